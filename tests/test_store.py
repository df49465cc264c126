"""ilc.runs.store: the run directory, its atomic commit protocol and exact round trip.

The synthetic run built here (no FMU) is also used by test_plots and
test_report: a ramp position reference and a staircase pressure reference,
tracked with errors that shrink by a known factor per cycle.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from ilc.errors import RunError
from ilc.runs.store import MemoryStore, RunStore
from ilc.loop.trial import NOT_FINITE, OK, TrialResult
from ilc.units import BAR, MM, RPM

N = 400
T_A = 1e-3
SP = 77 * BAR
#: the error amplitudes shrink by this factor per cycle, exactly
RATE = 0.8

RESOLVED = {
    "name": "synthetic",
    "description": "Ramp and staircase, errors decaying by 0.8 per cycle.",
    "plant": {"fmu": "fmus/InjectionUnit.fmu", "T_a": T_A},
    "switch": {"sp": SP, "filter_s": 0.005},
    "controller": {"K_px": 90 * RPM / MM, "K_pp": 10 * RPM / BAR},    # SI: (1/s)/m, (1/s)/Pa
    "ilc": {"q_x": 1.0, "q_p": 0.1, "q_u": 1e-6, "eta": 0.15, "cycles": 30},
}


def references() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t, w_x (ramp at 55 mm/s) and w_p (rise to 96.25 bar, then a staircase)."""
    t = np.arange(N + 1) * T_A
    w_x = 55 * MM * t
    w_p = np.where(t < 0.2, 96.25 * BAR * t / 0.2, 96.25 * BAR)
    w_p = np.where(t >= 0.3, 70 * BAR, w_p)
    return t, w_x, w_p


def synthetic_trial(j: int, rate: float = RATE) -> TrialResult:
    """Cycle ``j``: x and p follow w_x and w_p with errors scaled by rate**(j-1)."""
    t, w_x, w_p = references()
    a = rate ** (j - 1)
    e_x = a * 2 * MM * np.sin(2 * np.pi * t / 0.1) * np.exp(-t / 0.2)
    e_p = a * 8 * BAR * np.exp(-((t - 0.2) / 0.01) ** 2) + a * 2 * BAR * np.sin(40 * t)
    x, p = w_x - e_x, w_p - e_p
    k_switch = int(np.argmax(p >= SP))
    u_ff = (1500 * RPM) * (1 - a) * np.ones(N) + 0.1 * j * np.arange(N) / N
    u_r = np.where(np.arange(N) < k_switch, 90 * e_x[:N] / MM, 10 * e_p[:N] / BAR) * RPM
    return TrialResult(
        t=t, w_x=w_x, w_p=w_p, x=x, p=p, u_ff=u_ff, u_r=u_r, u=u_ff + u_r,
        k_switch=k_switch, extras={"n": np.cumsum(np.ones(N + 1)) * RPM, "F_L": p * 1e-3},
        status=OK, message="", k_end=N,
    )


def summary_row(j: int, trial: TrialResult, learned: bool = True) -> dict:
    """The row the runner would write, in the summary's units (mm, bar, eq. 19)."""
    ks = trial.k_switch if trial.k_switch is not None else trial.N + 1
    e_x = (trial.w_x - trial.x)[:ks] / MM
    e_p = (trial.w_p - trial.p)[ks:] / BAR
    return {
        "cycle": j,
        "J_ex": float(RESOLVED["ilc"]["q_x"] * e_x @ e_x),
        "J_ep": float(RESOLVED["ilc"]["q_p"] * e_p @ e_p),
        "e_x_max": float(np.max(np.abs(e_x))),
        "e_p_max": float(np.max(np.abs(e_p))) if e_p.size else float("nan"),
        "p_peak_bar": float(np.nanmax(trial.p)) / BAR,
        "k_switch": trial.k_switch,
        "t_switch": float(trial.t[trial.k_switch]) if trial.k_switch is not None else None,
        "learned": learned,
        "linearised": j == 1,
        "wall_s": 0.01 * j,
        "status": trial.status,
    }


def synthetic_run(root: Path, cycles: int = 30, rate: float = RATE, name: str = "synthetic",
                  not_learned: tuple[int, ...] = (12,)) -> RunStore:
    """A complete run of ``cycles`` synthetic cycles under ``root``."""
    resolved = dict(RESOLVED, name=name)
    store = RunStore.create(root, name, resolved, {"fmu_sha256": {"InjectionUnit.fmu": "ab" * 32}})
    for j in range(1, cycles + 1):
        trial = synthetic_trial(j, rate)
        nxt = synthetic_trial(j + 1, rate).u_ff if j < cycles else None
        store.write_cycle(j, trial, summary_row(j, trial, learned=j not in not_learned), nxt)
    return store


def assert_trials_identical(a: TrialResult, b: TrialResult) -> None:
    for name in ("t", "w_x", "w_p", "x", "p", "u_ff", "u_r", "u"):
        va, vb = getattr(a, name), getattr(b, name)
        assert va.dtype == vb.dtype and va.shape == vb.shape, name
        assert va.tobytes() == vb.tobytes(), name     # bit-identical, NaNs included
    assert list(a.extras) == list(b.extras)
    for name in a.extras:
        assert np.asarray(a.extras[name]).tobytes() == b.extras[name].tobytes(), name
    assert (a.k_switch, a.status, a.message, a.k_end) == (b.k_switch, b.status, b.message, b.k_end)


# --------------------------------------------------------------------------

def test_create_writes_campaign_and_meta(tmp_path):
    store = RunStore.create(tmp_path / "runs", "paper", RESOLVED, {"fmu_sha256": {"a.fmu": "00"}})
    assert store.path.parent == tmp_path / "runs" / "paper"
    assert len(store.path.name) == len("YYYYmmdd-HHMMSS")
    assert yaml.safe_load((store.path / "campaign.yaml").read_text()) == RESOLVED
    meta = json.loads((store.path / "meta.json").read_text())
    assert meta["fmu_sha256"] == {"a.fmu": "00"} and meta["campaign"] == "paper"
    for key in ("ilc_version", "git_commit", "python", "numpy", "fmpy", "started", "host"):
        assert key in meta
    assert store.figures_dir.is_dir() and store.completed_cycles() == 0
    reopened = RunStore.open(store.path)
    assert reopened.resolved == RESOLVED and reopened.meta == meta
    assert reopened.summary().empty


def test_create_same_second_gets_a_new_folder(tmp_path):
    a = RunStore.create(tmp_path, "c", RESOLVED, {})
    b = RunStore.create(tmp_path, "c", RESOLVED, {})
    assert a.path != b.path


def test_create_refuses_non_empty_run_dir(tmp_path):
    run_dir = tmp_path / "here"
    run_dir.mkdir()
    (run_dir / "something").write_text("x")
    with pytest.raises(RunError, match="here: directory exists and is not empty"):
        RunStore.create(tmp_path, "c", RESOLVED, {}, run_dir=run_dir)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert RunStore.create(tmp_path, "c", RESOLVED, {}, run_dir=empty).path == empty


def test_create_accepts_numpy_values(tmp_path):
    resolved = {"ilc": {"eta": np.float64(0.15), "cycles": np.int64(3), "w": np.arange(2.0)}}
    store = RunStore.create(tmp_path, "c", resolved, {})
    assert RunStore.open(store.path).resolved == {"ilc": {"eta": 0.15, "cycles": 3, "w": [0.0, 1.0]}}


def test_open_non_run_dir_names_what_is_missing(tmp_path):
    with pytest.raises(RunError, match="nope: not a run directory: no such directory"):
        RunStore.open(tmp_path / "nope")
    (tmp_path / "meta.json").write_text("{}")
    with pytest.raises(RunError, match=r"not a run directory: missing campaign\.yaml"):
        RunStore.open(tmp_path)


def test_open_detects_missing_cycle_file(tmp_path):
    store = synthetic_run(tmp_path, cycles=3)
    (store.path / "cycles" / "cycle_0002.parquet").unlink()
    with pytest.raises(RunError, match=r"lists 3 completed cycles but cycles/cycle_0002\.parquet"):
        RunStore.open(store.path)


def test_round_trip_is_exact(tmp_path):
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    trial = synthetic_trial(1)
    store.write_cycle(1, trial, summary_row(1, trial), synthetic_trial(2).u_ff)
    back = RunStore.open(store.path).load_cycle(1)
    assert_trials_identical(trial, back)


def test_round_trip_of_a_failed_trial(tmp_path):
    """NaN outputs after k_end, no switch, a status and a message survive."""
    good = synthetic_trial(1)
    x = good.x.copy()
    x[250:] = np.nan
    trial = TrialResult(t=good.t, w_x=good.w_x, w_p=good.w_p, x=x, p=good.p * 0.5,
                        u_ff=good.u_ff, u_r=good.u_r, u=good.u, k_switch=None,
                        status=NOT_FINITE, message="x is NaN from t = 0.25 s", k_end=250)
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    store.write_cycle(1, trial, summary_row(1, trial), None)
    assert_trials_identical(trial, store.load_cycle(1))
    assert store.summary()["k_switch"].isna().all()


def test_parquet_layout_and_units(tmp_path):
    store = synthetic_run(tmp_path, cycles=1)
    table = pq.read_table(store.path / "cycles" / "cycle_0001.parquet")
    assert table.num_rows == N + 1
    assert table.column_names == ["t", "w_x", "w_p", "x", "p", "u_ff", "u_r", "u", "n", "F_L"]
    units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
    assert units["t"] == "s" and units["x"] == "m" and units["p"] == "Pa" and units["u"] == "1/s"
    df = table.to_pandas()
    # u(k) is held over [t_k, t_k+1): nothing is applied after the last sample
    assert df[["u_ff", "u_r", "u"]].iloc[-1].isna().all()
    assert df[["u_ff", "u_r", "u"]].iloc[:-1].notna().all().all()


def test_memory_and_disk_give_the_same_summary(tmp_path):
    # the same rows into a run directory and into memory: the same frame, column for column, dtype for dtype
    import pandas as pd

    disk = synthetic_run(tmp_path, cycles=5, not_learned=(3,))
    mem = MemoryStore("synthetic")
    for j in range(1, 6):
        trial = synthetic_trial(j)
        mem.write_cycle(j, trial, summary_row(j, trial, learned=j != 3), None)
    a, b = disk.summary(), mem.summary()
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert a["J"].tolist() == (a["J_ex"] + a["J_ep"]).tolist()       # J = J_ex + J_ep, filled where a row lacks it
    assert a.attrs["units"]["J_ex"] == "mm^2" and a.attrs["units"]["e_p_max"] == "bar"


def test_summary_is_appended_not_rewritten(tmp_path):
    # a committed row is never written again: the bytes of the file before cycle 4 are its prefix after
    store = synthetic_run(tmp_path, cycles=3)
    before = (store.path / "summary.csv").read_bytes()
    store.write_cycle(4, synthetic_trial(4), summary_row(4, synthetic_trial(4)), None)
    after = (store.path / "summary.csv").read_bytes()
    assert after.startswith(before) and after.count(b"\n") == before.count(b"\n") + 1
    assert RunStore.open(store.path).completed_cycles() == 4


def test_summary_types_and_values(tmp_path):
    store = synthetic_run(tmp_path, cycles=4)
    df = store.summary()
    # the schema's columns, in its order (the checksums stay in the file)
    assert list(df.columns) == ["cycle", "status", "J_ex", "J_ep", "J", "e_x_max", "e_p_max", "p_peak_bar", "k_switch",
                                "t_switch", "k_cost", "learned", "linearised", "eta", "gain_x", "gain_p",
                                "verdict", "proposal", "radius", "base_cycle", "peak_rise", "peak_own", "p_backoff_bar",
                                "rejects", "changes", "trend_cycle", "trend_base", "trend_gain_x", "trend_gain_p",
                                "trend_scale", "miss", "J_pred", "p_pred_bar", "wall_s", "outcome"]
    header = (store.path / "summary.csv").read_text().splitlines()[0].split(",")
    assert header == [*df.columns, "cycle_sha256", "u_ff_sha256", "row_sha256"]
    assert df["cycle"].tolist() == [1, 2, 3, 4]
    expected = summary_row(3, synthetic_trial(3))
    # floats are written in shortest round-trip form: equality is exact
    assert df.loc[2, "J_ex"] == expected["J_ex"] and df.loc[2, "e_p_max"] == expected["e_p_max"]
    assert df.loc[2, "k_switch"] == expected["k_switch"]
    assert df["learned"].dtype == "boolean" and df["learned"].all()
    assert df["linearised"].tolist() == [True, False, False, False]


def test_summary_refuses_columns_the_schema_does_not_declare(tmp_path):
    # one schema (ilc.runs.summary): a column nobody declared would be on disk and not in memory
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    trial = synthetic_trial(1)
    with pytest.raises(RunError, match=r"summary row for cycle 1: expected the columns of ilc.runs.summary, "
                                       r"found note"):
        store.write_cycle(1, trial, summary_row(1, trial) | {"note": "disturbed"}, None)
    store.write_cycle(1, trial, summary_row(1, trial), None)
    assert store.summary()["k_switch"].dtype == "Int64"


def test_feedforward_of_each_cycle(tmp_path):
    store = synthetic_run(tmp_path, cycles=3)
    for j in (1, 2, 3):
        assert store.load_feedforward(j).tobytes() == synthetic_trial(j).u_ff.tobytes()
    (store.path / "feedforward" / "u_ff_0003.npy").unlink()
    # a completed cycle still knows the u_ff it used
    assert store.load_feedforward(3).tobytes() == synthetic_trial(3).u_ff.tobytes()
    with pytest.raises(RunError, match="no feedforward for cycle 5: .* cycle 4, which is not completed"):
        store.load_feedforward(5)
    with pytest.raises(RunError, match="u_ff_0004.npy: missing: cycle 3 was stored without"):
        store.load_feedforward(4)


def test_resume_feedforward_is_the_saved_one(tmp_path):
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    trial = synthetic_trial(1)
    u2 = synthetic_trial(2).u_ff
    store.write_cycle(1, trial, summary_row(1, trial), u2)
    assert store.load_feedforward(2).tobytes() == u2.tobytes()
    assert (store.path / "feedforward" / "u_ff_0002.npy").is_file()


def test_overwriting_a_completed_cycle_is_an_error(tmp_path):
    store = synthetic_run(tmp_path, cycles=3)
    before = (store.path / "summary.csv").read_bytes()
    with pytest.raises(RunError, match="cycle 2 is already completed .*would truncate the run"):
        store.write_cycle(2, synthetic_trial(2), summary_row(2, synthetic_trial(2)), None)
    with pytest.raises(RunError, match="cannot store cycle 5: the next cycle is 4"):
        store.write_cycle(5, synthetic_trial(5), summary_row(5, synthetic_trial(5)), None)
    assert (store.path / "summary.csv").read_bytes() == before


def test_row_naming_another_cycle_is_an_error(tmp_path):
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    with pytest.raises(RunError, match="summary row for cycle 1 says cycle 2"):
        store.write_cycle(1, synthetic_trial(1), summary_row(2, synthetic_trial(1)), None)
    assert store.completed_cycles() == 0


def test_leftover_temp_file_is_not_a_cycle(tmp_path):
    """A crash mid-write leaves a .tmp beside the real files; it counts for nothing."""
    store = synthetic_run(tmp_path, cycles=2)
    (store.path / "cycles" / ".cycle_0003.parquet.abc123.tmp").write_bytes(b"PAR1 half")
    (store.path / ".summary.csv.xyz.tmp").write_text("cycle\n1\n2\n3\n")
    reopened = RunStore.open(store.path)
    assert reopened.completed_cycles() == 2 and len(reopened.summary()) == 2
    with pytest.raises(RunError, match="cycle 3 is not completed"):
        reopened.load_cycle(3)
    trial = synthetic_trial(3)
    reopened.write_cycle(3, trial, summary_row(3, trial), None)
    assert reopened.completed_cycles() == 3


def test_parquet_without_summary_row_is_not_counted_and_is_overwritten(tmp_path, monkeypatch):
    """Kill the run between the cycle's parquet and its summary row, then resume."""
    store = synthetic_run(tmp_path, cycles=2)
    stale = synthetic_trial(3, rate=0.5)     # the run that died computed something else
    real_write = os.write

    def die_at_summary(fd, data):                # the row is appended with one write(): die there
        if os.readlink(f"/proc/self/fd/{fd}").endswith("summary.csv"):
            raise KeyboardInterrupt("killed")
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", die_at_summary)
    with pytest.raises(KeyboardInterrupt):
        store.write_cycle(3, stale, summary_row(3, stale), synthetic_trial(4).u_ff)
    monkeypatch.setattr(os, "write", real_write)

    assert (store.path / "cycles" / "cycle_0003.parquet").is_file()
    assert (store.path / "feedforward" / "u_ff_0004.npy").is_file()
    resumed = RunStore.open(store.path)
    assert resumed.completed_cycles() == 2
    with pytest.raises(RunError, match="not completed"):
        resumed.load_feedforward(4)                             # uncommitted
    trial = synthetic_trial(3)
    resumed.write_cycle(3, trial, summary_row(3, trial), None)
    assert resumed.completed_cycles() == 3
    assert_trials_identical(trial, resumed.load_cycle(3))


def test_failed_write_leaves_previous_file(tmp_path):
    store = synthetic_run(tmp_path, cycles=1)
    store.write_text("note.txt", "old")

    class Boom(Exception):
        pass

    from ilc.runs import store as store_module

    def bad(f):
        f.write(b"half")
        raise Boom

    with pytest.raises(Boom):
        store_module.atomic_write(store.path / "note.txt", bad)
    assert (store.path / "note.txt").read_text() == "old"
    assert [p.name for p in store.path.iterdir() if p.name.endswith(".tmp")] == []


def test_json_and_text_helpers(tmp_path):
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    path = store.write_json("cache/linearisation.json", {"a": np.float64(1.5), "b": [1, 2]})
    assert path == store.path / "cache" / "linearisation.json"
    assert store.read_json("cache/linearisation.json") == {"a": 1.5, "b": [1, 2]}
    assert store.write_text("notes.md", "# hi\n").read_text() == "# hi\n"
    with pytest.raises(RunError, match="not a relative path inside the run directory"):
        store.write_text("../escape.txt", "x")


def test_bad_trial_shapes_are_rejected(tmp_path):
    store = RunStore.create(tmp_path, "c", RESOLVED, {})
    good = synthetic_trial(1)
    bad = TrialResult(**{**good.__dict__, "extras": {"t": good.t}})
    with pytest.raises(RunError, match="extra 't' clashes"):
        store.write_cycle(1, bad, summary_row(1, good), None)
    bad = TrialResult(**{**good.__dict__, "u": good.u[:-1]})
    with pytest.raises(RunError, match=r"trial.t has shape \(401,\), expected \(400,\) \(N\+1 outputs for N = 399"):
        store.write_cycle(1, bad, summary_row(1, good), None)
    assert store.completed_cycles() == 0


# -------------------------------------------------------------------------- damage (issue 8, item 6)
# Every damage is found when the run is opened (what report, plot, compare and
# --resume all do first), and named: the file, the cycle, expected, found, a fix.

def _damage_message(path: Path) -> str:
    with pytest.raises(RunError) as info:
        RunStore.open(path)
    message = str(info.value)
    assert "\n" not in message          # one line, as the CLI prints it
    return message


def test_truncated_parquet_in_the_middle_of_a_run_is_named(tmp_path):
    store = synthetic_run(tmp_path, cycles=5)
    f = store.path / "cycles" / "cycle_0003.parquet"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    message = _damage_message(store.path)
    assert "cycle_0003.parquet: cycle 3's trajectories is damaged" in message
    assert f"{len(data) // 2} bytes" in message and "summary.csv (cycle 3) records sha256" in message
    assert "Restore it from a copy of the run, or keep cycles 1..2" in message


def test_empty_parquet_in_the_middle_of_a_run_is_named(tmp_path):
    store = synthetic_run(tmp_path, cycles=5)
    (store.path / "cycles" / "cycle_0002.parquet").write_bytes(b"")
    assert "cycle_0002.parquet: cycle 2's trajectories is damaged: 0 bytes" in _damage_message(store.path)


def test_a_parquet_of_a_run_before_checksums_is_still_checked(tmp_path):
    """A summary.csv without the checksum columns (an older run): the parquet must at least read."""
    store = synthetic_run(tmp_path, cycles=3)
    summary = store.path / "summary.csv"
    lines = [",".join(line.split(",")[:-3]) for line in summary.read_text().splitlines()]
    summary.write_text("\n".join(lines) + "\n")
    assert RunStore.open(store.path).completed_cycles() == 3
    (store.path / "cycles" / "cycle_0002.parquet").write_bytes(b"PAR1")
    assert "cycle_0002.parquet: cannot read cycle 2 (4 bytes)" in _damage_message(store.path)


def test_garbage_cell_in_summary_is_named(tmp_path):
    store = synthetic_run(tmp_path, cycles=4)
    summary = store.path / "summary.csv"
    lines = summary.read_text().splitlines()
    cells = lines[3].split(",")
    cells[lines[0].split(",").index("J_ex")] = "1.2x3"  # J_ex of cycle 3
    lines[3] = ",".join(cells)
    summary.write_text("\n".join(lines) + "\n")
    message = _damage_message(store.path)
    assert "summary.csv: line 4 (cycle 3): J_ex: expected a number, found '1.2x3'" in message
    assert "restore it from a copy of the run" in message


def test_truncated_row_in_summary_is_named(tmp_path):
    store = synthetic_run(tmp_path, cycles=4)
    summary = store.path / "summary.csv"
    text = summary.read_text()
    summary.write_text(text[: len(text) - 40])       # the last row cut inside its checksum
    assert "summary.csv: line 5 is cut short (no newline at its end)" in _damage_message(store.path)
    summary.write_text(text[: len(text) - 100].rsplit(",", 1)[0] + "\n")   # cut, newline added
    cells = text.splitlines()[0].count(",") + 1                  # the header's: 19 today
    assert f"summary.csv: line 5 (cycle 4): expected {cells} cells, found" in _damage_message(store.path)


def test_empty_summary_is_named(tmp_path):
    store = synthetic_run(tmp_path, cycles=2)
    (store.path / "summary.csv").write_text("")
    assert "summary.csv: empty, expected a header line" in _damage_message(store.path)


def test_damaged_feedforward_is_named_where_resume_reads_it(tmp_path):
    store = synthetic_run(tmp_path, cycles=3)
    u = store.path / "feedforward" / "u_ff_0003.npy"
    u.write_bytes(u.read_bytes()[:-8])
    message = _damage_message(store.path)        # open checks every committed file
    assert "u_ff_0003.npy: the feedforward for cycle 3 is damaged" in message


@pytest.mark.slow
@pytest.mark.parametrize("command", ["report", "plot", "compare"])
def test_the_cli_names_the_damage_and_writes_nothing(tmp_path, command):
    import subprocess
    import sys

    store = synthetic_run(tmp_path / "runs", cycles=4)
    f = store.path / "cycles" / "cycle_0002.parquet"
    f.write_bytes(f.read_bytes()[:100])
    before = sorted(p.name for p in store.path.rglob("*"))
    args = [store.path] + ([store.path, "--out", tmp_path / "cmp"] if command == "compare" else [])
    r = subprocess.run([sys.executable, "-m", "ilc.cli", command, *map(str, args)],
                       capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "cycle_0002.parquet: cycle 2's trajectories is damaged: 100 bytes" in r.stderr
    assert sorted(p.name for p in store.path.rglob("*")) == before     # nothing written, nothing lost
    assert not (tmp_path / "cmp").exists()


# -------------------------------------------------------------------------- modes (issue 8, item 7)

@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_run_files_respect_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        store = synthetic_run(tmp_path, cycles=2)
        store.write_text("report.md", "# r\n")
    finally:
        os.umask(old)
    files = [p for p in store.path.rglob("*") if p.is_file()]
    assert len(files) >= 7
    for p in files:     # what open(path, "w") would have made: 0o666 & ~umask
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, p


def test_a_creation_that_fails_half_way_leaves_nothing(tmp_path, monkeypatch):
    """PermissionError (or a full disk) while the run folder is made: one RunError, no half-made folder."""
    from ilc.runs import store as store_module

    real = store_module.atomic_write_text

    def refuse(path, text, fsync=True):
        if Path(path).name == "meta.json":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, text, fsync=fsync)

    monkeypatch.setattr(store_module, "atomic_write_text", refuse)
    with pytest.raises(RunError, match=r"new/run: cannot create the run directory: Permission denied "
                                       r"writing .*meta\.json; nothing is left behind; choose a folder you "
                                       r"can write to"):
        RunStore.create(tmp_path, "c", RESOLVED, {}, run_dir=tmp_path / "new" / "run")
    assert list(tmp_path.iterdir()) == []
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RunError):
        RunStore.create(tmp_path, "c", RESOLVED, {}, run_dir=empty)
    assert empty.is_dir() and list(empty.iterdir()) == []     # the user's folder stays, emptied of ours


def test_a_row_without_a_status_is_refused_before_it_is_written(tmp_path):
    """Reading would call such a summary damaged: the store does not write one."""
    store = RunStore.create(tmp_path, "c", RESOLVED, {"fmu_sha256": {}})
    row = summary_row(1, synthetic_trial(1))
    row.pop("status")
    with pytest.raises(RunError, match=r"summary row for cycle 1: status: expected a status word such as ok, found ''"):
        store.write_cycle(1, synthetic_trial(1), row, None)
    assert store.completed_cycles() == 0 and not (store.path / "summary.csv").exists()
