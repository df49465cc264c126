"""The shipped campaigns reproduce the paper (sections 5 and 6), through the runner.

These are the acceptance tests of the workbench: real FMU, real files, the
same code path as ``ilc run``.  One paper run of 60 cycles is shared by the
tests that read it.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ilc.api import run
from ilc.learning.metrics import first_within_tolerance, fit_rate
from ilc.runs.store import RunStore

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "campaigns"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory, injection_fmu):
    out = tmp_path_factory.mktemp("paper") / "run"
    return run(CAMPAIGNS / "paper.yaml", out=out, cycles=60, report=True)


def test_paper_reaches_the_papers_errors_by_cycle_45(paper_run):
    df = paper_run.summary
    assert not paper_run.stopped
    first = first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0)
    assert first is not None and first <= 45, f"first cycle within 0.1 mm / 1 bar: {first}"
    row45 = df[df.cycle == 45].iloc[0]
    assert row45.e_x_max <= 0.1 and row45.e_p_max <= 1.0
    # "from then on the ILC runs stably": no cycle after it leaves the tolerance by 2x
    later = df[df.cycle >= first]
    assert (later.e_x_max <= 0.2).all() and (later.e_p_max <= 2.0).all()


def test_paper_costs_fall_roughly_exponentially(paper_run):
    df = paper_run.summary
    for col in ("J_ex", "J_ep"):
        J = df[col].to_numpy()
        rate, a, b = fit_rate(J)
        assert rate < 0.9, f"{col}: fitted rate {rate:.3f} per cycle"
        # roughly exponential: log J is close to its straight-line fit over the fitted range
        k = np.arange(a, b + 1)
        logJ = np.log(J[a - 1:b])
        resid = logJ - np.polyval(np.polyfit(k, logJ, 1), k)
        assert np.std(resid) < 0.25 * (logJ.max() - logJ.min()), f"{col} is far from exponential"


def test_the_paper_run_meets_the_expectations_paper_yaml_states(paper_run):
    """paper.yaml's expect: (what `ilc run` checks for CI) holds on the run; 60 of its
    100 cycles: what needs cycle 100 is skipped, not failed."""
    got = {o.key: o.status for o in paper_run.check()}
    assert got == {"run": "passed", "expect.within": "passed", "expect.final.J_ex": "skipped",
                   "expect.final.J_ep": "skipped", "expect.monotone_from": "skipped",
                   "expect.no_failed_trial": "passed"}


def test_twenty_trials_reduce_both_phase_errors_tenfold(paper_run):
    # the engine's acceptance (section 5 settings): the cost of each phase (eq. 19)
    df = paper_run.summary.set_index("cycle")
    assert df.loc[20, "J_ex"] <= df.loc[1, "J_ex"] / 10
    assert df.loc[20, "J_ep"] <= df.loc[1, "J_ep"] / 10


def test_run_directory_has_everything(paper_run):
    d = paper_run.run_dir
    for name in ("campaign.yaml", "meta.json", "summary.csv", "report.html", "report.md",
                 "figures/tracking.png", "figures/sse.png", "cycles/cycle_0060.parquet",
                 "feedforward/u_ff_0061.npy"):
        assert (d / name).is_file(), name
    meta = json.loads((d / "meta.json").read_text())
    (fmu, digest), = meta["fmu_sha256"].items()         # provenance: which FMU, bit for bit
    assert fmu.endswith("InjectionUnit.fmu") and len(digest) == 64
    assert meta["ilc_version"] and "git_commit" in meta
    csv = pd.read_csv(d / "summary.csv")
    assert {"cycle", "J_ex", "J_ep", "e_x_max", "e_p_max"} <= set(csv.columns)
    assert len(csv) == 60
    html = (d / "report.html").read_text()
    assert "data:image/png;base64," in html and "http://" not in html and "https://" not in html


def test_frozen_sprue_recovers_within_15_cycles(tmp_path, injection_fmu):
    res = run(CAMPAIGNS / "frozen_sprue.yaml", out=tmp_path / "run", cycles=62)
    assert not res.stopped
    df = res.summary.set_index("cycle")
    J = df.J_ex + df.J_ep
    assert J[45] > 100 * J[44], "the blocked nozzle must show as a jump in cycle 45"
    assert not df.loc[45, "learned"]
    recovered = [j for j in range(46, 61) if J[j] <= 2 * J[44]]
    assert recovered and recovered[0] <= 60, f"J after the blockage: {J[46:61].tolist()}"
    assert (J[46:] <= 10 * J[44]).all()   # no divergence afterwards


def test_frozen_sprue_learned_from_recovers_cycle_by_cycle(tmp_path, injection_fmu):
    """The paper's Figure 7: the blocked cycle is learned from, the guard survives it, J falls back."""
    res = run(CAMPAIGNS / "frozen_sprue_learn.yaml", out=tmp_path / "run", cycles=82)
    assert not res.stopped, res.stopped
    df = res.summary.set_index("cycle")
    J = df.J_ex + df.J_ep
    assert J[45] > 100 * J[44] and df.loc[45, "learned"]
    # measured: J rises once more after the blocked cycle (47 -> 48), then falls every cycle
    assert all(J[j + 1] < J[j] for j in range(48, 82)), J[46:].tolist()
    # back to the pre-disturbance level (measured: from cycle 79)
    assert J[82] <= J[44], J[70:].tolist()


def test_machine_converges_above_the_simulations_floor(paper_run, tmp_path, injection_fmu):
    res = run(CAMPAIGNS / "machine.yaml", out=tmp_path / "run", cycles=60)
    assert not res.stopped
    m, s = res.summary, paper_run.summary
    J_m, J_s = (m.J_ex + m.J_ep).to_numpy(), (s.J_ex + s.J_ep).to_numpy()
    assert J_m[-1] < J_m[0] / 100                       # it converges
    assert J_m[-5:].mean() > 10 * J_s[-5:].mean()        # its floor sits well above the simulation's


def _rows(store_dir):
    df = pd.read_csv(store_dir / "summary.csv")
    return df.drop(columns=["wall_s", "row_sha256"])      # the row's checksum covers its wall time


def test_killed_and_resumed_run_equals_an_uninterrupted_one(tmp_path, injection_fmu):
    args = ["--cycles", "13"]
    campaign = CAMPAIGNS / "paper.yaml"
    full = tmp_path / "full"
    run(campaign, out=full, cycles=13)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(killed),
                             "--quiet", *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # kill it hard once 7 cycles are on disk (past a re-linearisation)
        if (killed / "summary.csv").exists() and len(pd.read_csv(killed / "summary.csv")) >= 7:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(pd.read_csv(killed / "summary.csv"))
    assert 7 <= done < 13, "the process was not interrupted mid-run"
    r = subprocess.run([sys.executable, "-m", "ilc.cli", "run", "--resume", str(killed), "--quiet",
                        "--no-report"],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    pd.testing.assert_frame_equal(_rows(killed), _rows(full))
    a, b = RunStore.open(full), RunStore.open(killed)
    for j in (1, done, done + 1, 13):
        ta, tb = a.load_cycle(j), b.load_cycle(j)
        np.testing.assert_array_equal(ta.x, tb.x)
        np.testing.assert_array_equal(ta.u_ff, tb.u_ff)
    np.testing.assert_array_equal(a.load_feedforward(14), b.load_feedforward(14))


def test_eta_auto_resumed_equals_uninterrupted(tmp_path, injection_fmu):
    """eta auto carries state between cycles (the gain correction, the last prediction): resumed from disk."""
    from ilc.runs.session import resume

    ov = {"ilc": {"eta": "auto", "relinearise": 1}}
    full = run(CAMPAIGNS / "machine.yaml", overrides=ov, out=tmp_path / "full", cycles=4)
    run(CAMPAIGNS / "machine.yaml", overrides=ov, out=tmp_path / "part", cycles=2)
    resume(tmp_path / "part", cycles=4)
    part = _rows(tmp_path / "part")
    # the same rows, but where the first part recorded how it ended (cycle 2: completed)
    assert part["outcome"].fillna("").tolist()[1:] == ["completed", "", "completed"]
    pd.testing.assert_frame_equal(part.drop(columns="outcome"), _rows(full.run_dir).drop(columns="outcome"))
    assert full.summary["eta"].notna().all()
    np.testing.assert_array_equal(RunStore.open(tmp_path / "part").load_feedforward(5),
                                  RunStore.open(full.run_dir).load_feedforward(5))


def test_divergence_stops_the_run_and_keeps_the_cycles(tmp_path, injection_fmu):
    # the learning model believes the pump 5x smaller than it is, and eta = 1:
    # every update overshoots fivefold, so the cost grows geometrically
    path = tmp_path / "bad.yaml"
    path.write_text(f"name: diverge\nextends: {CAMPAIGNS / 'paper.yaml'}\n"
                    "model:\n  parameters: {pump.V_g: 10.12 cm^3}\n"
                    "ilc: {eta: 1.0, cycles: 12, relinearise: 0}\n"
                    "expect: null\n")      # the paper's are about cycles 15 to 100
    res = run(path, out=tmp_path / "run", report=True)
    assert "learning diverged at cycle" in res.stopped and str(tmp_path / "run") in res.stopped
    n = len(res.summary)
    assert 2 <= n < 12
    assert RunStore.open(tmp_path / "run").completed_cycles() == n
    assert (tmp_path / "run" / "report.html").exists()   # what was computed is reported


def test_thin_wall_mould_converges_with_the_papers_settings(tmp_path, injection_fmu):
    res = run(CAMPAIGNS / "thin_wall.yaml", out=tmp_path / "run", cycles=45)
    assert not res.stopped
    first = first_within_tolerance(res.summary, e_x_tol=0.1, e_p_tol=1.0)
    assert first is not None and first <= 45, f"first cycle within 0.1 mm / 1 bar: {first}"
    # a harder mould: the cavity fills earlier (52.6 mm of stroke), so the switch is earlier
    assert res.summary.t_switch.iloc[-1] < 1.1


def test_eta_auto_at_the_default_relinearise_no_longer_stalls(injection_fmu):
    """paper.yaml with eta auto and relinearise 5 was stuck at 0.105 mm from cycle 7 (eta 0 ever after)."""
    res = run(CAMPAIGNS / "paper.yaml", overrides={"ilc": {"eta": "auto"}}, cycles=10)
    df = res.summary
    within = first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0)
    assert within is not None and within <= 8, df[["cycle", "e_x_max", "e_p_max", "eta", "proposal"]]
    above = (df.e_x_max > 0.1) | (df.e_p_max > 1.0)
    assert not ((df.eta == 0) & above).any(), "the feedforward was kept with the errors above the tolerance"
    J = (df.J_ex + df.J_ep).to_numpy()
    assert all(b <= a * 1.01 for a, b in zip(J, J[1:])), J     # no noise: J never rises by more than 1 %


def test_eta_auto_learning_from_a_blocked_shot_stays_safe_and_recovers(injection_fmu):
    """frozen_sprue_learn.yaml with eta auto went 0.15, 1, 1 after the blocked cycle, to 250 bar."""
    ov = {"ilc": {"eta": "auto"}, "disturbances": [{"kind": "parameters", "cycles": [8],
                                                     "parameters": {"mould.open": 0}}]}
    res = run(CAMPAIGNS / "frozen_sprue_learn.yaml", overrides=ov, cycles=18)
    assert not res.stopped, res.stopped
    df = res.summary.set_index("cycle")
    J = df.J_ex + df.J_ep
    # the blocked cycle is not learned from as the model would: undone (reject), or, where it came after a kept
    # feedforward (no step to blame), taken as a change of the machine
    assert J[8] > 100 * J[7] and df.loc[8, "verdict"] in ("reject", "changed"), df.loc[6:10, ["eta", "verdict"]]
    assert df.loc[8, "eta"] < 1.0, "a full step after a shot far from the prediction"
    peaks = [float(np.max(res.trial(j).p)) / 1e5 for j in range(9, 19)]
    assert max(peaks) < 1.10 * 96, peaks               # 110 % of the reference's peak (96 bar)
    recovered = [j for j in range(9, 19) if J[j] <= 1.01 * J[7]]
    assert recovered and recovered[0] <= 18, J.tolist()


def test_a_fixed_eta_run_branched_onto_eta_auto_under_a_ceiling_learns_from_where_it_is(tmp_path, injection_fmu):
    """The summary rows of a fixed eta carry no trust state (their predicted peak is NaN): the step control starts
    afresh after them, as on a first cycle, instead of building a constraint from NaN (a ValueError traceback)."""
    import yaml

    from ilc.runs.session import branch

    ov = {"ilc": {"eta": 0.15, "constraints": {"p_max": "99 bar", "u_limits": True}}, "expect": None}
    run(CAMPAIGNS / "paper.yaml", overrides=ov, out=tmp_path / "fixed", cycles=2)
    path = tmp_path / "fixed" / "campaign.yaml"
    c = yaml.safe_load(path.read_text())
    c["ilc"]["eta"] = "auto"
    path.write_text(yaml.safe_dump(c))
    res = branch(tmp_path / "fixed", out=tmp_path / "auto", cycles=5)
    assert res.outcome.status == "completed", res.outcome.message
    rules = res.summary["proposal"].tolist()
    assert rules[:2] == ["fixed", "fixed"], rules
    J = res.summary["J"].to_numpy()
    assert J[-1] < 0.1 * J[1], J            # the fixed step's 0.15 would have taken it down by about a quarter
    peaks = [float(np.max(res.trial(j).p)) / 1e5 for j in range(3, 6)]
    assert max(peaks) <= 99.0 + 0.5, peaks
