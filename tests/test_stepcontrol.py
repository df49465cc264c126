"""The step control of ``eta: auto`` (ilc.learning.stepcontrol) part by part, on a LinearPredictor, in milliseconds.

The judge is checked on its definition (hand-computed ratios), the selector on hand-written tables of
predictions, the predictor against the lifted matrices it is given, the state's row round trip, and whole
sequences on a linear plant whose disturbance drifts every cycle or jumps once: the loop must follow it, stay
within the tolerance once there (drift) and be back within a few cycles (jump).
"""

from __future__ import annotations

import numpy as np
import pytest

from ilc.learning.predictor import Bounds, Correction, LinearPredictor, Prediction
from ilc.learning.stepcontrol import (StepContext, StepSettings, StepState, Candidate, Observation, judge, propose,
                                      select, step_share, unexplained, machine_change, repeats,
                                      STATE_COLUMNS)
from ilc.update.norm_optimal import Weights
from ilc.loop.trial import TrialResult

S = StepSettings()
N = 40


def _pred(J, excess=0.5, feasible=True):
    z = np.zeros(3)
    return Prediction(u=z, e_x=z, e_p=z, p=z, J=J, excess=excess, peak=0.0, feasible=feasible)


def _ctx(J_base=10.0, excess=2.0, radius=1.0):
    return StepContext(J_base=J_base, excess_base=excess, radius=radius, J_far=0.0)


# -- the judge --------------------------------------------------------------------------------------------------

def _judge(J_base, J_pred, J_new, change, miss, margin, eta, radius, rejects, changes=0):
    return judge(Observation(J_base, J_pred, J_new, change, miss, margin), StepState(eta=eta, radius=radius,
                                                                                  rejects=rejects, changes=changes), S)


def test_the_judge_follows_the_trust_region_ratio():
    # predicted 10 -> 2 (gain 8); measured 4: rho = 6/8 = 0.75 (not above): trust, the radius stays
    j = _judge(10.0, 2.0, 4.0, change=8.0, miss=1.0, margin=0.0, eta=1.0, radius=0.5, rejects=0)
    assert (j.verdict, j.accepted, j.radius) == ("trust", True, 0.5) and j.ratio == pytest.approx(0.75)
    # measured 2.5 at the radius: rho = 0.9375 > 0.75: the radius doubles
    j = _judge(10.0, 2.0, 2.5, change=8.0, miss=0.5, margin=0.0, eta=0.5, radius=0.5, rejects=0)
    assert (j.verdict, j.radius) == ("expand", 1.0)
    # measured 9: rho = 1/8 < 0.25: the radius halves (from the step's size), re-linearised
    j = _judge(10.0, 2.0, 9.0, change=8.0, miss=7.0, margin=0.0, eta=0.5, radius=1.0, rejects=0)
    assert (j.verdict, j.radius, j.refresh) == ("shrink", 0.25, True)


def test_a_rise_is_rejected_until_the_step_cannot_be_smaller():
    j = _judge(10.0, 5.0, 11.0, change=5.0, miss=4.0, margin=0.5, eta=0.8, radius=1.0, rejects=0)
    assert (j.verdict, j.accepted, j.radius) == ("reject", False, pytest.approx(0.2))
    # within the noise margin a rise is no rise
    assert _judge(10.0, 5.0, 10.4, 5.0, 4.0, 0.5, 0.8, 1.0, 0).verdict == "shrink"
    # at the smallest radius, or after max_rejects, the trial is the base: no stall on the same trial
    assert _judge(10.0, 5.0, 11.0, 5.0, 4.0, 0.5, S.min_radius, 1.0, 0).verdict == "refresh"
    j = _judge(10.0, 5.0, 11.0, 5.0, 4.0, 0.5, 0.8, 1.0, S.max_rejects)
    assert (j.verdict, j.accepted) == ("refresh", True)


def test_a_miss_larger_than_the_step_says_the_machine_changed():
    # the step was predicted to change the errors by 0.1 (weighted squares); they missed by 3: no gain error of
    # the model explains that, the machine changed: accepted whatever its J, the radius kept
    j = _judge(1.0, 0.9, 4.0, change=0.1, miss=3.0, margin=0.0, eta=0.3, radius=0.6, rejects=0)
    assert (j.verdict, j.accepted, j.radius) == ("changed", True, 0.6)
    # the same miss from a step predicted to change them by 5 is the model's (a rise: rejected)
    assert _judge(1.0, 0.9, 4.0, 5.0, 3.0, 0.0, 0.3, 0.6, 0).verdict == "reject"
    assert judge(None, StepState(), S).verdict == "first"


def test_a_miss_after_a_large_step_or_along_the_step_is_the_models():
    # the miss that said "changed" above, after a step that changed the feedforward by 80 %: the model's, a rise
    obs = Observation(1.0, 0.9, 4.0, change=0.1, miss=3.0, step_share=0.8)
    assert judge(obs, StepState(eta=0.3, radius=0.6), S).verdict == "reject"
    # a model 50 times too weak misses by 49 times the step's change: all of it along the step, explained
    w, d = np.ones(4), (np.array([1.0, 2.0, 0.0, -1.0]), np.zeros(4))
    miss = (49.0 * d[0], d[1])
    assert unexplained(miss, d, w, w) == pytest.approx(0.0, abs=1e-9)
    assert unexplained((np.array([0.0, 0.0, 3.0, 0.0]), d[1]), d, w, w) == pytest.approx(9.0)   # orthogonal: all
    obs = Observation(1.0, 0.9, 4.0, change=6.0, miss=49 ** 2 * 6.0, unexplained=0.0)
    assert judge(obs, StepState(eta=0.3, radius=0.6), S).verdict == "reject"


def test_the_trend_is_the_part_of_the_machines_change_that_repeats():
    w, z = np.ones(3), np.zeros(3)
    own = (np.array([1.0, 1.0, 0.0]), z)
    assert repeats(own, None, w, w, 0.0) == 0.0                          # nothing before it
    assert repeats(own, own, w, w, 0.0) == pytest.approx(1.0)            # the same again: a drift
    assert repeats(own, (np.array([0.5, 0.5, 0.0]), z), w, w, 0.0) == pytest.approx(0.5)
    assert repeats(own, (np.array([0.0, 0.0, 1.0]), z), w, w, 0.0) == 0.0   # another change: a jump, no trend
    assert repeats(own, own, w, w, 5.0) == 0.0                           # within what noise explains
    # measured less predicted without the trend in force
    e, e_hat, t = (np.full(3, 2.0), z), (np.full(3, 1.5), z), (np.full(3, 0.5), z)
    np.testing.assert_allclose(machine_change(e, e_hat, e, t, w, w)[0], np.full(3, 1.0))


# -- the selector -----------------------------------------------------------------------------------------------

def test_the_selector_takes_the_lowest_predicted_J_among_the_feasible():
    cands = [Candidate("optimal", 1.0, _pred(1.0, feasible=False)), Candidate("optimal", 0.5, _pred(3.0)),
             Candidate("fixed", 0.15, _pred(6.0)), Candidate("keep", 0.0, _pred(10.0))]
    assert select(_ctx(), cands, S).eta == 0.5
    assert select(_ctx(), [Candidate("optimal", 1.0, _pred(1.0, feasible=False))], S) is None


def test_near_equal_J_the_smaller_excess_then_the_smaller_step_wins():
    # J within min_decrease (1 %) of the base's 10 counts as equal: 3.00 and 3.05; the one within the tolerance
    # raises J above keeping (3.2) by more than a tie: it is not sent
    cands = [Candidate("optimal", 1.0, _pred(3.00, excess=1.8)), Candidate("tolerance", 1.0, _pred(3.05, 1.2)),
             Candidate("fixed", 0.15, _pred(3.05, 1.2)), Candidate("optimal", 0.5, _pred(3.5, 0.1)),
             Candidate("keep", 0.0, _pred(3.2, 2.0))]
    best = select(_ctx(), cands, S)
    assert (best.proposal, best.eta) == ("fixed", 0.15)
    # within a tie of keeping and within the tolerance: the tolerance comes first
    cands[3] = Candidate("optimal", 0.5, _pred(3.25, 0.9))
    assert select(_ctx(), cands, S).eta == 0.5


def test_outside_the_tolerance_a_step_is_sent_and_within_it_the_tolerance_is_kept():
    # outside: keep is predicted best (every step raises J) and still a step goes out
    cands = [Candidate("fixed", 0.15, _pred(12.0, 2.5)), Candidate("keep", 0.0, _pred(10.0, 2.0))]
    assert select(_ctx(excess=2.0), cands, S).proposal == "fixed"
    # within: a step predicted lower in J but over the tolerance loses to keeping, and so does one predicted
    # within but higher in J than keeping
    cands = [Candidate("optimal", 1.0, _pred(0.5, 1.3)), Candidate("tolerance", 0.5, _pred(1.2, 0.6)),
             Candidate("keep", 0.0, _pred(1.0, 0.8))]
    assert select(_ctx(J_base=1.0, excess=0.8), cands, S).proposal == "keep"
    cands.append(Candidate("fixed", 0.15, _pred(0.9, 0.9)))
    assert select(_ctx(J_base=1.0, excess=0.8), cands, S).proposal == "fixed"


# -- the state ---------------------------------------------------------------------------------------------------

def test_the_state_row_round_trip_is_exact_and_a_row_without_its_columns_is_refused():
    st = StepState(radius=0.37, base_cycle=12, gain_x=0.81, gain_p=1.7, peak_rise=1.2, rejects=1, changes=2,
                   trend_cycle=12, trend_base=11, trend_scale=0.4, verdict="changed", proposal="tolerance",
                   eta=0.25, J_pred=0.123456789012345, p_pred_bar=97.3)
    row = st.to_row()
    assert tuple(row) == STATE_COLUMNS
    assert StepState.from_row(row) == st
    del row["trend_scale"]
    with pytest.raises(KeyError, match="trend_scale"):
        StepState.from_row(row)


def test_settings_out_of_range_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="fixed_eta"):
        StepSettings(fixed_eta=0.0)
    with pytest.raises(ValueError, match="shrink_below"):
        StepSettings(shrink_below=0.8, expand_above=0.75)


# -- the predictor and whole sequences on a linear plant ----------------------------------------------------------

def _plant(n=N, a=0.8, b=0.05):
    """Lifted matrices of a first-order lag per output (Markov parameters b a^(k-l)), mm and bar per 1/min."""
    k = np.arange(n)
    L = np.tril(b * a ** (k[:, None] - k[None, :]))
    return L, 4.0 * L


def _trial(u, y_x, y_p, w_x, w_p) -> TrialResult:
    """A trial in SI from outputs in mm and bar over samples 1..N (sample 0 at rest)."""
    z = np.zeros(1)
    return TrialResult(t=np.arange(len(u) + 1) * 1e-3, w_x=np.r_[z, w_x] / 1e3, w_p=np.r_[z, w_p] / 1e-5,
                       x=np.r_[z, y_x] / 1e3, p=np.r_[z, y_p] / 1e-5, u_ff=u, u_r=np.zeros_like(u), u=u,
                       k_switch=None)


def test_the_linear_predictor_is_the_base_plus_the_corrected_change():
    M_x, M_p = _plant()
    w = Weights.phased(1.0, 0.1, 1e-6, N, N // 2, 2.0)
    u0 = np.zeros(N)
    base = _trial(u0, np.zeros(N), np.zeros(N), np.ones(N), np.ones(N))
    trend = (np.full(N, 0.1), np.full(N, -0.2))
    pr = LinearPredictor(M_x, M_p, base, w, (0.1, 1.0), Correction(gain=(0.5, 2.0), trend=trend), Bounds())
    du = np.linspace(0, 1, N)                 # 1/s
    got = pr.predict(du, 1.0)
    g = du * 60.0
    np.testing.assert_allclose(got.e_x, 1.0 + 0.1 - 0.5 * M_x @ g, rtol=1e-12)
    np.testing.assert_allclose(got.e_p, 1.0 - 0.2 - 2.0 * M_p @ g, rtol=1e-12)
    assert got.J == pytest.approx(float(w.w_x @ got.e_x ** 2 + w.w_p @ got.e_p ** 2), rel=1e-12)


def _learn(disturbance, cycles=30, settings=S):
    """The step control's loop on the lifted plant y = M u + d_j: judge, propose, select, as the Learner does
    (the model is M, the plant's d_j unknown to it); returns the largest error over the tolerance per cycle and
    the verdicts."""
    M_x, M_p = _plant()
    w = Weights.phased(1.0, 0.1, 1e-6, N, N // 2, 2.0)
    u_star = 60.0 * np.sin(np.linspace(0, 3, N))         # 1/min: a reference the plant can follow exactly
    w_x, w_p = M_x @ u_star, M_p @ u_star
    tol = (0.1, 1.0)
    W = np.diag(np.r_[w.w_x, w.w_p])
    M = np.vstack([M_x, M_p])
    H = M.T @ W @ M + 1e-6 * np.eye(N)
    u = np.zeros(N)
    st, expected, base, verdicts, excess, trend, last = StepState(), None, None, [], [], None, None
    for j in range(1, cycles + 1):
        d_x, d_p = disturbance(j)
        tr = _trial(u, M_x @ (u * 60) + d_x, M_p @ (u * 60) + d_p, w_x, w_p)
        e_x, e_p = (tr.w_x[1:] - tr.x[1:]) * 1e3, (tr.w_p[1:] - tr.p[1:]) * 1e-5
        norm = lambda a, b: float(w.w_x @ a ** 2 + w.w_p @ b ** 2)     # noqa: E731
        if expected is None:
            jd = judge(None, st, settings)
        else:
            ex, ep, e0x, e0p = expected
            jd = judge(Observation(norm(e0x, e0p), norm(ex, ep), norm(e_x, e_p), norm(ex - e0x, ep - e0p),
                                   norm(e_x - ex, e_p - ep), 1e-6, step_share=step_share(tr.u_ff, base.u_ff)),
                       st, settings)
            if jd.accepted:        # the machine's own change and the part of it that repeats (a drift)
                own = machine_change((e_x, e_p), (ex, ep), (e0x, e0p), trend, w.w_x, w.w_p)
                share = repeats(own, last, w.w_x, w.w_p, 1e-9)
                trend, last = ((share * own[0], share * own[1]) if share > 0 else None), own
        verdicts.append(jd.verdict)
        st = StepState(radius=jd.radius, rejects=0 if jd.accepted else st.rejects + 1,
                       changes=st.changes + 1 if jd.changed else 0)
        if jd.accepted:
            base = tr
        pred = LinearPredictor(M_x, M_p, base, w, tol, Correction(trend=trend), Bounds())
        e0x, e0p = pred.e_x, pred.e_p
        excess.append(max(np.max(np.abs(e_x[w.r >= 0.5])) / tol[0], np.max(np.abs(e_p[w.s > 0.5])) / tol[1]))
        from ilc.learning.correction import tolerance_excess
        ctx = StepContext(J_base=norm(e0x, e0p), excess_base=tolerance_excess(w, e0x, e0p, *tol),
                          radius=st.radius, J_far=0.0)
        g = np.linalg.solve(H, M.T @ W @ np.r_[e0x, e0p]) / 60.0
        best = select(ctx, propose(ctx, pred, base.u_ff, [g], None, settings), settings)
        u = best.prediction.u
        st = StepState(radius=st.radius, rejects=st.rejects, changes=st.changes, eta=best.eta)
        expected = (best.prediction.e_x, best.prediction.e_p, e0x, e0p)
    return np.array(excess), verdicts


def _load(du):
    """An input disturbance ``du`` (1/min) as the outputs' disturbance (mm, bar): what a feedforward can cancel."""
    M_x, M_p = _plant()
    return M_x @ du, M_p @ du


def test_a_drifting_plant_is_followed_within_the_tolerance():
    # a load that grows by 2 1/min a cycle from cycle 5 on (the pressure error would leave the tolerance within
    # three cycles if the feedforward stood still)
    drift = lambda j: _load(np.full(N, 2.0 * max(0, j - 4)))    # noqa: E731
    excess, verdicts = _learn(drift)
    first = int(np.argmax(excess <= 1.0))
    assert excess[first] <= 1.0 and first < 5, excess
    # the first two cycles of the drift are outside (the first is its jump from a standing machine, the second the
    # one before a change is seen to repeat); from then on its change is predicted: within, every cycle
    assert np.all(excess[6:] <= 1.0), (excess, verdicts)
    assert verdicts[4:6] == ["changed", "changed"], verdicts


def test_a_jump_of_the_plant_is_recovered_in_a_few_cycles():
    jump = lambda j: _load(np.full(N, 30.0 if j >= 10 else 0.0))    # noqa: E731
    excess, verdicts = _learn(jump)
    assert excess[8] <= 1.0 and excess[9] > 1.0, excess      # within before, out at the jump (cycle 10)
    back = int(np.argmax(excess[9:] <= 1.0))
    assert excess[9 + back] <= 1.0 and back <= 3, (excess, verdicts)
    assert np.all(excess[9 + back:] <= 1.0), (excess, verdicts)
    assert verdicts[9] == "changed"
