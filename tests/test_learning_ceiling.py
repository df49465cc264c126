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
