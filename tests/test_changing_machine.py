"""A machine that changes from cycle to cycle, on the real injection-unit FMU (issue 30).

The step control tells the machine's change from the step's (ilc.learning.stepcontrol.judge): the runs below
must follow a drifting melt and a new material lot without stopping, say so in notices that reach the Python API,
the report and the run directory, and aim at the campaign's own tolerance.  The numbers asserted are below what
bench/bench_learning.py changing measured on the same points (stated at each), so that a regression fails and
the scatter of a shared machine does not.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ilc.api import run
from ilc.errors import LearningWarning
from ilc.learning.metrics import first_within_tolerance
from pathlib import Path

PAPER = Path(__file__).resolve().parents[1] / "campaigns" / "paper.yaml"
DRIFT = {"disturbances": [{"kind": "drift", "parameter": "mould.K_melt", "per_cycle": "1 %", "from_cycle": 5}]}
LOT = {"disturbances": [{"kind": "parameters", "cycles": ["12-40"],
                         "parameters": {"mould.K_melt": "1.8 GPa", "mould.Q_ref": "42.5 cm^3/s",
                                        "mould.n_flow": 0.385}}]}


def _inside(df, tol=(0.1, 1.0)):
    return ((df["e_x_max"] <= tol[0]) & (df["e_p_max"] <= tol[1])).to_numpy()


@pytest.mark.slow
def test_a_melt_stiffening_1_percent_a_cycle_is_followed_and_said(tmp_path, injection_fmu):
    """Before, eta auto held the feedforward (eta 0) while the error left the tolerance and stopped as diverged at
    cycle 7.  Now: no stop, and from the first cycle within, at least 80 % of the cycles inside (the benchmark: 92 %
    over 40 cycles), with a notice of the change in every place a result goes."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run(PAPER, overrides={"ilc": {"eta": "auto"}, "expect": None, **DRIFT}, out=tmp_path / "run",
                  cycles=25, report=True)
    assert res.outcome.status == "completed", res.outcome.message
    df = res.summary
    inside = _inside(df)
    first = int(np.argmax(inside))
    assert inside[first] and first < 4, df[["cycle", "e_x_max", "e_p_max"]]
    assert inside[first:].mean() >= 0.8, df[["cycle", "e_x_max", "e_p_max", "verdict", "proposal"]]
    assert (df["eta"].iloc[4:] > 0).sum() >= 15         # it follows: a step in most cycles of the drift
    changed = [n for n in res.notices if n.kind == "changed"]
    assert changed and changed[0].cycle == 5 and "the machine changed" in changed[0].message, res.notices
    assert any(issubclass(w.category, LearningWarning) and "the machine changed" in str(w.message) for w in caught)
    report = (tmp_path / "run" / "report.md").read_text()
    assert "Learning notices" in report and "the machine changed" in report


@pytest.mark.slow
def test_a_new_lot_is_recovered_within_six_cycles_and_stops_neither_method(tmp_path, injection_fmu):
    """Melt +20 %, flow -15 %, power-law index +10 % from cycle 12.  Before, the divergence guard compared with the
    best J ever seen and stopped every method, the fixed step too.  eta auto is back within the tolerance in at most
    6 cycles (the benchmark: 3); the fixed step goes on learning."""
    auto = run(PAPER, overrides={"ilc": {"eta": "auto"}, "expect": None, **LOT}, cycles=20)
    assert auto.outcome.status == "completed", auto.outcome.message
    df = auto.summary
    assert _inside(df)[10], df[["cycle", "e_x_max", "e_p_max"]]          # within before the lot (cycle 11)
    back = first_within_tolerance(df[df["cycle"] >= 12])
    assert back is not None and back - 12 <= 6, df[["cycle", "e_x_max", "e_p_max", "verdict"]]
    assert df.loc[df["cycle"] == 12, "verdict"].item() == "changed"
    fixed = run(PAPER, overrides={"expect": None, **LOT}, cycles=20)
    assert fixed.outcome.status == "completed", fixed.outcome.message


def test_eta_auto_aims_at_the_campaigns_tolerance(injection_fmu):
    from ilc.learning.policy import Learner
    from ilc.loop.reference import references
    from ilc.runs.session import prepare

    loose = prepare(PAPER, overrides={"expect": {"within": {"x": "0.3 mm", "p": "2 bar", "by_cycle": 5}}})
    learner = Learner(loose, references(loose), None, None)
    assert learner.tolerance() == pytest.approx((0.3, 2.0))
    none = prepare(PAPER, overrides={"expect": None})
    assert Learner(none, references(none), None, None).tolerance() == pytest.approx((0.1, 1.0))


def test_a_run_recorded_before_the_step_control_is_refused_in_one_line(injection_fmu):
    """A summary without the step control's columns (a run recorded by the rule-based version) cannot be resumed
    exactly: refused, naming the missing column, never resumed with a guessed state."""
    import pandas as pd

    from ilc.errors import LearningError
    from ilc.learning.policy import Learner
    from ilc.loop.reference import references
    from ilc.runs.session import prepare

    c = prepare(PAPER, overrides={"ilc": {"eta": "auto"}})
    learner = Learner(c, references(c), None, None)
    old = pd.DataFrame({"cycle": [1], "J_ex": [1.0], "J_ep": [1.0], "learned": [True], "linearised": [False],
                        "eta": [1.0], "step_rule": ["first"], "radius": [1.0]})
    with pytest.raises(LearningError, match=r"recorded by an earlier step control \(its summary has no column") as e:
        learner._resume_state(old, None, lambda j: None, None)
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_the_papers_campaign_gives_no_notice(tmp_path, injection_fmu):
    """make demo's run reaches the tolerance (cycle 41) and stays: no warning may fire (it used to end with a
    false "learning is flat outside the tolerance")."""
    res = run(PAPER, out=tmp_path / "run")
    assert res.outcome.status == "completed" and not res.notices, res.notices
    first = first_within_tolerance(res.summary)
    assert first is not None and first <= 45


def test_a_tolerance_without_x_or_p_and_a_tunable_out_of_range_are_one_line_each(tmp_path):
    """eta auto aims at expect.within, so its x and p are required; the step control's tunables are checked at
    validation: each problem one line naming the key, what was expected and what was found."""
    from ilc.campaign import validate_campaign

    text = PAPER.read_text().replace("within: {x: 0.1 mm, p: 1 bar, by_cycle: 45}", "within: {p: 1 bar, by_cycle: 45}")
    text = text.replace("  eta: 0.15\n", "  eta: auto\n  line_search: {change_ratio: 0, fixed_eta: 0.15 bar}\n")
    path = tmp_path / "campaign.yaml"
    path.write_text(text)
    problems = [str(p) for p in validate_campaign(path, check_fmu=False)]
    assert any("expect.within.x: expected a value (this key is required), found nothing" in p for p in problems), problems
    assert any("ilc.line_search.change_ratio: expected a value greater than 0, found 0" in p for p in problems)
    assert any("ilc.line_search.fixed_eta: expected a valid number, found 0.15 bar" in p for p in problems)
    assert all("\n" not in p for p in problems)
