"""The constrained norm-optimal update (sparse QP on the time-varying model).

Checked against two independent answers: without constraints the Riccati
recursion of ilc.update.norm_optimal (same minimiser of eq. 11); with constraints a dense
SLSQP solve of the lifted problem on a short trial.
"""

import numpy as np
import pytest
from scipy.optimize import minimize

from ilc.update.constrained import ConstrainedSolver, Limits
from ilc.linear.lifted import TimeVaryingModel, lifted_matrices
from ilc.update.norm_optimal import RiccatiSolver, Weights


def _random_model(N, n, seed=0):
    """A stable random LTV system whose states differ in scale by 1e6 (as Pa and m do)."""
    rng = np.random.default_rng(seed)
    scale = np.logspace(-3, 3, n)
    A = np.array([0.9 * np.eye(n) + 0.05 * rng.standard_normal((n, n)) for _ in range(N)])
    A = A * scale[None, :, None] / scale[None, None, :]
    B = rng.standard_normal((N, n)) * scale
    C = rng.standard_normal((N + 1, 2, n)) / scale
    return TimeVaryingModel(A=A, B=B, C=C, outputs=("x", "p"), T_a=1e-3), rng


@pytest.mark.parametrize("q_u", [1e-6, 1e-2])
def test_unconstrained_equals_riccati(q_u):
    N, n = 300, 7
    model, rng = _random_model(N, n)
    w = Weights.phased(1.0, 0.1, q_u, N, 150, 20)
    e_x, e_p, u = rng.standard_normal(N), rng.standard_normal(N) * 10, rng.standard_normal(N)
    g_ric = RiccatiSolver(model, w, compiled=False).step(e_x, e_p, u)
    res = ConstrainedSolver(model, w).step(e_x, e_p, u)
    # the brief: 1e-6 relative; both solve the same equality-constrained problem directly
    assert res.status == "Solved"
    assert np.abs(res.g - g_ric).max() <= 1e-6 * np.abs(g_ric).max()
    # loose limits change nothing
    loose = Limits(u_min=-1e3, u_max=1e3, du_max=1e3, p_max=1e6)
    res2 = ConstrainedSolver(model, w).step(e_x, e_p, u, loose, p=np.zeros(N))
    assert np.abs(res2.g - g_ric).max() <= 1e-6 * np.abs(g_ric).max()
    assert sum(res2.active.values()) == 0


def test_unconstrained_equals_riccati_on_the_injection_unit(injection_fmu):
    """The real linearised closed loop (6 states, 1.6 s, through the switch), in mm, bar and 1/min."""
    from ilc.campaign import load_campaign
    from ilc.loop.controller import SwitchedController
    from ilc.linear.linearise import linearise
    from ilc.loop.reference import references
    from ilc.learning.metrics import errors_eng
    from ilc.plant.factory import open_plant
    from ilc.loop.trial import run_trial

    c = load_campaign("campaigns/paper.yaml", overrides={"trajectories": {
        "duration": "1.6 s", "p": {"steps": [{"t": "1.38 s", "value": "96 bar"}]}}})
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                             c.controller.u_min, c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), c.plant.parameters)
        lin = linearise(plant, ctl, trial, parameters=c.plant.parameters)
    eng = lin.scaled(60.0, {"x": 1e3, "p": 1e-5})
    w = Weights.phased(1.0, 0.1, 1e-6, ref.N, trial.k_switch, 20)
    e_x, e_p = errors_eng(trial)
    u = trial.u_ff * 60
    g_ric = RiccatiSolver(eng, w).step(e_x, e_p, u)
    res = ConstrainedSolver(eng, w).step(e_x, e_p, u)
    err = np.abs(res.g - g_ric).max() / np.abs(g_ric).max()
    print(f"QP vs Riccati on the injection unit: {err:.2e} relative")
    assert err <= 1e-6


def test_constrained_matches_a_dense_solve_and_holds_every_limit():
    N, n = 40, 3
    model, rng = _random_model(N, n, seed=3)
    w = Weights.phased(1.0, 0.5, 1e-3, N, 20, 4)
    e_x, e_p = rng.standard_normal(N) * 3, rng.standard_normal(N) * 3
    u = 0.2 * rng.standard_normal(N)
    p = rng.standard_normal(N)
    M = lifted_matrices(model)
    g_free = RiccatiSolver(model, w, compiled=False).step(e_x, e_p, u)
    # limits that bind: a box of 30 %, a rate limit and a ceiling below the unconstrained prediction
    lim = Limits(u_min=-0.3 * np.abs(u + g_free).max(), u_max=0.3 * np.abs(u + g_free).max(),
                 du_max=0.5 * np.abs(np.diff(u + g_free)).max(),
                 p_max=float(np.percentile(p + M["p"] @ g_free, 80)))
    res = ConstrainedSolver(model, w).step(e_x, e_p, u, lim, p=p)
    # the limits bind (which of them depends on the others), so the step is not the free one
    assert res.status == "Solved" and sum(v > 0 for v in res.active.values()) >= 2, res.active
    v = u + res.g
    tol = 1e-7   # the interior-point tolerance is 1e-10; feasibility to 1e-7 of the limits
    assert v.min() >= lim.u_min - tol and v.max() <= lim.u_max + tol
    assert np.abs(np.diff(v)).max() <= lim.du_max * (1 + tol)
    np.testing.assert_allclose(res.dz_p, M["p"] @ res.g, rtol=0, atol=1e-9 * np.abs(res.dz_p).max())
    assert (p + res.dz_p).max() <= lim.p_max + tol

    # independent: SLSQP on the dense lifted problem, started from the clipped free step
    def J(g):
        d = np.diff(np.r_[0.0, u + g])
        return w.w_x @ (e_x - M["x"] @ g) ** 2 + w.w_p @ (e_p - M["p"] @ g) ** 2 + w.q_u * d @ d
    D = np.diff(np.eye(N), axis=0)
    cons = [{"type": "ineq", "fun": lambda g: lim.u_max - (u + g)},
            {"type": "ineq", "fun": lambda g: (u + g) - lim.u_min},
            {"type": "ineq", "fun": lambda g: lim.du_max - D @ (u + g)},
            {"type": "ineq", "fun": lambda g: lim.du_max + D @ (u + g)},
            {"type": "ineq", "fun": lambda g: lim.p_max - p - M["p"] @ g}]
    ref = minimize(J, np.clip(u + g_free, lim.u_min, lim.u_max) - u, method="SLSQP", constraints=cons,
                   options={"ftol": 1e-14, "maxiter": 2000})
    assert ref.success, ref.message
    # SLSQP stops at ftol 1e-14 on J ~ 10: the two optima agree in cost to 1e-6 relative,
    # and the QP's is never the higher one by more than that
    assert res.cost <= ref.fun * (1 + 1e-6)
    assert abs(res.cost - ref.fun) <= 1e-6 * ref.fun
    np.testing.assert_allclose(res.g, ref.x, atol=1e-4 * np.abs(ref.x).max())


def test_an_unreachable_ceiling_gives_the_least_violating_step():
    """A ceiling below anything a bounded feedforward reaches: the exact penalty's slack says by how much."""
    N, n = 30, 2
    model, rng = _random_model(N, n, seed=1)
    w = Weights.phased(1.0, 0.1, 1e-3, N, 15, 0)
    e_x, e_p = rng.standard_normal(N), rng.standard_normal(N)
    p = np.full(N, 5.0)
    lim = Limits(u_min=-1.0, u_max=1.0, p_max=-1e3)
    res = ConstrainedSolver(model, w).step(e_x, e_p, np.zeros(N), lim, p=p)
    assert res.p_excess > 0
    # the slack is the predicted peak's excess (to the solver's tolerance)
    assert abs((p + res.dz_p).max() - lim.p_max - res.p_excess) <= 1e-6 * res.p_excess
    # and no feasible step has a lower peak: minimise the peak alone by SLSQP on the lifted model
    M = lifted_matrices(model)["p"]
    peak = minimize(lambda v: v[-1], np.r_[np.zeros(N), 1e4], method="SLSQP", constraints=[
        {"type": "ineq", "fun": lambda v: v[-1] - (p + M @ v[:N])},
        {"type": "ineq", "fun": lambda v: 1.0 - v[:N]}, {"type": "ineq", "fun": lambda v: v[:N] + 1.0}],
        options={"ftol": 1e-12, "maxiter": 500})
    assert (p + res.dz_p).max() <= peak.fun + 1e-6 * abs(peak.fun)


def test_limits_are_checked():
    with pytest.raises(ValueError, match="du_max: must be > 0"):
        Limits(du_max=0.0)
    with pytest.raises(ValueError, match="u_min .* must be below u_max"):
        Limits(u_min=1.0, u_max=0.0)
