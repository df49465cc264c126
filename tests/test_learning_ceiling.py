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


def _linear_search(rho, limit_bar=97.0):
    """A line search on a linear 'model': the pressure is 90, 95, 94, 60 bar plus u (in bar per unit of u)."""
    from ilc.learning.update import Weights

    p0 = np.array([0.0, 90.0, 95.0, 94.0, 60.0])

    def trial(u):
        p = (p0 + np.concatenate([[0.0], u])) * BAR
        return SimpleNamespace(ok=True, p=p, x=np.zeros(5), w_x=np.zeros(5), w_p=np.full(5, 96.0 * BAR), u_ff=u)

    s = ModelLineSearch.__new__(ModelLineSearch)
    s.peak_rise, s.peak_own, s.u_limits, s.trials = 1.0, 0.0, None, 0
    s.weights = Weights.phased(1.0, 0.1, 1e-6, 4, 1)
    s.model_trial = trial
    s.peak_limit, s.peak_error = limit_bar * BAR, rho
    return s, trial


def test_a_step_whose_worst_case_passes_the_ceiling_is_cut_to_what_the_margin_allows():
    from ilc.learning.stepsize import PEAK_SLACK

    assert PEAK_SLACK == 0.5 * BAR
    s, trial = _linear_search(rho=1.0)
    u0, u1 = np.zeros(4), np.array([0.0, 2.0, 2.0, 0.0])   # the step raises the samples near the peak by 2 bar
    base = trial(u0)
    # predicted 97 bar (within the bound), worst case 97 + 1.0 x 2 = 99 bar, above 97 + 0.5: scaled by
    # (97.5 - 95) / (99 - 95) = 0.625 (the model is linear: one try), worst case then 95 + 2 x 1.25 = 97.5
    f, u, mt, J, peak = s.within_margin(base, base, u0 + u1, trial(u0 + u1), 97.0 * BAR)
    assert f == pytest.approx(0.625)
    np.testing.assert_allclose(u, 0.625 * u1)
    assert peak == pytest.approx(96.25 * BAR)
    assert J == pytest.approx(float(s.weights.w_p @ ((96.0 - np.array([90.0, 96.25, 95.25, 60.0])) ** 2)))
    # a ratio that leaves the worst case within: the step as it is (None); no ratio or no ceiling: None
    s.peak_error = 0.2          # 97 + 0.4 = 97.4 bar
    assert s.within_margin(base, base, u0 + u1, trial(u0 + u1), 97.0 * BAR) is None
    s.peak_error = 0.0
    assert s.within_margin(base, base, u0 + u1, trial(u0 + u1), 97.0 * BAR) is None
    s.peak_error, s.peak_limit = 1.0, None
    assert s.within_margin(base, base, u0 + u1, trial(u0 + u1), 97.0 * BAR) is None


def test_the_margin_scales_with_the_change_near_the_peak_only():
    s, trial = _linear_search(rho=5.0)
    u0 = np.zeros(4)
    base = trial(u0)
    p_meas = base.p[1:]
    # 20 bar of change in the last sample (60 bar, far below the peak) and none near it: no margin
    far = trial(np.array([0.0, 0.0, 0.0, 20.0]))
    assert s.worst_peak(p_meas + far.p[1:] - base.p[1:], p_meas, far, base, 1.0) == pytest.approx(95.0 * BAR)
    # 0.2 bar near the peak: 95.2 + 5 x 0.2
    near = trial(np.array([0.0, 0.2, 0.2, 0.0]))
    assert s.worst_peak(p_meas + near.p[1:] - base.p[1:], p_meas, near, base, 1.0) == pytest.approx(96.2 * BAR)
    # with the gain correction on p (0.5) the prediction is 95.1 bar; the margin is on the model's own change
    p_half = p_meas + 0.5 * (near.p[1:] - base.p[1:])
    assert s.worst_peak(p_half, p_meas, near, base, 0.5) == pytest.approx(96.1 * BAR)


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
