"""A crashing FMU in a worker process ends the trial, not the campaign."""

from pathlib import Path

import numpy as np
import pytest

from ilc.loop.controller import SwitchedController
from ilc.errors import FmuError
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.trial import INTEGRATION_FAILED, OK, run_trial
from ilc.plant.isolated import IsolatedPlant
from tests.fmus.build import linear_campaign_yaml, linear_start_values
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

T_A, N = 0.01, 100
ROLES = {"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}
CTL = SwitchedController(1.0, 1.0, 1e9, -10.0, 10.0)


def trial(plant, params):
    t = np.arange(N + 1) * T_A
    return run_trial(plant, CTL, t, t, t, np.ones(N), params)


def test_isolated_plant_gives_the_same_trial(linear_fmi2_fmu):
    params = linear_start_values([[-1.0, 0.5], [0.0, -2.0]], [1.0, 1.0], np.eye(2))
    fmu = linear_fmi2_fmu(n=2, q=2)
    with ModelExchangePlant(fmu, ROLES, T_A) as here, IsolatedPlant(fmu, ROLES, T_A) as there:
        assert there.compiled and there.n_states == 2
        a, b = trial(here, params), trial(there, params)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)


def test_a_crashing_fmu_ends_the_trial_and_the_worker_restarts(linear_fmi2_fmu):
    fmu = linear_fmi2_fmu(n=2, q=2)
    crash = linear_start_values(-np.eye(2), [1.0, 1.0], np.eye(2)) | {"crash_after": 0.5}
    with IsolatedPlant(fmu, ROLES, T_A) as plant:
        tr = trial(plant, crash)          # abort() inside the FMU after t = 0.5 s
        assert tr.status == INTEGRATION_FAILED
        assert "worker process died (signal SIGABRT)" in tr.message
        ok = trial(plant, crash | {"crash_after": 1e300})   # a fresh worker serves the next trial
        assert ok.status == OK


def test_errors_in_the_worker_keep_their_message(linear_fmi2_fmu):
    with pytest.raises(FmuError, match="role x: expected a variable of .*found 'nope'"):
        IsolatedPlant(linear_fmi2_fmu(n=2, q=2), {**ROLES, "x": VarSpec("nope", 1.0)}, T_A)


def _vendor_campaign(fmu, path, extra: str = "") -> Path:
    """A vendor FMU (FMI 2.0, its own names) swapped in by YAML, isolated."""
    path.write_text(linear_campaign_yaml(
        fmu, "vendor", "{cycles: 5}", plant_extra="  isolate: true\n" + extra,
        tail="disturbances:\n  - {kind: parameters, cycles: [3], parameters: {crash_after: 0.5, hang_after: 0.5}}\n"))
    return path


def test_campaign_with_a_vendor_fmu_that_crashes_stops_cleanly(linear_fmi2_fmu, tmp_path):
    """The vendor FMU crashes in cycle 3."""
    from ilc.api import run
    from ilc.runs.store import RunStore

    campaign = _vendor_campaign(linear_fmi2_fmu(n=2, q=2), tmp_path / "vendor.yaml")
    campaign.write_text(campaign.read_text().replace(", hang_after: 0.5", ""))
    res = run(campaign, out=tmp_path / "run", report=True)
    assert "cycle 3" in res.stopped and "worker process died (signal SIGABRT)" in res.stopped
    store = RunStore.open(tmp_path / "run")
    df = store.summary()
    assert list(df.cycle) == [1, 2, 3] and list(df.status) == ["ok", "ok", "integration_failed"]
    assert (tmp_path / "run" / "report.html").exists()


# ------------------------------------------------------------- hangs (issue 8, item 1)

HANG = linear_start_values(-np.eye(2), [1.0, 1.0], np.eye(2)) | {"hang_after": 0.5}


def _alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (a zombie waiting for its reaper does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pid: int, limit: float = 20.0) -> bool:
    """Wait (not a timed assert: the limit only bounds a failing test) until ``pid`` is gone."""
    import time

    end = time.monotonic() + limit
    while time.monotonic() < end:
        if not _alive(pid):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_a_hanging_fmu_times_out_and_the_worker_restarts(linear_fmi2_fmu):
    fmu = linear_fmi2_fmu(n=2, q=2)
    with IsolatedPlant(fmu, ROLES, T_A, timeout=3.0) as plant:
        hung = plant.worker_pid
        tr = trial(plant, HANG)            # der(x) spins forever after t = 0.5 s
        assert tr.status == INTEGRATION_FAILED
        assert f"{fmu}: no answer within 3 s while calling closed_loop (plant.timeout)" in tr.message
        assert "its worker process was killed. Raise plant.timeout if the FMU is just slow" in tr.message
        assert not _alive(hung)                                   # killed, not left spinning
        ok = trial(plant, HANG | {"hang_after": 1e300})           # a fresh worker serves the next trial
        assert ok.status == OK and plant.worker_pid != hung


@pytest.mark.slow
def test_timeout_is_typed_outside_a_trial(linear_fmi2_fmu):
    from ilc.errors import FmuTimeoutError

    with IsolatedPlant(linear_fmi2_fmu(n=2, q=2), ROLES, T_A, timeout=2.0) as plant:
        plant.reset(HANG | {"hang_after": -1.0})
        with pytest.raises(FmuTimeoutError, match="no answer within 2 s while calling step"):
            plant.step(0.0)
    with pytest.raises(ValueError, match="timeout must be > 0 seconds or None, got 0"):
        IsolatedPlant(linear_fmi2_fmu(n=2, q=2), ROLES, T_A, timeout=0)


_PARENT = """
import sys, numpy as np
sys.path.insert(0, {root!r})
from ilc.plant.description import VarSpec
from ilc.plant.isolated import IsolatedPlant
plant = IsolatedPlant({fmu!r}, {{"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}}, 0.01)
plant.reset({params!r})
print(plant.worker_pid, flush=True)
try:
    plant.step(0.0)                       # never returns: the FMU spins
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
"""


def _hanging_parent(fmu):
    import subprocess
    import sys
    from pathlib import Path

    code = _PARENT.format(root=str(Path(__file__).resolve().parents[1]), fmu=str(fmu),
                          params=HANG | {"hang_after": -1.0})
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())
    assert _alive(worker)
    return parent, worker


def test_a_killed_parent_leaves_no_worker(linear_fmi2_fmu):
    """SIGKILL the campaign while its FMU spins in the worker: the worker must not outlive it."""
    import signal

    parent, worker = _hanging_parent(linear_fmi2_fmu(n=2, q=2))
    parent.send_signal(signal.SIGKILL)
    parent.wait(30)
    assert _wait_gone(worker), f"worker {worker} survived its parent"


def test_ctrl_c_works_while_the_fmu_hangs(linear_fmi2_fmu):
    import signal
    import time

    parent, worker = _hanging_parent(linear_fmi2_fmu(n=2, q=2))
    time.sleep(0.5)                        # let the step reach the FMU
    parent.send_signal(signal.SIGINT)
    assert parent.wait(30) == 130 and parent.stdout.read() == "interrupted\n"
    assert _wait_gone(worker)


def _orphan(conn):
    from ilc.plant.isolated import _follow_parent

    conn.send("started")
    _follow_parent(parent_pid=-1)          # not our parent: as if it had died and we were re-parented
    import time
    time.sleep(60)                         # the watchdog must end this with exit code 1


def test_the_watchdog_ends_an_orphaned_worker():
    """Without PR_SET_PDEATHSIG (not Linux), the watchdog thread alone ends the worker."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe()
    proc = ctx.Process(target=_orphan, args=(b,))
    proc.start()
    b.close()
    assert a.recv() == "started"
    proc.join(20)
    assert proc.exitcode == 1


@pytest.mark.slow
def test_campaign_with_a_vendor_fmu_that_hangs_stops_within_its_time_limit(linear_fmi2_fmu, tmp_path):
    """The vendor FMU spins forever in cycle 3; plant.timeout: 3 s ends the trial, the campaign stops
    cleanly with cycles 1-3 on disk, exit 1 through the CLI (that the killed worker is gone is
    test_a_hanging_fmu_times_out_and_the_worker_restarts)."""
    import subprocess
    import sys
    from pathlib import Path

    from ilc.runs.store import RunStore

    campaign = _vendor_campaign(linear_fmi2_fmu(n=2, q=2), tmp_path / "vendor.yaml",
                                extra="  timeout: 3 s\n")
    campaign.write_text(campaign.read_text().replace("crash_after: 0.5, ", ""))
    r = subprocess.run([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(tmp_path / "run"),
                        "--quiet"], capture_output=True, text=True, timeout=300,     # bounds a failing test only
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "cycle 3" in r.stderr and "no answer within 3 s while calling closed_loop (plant.timeout)" in r.stderr
    df = RunStore.open(tmp_path / "run").summary()
    assert list(df.cycle) == [1, 2, 3] and list(df.status) == ["ok", "ok", "integration_failed"]
    assert (tmp_path / "run" / "report.html").exists()


# ------------------------------------------- no unpacked FMU left behind (issue 8, item 1)

def test_a_killed_process_leaves_no_unpacked_fmu_in_the_temp_directory(linear_fmi2_fmu, tmp_path, fmu_cache):
    """The FMU is unpacked once into the cache, named by its sha256: SIGKILL leaves nothing in TMPDIR,
    and the next plant of the same FMU reuses the folder."""
    import os
    import signal
    import subprocess
    import sys

    from ilc.plant.description import FmuDescription
    from ilc.plant.instance import unpacked

    fmu = linear_fmi2_fmu(n=2, q=2)
    tmp = tmp_path / "tmpdir"
    tmp.mkdir()
    parent = subprocess.Popen([sys.executable, "-c", _IN_PROCESS.format(root=str(Path(__file__).resolve().parents[1]),
                                                                         fmu=str(fmu))],
                              stdout=subprocess.PIPE, text=True, env={**os.environ, "TMPDIR": str(tmp)})
    folder = Path(parent.stdout.readline().strip())
    parent.send_signal(signal.SIGKILL)
    parent.wait(30)
    assert list(tmp.iterdir()) == []                      # nothing in the temp directory
    assert folder.parent == fmu_cache and folder.name == __import__("hashlib").sha256(fmu.read_bytes()).hexdigest()
    assert (folder / "modelDescription.xml").is_file()
    assert unpacked(FmuDescription(fmu).path) == folder   # reused, not unpacked again
    assert not [d for d in fmu_cache.iterdir() if d.name.startswith(".")]


_IN_PROCESS = """
import sys, time
sys.path.insert(0, {root!r})
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
plant = ModelExchangePlant({fmu!r}, {{"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}}, 0.01)
import ilc.plant.instance, gc
inst = next(o for o in gc.get_objects() if isinstance(o, ilc.plant.instance.FmuInstance))
print(inst.unzipdir, flush=True)
time.sleep(60)
"""
