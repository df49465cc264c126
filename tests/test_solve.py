"""The learning step's one interface (ilc.update.solve): SI in and out, the cost's scaling inside.

Each step of :class:`LearningSolver` is compared with the raw solver
(:mod:`ilc.update.norm_optimal`, :mod:`ilc.update.constrained`) called by hand
on inputs scaled to mm, bar and 1/min (to 1e-12: the same arithmetic), with
an independent solver (lifted against Riccati, to 1e-8: the Cholesky solve's
forward error at this conditioning), and the constrained step with its
limits checked in SI (the limits' scaling is right where they hold).
"""

import numpy as np
import pytest

from ilc.update.constrained import ConstrainedSolver, Limits
from ilc.linear.lifted import TimeVaryingModel, lifted_matrices
from ilc.update.solve import LearningSolver
from ilc.update.norm_optimal import LiftedSolver, RiccatiSolver, Weights

# SI -> the cost's units, written here independently of ilc.units: 1/s -> 1/min, m -> mm, Pa -> bar
U, X, P = 60.0, 1e3, 1e-5
N, n = 60, 3


def _si_model(rng) -> TimeVaryingModel:
    """A random stable time-varying closed loop in SI: u in rev/s, x in m (about mm per rev/s), p in Pa."""
    A0 = rng.standard_normal((n, n))
    A0 *= 0.9 / max(abs(np.linalg.eigvals(A0)))
    C = rng.standard_normal((N + 1, 2, n))
    C[:, 0] *= 1e-3
    C[:, 1] *= 1e5
    return TimeVaryingModel(A=A0 + 0.02 * rng.standard_normal((N, n, n)), B=rng.standard_normal((N, n)),
                            C=C, outputs=("x", "p"), T_a=1e-3)


def _scaled(model: TimeVaryingModel) -> TimeVaryingModel:
    return model.scaled(U, {"x": X, "p": P})


def _signals(rng):
    e_x = rng.standard_normal(N) * 0.5            # mm
    e_p = rng.standard_normal(N) * 3.0            # bar
    u = rng.standard_normal(N) * 10.0             # rev/s
    p = 80e5 + rng.standard_normal(N) * 1e5       # Pa
    return e_x, e_p, u, p


def _weights(k_switch=25):
    return Weights.phased(1.0, 0.1, 1e-6, N, k_switch, 3.0)


def _close(a, b, tol):
    assert np.max(np.abs(a - b)) <= tol * np.max(np.abs(b)), np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("solver", ["riccati", "lifted"])
def test_the_unconstrained_step_is_the_raw_solvers_on_scaled_inputs(solver):
    rng = np.random.default_rng(1)
    model, w = _si_model(rng), _weights()
    e_x, e_p, u, _ = _signals(rng)
    raw = RiccatiSolver(_scaled(model), w) if solver == "riccati" else LiftedSolver.from_model(_scaled(model), w)
    _close(LearningSolver(model, w, solver).step(e_x, e_p, u), raw.step(e_x, e_p, u * U) / U, 1e-12)
    # and in the cost's units, for the step control's linear gain and noise bias
    g = LearningSolver(model, w, solver).cost_step(e_x, e_p, u)
    _close(g, raw.step(e_x, e_p, u * U), 1e-12)
    zero = np.zeros(N)
    pe, pe_raw = LearningSolver(model, w, solver).predicted_errors(zero, zero, g), raw.predicted_errors(zero, zero, g)
    _close(pe.e_x, pe_raw.e_x, 1e-12)
    _close(pe.e_p, pe_raw.e_p, 1e-12)


def test_riccati_lifted_and_the_lifted_matrices_give_one_step():
    """Three independent routes to eq. (13): Riccati, the lifted solver on the model, the lifted matrices in SI."""
    rng = np.random.default_rng(2)
    model, w = _si_model(rng), _weights()
    e_x, e_p, u, _ = _signals(rng)
    ref = LearningSolver(model, w, "riccati").step(e_x, e_p, u)
    _close(LearningSolver(model, w, "lifted").step(e_x, e_p, u), ref, 1e-8)
    M = lifted_matrices(model)
    _close(LearningSolver.from_lifted(M["x"], M["p"], w).step(e_x, e_p, u), ref, 1e-8)
    with pytest.raises(ValueError, match="constraints need a state-space model"):
        LearningSolver.from_lifted(M["x"], M["p"], w).step(e_x, e_p, u, limits=Limits(u_max=1.0))


def test_other_weights_on_the_same_linearisation():
    rng = np.random.default_rng(3)
    model, w, w2 = _si_model(rng), _weights(), _weights(40)
    e_x, e_p, u, _ = _signals(rng)
    _close(LearningSolver(model, w).weighted(w2).step(e_x, e_p, u),
           RiccatiSolver(_scaled(model), w2).step(e_x, e_p, u * U) / U, 1e-12)


def test_the_constrained_step_is_the_qps_on_scaled_inputs_and_holds_its_limits_in_si():
    rng = np.random.default_rng(4)
    model, w = _si_model(rng), _weights()
    e_x, e_p, u, p = _signals(rng)
    u = 0.01 * u        # the last feedforward within the limits: g = 0 meets them all (a feasible QP, no slack)
    free = LearningSolver(model, w).step(e_x, e_p, u)
    reach = np.abs(u + free).max()
    lim = Limits(u_min=-0.5 * reach, u_max=0.5 * reach, du_max=0.2 * np.abs(np.diff(u + free)).max(),
                 p_max=float(np.max(p)) + 2e5)                          # SI: 1/s, 1/s per sample, Pa
    solver = LearningSolver(model, w)
    g = solver.step(e_x, e_p, u, p, lim)
    raw = ConstrainedSolver(_scaled(model), w).step(
        e_x, e_p, u * U, Limits(u_min=lim.u_min * U, u_max=lim.u_max * U, du_max=lim.du_max * U,
                                p_max=lim.p_max * P), p=p * P)
    _close(g, raw.g / U, 1e-12)       # the same QP on the same inputs, scaled with constants written here
    assert raw.p_excess == 0.0 and raw.status == "Solved"
    v = u + g
    slack = 1e-7 * reach
    assert v.min() >= lim.u_min - slack and v.max() <= lim.u_max + slack
    assert np.abs(np.diff(v)).max() <= lim.du_max + slack
    # the predicted pressure (SI: p + C_p dz) stays under the ceiling
    M = lifted_matrices(model)
    assert float(np.max(p + M["p"] @ g)) <= lim.p_max + 1e-6 * lim.p_max
    assert not np.allclose(g, free)                          # the limits were active
    _close(solver.step(e_x, e_p, u, p, lim), g, 0.0)         # the QP kept for the next step gives the same
