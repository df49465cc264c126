"""ilc.runs.expect: expectations judged on hand-made summary tables, and their JUnit XML (no FMU)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import numpy as np
import pandas as pd
import pytest

from ilc.campaign import Bound, Expectations, Final, Within
from ilc.runs.expect import FAILED, PASSED, SKIPPED, evaluate, failures, junit_xml, write_junit
from ilc.units import BAR, MM


def summary(e_x, e_p, J_ex=None, J_ep=None, learned=None, status=None) -> pd.DataFrame:
    """A summary table as summary.csv has it: e_x_max in mm, e_p_max in bar, J in the paper's scaling."""
    n = len(e_x)
    return pd.DataFrame({
        "cycle": np.arange(1, n + 1),
        "J_ex": J_ex if J_ex is not None else np.square(e_x) * 100,
        "J_ep": J_ep if J_ep is not None else np.square(e_p) * 10,
        "e_x_max": e_x, "e_p_max": e_p,
        "learned": learned if learned is not None else [True] * n,
        "status": status if status is not None else ["ok"] * n,
    })


def expect(within=None, final=None, monotone_from=None, monotone_slack=0.0, no_failed_trial=False):
    """The resolved expect: section (SI), as ilc.campaign makes it."""
    return Expectations(within=within, final=final, monotone_from=monotone_from,
                        monotone_slack=monotone_slack, no_failed_trial=no_failed_trial)


def within(x_mm=0.1, p_bar=1.0, by_cycle=45):
    return expect(within=Within(x=x_mm * MM, p=p_bar * BAR, by_cycle=by_cycle))


def bound(below=None, above=None):
    return Bound(below=below, above=above)


def final(J_ex=None, J_ep=None, e_x_max=None, e_p_max=None):
    return Final(J_ex=J_ex, J_ep=J_ep, e_x_max=e_x_max, e_p_max=e_p_max)


#: errors shrinking by 0.8 per cycle from 1 mm and 10 bar: within 0.1 mm from cycle 12
#: (0.8**11 = 0.086 <= 0.1 < 0.8**10 = 0.107) and 1 bar from cycle 12 too
DECAY = 0.8 ** np.arange(60)
RUN = summary(1.0 * DECAY, 10.0 * DECAY)


def test_within_passes_at_the_first_cycle_within_both():
    [o] = evaluate(RUN, within(by_cycle=12))
    assert o.status == PASSED and o.message == "first within at cycle 12"
    assert o.name == "e_x_max <= 0.1 mm and e_p_max <= 1 bar by cycle 12"


def test_within_fails_and_says_how_close_the_run_came():
    [o] = evaluate(RUN, within(by_cycle=11))
    assert o.status == FAILED
    # cycle 11 is the closest: e_x_max = 0.8**10 mm, e_p_max = 10 * 0.8**10 bar
    assert o.message == ("not within by cycle 11; the closest was cycle 11 with e_x_max 0.1074 mm, "
                         "e_p_max 1.074 bar (first within at cycle 12, later)")


def test_within_needs_both_tolerances_and_a_nan_is_not_within():
    e_x = np.array([1.0, 0.05, 0.05, np.nan, 0.05])
    e_p = np.array([9.0, 2.0, 0.5, 0.1, 0.5])
    [o] = evaluate(summary(e_x, e_p), within(by_cycle=5))
    assert o.status == PASSED and o.message.endswith("cycle 3")
    [o] = evaluate(summary(e_x, e_p), within(by_cycle=2))
    assert o.status == FAILED and "closest was cycle 2" in o.message


def test_a_shortened_run_skips_what_it_did_not_reach_and_a_stopped_one_fails():
    short = RUN.iloc[:5]
    [o] = evaluate(short, within(by_cycle=45), planned=100)
    assert o.status == SKIPPED
    assert o.message == ("the run has 5 of the campaign's 100 cycles (a shortened try-out); "
                         "not within up to cycle 5")
    run, o = evaluate(short, within(by_cycle=45), planned=100, stopped="learning diverged at cycle 5")
    assert (run.key, run.status, run.message) == ("run", FAILED, "learning diverged at cycle 5")
    assert o.status == FAILED and o.message.endswith("; the run stopped at cycle 5")
    # reached within the part that was run: passed even though shortened
    [o] = evaluate(RUN.iloc[:20], within(by_cycle=45), planned=100)
    assert o.status == PASSED


def test_final_bounds_in_the_summary_units():
    spec = expect(final=final(J_ex=bound(below=1e-3), J_ep=bound(below=1.0, above=1e-9),
                              e_x_max=bound(below=0.05 * MM)))
    outcomes = evaluate(RUN, spec)
    assert [o.key for o in outcomes] == ["expect.final.J_ex", "expect.final.J_ep", "expect.final.e_x_max"]
    jx, jp, ex = outcomes
    # last cycle (60): J_ex = 100 * 0.8**118 = 3.8e-10, e_x_max = 0.8**59 mm = 1.9e-6 mm
    assert jx.status == PASSED and jx.message == f"cycle 60: J_ex = {100 * 0.8 ** 118:.4g} mm^2"
    assert jp.status == PASSED and jp.name == "J_ep of the last cycle above 1e-09 bar^2 and below 1 bar^2"
    assert ex.status == PASSED and ex.name == "e_x_max of the last cycle below 0.05 mm"
    strict = expect(final=final(J_ex=bound(below=1e-12)))
    [o] = evaluate(RUN, strict)
    assert o.status == FAILED and o.message == f"cycle 60: J_ex = {100 * 0.8 ** 118:.4g} mm^2"
    [o] = evaluate(RUN.iloc[:10], strict, planned=60)
    assert o.status == SKIPPED


def test_final_of_a_failed_last_trial_fails():
    df = summary([1.0, np.nan], [5.0, np.nan], J_ex=[1.0, np.nan], J_ep=[1.0, np.nan],
                 learned=[True, False], status=["ok", "not_finite"])
    [o] = evaluate(df, expect(final=final(J_ex=bound(below=10.0))))
    assert o.status == FAILED and o.message == "cycle 2: J_ex = nan mm^2"


def test_monotone_from_ignores_cycles_not_learned_from():
    J = 100.0 * DECAY[:20]
    J[4] *= 1.3                       # a rise at cycle 5
    J[12] = 1e6                       # an outlier (a frozen sprue) not learned from
    learned = [j != 13 for j in range(1, 21)]
    df = summary(DECAY[:20], DECAY[:20], J_ex=J, J_ep=np.zeros(20), learned=learned)
    [o] = evaluate(df, expect(monotone_from=6))
    assert o.status == PASSED and o.message.startswith("no rise in cycles 6-20")
    [o] = evaluate(df, expect(monotone_from=2))
    assert o.status == FAILED
    assert o.message == f"J rose from {J[3]:.4g} at cycle 4 to {J[4]:.4g} at cycle 5"


def test_monotone_slack_allows_a_creep_at_the_floor():
    J = np.concatenate([100.0 * DECAY[:10], np.full(10, 100.0 * DECAY[9])])
    J[15] *= 1 + 2e-5                 # a creep of 0.002 % on the floor
    df = summary(DECAY[:20], DECAY[:20], J_ex=J, J_ep=np.zeros(20))
    [o] = evaluate(df, expect(monotone_from=5))
    assert o.status == FAILED and "at cycle 16" in o.message and "(2 rises in all)" not in o.message
    [o] = evaluate(df, expect(monotone_from=5, monotone_slack=1e-4))
    assert o.status == PASSED and o.name.endswith("(by more than 0.01 %)")


def test_no_failed_trial():
    df = summary([1.0, 0.5, np.nan], [1.0, 0.5, np.nan], status=["ok", "ok", "integration_failed"])
    [o] = evaluate(df, expect(no_failed_trial=True))
    assert o.status == FAILED and o.message == "cycle 3: integration_failed"
    [o] = evaluate(df.iloc[:2], expect(no_failed_trial=True))
    assert o.status == PASSED


def test_nothing_expected():
    assert evaluate(RUN, None) == []
    assert [o.status for o in evaluate(RUN, None, stopped="")] == [PASSED]


# -- JUnit XML ---------------------------------------------------------------

def test_junit_xml_one_case_per_expectation(tmp_path):
    spec = expect(within=within(by_cycle=11).within, monotone_from=2, no_failed_trial=True,
                  final=final(J_ex=bound(below=1.0)))
    outcomes = evaluate(RUN.iloc[:30], spec, planned=60, stopped="")
    assert [o.status for o in outcomes] == [PASSED, FAILED, SKIPPED, SKIPPED, PASSED]
    assert [o.key for o in failures(outcomes)] == ["expect.within"]
    path = write_junit(tmp_path / "out" / "paper.xml", "paper", outcomes, time_s=9.5,
                       properties={"run_dir": "runs/paper/x"})
    root = ET.parse(path).getroot()          # well-formed, and what Jenkins/GitLab read:
    assert root.tag == "testsuites" and root.get("failures") == "1"
    [suite] = root.findall("testsuite")
    assert (suite.get("name"), suite.get("tests"), suite.get("failures"), suite.get("skipped"),
            suite.get("time")) == ("paper", "5", "1", "2", "9.500")
    assert suite.find("properties/property").attrib == {"name": "run_dir", "value": "runs/paper/x"}
    cases = suite.findall("testcase")
    assert [c.get("name") for c in cases] == [f"{o.key}: {o.name}" for o in outcomes]
    assert {c.get("classname") for c in cases} == {"ilc.paper"}
    [failed] = [c for c in cases if c.find("failure") is not None]
    # as pytest's assert message: the bound, then what was found
    assert failed.find("failure").get("message") == f"expected {outcomes[1].name}; found {outcomes[1].message}"
    assert failed.find("failure").text == failed.find("failure").get("message")
    assert len([c for c in cases if c.find("skipped") is not None]) == 2
    assert not list((tmp_path / "out").glob(".*.tmp"))      # written atomically


def test_junit_xml_escapes_what_it_quotes():
    o = evaluate(summary([1.0], [1.0]), expect(no_failed_trial=True))[0]
    text = junit_xml('a<b>&"c"', [o.__class__(o.key, o.name, FAILED, 'x < y & "z"')])
    case = ET.fromstring(text.split("\n", 1)[1]).find("testsuite/testcase")
    assert case.find("failure").get("message") == 'expected every trial ended with status ok; found x < y & "z"'
    assert case.get("classname") == 'ilc.a<b>&"c"'


@pytest.mark.parametrize("status", [PASSED, FAILED, SKIPPED])
def test_outcome_line(status):
    o = evaluate(RUN, expect(no_failed_trial=True))[0]
    line = o.__class__(o.key, o.name, status, "found").line()
    assert line.startswith(status.upper()) and line.endswith("expect.no_failed_trial: every trial ended "
                                                             "with status ok: found")


# -- the pressure ceiling, judged on the plant's measured peak ------------------------------

def _peaks(*bar):
    df = RUN.iloc[:len(bar)].copy()
    df["p_peak_bar"] = list(bar)
    return df


def test_ceiling_fails_on_a_peak_above_p_max_plus_the_slack_from_cycle_2_and_names_it():
    # 97 bar + 0.5 allowed: 97.5 holds (not strictly above), 97.6 and 98.58 do not
    [o] = evaluate(_peaks(96.0, 97.5, 98.58, 97.6, 96.9), None, ceiling=97 * BAR)
    assert o.key == "ilc.constraints.p_max" and o.status == FAILED
    assert o.name == "the plant's peak pressure <= 97 bar + 0.5 bar from cycle 2"
    assert o.message.startswith("above it in cycles 3, 4; the largest 98.58 bar at cycle 3 (+1.58 bar against p_max)")


def test_ceiling_passes_and_cycle_1_is_said_not_judged():
    [o] = evaluate(_peaks(120.0, 96.2, 97.4), None, ceiling=97 * BAR)
    assert o.status == PASSED
    assert o.message == ("largest peak from cycle 2: 97.4 bar (+0.40 bar against p_max); cycle 1 (before any "
                         "learned step) peaked at 120 bar")


def test_ceiling_of_a_run_without_the_peak_column_is_skipped_not_passed():
    [o] = evaluate(RUN.iloc[:5], None, ceiling=97 * BAR)       # a run begun before p_peak_bar was recorded
    assert o.status == SKIPPED and "no p_peak_bar" in o.message
    [o] = evaluate(_peaks(96.0), None, ceiling=97 * BAR)        # one cycle: nothing learned yet to judge
    assert o.status == SKIPPED


def test_ceiling_comes_with_the_expectations_and_without_them():
    outs = evaluate(_peaks(96.0, 99.0), within(by_cycle=2), ceiling=97 * BAR)
    assert [o.key for o in outs] == ["ilc.constraints.p_max", "expect.within"]
    assert [o.key for o in failures(outs)] == ["ilc.constraints.p_max", "expect.within"]
    assert evaluate(_peaks(96.0, 99.0), None) == []               # no ceiling, nothing expected: nothing judged
