"""The step control of ``eta: auto`` (ilc.learning.stepsize): the trust-region rule, then the policy on a small LTI FMU.

The rule is checked against its definition (Nocedal & Wright, Algorithm 4.1:
ratio of the measured to the predicted decrease; shrink below 1/4, expand
above 3/4 at the radius, reject a rise), the policy on the linear FMU of
tests/test_learning.py against what the rule promises: no cycle keeps the
feedforward while the errors are above the tolerance, a rise is undone, a
faulty shot is never followed by a full step, a ceiling below the reference
is refused.
"""

from __future__ import annotations

import numpy as np
import pytest

from ilc.learning.stepsize import MIN_RADIUS, RULES, judge, noise_margin, peak_rise
from ilc.learning.update import Weights
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)
from tests.test_learning import LTI, _learn, _lti_campaign


# --------------------------------------------------------------------------- the rule


def test_the_ratio_decides_the_radius():
    # predicted 100 -> 10 (a decrease of 90); measured as predicted: ratio 1, at the radius: doubled
    v = judge(100.0, 10.0, 10.0, eta=0.5, radius=0.5)
    assert v.accepted and v.rule == "expand" and v.radius == 1.0 and v.ratio == pytest.approx(1.0)
    # the same ratio but the step inside the radius: the radius holds
    v = judge(100.0, 10.0, 10.0, eta=0.25, radius=0.5)
    assert v.accepted and v.rule == "trust" and v.radius == 0.5
    # measured 90 against the predicted 10: ratio 10/90 < 1/4: accepted (J fell) but halved
    v = judge(100.0, 10.0, 90.0, eta=0.5, radius=1.0)
    assert v.accepted and v.rule == "shrink" and v.radius == 0.25 and v.ratio == pytest.approx(10 / 90)
    # J rose beyond the margin: rejected, a quarter of the step, never below MIN_RADIUS
    v = judge(100.0, 10.0, 103.0, eta=0.5, radius=1.0, margin=2.0)
    assert not v.accepted and v.rule == "reject" and v.radius == 0.125
    assert judge(100.0, 10.0, 200.0, eta=0.08, radius=0.08).radius == MIN_RADIUS
    # ... but not within it (noise)
    assert judge(100.0, 10.0, 101.5, eta=0.5, radius=1.0, margin=2.0).accepted
    # a step predicted to gain nothing (the fallback) is judged by the rise alone; if it helped, the radius grows
    v = judge(100.0, 100.5, 99.8, eta=0.15, radius=0.25)
    assert v.accepted and v.rule == "trust" and v.radius == 0.25
    v = judge(100.0, 100.5, 80.0, eta=0.15, radius=0.25)
    assert v.accepted and v.rule == "expand" and v.radius == 0.5
    assert judge(None, None, 5.0, eta=float("nan"), radius=1.0).rule == "first"
    assert all(r in RULES for r in ("first", "trust", "expand", "shrink", "reject", "relinearise", "fallback",
                                    "floor", "ceiling", "rebase", "switch", "hold"))


def test_noise_margin_is_three_sigma_of_the_difference_of_two_cycles():
    """Against a Monte-Carlo of J = sum w (s + n)^2 over two independent noise draws."""
    rng = np.random.default_rng(0)
    N = 400
    w = Weights.phased(1.0, 0.1, 1e-6, N, 200, 0.0)
    s_x, s_p = 0.05 * np.sin(np.arange(N) / 30), 0.5 * np.cos(np.arange(N) / 50)
    sig_x, sig_p = 0.01, 0.2
    J = lambda: float(w.w_x @ (s_x + rng.normal(0, sig_x, N)) ** 2   # noqa: E731
                      + w.w_p @ (s_p + rng.normal(0, sig_p, N)) ** 2)
    diffs = np.array([J() - J() for _ in range(4000)])
    assert noise_margin(s_x, s_p, w, sig_x, sig_p) == pytest.approx(3 * diffs.std(), rel=0.1)


def test_peak_rise_learns_an_underestimate_at_once_and_forgets_slowly():
    bar = 1e5
    assert peak_rise(94 * bar, 96 * bar, 100 * bar, 1.0) == pytest.approx(3.0)    # rose 6 where 2 was predicted
    assert peak_rise(94 * bar, 96 * bar, 95 * bar, 3.0) == pytest.approx(1 + 0.7 * 2)
    assert peak_rise(94 * bar, 94.05 * bar, 99 * bar, 2.0) == pytest.approx(1.7)  # a 0.05 bar rise says nothing
    assert peak_rise(94 * bar, 96 * bar, 93 * bar, 1.0) == 1.0


# --------------------------------------------------------------------------- the policy on the LTI FMU


def _rules(steps):
    return [s.control["step_rule"] for s in steps]


def test_eta_auto_never_keeps_the_feedforward_above_the_tolerance(tmp_path, linear_fmi2_fmu):
    """Exact and mismatched models (the drive 25 % weak, and 40 % strong): every cycle above 0.1 mm / 1 bar steps.

    The mismatched ones are hard on purpose: the switch to pressure control moves by 5 samples under a
    step of 0.04, so J jumps (0.76 -> 5.9); the rule undoes such a step and, when even the smallest step
    (or one the model foresaw raising J) does it above the tolerance, takes the new trial as the base
    (rule switch) and learns on from it: a hold is only allowed within the tolerance."""
    fmu = linear_fmi2_fmu(n=2, q=2)
    for model in (None, {"parameters": {**LTI, "b_2": 0.3}}, {"parameters": {**LTI, "b_2": 0.56}}):
        c = _lti_campaign(tmp_path, fmu, {"eta": "auto", "relinearise": 5}, model=model)
        steps, _, _ = _learn(c, 12)
        rules = _rules(steps)
        etas = [t.eta for t in steps]
        for k, s in enumerate(steps):
            above = s.metrics.e_x_max > 0.1 or s.metrics.e_p_max > 1.0
            assert s.control["step_rule"] in RULES
            assert not (above and not s.eta > 0), (model, k + 1, rules, etas)
            if rules[k] == "switch":    # the cycle before it took the smallest step, or one foreseen to raise J
                assert steps[k].metrics.J > steps[k - 1].metrics.J or rules[k - 1] == "reject", (rules, etas)
            assert not s.diverged, (model, rules, s.diverged)
        J = [s.metrics.J for s in steps]
        assert J[-1] < 0.05 * J[0], (model, J, rules)
        # a rejected cycle is undone: within two cycles learning is back at the cost of the cycle before it
        for k in range(1, len(J) - 2):
            # (on the mismatched models the switch moves by 4-6 samples under the smallest step, J
            # jumps 5-8 fold, and the rule may rebase or switch instead; the exact model must come back)
            if model is None and rules[k] == "reject" and rules[k - 1] != "reject":
                assert min(J[k + 1:k + 3]) <= 1.01 * J[k - 1], (model, k, J, rules)


def test_a_rise_is_undone_and_a_faulty_shot_is_not_followed_by_a_full_step(tmp_path, linear_fmi2_fmu):
    """A shot that barely moved (x and p at a tenth of the learned trial's) in cycle 4: rejected, small step after."""
    from dataclasses import replace

    from ilc.learning.policy import Learner
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"})
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        learner = Learner(c, ref, plant, ctl)
        u, steps = np.zeros(ref.N), []
        for j in range(1, 7):
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u, parameters=c.plant.parameters)
            if j == 4:
                trial = replace(trial, x=0.1 * trial.x, p=0.1 * trial.p)
            steps.append(learner.observe(j, trial))
            u = steps[-1].u_next
    rules = _rules(steps)
    assert rules[3] == "reject", rules
    u3, u4, u5 = steps[1].u_next, steps[2].u_next, steps[3].u_next
    # the step after the faulty shot starts from cycle 3's feedforward, not cycle 4's, and is at most a
    # quarter of the step that led to cycle 4 (or the smallest radius)
    assert steps[3].eta <= max(MIN_RADIUS, 0.25 * steps[2].eta) + 1e-12, [s.eta for s in steps]
    assert np.abs(u5 - u3).max() < np.abs(u4 - u3).max(), "not a smaller step from the last accepted cycle"
    # the shot that follows is back at (or below) the cost before the faulty one
    J = [s.metrics.J for s in steps]
    assert J[4] <= J[2] * 1.01, J
    # and its predicted peak stays below 110 % of the reference's peak
    assert steps[3].control["p_pred_bar"] <= 1.1 * float(np.max(ref.w_p)) / 1e5


def test_a_ceiling_below_the_reference_peak_is_refused(tmp_path, linear_fmi2_fmu):
    from ilc.campaign import validate_campaign

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto", "constraints": {"p_max": "89 bar"}})
    problems = validate_campaign(c.source, check_fmu=False)
    assert any("ilc.constraints.p_max: expected a ceiling at or above the pressure reference's peak, 90 bar "
               "(trajectories.p), found 89 bar" in p for p in problems), problems
    ok = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto", "constraints": {"p_max": "90 bar"}})
    assert not any("p_max" in p for p in validate_campaign(ok.source, check_fmu=False))


# --------------------------------------------------------------------------- the tolerance-weighted step (polish)


def test_tolerance_weights_rise_from_half_the_tolerance_to_focus_times_the_cost():
    from ilc.learning.stepsize import POLISH_FOCUS, POLISH_FROM, tolerance_excess, tolerance_weights

    N, k = 10, 5
    w = Weights.phased(1.0, 0.1, 1e-6, N, k + 1, 0.0)    # entries 0..4 (samples 1..5) position, 5..9 pressure
    assert np.array_equal(w.r, [1] * k + [0] * k)
    e_x = np.array([0.0, 0.04, 0.075, 0.1, 0.3, 9.0, 9.0, 9.0, 9.0, 9.0])    # mm; from sample 5 on: not x's phase
    e_p = np.array([9.0, 9.0, 9.0, 9.0, 9.0, 0.2, 0.5, 0.75, 1.0, 2.0])      # bar; before sample 5: not p's phase
    t = tolerance_weights(w, e_x, e_p, 0.1, 1.0)
    assert np.all((t.r >= 0) & (t.r <= 1)) and np.all((t.s >= 0) & (t.s <= 1))
    ramp = lambda a: 1 + (POLISH_FOCUS - 1) * np.clip((a - POLISH_FROM) / (1 - POLISH_FROM), 0, 1)   # noqa: E731
    # by hand: the factor per sample, 1 below half the tolerance, POLISH_FOCUS at and above it
    np.testing.assert_allclose(t.w_x[:k], w.w_x[:k] * [1, 1, ramp(0.75), POLISH_FOCUS, POLISH_FOCUS], rtol=1e-12)
    np.testing.assert_allclose(t.w_p[k:], w.w_p[k:] * [1, 1, ramp(0.75), POLISH_FOCUS, POLISH_FOCUS], rtol=1e-12)
    assert ramp(0.75) == pytest.approx(15.5)
    np.testing.assert_array_equal(t.w_x[k:], 0.0)     # the other phase stays unweighted
    # the excess: the largest error over the tolerance where the tolerance is checked (3 mm / 0.1, not 9 mm)
    assert tolerance_excess(w, e_x, e_p, 0.1, 1.0) == pytest.approx(3.0)
    assert tolerance_excess(w, np.minimum(e_x, 0.05), np.minimum(e_p, 0.9), 0.1, 1.0) == pytest.approx(0.9)


def test_one_tolerance_weighted_step_brings_a_corner_within_the_tolerance_where_js_optimum_does_not():
    """A lifted first-order lag and a reference with a 0.5 mm corner: the norm-optimal update (q_u smoothing the
    input) leaves the corner at 0.126 mm; one reweighted step from there brings it within 0.1 mm. It pays in the
    full cost (J plus q_u |Delta u|^2), of which J's update is the minimiser."""
    from ilc.learning.stepsize import tolerance_excess, tolerance_weights
    from ilc.learning.update import LiftedSolver

    N, a = 120, 0.8
    h = (1 - a) * a ** np.arange(N)                       # impulse response of y(k+1) = a y(k) + (1 - a) u(k)
    M = np.array([[h[i - j] if i >= j else 0.0 for j in range(N)] for i in range(N)])
    w = Weights.phased(1.0, 0.1, 0.02, N, N + 1, 0.0)     # position throughout
    t = np.arange(N)
    ref = np.where(t < 60, 0.0, 0.5) + 0.01 * t           # mm
    zero, Mp = np.zeros(N), np.zeros((N, N))
    full = lambda u: float(w.w_x @ (ref - M @ u) ** 2 + w.q_u * np.sum(np.diff(u, prepend=0.0) ** 2))  # noqa: E731
    g = LiftedSolver(M, Mp, w).step(ref, zero, zero)      # from u = 0: the error is the reference
    e_J = ref - M @ g
    assert tolerance_excess(w, e_J, zero, 0.1, 1.0) == pytest.approx(1.257, abs=0.01)    # 0.126 mm at the corner
    assert np.argmax(np.abs(e_J)) in (59, 60)               # either side of the corner
    tw = tolerance_weights(w, e_J, zero, 0.1, 1.0)
    u = g + LiftedSolver(M, Mp, tw).step(e_J, zero, g)
    assert tolerance_excess(w, ref - M @ u, zero, 0.1, 1.0) < 0.7
    assert full(u) > full(g)                              # g minimises the full cost: the reweighted step pays
    # and a second J step from g changes nothing (g is J's optimum)
    assert np.abs(LiftedSolver(M, Mp, w).step(e_J, zero, g)).max() < 1e-8 * np.abs(g).max()


def test_polish_brings_the_lti_loop_within_the_tolerance_where_js_steps_flatten(tmp_path, linear_fmi2_fmu, monkeypatch):
    """The exact LTI model: J's own steps flatten at e_p_max 1.47 bar (the fallback's 0.15 every cycle, J -0.2 %
    per cycle: a stall in all but name); the tolerance-weighted step (rule polish) is within at cycle 4, J lower."""
    from ilc.learning import policy

    def run():
        c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"})
        steps, _, _ = _learn(c, 8)
        within = [s.metrics.e_x_max <= 0.1 and s.metrics.e_p_max <= 1.0 for s in steps]
        return steps, (within.index(True) + 1 if any(within) else None)

    steps, first = run()
    J = [s.metrics.J for s in steps]
    assert first is not None and first <= 4, (first, _rules(steps))
    assert "polish" in _rules(steps)[:first]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(J, J[1:])), J      # the exact model: J never rises
    with monkeypatch.context() as mp:      # the same without the polish: outside the tolerance for 8 cycles
        mp.setattr(policy.Learner, "_polish", lambda self, *a, **k: None)
        steps_j, first_j = run()
    assert first_j is None, _rules(steps_j)
    assert min(s.metrics.e_p_max for s in steps_j) > 1.2
    assert J[-1] < 0.8 * steps_j[-1].metrics.J


@pytest.mark.slow
def test_after_a_large_step_its_miss_does_not_forbid_the_polish(tmp_path, injection_fmu):
    """An exact model of a stiffer melt (plant and model at K_melt 1.95 GPa): cycle 2's step took J from 848 to
    0.475 against 0.590 predicted.  Charged whole against the polish step (J may change by a fraction of 0.475),
    that miss forbade it until the next re-linearisation: the fallback's 0.075 for five cycles, 0.119 -> 0.114 mm,
    within at cycle 9.  Per unit of the change the step was predicted to make it is 1.4e-4 x J: within at 4."""
    from pathlib import Path

    from ilc.api import run

    stiff = {"mould.K_melt": "1.95 GPa"}
    res = run(Path(__file__).resolve().parents[1] / "campaigns" / "paper.yaml", cycles=5, out=tmp_path / "run",
              overrides={"plant": {"parameters": stiff}, "model": {"parameters": stiff},
                         "ilc": {"eta": "auto"}, "expect": None})
    df = res.summary
    within = df[(df["e_x_max"] <= 0.1) & (df["e_p_max"] <= 1.0)]["cycle"]
    assert len(within) and int(within.iloc[0]) <= 4, df[["cycle", "e_x_max", "e_p_max", "step_rule"]]
    assert "polish" in list(df["step_rule"])
    J = df["J"].to_numpy()
    assert all(b <= a * 1.01 for a, b in zip(J[1:], J[2:])), J     # J never up by more than 1 %


def test_the_divergence_guard_measures_from_the_switch_over_in_force():
    """A step that moved the switch-over (rule switch) starts a new regime: its J is not judged against the best of
    the old one (cavity -10 %: 1.23 before, 70 at the switch, 18 on the way down), but a rise within the new regime
    still is divergence."""
    from types import SimpleNamespace

    from ilc.learning.policy import Learner

    il = SimpleNamespace(divergence=10.0, divergence_cycles=1)
    # cycle 5 moved the switch-over (rule switch); each cycle's J is recorded before it is judged (observe)
    J = [6e4, 48.7, 7.7, 1.23, 70.3, 18.3]
    state = SimpleNamespace(c=SimpleNamespace(ilc=il), _J=J, _learned=[True] * 6, _regime=0)
    assert Learner._divergence(state, 6, 18.3, True).startswith("learning diverged at cycle 6: J = 18.3 is more "
                                                                "than ilc.divergence = 10 times the best J = 1.23")
    state._regime = 4
    assert Learner._divergence(state, 6, 18.3, True) == ""
    state._J, state._learned = J + [200.0], [True] * 7
    assert "the best J = 18.3" in Learner._divergence(state, 7, 200.0, True)


def test_a_candidate_that_leaves_the_cost_switch_for_later_is_refused_and_one_that_comes_back_is_a_switch():
    """The two sides of the switch-over regime (SWITCH_LEAD = 5 samples of the cost's phase switch): the line search
    refuses a candidate whose model trial switches over later than that where the model's base switches over at it
    (and never: a pressure that no longer reaches sp); the judge takes a measured trial that came back to it."""
    from types import SimpleNamespace as T

    from ilc.learning.stepsize import SWITCH_LEAD, ModelLineSearch, after_cost_switch, at_cost_switch

    assert SWITCH_LEAD == 5
    assert at_cost_switch(1365, 1360) and at_cost_switch(1355, 1360) and not at_cost_switch(1366, 1360)
    assert not at_cost_switch(None, 1360) and not at_cost_switch(1360, None)
    assert after_cost_switch(1366, 1360) and after_cost_switch(None, 1360) and not after_cost_switch(1365, 1360)
    assert not after_cost_switch(1300, 1360) and not after_cost_switch(1400, None)
    search = ModelLineSearch.__new__(ModelLineSearch)
    search.k_cost = 1360
    leaves = search._leaves_cost_switch
    assert leaves(T(k_switch=1359), T(k_switch=1383)) and leaves(T(k_switch=1359), T(k_switch=None))
    assert not leaves(T(k_switch=1359), T(k_switch=1363))        # stays at it
    assert not leaves(T(k_switch=1381), T(k_switch=1390))        # the base was not at it: nothing to keep
    assert not leaves(T(k_switch=1359), T(k_switch=1340))        # earlier: the cost's switch follows it
    search.k_cost = None
    assert not leaves(T(k_switch=1359), T(k_switch=1383))


def test_the_cut_and_the_second_steps_refuse_a_candidate_that_leaves_the_cost_switch_for_later():
    """Every step the line search sends is checked against leaving the cost's phase switch, not only the chain's and
    the polish's first candidates: the within rule's cut (a fraction of the chosen step) and the second steps (the
    polish's further step, rule through) skip a fraction whose model trial switches over later than SWITCH_LEAD
    samples after the cost's switch where the model's base switches over at it."""
    from types import SimpleNamespace as T

    from ilc.learning.stepsize import ModelLineSearch

    N = 20
    z = np.zeros(N + 1)
    trial = T(u_ff=np.zeros(N), w_x=z, x=z, w_p=z, p=z)
    base = T(k_switch=10, p=z, x=z)
    search = ModelLineSearch.__new__(ModelLineSearch)
    search.k_cost = 10
    search.weights = Weights(q_x=1.0, q_p=0.1, q_u=1e-6, r=np.ones(N), s=np.zeros(N))
    search.peak_own = 0.0
    search.u_limits = None
    # the model's trials: the half step (u = 0.5 on the full step of ones) leaves the switch for later, the quarter not
    search.model_trial = lambda u: T(ok=True, k_switch=None if u[0] == 0.5 else 11, p=z, x=z)
    search.checked_peak = lambda p_pred, p_meas: 0.0
    cut = search.cut(trial, base, np.ones(N), 0.8, (0.1, 1.0), None)
    assert cut is not None and cut[0] == pytest.approx(0.25 * 0.8) and cut[2].k_switch == 11
    seconds = list(search._second_steps(trial, base, np.zeros(N), np.ones(N), [0.5, 0.25], (1.0, 1.0), None, 1.0))
    assert [s[1].k_switch for s in seconds] == [11]


def test_the_smallest_step_raising_J_holds_the_feedforward_only_within_the_tolerance():
    """Rule hold keeps the last accepted feedforward where even the smallest step raised J; outside the tolerance
    that would be the same trial every cycle for good (the stall eta auto must never give): there the raised trial
    becomes the base (rule rebase) and learning goes on from it."""
    from types import SimpleNamespace as T

    from ilc.learning.metrics import cycle_metrics
    from ilc.learning.policy import Learner

    N = 10
    w = Weights(q_x=1.0, q_p=0.1, q_u=1e-6, r=np.ones(N), s=np.zeros(N))
    z = np.zeros(N + 1)

    def trial(e_x_mm):     # a ram behind its reference by e_x_mm on every sample, the same switch-over
        return T(w_x=np.full(N + 1, 0.05), x=np.full(N + 1, 0.05 - e_x_mm * 1e-3), w_p=z, p=z, k_switch=5,
                 u_ff=np.zeros(N))

    for e_base, e_new, within in ((0.5, 0.52, False), (0.05, 0.052, True)):
        base, new = trial(e_base), trial(e_new)
        tr = T(base=base, eta=MIN_RADIUS, radius=MIN_RADIUS, J_pred=cycle_metrics(base, w).J * 1.001, rejects=0,
               hold_u=None)
        state = T(_trust=tr, weights=w, _sigmas=lambda e_x, e_p: (0.0, 0.0), k_cost=5,
                  _to_cost_switch=lambda b, t: False)
        state._within = lambda t: Learner._within(state, t)
        v = Learner._judge(state, new, cycle_metrics(new, w))
        if within:
            assert not v.accepted and v.rule == "reject" and tr.hold_u is not None
        else:
            assert v.accepted and v.rule == "rebase" and tr.hold_u is None
