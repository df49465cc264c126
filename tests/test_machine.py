"""The machine in the loop (ilc.machine) against the virtual machine, over real localhost sockets.

Every server here listens on 127.0.0.1 with certificates made in the test,
and is stopped by its fixture; every wait has a time limit of a few seconds.
The equality test compares a machine run with the simulated run of the same
campaign: the virtual machine runs exactly the simulated trials (published
in SI units, so no unit conversion rounds), so the summaries agree to 1e-9.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ilc.campaign import load_campaign
from ilc.errors import CampaignError, MachineError
from ilc.loop.controller import SwitchedController
from ilc.loop.reference import references
from ilc.machine.security import make_certificate, make_pki
from ilc.machine.server import ServerSecurity, VirtualMachine, campaign_shot, node_map
from ilc.machine.shots import RecordedShot, ShotRejected, check_shot
from ilc.runs.runner import run_campaign

ROOT = Path(__file__).resolve().parents[1]

SIM = """
name: sim
extends: {root}/campaigns/paper.yaml
trajectories:
  duration: 1.6 s
  x: {{start: 0 mm, segments: [{{ramp: 55 mm/s, until: 1.6 s}}], smooth: 50 ms}}
  p: {{start: 77 bar, steps: [{{t: 1.38 s, value: 96 bar}}], rise: 80 ms}}
ilc: {{cycles: 3, relinearise: 1}}
expect: null
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def sim(tmp_path_factory, injection_fmu):
    d = tmp_path_factory.mktemp("sim")
    (d / "sim.yaml").write_text(SIM.format(root=ROOT))
    return d / "sim.yaml"


def _machine_campaign(d: Path, sim: Path, pki, port: int, si=True, **plant) -> Path:
    (d / "nodes.yaml").write_text(yaml.safe_dump(node_map(si=si)))
    spec = {"kind": "opcua", "endpoint": f"opc.tcp://127.0.0.1:{port}/ilc", "nodes": "nodes.yaml",
            "security": {"certificate": str(pki["client_cert"]), "private_key": str(pki["client_key"]),
                         "trust": [str(pki["server_cert"])]},
            "timeouts": {"connect": "3 s", "shot": "10 s", "reconnect": "2 s"}}
    for k, v in plant.items():
        spec[k] = v if not isinstance(v, dict) else {**spec.get(k, {}), **v}
    (d / "machine.yaml").write_text(yaml.safe_dump({"name": "mach", "extends": str(sim), "plant": spec,
                                                    "model": {"fmu": "default"}}))
    return d / "machine.yaml"


class _Server:
    """A virtual machine of ``sim`` on a free port; ``shot`` may be replaced to inject faults."""

    def __init__(self, sim: Path, pki, users=None, si=True):
        self.campaign = load_campaign(sim)
        self.real, self.close_plant, self.N, _ = campaign_shot(self.campaign)
        self.port = _port()
        self.fault = None
        self.vm = VirtualMachine(self._shot, self.N, f"opc.tcp://127.0.0.1:{self.port}/ilc",
                                 ServerSecurity(pki["server_cert"], pki["server_key"], users=users or {}), si=si)

    def _shot(self, j, u):
        return self.fault(j, u) if self.fault else self.real(j, u)

    def start(self):
        self.vm.start()
        return self

    def close(self):
        self.vm.close()
        self.close_plant()


@pytest.fixture
def server(sim, pki):
    s = _Server(sim, pki).start()
    yield s
    s.close()


# -- equality: the machine run is the simulated run ---------------------------------------------------

def test_a_run_on_the_virtual_machine_gives_the_simulated_summary(server, sim, pki, tmp_path):
    # with a pressure limit that holds: the safety check's model trials must not disturb the learning's model
    machine = run_campaign(load_campaign(_machine_campaign(tmp_path, sim, pki, server.port,
                                                           safety={"p_max": "500 bar"})))
    simulated = run_campaign(load_campaign(sim))
    assert machine.stopped == ""
    a, b = machine.summary, simulated.summary
    assert len(a) == len(b) == 3
    for col in ("J_ex", "J_ep", "e_x_max", "e_p_max"):     # the same trials, bit for bit: 1e-9 is slack
        np.testing.assert_allclose(a[col], b[col], rtol=1e-9, atol=0)
    assert list(a["k_switch"]) == list(b["k_switch"])
    assert server.vm.counter == 3


@pytest.mark.slow
def test_the_machine_campaign_on_the_virtual_machine_equals_its_simulation_without_noise(pki, tmp_path):
    """campaigns/machine.yaml (4 s, the perturbed plant) without its noise, 5 cycles, machine vs simulation."""
    d = tmp_path
    (d / "sim.yaml").write_text(yaml.safe_dump({"name": "sim", "extends": str(ROOT / "campaigns/machine.yaml"),
                                                "disturbances": [], "expect": None, "ilc": {"cycles": 5}}))
    s = _Server(d / "sim.yaml", pki).start()
    try:
        path = _machine_campaign(d, d / "sim.yaml", pki, s.port)
        data = yaml.safe_load(path.read_text())
        data["model"] = {"fmu": "default", "parameters": {}}
        path.write_text(yaml.safe_dump(data))
        machine = run_campaign(load_campaign(path))
        simulated = run_campaign(load_campaign(d / "sim.yaml"))
    finally:
        s.close()
    J = lambda r: (r.summary["J_ex"] + r.summary["J_ep"]).to_numpy()  # noqa: E731
    np.testing.assert_allclose(J(machine), J(simulated), rtol=1e-9, atol=0)


@pytest.mark.slow
def test_engineering_units_on_the_wire_agree_to_rounding(sim, pki, tmp_path):
    """mm, bar, 1/min on the wire (the shipped node map): each conversion rounds once, J agrees closely."""
    s = _Server(sim, pki, si=False).start()
    try:
        machine = run_campaign(load_campaign(_machine_campaign(tmp_path, sim, pki, s.port, si=False)))
    finally:
        s.close()
    simulated = run_campaign(load_campaign(sim))
    # one rounding per value and conversion (~1e-16 relative) grows through three learning steps
    np.testing.assert_allclose(machine.summary["J_ex"], simulated.summary["J_ex"], rtol=1e-6)


# -- faults -------------------------------------------------------------------------------------------

def test_a_machine_that_is_not_there_is_a_one_line_error(sim, pki, tmp_path):
    path = _machine_campaign(tmp_path, sim, pki, _port())
    with pytest.raises(MachineError, match="not reachable") as exc:
        run_campaign(load_campaign(path))
    assert "\n" not in str(exc.value)


def test_an_untrusted_server_certificate_is_refused(server, sim, pki, tmp_path):
    other = tmp_path / "other"
    make_certificate(other / "key.pem", other / "cert.der", "urn:someone:else", server=True)
    path = _machine_campaign(tmp_path, sim, pki, server.port, security={"trust": [str(other / "cert.der")]})
    with pytest.raises(MachineError, match="not on the trust list"):
        run_campaign(load_campaign(path))
    assert server.vm.counter == 0


def test_bad_credentials_are_refused_and_good_ones_are_not_printed(sim, pki, tmp_path, monkeypatch):
    s = _Server(sim, pki, users={"operator": "s3cret-pw"}).start()
    try:
        path = _machine_campaign(tmp_path, sim, pki, s.port, security={"credentials": {"env": "ILC_TEST"}})
        monkeypatch.setenv("ILC_TEST_USER", "operator")
        monkeypatch.setenv("ILC_TEST_PASSWORD", "wrong-pw")
        with pytest.raises(MachineError, match="refused") as exc:
            run_campaign(load_campaign(path))
        assert "wrong-pw" not in str(exc.value)
        monkeypatch.setenv("ILC_TEST_PASSWORD", "s3cret-pw")
        result = run_campaign(load_campaign(path).model_copy(update={"ilc": load_campaign(path).ilc.model_copy(
            update={"cycles": 1})}))
        assert result.stopped == "" and len(result.summary) == 1
        assert "s3cret-pw" not in (tmp_path / "machine.yaml").read_text()
    finally:
        s.close()


def test_a_shot_that_never_comes_stops_the_run_after_its_time_limit(server, sim, pki, tmp_path):
    from ilc.runs.session import create_store

    server.fault = lambda j, u: None if j == 2 else server.real(j, u)
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port, timeouts={"shot": "1 s"}))
    store = create_store(c, tmp_path / "run")
    t0 = time.monotonic()
    result = run_campaign(c, store)
    assert time.monotonic() - t0 < 30
    assert "no shot within 1 s" in result.stopped
    assert store.completed_cycles() == 1          # cycle 1 is on disk, and u_2 with it
    assert store.has_feedforward(2)


def test_a_shot_with_the_wrong_length_is_refused_kept_and_not_learned(server, sim, pki, tmp_path):
    from ilc.runs.session import create_store

    def short_once(j, u, seen=[]):
        out = dict(server.real(j, u))
        if j == 2 and not seen:
            seen.append(1)
            out["x"] = out["x"][:-5]
        return out

    server.fault = short_once
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port))
    store = create_store(c, tmp_path / "run")
    result = run_campaign(c, store)
    assert result.stopped == ""
    assert store.completed_cycles() == 3
    [kept] = (tmp_path / "run" / "machine").glob("rejected_0002_1.json")
    assert "x: expected 1601 samples, found 1596" in kept.read_text()
    # the refused shot was not learned: the summary equals the simulated run's
    np.testing.assert_allclose(result.summary["J_ex"], run_campaign(load_campaign(sim)).summary["J_ex"], rtol=1e-9)


def test_units_that_disagree_with_the_servers_engineering_units_are_refused(server, sim, pki, tmp_path):
    path = _machine_campaign(tmp_path, sim, pki, server.port)
    nodes = yaml.safe_load((tmp_path / "nodes.yaml").read_text())
    nodes["p"]["unit"] = "bar"                           # the server publishes Pa
    (tmp_path / "nodes.yaml").write_text(yaml.safe_dump(nodes))
    with pytest.raises(MachineError, match=r"nodes.p: the node map says bar, the server declares EngineeringUnits 'Pa'"):
        run_campaign(load_campaign(path))


@pytest.mark.slow
def test_a_connection_lost_mid_run_stops_with_the_cycles_on_disk_and_resumes(sim, pki, tmp_path):
    from ilc.runs.session import create_store, resume

    s = _Server(sim, pki).start()
    try:
        stop_after_first = threading.Event()

        def shot(j, u):
            out = s.real(j, u)
            if j == 2:
                stop_after_first.set()
                return None                               # the machine goes away during cycle 2
            return out

        s.fault = shot
        c = load_campaign(_machine_campaign(tmp_path, sim, pki, s.port))
        store = create_store(c, tmp_path / "run")
        stopper = threading.Thread(target=lambda: (stop_after_first.wait(20), s.vm.stop()))
        stopper.start()
        result = run_campaign(c, store)
        stopper.join(20)
        assert "the connection was lost and did not come back within 2 s" in result.stopped
        assert store.completed_cycles() == 1
        # the machine is back: the run resumes where it stopped and ends as the simulated one
        s.fault = None
        s.vm.start()
        resumed = resume(tmp_path / "run")
        assert resumed.stopped == "" and len(resumed.summary) == 3
        np.testing.assert_allclose(resumed.summary["J_ex"], run_campaign(load_campaign(sim)).summary["J_ex"],
                                   rtol=1e-9)
    finally:
        s.close()


def test_an_unsafe_feedforward_is_not_written(server, sim, pki, tmp_path):
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port, safety={"p_max": "78 bar"}))
    result = run_campaign(c)
    assert "the model predicts" in result.stopped and "above p_max = 78 bar" in result.stopped
    assert server.vm.counter == 0       # not even the first (zero) feedforward reached the machine


def test_dry_run_writes_no_feedforward(server, sim, pki, tmp_path):
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port, dry_run=True))
    result = run_campaign(c)
    assert result.stopped == ""
    # every shot ran with the machine's own (zero) table: the trials learned from had u_ff = 0
    for j in (1, 2, 3):
        assert np.all(result.trial(j).u_ff == 0.0)
    assert np.any(result.feedforward != 0.0)   # yet the learning computed and stored one


@pytest.mark.slow
def test_a_connection_that_comes_back_within_the_limit_loses_nothing(sim, pki, tmp_path):
    """The server goes away in the middle of cycle 2 and is back 1 s later: the run asks again and goes on."""
    s = _Server(sim, pki).start()
    try:
        def shot(j, u, once=[]):
            if j == 2 and not once:
                once.append(1)
                threading.Thread(target=lambda: (s.vm.stop(), time.sleep(1.0), s.vm.start())).start()
                return None                               # the request dies with the server
            return s.real(j, u)

        s.fault = shot
        c = load_campaign(_machine_campaign(tmp_path, sim, pki, s.port, timeouts={"reconnect": "20 s", "shot": "20 s"}))
        result = run_campaign(c)
        assert result.stopped == ""
        np.testing.assert_allclose(result.summary["J_ex"], run_campaign(load_campaign(sim)).summary["J_ex"],
                                   rtol=1e-9)
    finally:
        s.close()


def _server_value(s: _Server, kind: str):
    import asyncio

    return asyncio.run_coroutine_threadsafe(s.vm.nodes[kind].read_value(), s.vm._loop).result(5)


def _server_write(s: _Server, kind: str, value: int) -> None:
    import asyncio

    from asyncua import ua

    asyncio.run_coroutine_threadsafe(s.vm.nodes[kind].write_value(ua.Variant(value, ua.VariantType.Int32)),
                                     s.vm._loop).result(5)


def test_on_stop_zero_leaves_the_machine_with_a_zero_table(server, sim, pki, tmp_path):
    server.fault = lambda j, u: None if j == 2 else server.real(j, u)
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port, on_stop="zero", timeouts={"shot": "1 s"}))
    result = run_campaign(c)
    assert "no shot within 1 s" in result.stopped
    assert np.all(np.asarray(_server_value(server, "feedforward")) == 0.0)
    assert np.any(result.feedforward != 0.0)        # the learned one stays on disk for the resume


def test_approve_waits_for_the_operator_node(server, sim, pki, tmp_path):
    c = load_campaign(_machine_campaign(tmp_path, sim, pki, server.port, approve=True, timeouts={"shot": "3 s"}))
    c = c.model_copy(update={"ilc": c.ilc.model_copy(update={"cycles": 2})})
    _server_write(server, "approved", 1)                          # the operator approves cycle 1 only
    result = run_campaign(c)
    assert server.vm.counter == 1 and len(result.summary) == 1
    assert "the feedforward was not approved (nodes.approved did not become 2" in result.stopped


def test_approve_without_a_terminal_or_an_operator_node_is_refused(server, sim, pki, tmp_path):
    path = _machine_campaign(tmp_path, sim, pki, server.port, approve=True)
    nodes = yaml.safe_load((tmp_path / "nodes.yaml").read_text())
    del nodes["approved"]
    (tmp_path / "nodes.yaml").write_text(yaml.safe_dump(nodes))
    result = run_campaign(load_campaign(path))             # pytest's stdin is not a terminal
    assert "approve: true asks in the terminal, and there is none" in result.stopped
    assert server.vm.counter == 0


# -- the campaign's machine keys ----------------------------------------------------------------------

def test_an_insecure_connection_is_refused_unless_allowed(sim, pki, tmp_path):
    path = _machine_campaign(tmp_path, sim, pki, 4840, security={"policy": "None", "mode": "None"})
    with pytest.raises(CampaignError, match="allow_insecure: true"):
        load_campaign(path)
    path = _machine_campaign(tmp_path, sim, pki, 4840, security={"policy": "None", "mode": "None",
                                                                 "allow_insecure": True})
    assert load_campaign(path).plant.security.mode == "None"


def test_a_machine_campaign_needs_a_model(sim, pki, tmp_path):
    path = _machine_campaign(tmp_path, sim, pki, 4840)
    data = yaml.safe_load(path.read_text())
    del data["model"]
    (tmp_path / "paper_machine.yaml").write_text(yaml.safe_dump(data | {"extends": str(ROOT / "campaigns/paper.yaml")}))
    with pytest.raises(CampaignError, match="plant.kind: opcua needs a model: section, the FMU the learning linearises"):
        load_campaign(tmp_path / "paper_machine.yaml")


def test_the_shipped_machine_campaign_validates():
    from ilc.campaign import validate_campaign

    assert validate_campaign(ROOT / "campaigns/machine_opcua.yaml") == []
    c = load_campaign(ROOT / "campaigns/machine_opcua.yaml")
    assert c.plant.kind == "opcua" and c.plant.nodes.x.scale == 1e-3 and c.plant.security.policy == "Basic256Sha256"
    assert c.model.parameters["mould.K_melt"] == 1.5e9       # the nominal model, not machine.yaml's plant
    # its node map is the virtual machine's (the two cannot drift apart)
    shipped = yaml.safe_load((ROOT / "campaigns/machine_opcua.yaml").read_text())["plant"]["nodes"]
    full = lambda m: {k: ({"node": v} if isinstance(v, str) else full(v) if k == "record" else v)  # noqa: E731
                      for k, v in m.items()}
    assert full(shipped) == node_map()


# -- shot checks, without a server ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def grid(sim):
    c = load_campaign(sim)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min, c.controller.u_max)
    return c, references(c), ctl


def _shot(ref, **kw):
    base = dict(x=ref.w_x.copy(), p=np.linspace(0, 90e5, ref.N + 1), u_ff=np.zeros(ref.N), counter=1)
    return RecordedShot(**(base | kw))


def test_a_jittering_recorder_is_resampled_within_the_tolerance_and_refused_beyond(grid):
    c, ref, ctl = grid
    rng = np.random.default_rng(0)
    t = ref.t + rng.uniform(-0.1, 0.1, ref.N + 1) * ref.T_a
    t[0] = 0.0
    x_true = lambda tt: 0.01 * tt + 0.002 * tt ** 2   # noqa: E731  (smooth: linear interpolation errs by O(T_a^2))
    trial = check_shot(_shot(ref, x=x_true(t), time=t + 5.0), ref, ctl, _checks(), 0)
    # linear interpolation errs by at most max|x''|/8 h^2, h <= 1.4 T_a the largest spacing
    np.testing.assert_allclose(trial.x, x_true(ref.t), rtol=0, atol=0.004 / 8 * (1.4 * ref.T_a) ** 2)
    t_bad = ref.t.copy()
    t_bad[100] += 0.3 * ref.T_a
    with pytest.raises(ShotRejected, match="time: expected the samples within 0.2 T_a.*sample 100"):
        check_shot(_shot(ref, time=t_bad), ref, ctl, _checks(), 0)


def _checks():
    from ilc.campaign.resolved import ShotChecks

    return ShotChecks(time_tolerance=0.2, x=(-0.01, 1.0), p=(-1e6, 1e8), max_rejected=3)


def test_bad_shots_are_refused_with_their_reason(grid):
    _, ref, ctl = grid
    x = ref.w_x.copy()
    x[7] = np.nan
    with pytest.raises(ShotRejected, match="x: expected finite values, found nan at sample 7"):
        check_shot(_shot(ref, x=x), ref, ctl, _checks(), 0)
    with pytest.raises(ShotRejected, match=r"p: expected <= 1000 bar \(checks.p.max\)"):
        check_shot(_shot(ref, p=np.full(ref.N + 1, 2e8)), ref, ctl, _checks(), 0)
    with pytest.raises(ShotRejected, match="status: the controller marks the shot as bad"):
        check_shot(_shot(ref, status=3), ref, ctl, _checks(), 0)
    with pytest.raises(ShotRejected, match="shot_cycle: expected the shot that answered request 4"):
        check_shot(_shot(ref, cycle=3), ref, ctl, _checks(), 4)


def test_the_feedback_computed_from_a_shot_is_the_trials(grid):
    """A shot without u and u_r: the controller's output rebuilt from x, p equals run_trial's."""
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant

    c, ref, ctl = grid
    plant = open_plant(c.plant, ref.T_a)
    try:
        u_ff = np.full(ref.N, 100 / 60)
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u_ff, parameters=c.plant.parameters)
    finally:
        plant.close()
    rebuilt = check_shot(_shot(ref, x=trial.x, p=trial.p, u_ff=u_ff), ref, ctl, _checks(), 0)
    assert rebuilt.k_switch == trial.k_switch
    np.testing.assert_array_equal(rebuilt.u_r, trial.u_r)
    np.testing.assert_array_equal(rebuilt.u, trial.u)


# -- the folder exchange -------------------------------------------------------------------------------

def test_the_folder_exchange_learns_as_the_simulation_does(sim, tmp_path):
    import pandas as pd

    sim_c = load_campaign(sim)
    shot, close, N, _ = campaign_shot(sim_c)
    box = tmp_path / "exchange"
    box.mkdir()
    done = threading.Event()

    def rig():                                     # the rig: answers feedforward_<j> with shot_<j>
        j = 1
        while not done.is_set() and j <= 3:
            f = box / f"feedforward_{j}.csv"
            if not f.is_file():
                time.sleep(0.01)
                continue
            table = pd.read_csv(f)
            out = shot(j, table["u_ff [1/min]"].to_numpy() / 60.0)
            last = np.array([np.nan])
            frame = pd.DataFrame({"t [s]": out["time"], "x [m]": out["x"], "p [Pa]": out["p"],
                                  "u [1/s]": np.concatenate([out["u"], last]),
                                  "u_r [1/s]": np.concatenate([out["u_r"], last])})
            frame.to_csv(box / f".shot_{j}.tmp", index=False, float_format="%.17g")
            (box / f".shot_{j}.tmp").rename(box / f"shot_{j}.csv")
            j += 1

    (tmp_path / "folder.yaml").write_text(yaml.safe_dump({
        "name": "folder", "extends": str(sim), "model": {"fmu": "default"},
        "plant": {"kind": "folder", "path": "exchange", "timeouts": {"shot": "20 s"}}}))
    thread = threading.Thread(target=rig, daemon=True)
    thread.start()
    try:
        result = run_campaign(load_campaign(tmp_path / "folder.yaml"))
    finally:
        done.set()
        thread.join(10)
        close()
    assert result.stopped == ""
    np.testing.assert_allclose(result.summary["J_ep"], run_campaign(sim_c).summary["J_ep"], rtol=1e-9)


def test_a_folder_shot_without_units_in_its_header_is_refused_and_kept(sim, tmp_path):
    import pandas as pd

    box = tmp_path / "exchange"
    box.mkdir()
    N = load_campaign(sim).trajectories.N
    (tmp_path / "folder.yaml").write_text(yaml.safe_dump({
        "name": "folder", "extends": str(sim), "model": {"fmu": "default"},
        "plant": {"kind": "folder", "path": "exchange", "checks": {"max_rejected": 1}, "timeouts": {"shot": "10 s"}}}))
    pd.DataFrame({"t": np.arange(N + 1) * 1e-3, "x [mm]": 0.0, "p [bar]": 0.0}).to_csv(box / "shot_1.csv", index=False)
    result = run_campaign(load_campaign(tmp_path / "folder.yaml"))
    assert "column 't' has no [unit] in its header" in result.stopped
    assert (box / "feedforward_1.csv").is_file() and (box / "shot_1.rejected_1.csv").is_file()
    header = (box / "feedforward_1.csv").read_text().splitlines()[0]
    assert header == "k,t [s],u_ff [1/min]"


# -- the two terminals ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_ilc_machine_serve_and_ilc_run_in_two_processes(sim, tmp_path):
    """`ilc machine serve` in one process, `ilc run` of a machine campaign in another, as docs/machine.md says."""
    import subprocess
    import sys

    port = _port()
    ilc = [str(Path(sys.executable).parent / "ilc")]
    server = subprocess.Popen([*ilc, "machine", "serve", str(sim), "--endpoint", f"opc.tcp://127.0.0.1:{port}/ilc",
                               "--pki", str(tmp_path / "pki"), "--si"], cwd=tmp_path,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for _ in range(600):                    # until it says where it listens (60 s at most)
            line = server.stdout.readline()
            if "Ctrl-C stops it" in line or server.poll() is not None:
                break
        assert server.poll() is None, "the virtual machine did not start"
        pki = {"client_cert": tmp_path / "pki/client_cert.der", "client_key": tmp_path / "pki/client_key.pem",
               "server_cert": tmp_path / "pki/server_cert.der"}
        path = _machine_campaign(tmp_path, sim, pki, port)
        run = subprocess.run([*ilc, "run", str(path), "--out", str(tmp_path / "run"), "--no-report", "--quiet"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
    finally:
        server.terminate()
        server.wait(20)
    import pandas as pd

    summary = pd.read_csv(tmp_path / "run" / "summary.csv")
    np.testing.assert_allclose(summary["J_ex"], run_campaign(load_campaign(sim)).summary["J_ex"], rtol=1e-9)


def test_credentials_from_a_file_and_the_password_never_shows(tmp_path, monkeypatch):
    from ilc.campaign.resolved import Credentials
    from ilc.machine.security import load_credentials

    f = tmp_path / "login.yaml"
    f.write_text("user: operator\npassword: hunter2-pw\n")
    login = load_credentials(Credentials(env=None, file=str(f)))
    assert login.user == "operator" and login.password.reveal() == "hunter2-pw"
    assert "hunter2" not in repr(login) and "hunter2" not in str(login.password)
    f.write_text("user: operator\n")
    with pytest.raises(MachineError, match="expected a mapping with the strings user and password"):
        load_credentials(Credentials(env=None, file=str(f)))


def test_ilc_run_of_an_unreachable_machine_prints_one_red_line(sim, pki, tmp_path):
    from click.testing import CliRunner

    from ilc.cli import cli

    path = _machine_campaign(tmp_path, sim, pki, _port())
    result = CliRunner().invoke(cli, ["run", str(path), "--out", str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: opc.tcp://127.0.0.1:") and "not reachable" in lines[0]
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())


@pytest.mark.slow
def test_the_shipped_machine_campaign_passes_its_expectations_on_the_virtual_machine(pki, tmp_path, injection_fmu):
    """campaigns/machine_opcua.yaml, whole (100 cycles), against `ilc machine serve campaigns/machine.yaml`."""
    from ilc.runs.expect import PASSED
    from ilc.runs.session import run_new

    s = _Server(ROOT / "campaigns/machine.yaml", pki, si=False).start()
    try:
        c = load_campaign(ROOT / "campaigns/machine_opcua.yaml", overrides={"plant": {
            "endpoint": f"opc.tcp://127.0.0.1:{s.port}/ilc",
            "security": {"certificate": str(pki["client_cert"]), "private_key": str(pki["client_key"]),
                         "trust": [str(pki["server_cert"])]}}})
        result = run_new(c, tmp_path / "run")
    finally:
        s.close()
    outcomes = result.check()
    bad = [o.line() for o in outcomes if o.status != PASSED]
    assert not bad, "\n".join(bad)
    assert len(outcomes) >= 3


def test_the_safety_check_predicts_with_the_parameters_fitted_to_the_machines_cycle_1(sim, pki, tmp_path,
                                                                                      monkeypatch):
    """A machine whose drive is twice as slow as the model's, a campaign with model.fit: from cycle 2 the check
    of each feedforward before it is written runs the model with the fitted time constants, not the nominal."""
    import ilc.machine.plant as machine_plant

    slow = tmp_path / "slow.yaml"
    slow.write_text(yaml.safe_dump({"name": "slow", "extends": str(sim),
                                    "plant": {"parameters": {"drive.T_0": "40 ms", "drive.T_1": "60 ms"}}}))
    seen = []
    check = machine_plant.check_feedforward

    def recording(u_ff, j, campaign, ref, controller, model, parameters=None):
        seen.append((j, None if parameters is None else dict(parameters)))
        return check(u_ff, j, campaign, ref, controller, model, parameters)
    monkeypatch.setattr(machine_plant, "check_feedforward", recording)
    s = _Server(slow, pki).start()
    try:
        path = _machine_campaign(tmp_path, sim, pki, s.port, safety={"p_max": "500 bar"})
        spec = yaml.safe_load(path.read_text())
        spec["model"]["fit"] = {"parameters": ["drive.T_0", "drive.T_1"]}
        spec["ilc"] = {"cycles": 2}
        path.write_text(yaml.safe_dump(spec))
        result = run_campaign(load_campaign(path))
    finally:
        s.close()
    assert result.stopped == ""
    assert [j for j, _ in seen] == [1, 2]
    fitted = seen[1][1]
    assert fitted is not None, "cycle 2's check ran with the campaign's parameters, not the fitted ones"
    assert fitted["drive.T_0"] == pytest.approx(0.040, rel=0.1) and fitted["drive.T_1"] == pytest.approx(0.060, rel=0.1)
    assert seen[0][1] is None or seen[0][1].get("drive.T_1", 0.030) == pytest.approx(0.030, rel=1e-6)
