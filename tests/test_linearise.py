"""Linearisation of the closed loop G_w: fast, directional and reference methods.

On a linear plant the closed loop with the switched P controller is exactly
    z(k+1) = (A_d + B_d G_k C) z(k) + B_d u_ff(k),  y(k) = C z(k),
with G_k = (-K_px, 0) before the switch and (0, -K_pp) after it (the ZOH
discretisation A_d, B_d from scipy), so its lifted matrices are known.
"""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from ilc.campaign import load_campaign
from ilc.loop.controller import SwitchedController
from ilc.linear.lifted import TimeVaryingModel, lifted_matrices
from ilc.linear.linearise import lifted_reference, linearise
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.reference import references
from ilc.plant.factory import open_plant
from ilc.loop.trial import run_trial

M, K, D = 2.0, 8.0, 1.6
A = np.array([[0.0, 1.0], [-K / M, -D / M]])
B = np.array([0.0, 1.0 / M])
T_A, N = 0.01, 120


@pytest.fixture(scope="module")
def msd_loop(msd_fmi3):
    plant = ModelExchangePlant(msd_fmi3, {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}, T_A)
    ctl = SwitchedController(K_px=3.0, K_pp=0.5, sp=0.4, u_min=-100, u_max=100)
    t = np.arange(N + 1) * T_A
    trial = run_trial(plant, ctl, t, 0.3 * t, np.full(N + 1, 0.2), np.full(N, 4.0))
    assert trial.ok and 10 < trial.k_switch < N - 10   # the mode changes within the trial
    Ad, Bd, *_ = cont2discrete((A, B[:, None], np.eye(2), np.zeros((2, 1))), T_A)
    G = [np.array(ctl.gain_row(0 if k < trial.k_switch else 1)) for k in range(N)]
    exact = TimeVaryingModel(A=np.array([Ad + np.outer(Bd[:, 0], g) for g in G]),
                             B=np.tile(Bd[:, 0], (N, 1)), C=np.tile(np.eye(2), (N + 1, 1, 1)),
                             outputs=("x", "p"), T_a=T_A)
    yield plant, ctl, trial, lifted_matrices(exact)
    plant.close()


def _lifted(plant, ctl, trial, method, central, **kw):
    """``{"x": M_x, "p": M_p}`` from any of the three methods."""
    if method == "reference":
        m = lifted_reference(plant, ctl, trial, **kw)
        return {"x": m.M_x, "p": m.M_p}
    return lifted_matrices(linearise(plant, ctl, trial, method=method, central=central, **kw))


# Linear plant: differences have no truncation error, only rounding, eps/rel_step
# ~ 1e-10 per one-step Jacobian, grown to ~3e-8 (measured) through 120 products;
# directional derivatives differentiate the RK4 map exactly, which differs from the
# exact ZOH map by ~1e-11; the reference method rounds eps*|y|/du over whole
# trials (~2e-7 measured).  Tolerances are ~4-6x the measured errors.
@pytest.mark.parametrize("method, central, tol", [
    ("fast", False, 1e-7), ("fast", True, 1e-7), ("directional", False, 1e-10), ("reference", False, 1e-6)])
def test_closed_loop_lifted_matrices_are_exact(msd_loop, method, central, tol):
    plant, ctl, trial, exact = msd_loop
    M = _lifted(plant, ctl, trial, method, central)
    for y in ("x", "p"):
        scale = np.abs(exact[y]).max()
        np.testing.assert_allclose(M[y], exact[y], rtol=0, atol=tol * scale)
        assert np.all(np.abs(np.diag(M[y])) > 0) or y == "x"  # u(k) acts on v(k+1) at once
    assert np.allclose(np.triu(M["x"], 1), 0.0)               # causal: lower triangular


def _short_paper(duration: str):
    """The paper campaign cut to ``duration`` of injection (no packing steps), its reference and controller."""
    c = load_campaign("campaigns/paper.yaml", overrides={
        "trajectories": {"duration": duration, "p": {"start": "77 bar", "steps": []}}})
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                             c.controller.u_min, c.controller.u_max)
    return c, references(c), ctl


@pytest.mark.slow      # the injection unit, four methods (the small FMUs above are the fast tier)
def test_injection_unit_methods_agree(injection_fmu):
    """Fast, central, directional and reference agree on the nonlinear plant (0.4 s of injection)."""
    c, ref, ctl = _short_paper("0.4 s")
    with open_plant(c.plant, ref.T_a) as plant:
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.full(ref.N, 3.0), c.plant.parameters)
        got = {}
        for method, central in (("fast", False), ("fast", True), ("directional", False), ("reference", False)):
            got[(method, central)] = _lifted(plant, ctl, trial, method, central, parameters=c.plant.parameters,
                                             check_stiffness=method == "fast" and not central)
    base = got[("directional", False)]
    for key, M in got.items():
        for y in ("x", "p"):
            scale = np.abs(base[y]).max()
            # forward differences of a nonlinear map at rel_step 1e-6: ~1e-6 relative
            np.testing.assert_allclose(M[y], base[y], rtol=0, atol=2e-5 * scale, err_msg=f"{key} {y}")


def test_fast_jacobians_reuse_the_nominal_bit_for_bit(injection_fmu):
    """The kernel takes each forward difference's unperturbed sample from the nominal states it has just
    computed (states_along): the same A, B, C, bit for bit, as computing that sample again, and the same
    as the per-sample path (sample_jacobian).  Another Z, another u, or a reset in between: computed again."""
    from ilc.linear.linearise import _input_step, _steps, nominal_states

    c, ref, ctl = _short_paper("0.3 s")
    with open_plant(c.plant, ref.T_a) as plant:
        assert plant.compiled
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.full(ref.N, 3.0), c.plant.parameters)
        Z = nominal_states(plant, trial, c.plant.parameters)
        dz, du = _steps(Z, plant, 1e-6), _input_step(trial, 1e-6)
        assert plant._is_nominal(trial.t, Z, trial.u)
        reused = plant.sample_jacobians(trial.t, Z, trial.u, dz, du)
        assert not plant._is_nominal(trial.t, Z, trial.u + 1e-9) and not plant._is_nominal(trial.t, Z + 1e-12, trial.u)
        plant._nominal = None                                   # as after a reset: every sample computed
        again = plant.sample_jacobians(trial.t, Z, trial.u, dz, du)
        for a, b in zip(reused, again):
            assert np.array_equal(a, b)
        for k in (0, 17, ref.N - 1):                            # the one-sample path computes its own
            Fz, Fu = plant.sample_jacobian(trial.t[k], Z[k], trial.u[k], dz, du)
            assert np.array_equal(Fz, reused[0][k]) and np.array_equal(Fu, reused[1][k])
        plant.reset(c.plant.parameters)
        assert plant._nominal is None
