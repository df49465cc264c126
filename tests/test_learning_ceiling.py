"""eta auto's pressure ceiling holds on the plant, not only on the model (issue 17, items 2 and 3).

The learning model is the nominal injection unit; the plant's drive is twice
as slow (drive.T_0, drive.T_1 x 2).  With the paper's staircase (peak 96 bar)
and ``p_max: 98 bar``, the sample-wise prediction of the first learned step
said 96.3 bar and the plant rose to 102.1 bar (its peak rings after the
switch, where the model's change is small).  The peak predicted peak by peak
too (:meth:`ModelLineSearch.predicted_peak`) keeps it below the ceiling.
"""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ilc.api import run
from ilc.learning.stepsize import ModelLineSearch

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "campaigns"
BAR = 1e5
SLOW_DRIVE = {"plant": {"parameters": {"drive.T_0": "40 ms", "drive.T_1": "60 ms"}}, "model": {"parameters": {}}}


def _search(peak_rise=1.0, peak_own=0.0):
    s = ModelLineSearch.__new__(ModelLineSearch)    # only the peak prediction: no model, no reference
    s.peak_rise, s.peak_own = peak_rise, peak_own
    return s


def _trial(p_bar):
    return SimpleNamespace(p=np.concatenate([[0.0], np.asarray(p_bar, dtype=float) * BAR]))


def test_the_peak_predicted_peak_by_peak_is_the_measured_peak_plus_the_rise_of_the_models_own():
    # the plant peaks at sample 1 (95 bar); the model's change is largest at sample 3, where the model peaks
    p_meas = np.array([90.0, 95.0, 80.0, 70.0]) * BAR
    base, mt = _trial([80.0, 84.0, 85.0, 86.0]), _trial([81.0, 85.0, 88.0, 92.0])   # the model's peak rises 6 bar
    p_pred = p_meas + (mt.p[1:] - base.p[1:])                                        # sample-wise: peak 96 bar
    assert _search().predicted_peak(p_pred, p_meas, mt, base) == pytest.approx(96.0 * BAR)
    # sample-wise scaled by the learned rise factor: 95 + 2 x (96 - 95)
    assert _search(peak_rise=2.0).predicted_peak(p_pred, p_meas, mt, base) == pytest.approx(97.0 * BAR)
    # peak by peak: 95 + 6 bar (the larger of the two), with the gain correction on p: 95 + 0.5 x 6
    assert _search(peak_own=1.0).predicted_peak(p_pred, p_meas, mt, base) == pytest.approx(101.0 * BAR)
    assert _search(peak_own=1.0).predicted_peak(p_pred, p_meas, mt, base, gain_p=0.5) == pytest.approx(98.0 * BAR)
    # a step that lowers the model's own peak: the sample-wise prediction alone
    lower = _trial([81.0, 85.0, 84.0, 80.0])
    p_low = p_meas + (lower.p[1:] - base.p[1:])
    assert _search(peak_own=1.0).predicted_peak(p_low, p_meas, lower, base) == pytest.approx(float(np.max(p_low)))
    # no step: the measured peak (a small step is always allowed below the bound)
    assert _search(2.0, 1.0).predicted_peak(p_meas, p_meas, base, base) == pytest.approx(95.0 * BAR)


@pytest.mark.slow
def test_a_ceiling_holds_on_a_slower_plant_from_the_first_learned_step(tmp_path, injection_fmu):
    """Fails on the sample-wise prediction alone: cycle 2 peaked at 102.1 bar, 4.1 bar above p_max."""
    ov = {**SLOW_DRIVE, "ilc": {"eta": "auto", "relinearise": 1,
                                 "constraints": {"p_max": "98 bar", "u_limits": True}}}
    res = run(CAMPAIGNS / "paper.yaml", overrides=ov, out=tmp_path / "run", cycles=3)
    df = res.summary
    peaks = [float(np.max(res.trial(j).p)) / BAR for j in (1, 2, 3)]
    assert max(peaks[1:]) <= 98.0 + 0.5, f"the plant's peak from cycle 2: {peaks}"
    # the first step was judged peak by peak too (the model is not the plant), its prediction below p_max
    assert df["peak_own"].iloc[0] == 1.0 and df["p_pred_bar"].iloc[0] <= 98.0
    # and it learned: J fell in each cycle
    J = df["J"].to_numpy()
    assert J[1] < J[0] and J[2] < J[1]


@pytest.mark.slow
def test_a_blocked_shot_learned_from_stays_below_110_bar_and_recovers_within_10_cycles(tmp_path, injection_fmu):
    """Issue 17 item 3: the nozzle closed in cycle 4, learned from (no outlier rejection), on the slow plant."""
    block = 4
    ov = {**SLOW_DRIVE, "ilc": {"eta": "auto", "relinearise": 1, "reject": None, "divergence": 10,
                                 "divergence_cycles": 3},
          "disturbances": [{"kind": "parameters", "cycles": [block], "parameters": {"mould.open": 0}}]}
    res = run(CAMPAIGNS / "paper.yaml", overrides=ov, out=tmp_path / "run", cycles=block + 10)
    assert not res.stopped
    df = res.summary
    J = df["J"].to_numpy()
    after = [float(np.max(res.trial(j).p)) / BAR for j in range(block + 1, block + 11)]
    assert max(after) < 110.0, f"peaks after the blocked shot: {after}"
    # the step after the blocked shot is no full step (it departed from the prediction: J rose)
    assert df["eta"].iloc[block - 1] < 1.0
    # back to the cost before the disturbance (1 % for the scatter of the switch sample) within 10 cycles
    assert np.min(J[block:block + 10]) <= 1.01 * J[block - 2], f"J: {J.tolist()}"


# -- the ceiling's margin from the plant's record (ModelLineSearch.peak_check, peak_error_ratio) ---------------

def test_the_peak_error_ratio_counts_over_and_under_prediction_less_the_noise_and_halves_per_step():
    from ilc.learning.stepsize import PEAK_ERROR_DECAY, peak_error_ratio

    # 2 bar missed on a step that moved the pressure near its peak by 10 bar: 0.2, either sign
    assert peak_error_ratio(96e5, 98e5, 10e5, 0.0, 0.0) == pytest.approx(0.2)
    assert peak_error_ratio(98e5, 96e5, 10e5, 0.0, 0.0) == pytest.approx(0.2)
    # three sigma of the noise explain that much of the miss: (2 - 3 x 0.2) / 10
    assert peak_error_ratio(96e5, 98e5, 10e5, 0.2e5, 0.0) == pytest.approx(0.14)
    # a step that hardly moved the pressure divides by the smallest change (1 bar), not by its own
    assert peak_error_ratio(96e5, 96.3e5, 0.01e5, 0.0, 0.0) == pytest.approx(0.3)
    # an exact prediction keeps half of the earlier ratio; a larger new one replaces it
    assert peak_error_ratio(96e5, 96e5, 10e5, 0.0, 0.5) == pytest.approx(PEAK_ERROR_DECAY * 0.5) == 0.25
    assert peak_error_ratio(96e5, 99e5, 10e5, 0.0, 0.1) == pytest.approx(0.3)


def _check_case(rho, change_near, change_far=0.0):
    """A measured pressure peaking at 95 bar (samples 1-2 near the peak) and a model step moving it there."""
    s = _search()
    s.peak_limit, s.peak_error = 97.0 * BAR, rho
    p_meas = np.array([60.0, 95.0, 94.0, 70.0]) * BAR
    base = _trial([50.0, 90.0, 89.0, 60.0])
    mt = _trial([50.0 + change_far, 90.0 + change_near, 89.0 + change_near, 60.0])
    p_pred = p_meas + (mt.p[1:] - base.p[1:])
    return s, p_pred, p_meas, mt, base


def test_the_checked_peak_adds_the_margin_where_it_exceeds_the_head_room_above_the_ceiling():
    # the step raises the pressure near the peak by 1.5 bar: predicted 96.5 bar, within the bound of 97 bar
    s, p_pred, p_meas, mt, base = _check_case(rho=1.0, change_near=1.5)
    peak, checked = s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)
    assert peak == pytest.approx(96.5 * BAR)
    # the worst case 96.5 + 1.0 x 1.5 = 98 bar is 0.5 bar above the ceiling's 97 + 0.5: checked 97.5, refused
    assert checked == pytest.approx(97.5 * BAR)
    # a ratio of 0.6: 96.5 + 0.9 = 97.4 bar, within 97.5: checked 96.5 + (0.9 - 0.5), below the bound
    s.peak_error = 0.6
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)[1] == pytest.approx(96.9 * BAR)
    # with the gain correction on p the change is alpha x 1.5: 96.5 + 1.0 x 0.75 = 97.25 bar, within
    s.peak_error = 1.0
    assert s.peak_check(p_pred, p_meas, mt, base, 0.5, 97.0 * BAR)[1] == pytest.approx(96.75 * BAR)
    # no ratio learned yet, or no ceiling: the prediction alone
    s.peak_error = 0.0
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)[1] == pytest.approx(96.5 * BAR)
    s.peak_error, s.peak_limit = 1.2, None
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)[1] == pytest.approx(96.5 * BAR)


def test_the_margin_scales_with_the_change_near_the_peak_only():
    # 20 bar of change in the filling phase (sample 0, far below the peak) and none near it: no margin
    s, p_pred, p_meas, mt, base = _check_case(rho=5.0, change_near=0.0, change_far=20.0)
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR) == (pytest.approx(95.0 * BAR),) * 2
    # a small step near the peak is allowed: 95.2 + 5 x 0.2 = 96.2 bar worst case, below 97.5
    s, p_pred, p_meas, mt, base = _check_case(rho=5.0, change_near=0.2)
    peak, checked = s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)
    assert peak == pytest.approx(95.2 * BAR) and checked == pytest.approx((95.2 + 1.0 - 0.5) * BAR)
    # ... a large one is not: 96.5 + 5 x 1.5 = 104 bar worst case
    s, p_pred, p_meas, mt, base = _check_case(rho=5.0, change_near=1.5)
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 97.0 * BAR)[1] > 97.0 * BAR
    # a base already above the ceiling (allowed = its peak, 98 bar): the head-room is 0.5 bar above that; a
    # step lowering the pressure near the peak by 1 bar is predicted at 94, worst case 95 bar: allowed
    s, p_pred, p_meas, mt, base = _check_case(rho=1.0, change_near=-1.0)
    assert s.peak_check(p_pred, p_meas, mt, base, 1.0, 98.0 * BAR) == (pytest.approx(94.0 * BAR),
                                                                      pytest.approx(94.5 * BAR))


#: a short cycle (N = 800) on a plant whose melt is 20 % softer than the model's, 97 bar ceiling: without the
#: margin the third cycle's step was predicted within the bound (the two before over-predicted by 3-5 bar)
#: and the plant reached 98.92 bar, 1.92 above p_max
SOFT_MELT_SHORT = {
    "trajectories": {"T_a": "2 ms", "duration": "1.6 s", "x": {"segments": [{"ramp": "55 mm/s", "until": "1.6 s"}]},
                     "p": {"start": "77 bar", "steps": [{"t": "1.38 s", "value": "96 bar"}], "rise": "80 ms"}},
    "plant": {"parameters": {"mould.K_melt": "1.2 GPa"}}, "model": {"parameters": {}},
    "ilc": {"eta": "auto", "constraints": {"p_max": "97 bar", "u_limits": True}},
}


def test_a_ceiling_holds_on_a_softer_melt_where_the_prediction_erred_before(tmp_path, injection_fmu):
    res = run(CAMPAIGNS / "paper.yaml", overrides=SOFT_MELT_SHORT, out=tmp_path / "run", cycles=4)
    df = res.summary
    peaks = [float(np.max(res.trial(j).p)) / BAR for j in range(1, 5)]
    assert max(peaks[1:]) <= 97.0 + 0.5, f"the plant's peak from cycle 2: {peaks}"
    # the margin was learned from the first measured steps (their predictions missed by more than the noise)
    assert df["peak_error"].iloc[1] > 0.0
    # and it learned: J fell in each cycle
    J = df["J"].to_numpy()
    assert all(b < a for a, b in zip(J, J[1:])), J


def test_a_resumed_run_under_a_ceiling_carries_the_margin_on(tmp_path, injection_fmu):
    """The error ratio is state between cycles: the summary's peak_error column restores it."""
    from ilc.runs.session import resume

    full = run(CAMPAIGNS / "paper.yaml", overrides=SOFT_MELT_SHORT, out=tmp_path / "full", cycles=4)
    run(CAMPAIGNS / "paper.yaml", overrides=SOFT_MELT_SHORT, out=tmp_path / "part", cycles=2)
    part = resume(tmp_path / "part", cycles=4).summary
    cols = ["J", "eta", "step_rule", "p_pred_bar", "peak_error"]
    assert part[cols].equals(full.summary[cols]), (part[cols], full.summary[cols])
