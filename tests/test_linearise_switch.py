"""The switch-aware linearisation: the switching instant moves with the feedforward.

On the linear mass-spring-damper with the switched P controller (as in
test_linearise.py) the only nonlinearity of the closed loop is the switch
(the first sample with p >= sp), so every difference between the fixed-
schedule model and the true next trial is the moving switch.  The aware model
adds its first-order effect; its prediction must be closer to the truth, the
next trial simulated with the switch free (run_trial), and to the column
reference run with the switch free (lifted_reference(switch="aware")).
"""

import numpy as np
import pytest

from ilc.loop.controller import SwitchedController
from ilc.linear.lifted import lifted_matrices
from ilc.linear.linearise import lifted_reference, linearise
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.trial import run_trial

T_A, N = 0.01, 120


@pytest.fixture(scope="module")
def loop(msd_fmi3):
    plant = ModelExchangePlant(msd_fmi3, {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}, T_A)
    ctl = SwitchedController(K_px=3.0, K_pp=0.5, sp=0.4, u_min=-100, u_max=100)
    t = np.arange(N + 1) * T_A
    refs = (t, 0.3 * t, np.full(N + 1, 0.2))
    u0 = np.full(N, 4.0)
    trial = run_trial(plant, ctl, *refs, u0)
    assert trial.ok and 10 < trial.k_switch < N - 10
    models = {s: lifted_matrices(linearise(plant, ctl, trial, switch=s)) for s in ("fixed", "aware")}
    yield plant, ctl, refs, u0, trial, models
    plant.close()


@pytest.mark.parametrize("step", [0.2, 0.5, -0.3, -0.6])   # moves the switch by -1, -3, +2, +4 samples
def test_aware_predicts_the_next_trial_better(loop, step):
    plant, ctl, refs, u0, trial, models = loop
    d = np.full(N, step)
    nxt = run_trial(plant, ctl, *refs, u0 + d)
    assert nxt.k_switch != trial.k_switch          # the perturbation moves the switch
    y0, y1 = np.r_[trial.x[1:], trial.p[1:]], np.r_[nxt.x[1:], nxt.p[1:]]
    err = {s: np.linalg.norm(y0 + np.r_[M["x"] @ d, M["p"] @ d] - y1) / np.linalg.norm(y1 - y0)
           for s, M in models.items()}
    print(f"step {step}: switch moves {nxt.k_switch - trial.k_switch:+d}; prediction error "
          f"fixed {err['fixed']:.4f}, aware {err['aware']:.4f}")
    # measured ratios 0.09-0.44: the rest is the switch's quantisation to whole samples,
    # which no linear model has; the fixed model misses the whole first-order effect
    assert err["aware"] < 0.5 * err["fixed"]


def test_aware_is_closer_to_the_free_switch_column_reference(loop):
    """Columns l just before the switch, by a pulse that moves the switch by a few samples.

    The reference simulates the rest of the trial for each column with the
    switch free; the pulse is 4x what it takes to move the switch by one
    sample (at 1.5x the quantisation to whole samples dominates both models'
    errors: measured 0.0079 fixed vs 0.0046 aware).
    """
    plant, ctl, refs, u0, trial, models = loop
    k_s = trial.k_switch
    cols = np.arange(k_s - 6, k_s - 1)
    need = (ctl.sp - trial.p[k_s - 1]) / models["fixed"]["p"][k_s - 2, cols]
    du = 4.0 * float(need.max())
    free = lifted_reference(plant, ctl, trial, switch="aware", du=du)
    forced = lifted_reference(plant, ctl, trial, switch="fixed", du=du)
    free, forced = ({"x": M.M_x, "p": M.M_p} for M in (free, forced))

    def gap(M):
        return np.linalg.norm(np.r_[M["x"][:, cols] - free["x"][:, cols], M["p"][:, cols] - free["p"][:, cols]])
    g = {s: gap(M) for s, M in models.items()}
    print(f"columns {cols[0]}..{cols[-1]} vs the free-switch reference: fixed {g['fixed']:.4g}, "
          f"aware {g['aware']:.4g}, forced reference {gap(forced):.4g}")
    # the forced reference is the fixed model (a linear plant: only rounding differs)
    assert abs(gap(forced) - g["fixed"]) < 1e-3 * g["fixed"]
    assert g["aware"] < 0.5 * g["fixed"]        # measured 0.22


def test_switch_key_is_checked(loop):
    plant, ctl, refs, u0, trial, models = loop
    with pytest.raises(ValueError, match="linearisation switch: expected one of fixed, aware"):
        linearise(plant, ctl, trial, switch="moving")
