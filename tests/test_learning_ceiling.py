"""eta auto's pressure ceiling holds on the plant, not only on the model (issue 17, items 2 and 3).

The learning model is the nominal injection unit; the plant's drive is twice
as slow (drive.T_0, drive.T_1 x 2).  With the paper's staircase (peak 96 bar)
and ``p_max: 98 bar``, the sample-wise prediction of the first learned step
said 96.3 bar and the plant rose to 102.1 bar (its peak rings after the
switch, where the model's change is small).  The peak predicted peak by peak
too (:class:`ilc.learning.predictor.ModelPredictor`, ``peak_own``) keeps it below the ceiling.
"""

from pathlib import Path

import numpy as np
import pytest

from ilc.api import run

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = ROOT / "campaigns"
BAR = 1e5
SLOW_DRIVE = {"plant": {"parameters": {"drive.T_0": "40 ms", "drive.T_1": "60 ms"}}, "model": {"parameters": {}}}


def _trial(p_bar, u=None):
    """A trial of 4 samples with pressures ``p_bar`` over samples 1..4 (the rest at rest)."""
    from ilc.loop.trial import TrialResult

    z = np.zeros(5)
    p = np.concatenate([[0.0], np.asarray(p_bar, dtype=float) * BAR])
    u = np.zeros(4) if u is None else u
    return TrialResult(t=np.arange(5) * 1e-3, w_x=z, w_p=z, x=z, p=p, u_ff=u, u_r=np.zeros(4), u=u, k_switch=None)


def test_the_peak_is_judged_sample_by_sample_and_peak_by_peak():
    """The sample-wise peak is the measured pressure plus the model's change, its rise scaled by kappa; peak by
    peak (peak_own) it is the measured peak plus alpha_p times the rise of the model's own peak, and the larger of
    the two is judged: a plant that rings after the switch-over peaks where the model's change is small."""
    from ilc.learning.predictor import Bounds, Correction, ModelPredictor
    from ilc.update.norm_optimal import Weights

    machine = _trial([80, 95, 96, 90])                 # the measured base: peak 96 bar at sample 3
    model_base = _trial([80, 94, 92, 88])              # the model's own with the same feedforward: peak 94
    model_step = _trial([82, 97, 92, 88])              # after the step: +2 bar at sample 2, peak 97 (+3 bar)
    w = Weights(q_x=1.0, q_p=0.1, q_u=1e-6, r=np.zeros(4), s=np.ones(4))

    def predictor(**corr):
        return ModelPredictor(lambda u: model_step, machine, model_base, w, (0.1, 1.0), Correction(**corr),
                              Bounds(peak=98.0 * BAR))
    u = np.ones(4)
    # sample by sample: 95 + 3 = 98 at sample 2, above the measured 96: the rise of 2 bar, x kappa 1.5 = 99
    assert predictor().predict(u, 1.0).peak == pytest.approx(98.0 * BAR)
    got = predictor(kappa=1.5).predict(u, 1.0)
    assert got.peak == pytest.approx(99.0 * BAR) and not got.feasible and "above the bound" in got.why
    # peak by peak: 96 + alpha_p 2 x 3 = 102 bar, larger than the sample-wise 98
    got = predictor(gain=(1.0, 2.0), peak_own=1.0).predict(u, 1.0)
    assert got.peak == pytest.approx(max(96.0 + 2.0 * 3.0, 95.0 + 2.0 * 3.0) * BAR)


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
