"""Sweeps under faults: killed and aborting workers, hangs and Ctrl-C, a second sweep, bad schedulers,
grids too large, sweeps whose variants all fail; what the progress and the reports say of them.

The fault tests use real Dask (a ``LocalCluster`` of worker processes on 127.0.0.1) and the linear
FMI 2.0 test FMU (tests/fmus/linear_fmi2), whose parameters ``crash_after`` (abort()) and
``hang_after`` (spins in C) make a variant crash or hang at a chosen time.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
import warnings
from pathlib import Path

import pandas as pd
import pytest

from ilc.errors import RunError
from ilc.sweep import load_sweep, validate_sweep
from ilc.sweep import execute
from ilc.sweep.execute import SweepLock, check_scheduler, run_sweep
from ilc.sweep.results import read_records
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

ROOT = Path(__file__).resolve().parents[1]
MACHINE = ROOT / "campaigns" / "machine.yaml"
ILC = [str(Path(sys.executable).with_name("ilc"))]


def write(tmp_path: Path, body: str, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body), encoding="utf-8")
    return p


def linear_sweep(tmp_path: Path, fmu: Path, grid: str, cycles: int = 3, name: str = "lin",
                 T_a: str = "10 ms") -> Path:
    """A sweep over the linear test FMU's campaign (1 s of ``T_a`` samples); ``grid``: its grid: lines."""
    from tests.fmus.build import linear_campaign_yaml

    text = linear_campaign_yaml(fmu, "vendor", ilc=f"{{cycles: {cycles}}}").replace("T_a: 10 ms", f"T_a: {T_a}")
    base = write(tmp_path, text, "vendor.yaml")
    return write(tmp_path, f"name: {name}\nbase: {base}\ngrid:\n{grid}", f"{name}.yaml")


def one_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, text
    return lines[0]


# --------------------------------------------------------------------------
# validation: as strict as a campaign's, and fast for large grids

def test_a_misspelt_fmu_parameter_in_a_grid_gets_the_closest_names(tmp_path, injection_fmu):
    p = write(tmp_path, f"""\
name: typo
base: {MACHINE}
grid:
  ilc.eta: [0.1, 0.2]
  plant.parameters.mould.K_mlet: [1.2 GPa, 1.5 GPa]
""")
    problems = validate_sweep(p)
    assert len(problems) == 1, problems
    assert problems[0].startswith(f"{p}:5: plant.parameters[\"mould.K_mlet\"]: expected a parameter of ")
    assert "closest: mould.K_melt" in problems[0]
    # the same typo in a campaign reads the same
    from ilc.campaign import validate_campaign
    camp = write(tmp_path, f"extends: {MACHINE}\nname: typo\nplant:\n  parameters:\n    mould.K_mlet: 1.2 GPa\n",
                 "c.yaml")
    assert [q.split(": ", 1)[1] for q in validate_campaign(camp)] == [problems[0].split(": ", 1)[1]]


def test_a_grid_above_the_limit_is_refused_before_it_is_made(tmp_path):
    values = ", ".join(str(0.001 * (i + 1)) for i in range(100))
    qs = ", ".join(f"{1e-7 * (i + 1):g}" for i in range(100))
    ps = ", ".join(f"{0.01 * (i + 1):.2f} bar" for i in range(100))
    p = write(tmp_path, f"name: big\nbase: {MACHINE}\ngrid:\n  ilc.eta: [{values}]\n  ilc.q_u: [{qs}]\n"
                        f"  noise.p: [{ps}]\n")
    # 10^6 variants: refused from the lengths of the lists (the expansion would take minutes and GBs)
    assert validate_sweep(p, check_fmu=False) == [
        f"{p}:3: grid: expected at most 20000 variants in one sweep, found 1000000 (100 x 100 x 100); "
        "split it into several sweep files"]


def test_a_large_grid_is_validated_one_variant_per_value_and_finds_a_bad_value(tmp_path, monkeypatch):
    """Above FULL_CHECK variants validate resolves a few (every value of every key in one of them):
    a bad value deep in the third list is still found, at its line."""
    from ilc.sweep import spec

    monkeypatch.setattr(spec, "FULL_CHECK", 10)
    etas = ", ".join(f"{0.01 * (i + 1):.2f}" for i in range(20))
    p = write(tmp_path, f"name: mid\nbase: {MACHINE}\ngrid:\n  ilc.eta: [{etas}]\n  ilc.q_u: [1.0e-6, 2.0e-6]\n"
                        "  noise.p: [0.1 bar, 0.2 bar, -1 bar]\n")
    calls = []
    real = spec._Base.variant
    monkeypatch.setattr(spec._Base, "variant", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    problems = validate_sweep(p, check_fmu=False)
    assert len(calls) == 20                       # max(20, 2, 3), not 20 x 2 x 3
    assert problems == [f"{p}:6: disturbances[0].p: expected a pressure >= 0, found -1 bar"]
    with pytest.raises(Exception, match="-1 bar"):   # the run resolves every variant
        load_sweep(p, check_fmu=False)


def test_two_grid_values_that_are_one_value_are_named(tmp_path):
    p = write(tmp_path, f"name: dup\nbase: {MACHINE}\ngrid:\n  plant.parameters.mould.K_melt: [1.5 GPa, 1500 MPa]\n")
    problems = validate_sweep(p, check_fmu=False)
    assert any(f"{p}:4: grid.plant.parameters.mould.K_melt" in q or ":4:" in q for q in problems), problems
    assert any("1500 MPa, the same as item 0 (1.5 GPa)" in q for q in problems), problems


def test_a_sweep_over_a_machine_campaign_is_one_line_at_its_plant_kind(tmp_path, injection_fmu):
    """A machine (plant.kind opcua or folder) runs one campaign at a time: refused before anything runs."""
    from click.testing import CliRunner

    from ilc.cli import cli

    opcua = ROOT / "campaigns" / "machine_opcua.yaml"
    folder = write(tmp_path, f"extends: {MACHINE}\nname: rig\nplant:\n  kind: folder\n  path: {tmp_path / 'x'}\n",
                   "rig.yaml")
    for base, kind in ((opcua, "opcua"), (folder, "folder")):
        line = next(i for i, t in enumerate(base.read_text().splitlines(), 1) if t.strip() == f"kind: {kind}")
        sweep = write(tmp_path, f"name: m\nbase: {base}\ngrid:\n  ilc.eta: [0.1, 0.2]\n")
        expect = (f"{base.name}:{line}: plant.kind: expected a simulated plant (fmu) in a sweep's variants, "
                  f"found {kind}: a machine runs one campaign at a time")
        for check_fmu in (False, True):
            problems = validate_sweep(sweep, check_fmu=check_fmu)
            assert len(problems) == 1 and expect in problems[0], problems
        out = tmp_path / "out"
        r = CliRunner().invoke(cli, ["sweep", str(sweep), "--workers", "0", "--out", str(out), "--quiet"])
        # the sweep file's error, as any of its problems: its name, then the one problem
        assert r.exit_code == 1 and r.output.startswith(f"error: {sweep}: 1 problem\n"), r.output
        assert expect in one_line(r.output.split("\n", 1)[1]), r.output
        assert "Traceback" not in r.output and not out.exists()


# --------------------------------------------------------------------------
# faults of the infrastructure: a killed worker, an aborting FMU

class Killer(threading.Thread):
    """SIGKILLs the Dask worker process running the variant ``key`` (up to ``times`` times),
    once the variant has made its run directory (it is running, not only assigned)."""

    def __init__(self, client, key: str, times: int, out: Path):
        super().__init__(daemon=True)
        self.client, self.key, self.times, self.kills = client, key, times, 0
        self.run_dir = out / "variants" / key
        self.stop = threading.Event()
        self.seen: set[str] = set()

    def run(self):
        while not self.stop.is_set() and self.kills < self.times:
            try:
                processing = self.client.processing()
            except Exception:  # noqa: BLE001 - the cluster is closing
                return
            for addr, keys in processing.items():
                mine = [k for k in keys if str(k).startswith(f"variant-{self.key}-") and k not in self.seen]
                if mine and self.run_dir.is_dir():
                    pid = self.client.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    self.seen.update(mine)
                    self.kills += 1
            time.sleep(0.02)


@pytest.fixture
def cluster2():
    """Two workers as `ilc sweep --workers 2` starts them (the scheduler's settings included)."""
    import dask
    from distributed import Client, LocalCluster

    with dask.config.set(execute.DASK_CONFIG), LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                      silence_logs=50) as cluster, Client(cluster, set_as_default=False) as client:
        yield client


@pytest.mark.slow
def test_a_killed_worker_costs_its_variant_a_retry_and_no_other_variant_anything(tmp_path, linear_fmi2_fmu,
                                                                                 cluster2):
    # 30 cycles of N = 1000: about 0.5 s a variant, long enough to be killed mid-run
    s = load_sweep(linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.5, 0.6, 0.7, 0.8]\n",
                                cycles=30, T_a="1 ms"))
    target = s.variants[1].key
    killer = Killer(cluster2, target, times=1, out=tmp_path / "out")
    killer.start()
    t = run_sweep(s, out=tmp_path / "out", client=cluster2, progress=False, report=False).table
    killer.stop.set()
    assert killer.kills == 1
    assert list(t["status"]) == ["ok"] * 4 and list(t["cycles"]) == [30] * 4
    tries = {k: r["tries"] for k, r in read_records(tmp_path / "out").items()}
    assert tries == {v.key: (2 if v.key == target else 1) for v in s.variants}
    # the retried variant's result is the one an undisturbed run gives (serially, in a child process)
    serial = run_sweep(s, out=tmp_path / "serial", workers=0, progress=False, report=False).table
    cols = [c for c in t.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(t[cols], serial[cols], check_exact=True)


@pytest.mark.slow
def test_a_variant_killed_on_every_try_is_lost_and_a_rerun_tries_it_again(tmp_path, linear_fmi2_fmu, cluster2):
    s = load_sweep(linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.5, 0.6, 0.7]\n", cycles=30,
                                T_a="1 ms"))
    target = s.variants[0].key
    killer = Killer(cluster2, target, times=execute.TRIES, out=tmp_path / "out")
    killer.start()
    out = tmp_path / "out"
    t = run_sweep(s, out=out, client=cluster2, progress=False, report=False).table
    killer.stop.set()
    assert killer.kills == execute.TRIES == 3
    assert list(t["status"]) == ["lost", "ok", "ok"]
    assert t.loc[0, "reason"].startswith("its worker process died 3 times while running it (Dask: KilledWorker)")
    assert "rerun the sweep to try it again" in t.loc[0, "reason"]
    rerun = run_sweep(s, out=out, client=cluster2, progress=False, report=False)
    assert rerun.ran == (target,) and list(rerun.table["status"]) == ["ok"] * 3


@pytest.mark.slow
@pytest.mark.parametrize("workers", [2, 0])
def test_an_aborting_fmu_fails_its_variant_alone(tmp_path, linear_fmi2_fmu, workers):
    """abort() in the FMU (not isolated) kills the process running the variant: with two workers
    no other variant is touched (none waits on that worker), serially the sweep goes on in a new
    child process; the reason says what killed it (faulthandler's line)."""
    grid = "  plant.parameters.crash_after: [1.0e300, 0.5, 1.0e299, 1.0e298, 1.0e297]\n"
    s = load_sweep(linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), grid))
    t = run_sweep(s, out=tmp_path / "out", workers=workers, progress=False, report=False).table
    assert list(t["status"]) == ["ok", "failed", "ok", "ok", "ok"]
    assert list(t["cycles"]) == [3, 0, 3, 3, 3]
    assert t.loc[1, "reason"].startswith("the process running it died: Fatal Python error: Aborted (")
    assert ("killed by SIGABRT" if workers == 0 else "KilledWorker") in t.loc[1, "reason"]
    fault = tmp_path / "out" / "faults" / f"{t.loc[1, 'key']}.txt"
    assert "Fatal Python error: Aborted" in fault.read_text()
    # an aborting FMU is the variant's own fault: tried once, and done (a rerun does not run it again)
    assert {r["tries"] for r in read_records(tmp_path / "out").values()} == {1}
    assert not [f for f in (tmp_path / "out" / "faults").iterdir() if f.name != fault.name]


# --------------------------------------------------------------------------
# the sweep directory: one sweep at a time

def test_a_second_sweep_into_the_same_directory_is_refused_with_the_holders_pid(tmp_path, linear_fmi2_fmu):
    s = load_sweep(linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.5]\n"), check_fmu=False)
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""\
        import sys, time
        from ilc.sweep.execute import SweepLock
        with SweepLock({str(out)!r}):
            print("locked", flush=True)
            time.sleep(60)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunError, match=rf"another sweep \(pid {holder.pid}\) is running into this directory"):
            run_sweep(s, out=out, workers=0, progress=False, report=False)
        assert sorted(p.name for p in out.iterdir()) == ["sweep.lock"]   # nothing of the sweep's written
    finally:
        holder.kill()
        holder.wait()
    # the holder gone (its flock with it), the directory is free again
    with SweepLock(out):
        assert (out / "sweep.lock").read_text().strip() == str(os.getpid())


# --------------------------------------------------------------------------
# scheduler addresses: checked up front, a line and a time limit, nothing written

@pytest.fixture(params=[b"", b"HTTP/1.1 200 OK\r\nContent-Length: 5\r\n\r\nhello"], ids=["silent", "http"])
def other_server(request):
    """Something that is not Dask: accepts connections and never answers, or answers as a web server."""
    answer = request.param
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    conns = []
    stop = threading.Event()

    def serve():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                conns.append(srv.accept()[0])
                if answer:
                    conns[-1].sendall(answer)
            except OSError:
                pass

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}", bool(answer)
    stop.set()
    th.join()
    for c in conns:
        c.close()
    srv.close()


def test_a_scheduler_address_that_is_not_one_is_one_line_and_writes_nothing(tmp_path, other_server):
    from click.testing import CliRunner

    from ilc.cli import cli

    sweep = write(tmp_path, f"name: one\nbase: {MACHINE}\ngrid:\n  ilc.eta: [0.15]\n")
    for address, expect in (("notanaddress", "--scheduler notanaddress: expected a Dask scheduler address such "
                                             "as tcp://10.0.0.5:8786, found 'notanaddress'"),
                            ("tcp://127.0.0.1:1", "--scheduler tcp://127.0.0.1:1: nothing answers at 127.0.0.1:1 "
                                                  "within 10 s (Connection refused)")):
        out = tmp_path / "out"
        t0 = time.monotonic()
        r = CliRunner().invoke(cli, ["sweep", str(sweep), "--scheduler", address, "--out", str(out)])
        assert time.monotonic() - t0 < 30
        assert r.exit_code == 1 and one_line(r.output).startswith(f"error: {expect}"), r.output
        assert "Traceback" not in r.output and not out.exists()
    # a server that is not Dask: silent, the handshake's time limit (2 + 5 s here), then a line; a web
    # server's answer read as a Dask frame, a line at once
    address, answers = other_server
    t0 = time.monotonic()
    expect = ("something answers there, but not as a Dask scheduler" if answers else
              r"something answers at 127.0.0.1:\d+, but no Dask scheduler handshake came within 7 s")
    with pytest.raises(RunError, match=rf"--scheduler {address}: {expect}"):
        check_scheduler(address, timeout=2)
    assert time.monotonic() - t0 < 15


# --------------------------------------------------------------------------
# Ctrl-C: within seconds, one line, the right advice, nothing left running

def _alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["2", "0"])
def test_ctrl_c_ends_a_sweep_with_a_hanging_variant_within_seconds(tmp_path, linear_fmi2_fmu, workers):
    """SIGINT to the sweep's process group, as a terminal's Ctrl-C sends it, while one variant spins
    inside its FMU (hang_after; in the worker's process, not isolated)."""
    sweep = linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  plant.parameters.hang_after: [1.0e300, 0.3]\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([*ILC, "sweep", str(sweep), "--workers", workers, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        hanging = load_sweep(sweep, check_fmu=False).variants[1].key
        deadline = time.monotonic() + 120
        # the healthy variant done and the hanging one started
        while not ((out / "variants" / hanging).is_dir() and len(read_records(out)) == 1):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.2)
        time.sleep(1.0)
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, (stdout, stderr)
    assert took < 20   # "within seconds": a generous bound on a loaded 2-core machine
    assert one_line(stderr) == (f"interrupted: 1 of 2 variants have their result in {out}; "
                                f"continue with `ilc sweep {sweep} --out {out}`")
    assert "--resume" not in stderr and "Traceback" not in stdout + stderr
    # nothing of the sweep's is left running (its workers and their children are in its process group)
    end = time.monotonic() + 15
    while _alive(proc.pid) and time.monotonic() < end:
        time.sleep(0.2)
    assert not _alive(proc.pid)
    assert list(read_records(out)) == [load_sweep(sweep, check_fmu=False).variants[0].key]


# --------------------------------------------------------------------------
# what the sweep says: exit codes, progress, reports

@pytest.mark.slow
def test_a_sweep_whose_variants_all_fail_exits_1_without_warnings_or_empty_figures(tmp_path, linear_fmi2_fmu):
    from click.testing import CliRunner

    from ilc.cli import cli

    sweep = linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  plant.parameters.crash_after: [0.5, 0.25]\n")
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # no numpy "All-NaN slice" (or any other) warning
        r = CliRunner().invoke(cli, ["sweep", str(sweep), "--workers", "0", "--out", str(out), "--quiet"])
    assert r.exit_code == 1, r.output
    assert r.output.strip().splitlines()[-1].startswith(
        "error: all 2 variants failed; the first, v0000: the process running it died: Fatal Python error: Aborted")
    assert "Warning" not in r.output and "Traceback" not in r.output
    assert (out / "report.html").is_file() and (out / "results.csv").is_file()
    assert not (out / "figures" / "spread.png").exists()   # no variant completed a cycle: no empty figure
    assert list(pd.read_csv(out / "results.csv")["status"]) == ["failed", "failed"]


@pytest.mark.slow
def test_progress_lines_when_piped_and_a_resumed_sweep_says_what_it_skips(tmp_path, linear_fmi2_fmu):
    from click.testing import CliRunner

    from ilc.cli import cli

    sweep = linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.5, 0.6, 0.7]\n")
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["sweep", str(sweep), "--workers", "0", "--out", str(out)])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    assert lines[0] == f"3 variants to run into {out}"
    for i, line in enumerate(lines[1:4]):
        assert line.startswith(f"v000{i} ok: 3 cycles, ") and line.endswith(f"[{i + 1}/3 done, 0 failed]"), line
    recs = read_records(out)
    (out / "results" / f"{load_sweep(sweep, check_fmu=False).variants[1].key}.json").unlink()
    r = CliRunner().invoke(cli, ["sweep", str(sweep), "--workers", "0", "--out", str(out)])
    lines = r.output.splitlines()
    assert lines[0] == f"2 of 3 variants already done in {out}: skipped; 1 to run"
    assert lines[1].startswith("v0001 ok: 3 cycles") and lines[1].endswith("[3/3 done, 0 failed]")
    assert "3 variants (1 run now, 2 done before): 3 ok, 0 diverged, 0 failed" in r.output
    assert len(recs) == 3


@pytest.mark.slow
def test_running_never_counts_more_than_the_workers_and_no_dashboard_listens_unless_asked(
        tmp_path, linear_fmi2_fmu, monkeypatch):
    import psutil

    from ilc.sweep import progress

    sweep = load_sweep(linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.3, 0.4, 0.5, 0.6, 0.7]\n",
                                    cycles=10))
    seen_running, ports = [], set()
    real_running, real_finished = progress.Progress.running, progress.Progress.finished

    def listening() -> set[int]:
        me = psutil.Process()
        out = set()
        for p in [me, *me.children(recursive=True)]:
            try:
                out |= {c.laddr.port for c in p.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
            except psutil.Error:
                pass
        return out

    monkeypatch.setattr(progress.Progress, "running",
                        lambda self, n: seen_running.append(n) or real_running(self, n))
    monkeypatch.setattr(progress.Progress, "finished",
                        lambda self, rec: ports.update(listening()) or real_finished(self, rec))
    res = run_sweep(sweep, out=tmp_path / "off", workers=2, progress="lines", report=False)
    assert list(res.table["status"]) == ["ok"] * 5 and res.dashboard is None
    assert seen_running and max(seen_running) <= 2
    assert ports and 8787 not in ports
    # asked for: the dashboard answers at the address given, and its link is returned
    import urllib.request
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    links = []
    monkeypatch.setattr(progress.Progress, "finished", lambda self, rec: links.append(
        urllib.request.urlopen(f"http://127.0.0.1:{port}/status", timeout=10).status) or real_finished(self, rec))
    res = run_sweep(sweep, out=tmp_path / "on", workers=1, progress=False, report=False,
                    dashboard=f"127.0.0.1:{port}")
    assert res.dashboard == f"http://127.0.0.1:{port}/status" and links and set(links) == {200}


def test_compare_on_an_unfinished_sweep_is_one_line(tmp_path, linear_fmi2_fmu):
    from click.testing import CliRunner

    from ilc.cli import cli
    from ilc.sweep.execute import _prepare

    sweep = linear_sweep(tmp_path, linear_fmi2_fmu(n=2, q=2), "  ilc.eta: [0.5, 0.6]\n")
    s = load_sweep(sweep, check_fmu=False)
    out = tmp_path / "out"
    out.mkdir()
    _prepare(s, out, sweep)   # what an interrupted sweep leaves before its first variant is done
    r = CliRunner().invoke(cli, ["compare", str(out), str(out), "--out", str(tmp_path / "c")])
    assert r.exit_code == 1
    assert one_line(r.output) == (f"error: {out}: the sweep lin is unfinished (0 of 2 variants have a result, "
                                  f"no results table); rerun `ilc sweep {sweep} --out {out}` to finish it")
    assert not (tmp_path / "c").exists()


# --------------------------------------------------------------------------
# "never" counted honestly

def test_the_heat_map_and_the_tables_count_never_as_later_than_any_cycle():
    from ilc.sweep.report import _cells, cycle_text, median_cycle

    na = pd.NA
    table = pd.DataFrame({"a": [1, 1, 1, 2, 2, 1, 2], "b": [0, 0, 0, 0, 0, 1, 1],
                          "cycle_within": pd.array([36, 40, na, 30, na, na, 12], dtype="Int64")})
    xa, xb, Z, text = _cells(table, "a", "b", "cycle_within")
    # (a=1, b=0): 36, 40, never -> the median of (36, 40, inf) is 40, not the 38 of the two that got there
    assert Z[0, 0] == 40 and text[0][0] == "40\n(1 of 3 never)"
    # (a=2, b=0): 30, never -> the median of (30, inf) is inf: "never", not 30
    assert Z[0, 1] == float("inf") and text[0][1] == "never\n(1 of 2)"
    assert text[1][0] == "never" and text[1][1] == "12"
    assert median_cycle([]) != median_cycle([])   # NaN: no variants
    assert cycle_text([5, 7, None, 9]) == "8 (1 of 4 never)"   # median of (5, 7, 9, inf)


def test_the_dashboard_needs_a_cluster(tmp_path):
    from click.testing import CliRunner

    from ilc.cli import cli

    sweep = write(tmp_path, f"name: one\nbase: {MACHINE}\ngrid:\n  ilc.eta: [0.15]\n")
    r = CliRunner().invoke(cli, ["sweep", str(sweep), "--workers", "0", "--dashboard", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--dashboard shows a Dask cluster's work; --workers 0 starts none" in r.output
    assert not (tmp_path / "o").exists()
