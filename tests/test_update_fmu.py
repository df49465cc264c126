"""The norm-optimal update driving real FMUs through trials (eqs. 10-14).

The numerics of the solvers are tested on matrices in test_update.py; here the
whole loop runs: trial on the FMU, linearisation, update, next trial.
"""

import numpy as np
import pytest

from ilc.campaign import load_campaign
from ilc.loop.controller import SwitchedController
from ilc.linear.linearise import linearise
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.reference import references
from ilc.learning.metrics import errors_eng
from ilc.plant.factory import open_plant
from ilc.loop.trial import run_trial
from ilc.update.norm_optimal import LiftedSolver, RiccatiSolver, Weights

T_A, N = 0.01, 150


def test_exact_linear_fmu_learns_to_1e_6_with_non_increasing_cost(msd_fmi3):
    """MSD with P position control: a linear plant, so the linearisation is exact."""
    ctl = SwitchedController(K_px=3.0, K_pp=0.0, sp=1e9, u_min=-1e6, u_max=1e6)
    t = np.arange(N + 1) * T_A
    w_x = 0.2 * (1 - np.cos(np.pi * t / t[-1]))        # a smooth move of 0.4 m
    w_p = np.zeros(N + 1)
    with ModelExchangePlant(msd_fmi3, {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}, T_A) as plant:
        u = np.zeros(N)
        trial = run_trial(plant, ctl, t, w_x, w_p, u)
        lin = linearise(plant, ctl, trial)
        w = Weights.phased(q_x=1.0, q_p=0.0, q_u=1e-12, N=N, k_switch=N + 1)
        solver = RiccatiSolver(lin, w)
        e0 = np.abs(w_x[1:] - trial.x[1:]).max()
        costs, errs = [], []
        for _ in range(4):
            e_x, e_p = w_x[1:] - trial.x[1:], w_p[1:] - trial.p[1:]
            g = solver.step(e_x, e_p, u)
            costs.append(solver.cost(e_x, e_p, u, np.zeros(N)))
            errs.append(np.abs(e_x).max())
            u = u + g
            trial = run_trial(plant, ctl, t, w_x, w_p, u)
    errs.append(np.abs(w_x[1:] - trial.x[1:]).max())
    # exact model, eta = 1, q_u -> 0: one update solves the tracking problem up to
    # the q_u regularisation and rounding; 1e-6 of the initial error is the brief
    assert errs[2] < 1e-6 * e0, errs
    assert all(b <= a * (1 + 1e-9) for a, b in zip(costs, costs[1:])), costs


@pytest.mark.slow      # an O(N^3) lifted solve at N = 2000 on the injection unit
def test_riccati_equals_lifted_on_the_injection_unit(injection_fmu):
    c = load_campaign("campaigns/paper.yaml", overrides={"trajectories": {
        "duration": "2 s", "p": {"steps": [{"t": "1.38 s", "value": "96 bar"}]}}})
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                             c.controller.u_min, c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), c.plant.parameters)
        lin = linearise(plant, ctl, trial, parameters=c.plant.parameters)
    eng = lin.scaled(60.0, {"x": 1e3, "p": 1e-5})     # the cost in mm, bar and 1/min
    w = Weights.phased(1.0, 0.1, 1e-6, ref.N, trial.k_switch, 20)
    e_x, e_p = errors_eng(trial)
    u = trial.u_ff * 60
    lifted, riccati = LiftedSolver.from_model(eng, w), RiccatiSolver(eng, w)
    g_l, g_r = lifted.step(e_x, e_p, u), riccati.step(e_x, e_p, u)
    cond = lifted.condition_number
    # 1e-8 relative, or what the conditioning allows (cond * eps), whichever is larger
    tol = max(1e-8, 10 * cond * np.finfo(float).eps)
    err = np.abs(g_l - g_r).max() / np.abs(g_l).max()
    print(f"riccati vs lifted: {err:.2e} relative, cond(H) = {cond:.2e}")
    assert err <= tol, f"relative difference {err:.2e} with cond(H) = {cond:.2e}"
