r"""Step-size control on the model: ``ilc.eta: auto`` (paper, eq. 10).

The paper's fixed :math:`\eta = 0.15` buys robustness with 45 cycles.  A
larger step is safe when its effect is checked first, and the ILC's model is
an FMU that runs a trial in about 10 ms.  So, after trial ``j``, each
candidate :math:`u_j + \eta g_j` is run on the model *before the machine
sees it*, and the one with the lowest predicted cost is sent.

**The prediction corrects for the model's error.**  The model's absolute
output is not trusted (a mismatched model would be judged by its own
errors); what it predicts is the *change* a candidate makes:

.. math::

    \hat e_{j+1}(\eta) = e_j - \bigl(y_{model}(u_j + \eta g_j) - y_{model}(u_j)\bigr),

the measured error minus the model's predicted change (eq. 2's model error
:math:`y_r` cancels), and the same for the pressure the ceiling judges,
:math:`\hat p_{j+1} = p_j + p_{model}(u_j + \eta g_j) - p_{model}(u_j)`.
The predicted cost is the tracking cost of eq. (19) with the cost's phase
weights, :math:`\hat J = \hat e_x^T Q_x \hat e_x + \hat e_p^T Q_p \hat e_p`.

**The model's gain is corrected too.**  A model whose drive is 25 % weak
predicts 25 % too little change, and the step it judges best then
overshoots.  So the change the model predicted for the step just taken is
compared with the change the machine showed (:func:`gain_correction`), one
factor :math:`\alpha` per output, and the predictions are
:math:`e_j - \alpha (y_{model}(u_j + \eta g_j) - y_{model}(u_j))`.  The
factor is a ridge estimate pulled towards 1 by the noise the measured change
carries, and bounded to [0.5, 2].

**Several steps on the model per cycle.**  After the first candidate is
chosen, the model is re-linearised along its own trial with it and a new
step is searched from there (``model_iterations``): a Gauss-Newton
iteration on the model's nonlinear cost, still corrected by the measured
error.  The first iteration may search along several directions (the
learner passes the step along the machine's trajectory and along the
model's own, see :mod:`ilc.learning.policy`); the best candidate of all wins.

**Near the floor, the paper's step.**  Where the best candidate is predicted
to gain less than ``near_floor`` (10 %) of J, what is left is mostly what
the prediction cannot see (noise the next cycle draws anew, the model's
error), and a large step learns it into the feedforward, where it stays: on
machine.yaml the floor was 1.7 % higher with eta 0.35 there than with the
paper's 0.15.  So there the step is at most ``floor_eta`` (0.15, the
paper's averaging gain).

**The trust region.**  The model's prediction is trusted only as far as
the machine confirms it (Nocedal and Wright, ch. 4; parameter-optimal ILC,
Owens and Feng 2003, is the monotone special case).  Each measured cycle
judges the step that produced it by :func:`judge`, the ratio of the
measured to the predicted decrease of J: a step that raised J beyond what
noise explains (:func:`noise_margin`) is undone, and the radius (the
largest eta a candidate may take) shrinks below a ratio of 1/4 and grows
above 3/4.  When no candidate is predicted to help, the learner
re-linearises and searches again, then takes the paper's step
(``floor_eta``, at most the radius): it never keeps the feedforward while
the errors are above the tolerance.  Where that step is foreseen to raise J
by more than :data:`RISE` (a pressure grazing ``sp``: any step moves the
switch-over), one further step on the model along its own trial may carry
the two below (:meth:`ModelLineSearch.through`, rule ``through``).
:data:`RULES` names every rule; the
summary's ``step_rule`` says which one chose each step.

**J's floor is not the tolerance.**  J weighs the whole trajectory, the
tolerance (0.1 mm, 1 bar) its worst sample.  Where J's step gains little
(or none lowers J) and leaves the largest error above the tolerance, a step
along the update with the weights raised where the error nears the
tolerance (:func:`tolerance_weights`, reweighted least squares towards the
max-norm) is searched by :meth:`ModelLineSearch.polish`: the candidate with
the lowest predicted :func:`tolerance_excess` whose J is predicted not to
rise (rule ``polish``; the policy decides when, :meth:`ilc.learning.policy.Learner._polish`).

**The pressure bound.**  A candidate whose predicted peak pressure is
above the bound is refused: the ceiling ``p_max`` lowered by what the
plant showed above it, or, without one, 110 % of the reference's peak
(never raising a peak already above it).  The predicted rise of the peak
is scaled by :func:`peak_rise`, what the plant's peak rose by against the
prediction; before any step was measured, a model that is not the plant
gets the gain correction's bound.  Before that first measured step, and
after a shot whose peak departed from its prediction, the peak is also
predicted peak by peak (:meth:`ModelLineSearch.predicted_peak`: the measured
peak plus the rise of the model's own peak), and the larger is judged: a
plant that rings longer than the model peaks where the model's change is
small.  The model iterations may pass above the
bound (only the model sees them); the step sent is the last iterate within
it.

**Noise.**  The measured error contains the sensor noise :math:`n`; a step
learns it (:math:`g = L e`), and the prediction above rewards that, although
the next trial's noise is a new draw.  To first order the predicted cost is
low by :math:`2 \eta\, E[n^T W M L n]`; this bias is estimated from the
data: the noise's standard deviation from the errors' first differences
(their median absolute deviation; the tracking error itself is smooth at
1 ms), and the trace by two random draws through the linear model.  It is
added to every candidate's prediction, in proportion to the total step
taken, so that at the noise floor a small step wins (the paper's averaging)
and far from it the large one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ilc.errors import LearningError
from ilc.learning.metrics import errors_eng
from ilc.loop.trial import TrialResult, run_trial
from ilc.units import TO_ENG
from ilc.learning.update import Weights

__all__ = ["StepChoice", "ModelLineSearch", "RISE", "noise_sigma", "noise_bias", "gain_correction", "peak_rise",
           "tolerance_excess", "tolerance_weights"]

#: the bounds of the gain correction
GAIN_BOUNDS = (0.5, 2.0)


def noise_sigma(e: np.ndarray) -> float:
    """White-noise standard deviation of ``e``, from its first differences (robust: median absolute deviation).

    For ``e = s + n`` with ``s`` smooth at the sample rate and ``n`` white,
    ``diff(e) ~ diff(n)`` has standard deviation ``sqrt(2) sigma``.
    """
    e = np.asarray(e, dtype=float)
    if e.size < 3:
        return 0.0
    d = np.diff(e)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def noise_bias(step: Callable[[np.ndarray, np.ndarray], np.ndarray],
               change: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
               weights: Weights, sigma_x: float, sigma_p: float, seed: int, draws: int = 2) -> float:
    r"""Monte-Carlo estimate of :math:`E[n^T W M L n]`: how much a unit step's prediction gains by learning noise.

    ``step(e_x, e_p)`` is the linear learning step :math:`L e` (eq. 13 with
    ``u = 0``), ``change(g)`` the model's linear output change :math:`M g`
    as ``(dx, dp)``; all in the cost's units.
    """
    if sigma_x == 0 and sigma_p == 0:
        return 0.0
    rng = np.random.default_rng(seed)
    N = weights.N
    out = []
    for _ in range(draws):
        n_x, n_p = rng.normal(0.0, sigma_x, N), rng.normal(0.0, sigma_p, N)
        dx, dp = change(step(n_x, n_p))
        out.append(float(weights.w_x @ (n_x * dx) + weights.w_p @ (n_p * dp)))
    return float(np.mean(out))


def gain_correction(predicted: np.ndarray, actual: np.ndarray, w: np.ndarray, sigma: float,
                    prior: float = 1.0) -> float:
    r"""The factor :math:`\alpha` with ``actual ~ alpha * predicted``: weighted least squares, pulled to ``prior``.

    .. math::

        \alpha = \frac{\langle a, p \rangle_w + \lambda \alpha_0}{\langle p, p \rangle_w + \lambda},
        \quad \lambda = 2 \sigma^2 \textstyle\sum w,

    ``lambda`` being what the two noise draws in a measured change weigh, so
    a change smaller than the noise (or none: the step was 0) leaves the
    previous estimate :math:`\alpha_0` as it is; bounded to :data:`GAIN_BOUNDS`.
    """
    lam = max(2.0 * sigma ** 2 * float(np.sum(w)), 1e-12 * float(w @ (predicted * predicted)), 1e-300)
    num = float(w @ (actual * predicted)) + lam * prior
    den = float(w @ (predicted * predicted)) + lam
    if not den > 0:
        return 1.0
    return float(np.clip(num / den, *GAIN_BOUNDS))


#: the rules that choose a step (the summary's ``step_rule`` column), in the order they are tried
RULES = {
    "first": "the first learned cycle: no step to judge yet; the best candidate on the model",
    "trust": "the last step did what the model predicted (ratio >= 0.25): the best candidate within the radius",
    "expand": "the last step did what was predicted and used the whole radius (ratio > 0.75): radius doubled",
    "shrink": "the last step gained less than a quarter of its prediction: radius halved, model re-linearised",
    "reject": "the last step raised the measured J: it is undone (the next step starts from the last accepted "
              "cycle) and the radius is a quarter of that step",
    "relinearise": "no candidate was predicted to lower J along the old linearisation: re-linearised along the "
                   "cycle and searched again",
    "fallback": "no candidate was predicted to lower J: the paper's fixed step (at most the radius)",
    "averaging": "near the floor: the linearisation predicts less than near_floor x J from any step, so the "
                 "paper's fixed step (at most the radius) is sent after one check on the model, without a search "
                 "over the candidates",
    "floor": "within the tolerance and no candidate predicted to help: the paper's fixed step, averaging",
    "within": "within the tolerance, the chosen step was predicted to lift a sample over it: the step halved "
              "until it is predicted to stay within (twice at most), else the tolerance-weighted step that "
              "lowers J and is predicted within, else the feedforward kept",
    "rebase": "a third cycle in a row above the last accepted one, or the smallest step raised J: the plant "
              "changed or its cost jumps (the switch moving by samples), not the step's size; the step starts "
              "from this cycle",
    "switch": "the smallest step raised J and moved the switch-over, or a step raised J and brought the "
              "switch-over to the cost's phase switch from more than 5 samples after it, with the errors above the "
              "tolerance: J jumps with the switch sample, not with the step's size; the new trial is the base, the "
              "model is re-linearised along it (the cost's phase switch and the mode schedule follow it), and the "
              "rise is no divergence (the guard measures from it)",
    "hold": "within the tolerance, even the smallest step (MIN_RADIUS) from the last accepted cycle raised J: "
            "no smaller step helps, so its feedforward stays (a worse trial is not learned from) until a new "
            "cycle is accepted with another feedforward",
    "through": "no candidate lowered J and the paper's step was predicted to raise it by more than RISE (a "
               "pressure grazing sp: any step moves the switch-over by samples): one further step on the model, "
               "linearised along that step's trial, and the two sent as one, J predicted to fall",
    "ceiling": "every step was predicted above the pressure bound: the largest step that keeps below it",
    "polish": "outside the tolerance where J no longer says where the error is (its floor, or a step predicted "
              "to leave the worst samples above 0.1 mm / 1 bar): a step along the update with the weights raised "
              "where the error nears the tolerance, chosen by the predicted largest error relative to the "
              "tolerance, J predicted not to rise (more than POLISH_SLACK) and to keep half the J step's gain",
}

#: samples a switch-over may lie from the cost's phase switch and still be at it (:func:`at_cost_switch`)
SWITCH_LEAD = 5


def at_cost_switch(k_switch: int | None, k_cost: int | None) -> bool:
    """Whether a trial's switch-over (sample) is at the cost's phase switch, within :data:`SWITCH_LEAD`."""
    return k_switch is not None and k_cost is not None and abs(k_switch - k_cost) <= SWITCH_LEAD


def after_cost_switch(k_switch: int | None, k_cost: int | None) -> bool:
    """Whether a trial switched over more than :data:`SWITCH_LEAD` samples after the cost's phase switch (or never):
    the stroke has ended and the pressure dipped below sp, on samples the cost counts as packing."""
    return k_cost is not None and (k_switch is None or k_switch - k_cost > SWITCH_LEAD)


#: trust-region ratio thresholds (Nocedal & Wright, Algorithm 4.1)
RATIO_SHRINK, RATIO_EXPAND = 0.25, 0.75
#: the smallest trust radius (a step this small is still a step: the guarantee never keeps u)
MIN_RADIUS = 0.04
#: a rise of J by more than this fraction is a rise (issue 17: "J never up by more than 1 % without noise")
RISE = 0.01


#: model iterations beyond ``model_iterations`` while none is within the pressure bound (ModelLineSearch._chain)
EXTRA_ITERATIONS = 2
#: the polish step's weights (:func:`tolerance_weights`): up to POLISH_FOCUS times the cost's where the error
#: reaches the tolerance, rising from POLISH_FROM x the tolerance; the J it may add (fraction of the base's J)
POLISH_FOCUS, POLISH_FROM, POLISH_SLACK = 30.0, 0.5, 0.005


def predicted(e_x: np.ndarray, e_p: np.ndarray, p_meas: np.ndarray, mt: TrialResult, base: TrialResult,
              gain: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the plant is predicted to show after a step: ``(e_x, e_p, p)`` over samples 1..N (mm, bar, Pa),
    the measured errors ``e_x``, ``e_p`` and pressure ``p_meas`` less (plus) the model's change, its trial
    ``mt`` against ``base``, scaled by the gain correction ``gain`` (alpha_x, alpha_p)."""
    dp = mt.p[1:] - base.p[1:]
    return (e_x - gain[0] * (mt.x[1:] - base.x[1:]) * TO_ENG["x"], e_p - gain[1] * dp * TO_ENG["p"],
            p_meas + gain[1] * dp)


def tolerance_excess(weights: Weights, e_x: np.ndarray, e_p: np.ndarray, tol_x: float, tol_p: float) -> float:
    """The largest error relative to the tolerance, where the tolerance is checked (``r >= 1/2``, ``s > 1/2``).

    Below 1: within the tolerance (:func:`ilc.learning.metrics.cycle_metrics`'s ``e_x_max``, ``e_p_max``).
    """
    bx, bp = weights.r >= 0.5, weights.s > 0.5
    ex = float(np.max(np.abs(e_x[bx]))) / tol_x if bx.any() else 0.0
    ep = float(np.max(np.abs(e_p[bp]))) / tol_p if bp.any() else 0.0
    return max(ex, ep)


def tolerance_weights(weights: Weights, e_x: np.ndarray, e_p: np.ndarray, tol_x: float, tol_p: float,
                      focus: float = POLISH_FOCUS, start: float = POLISH_FROM) -> Weights:
    r"""The cost's weights raised where the error nears the tolerance: the max-norm, reweighted (IRLS).

    J weighs the whole trajectory, the tolerance its worst sample: at J's floor a few samples (the
    transition's edge) may stay above 0.1 mm while the rest is far below.  Per sample the weight is
    multiplied by :math:`1 + (F - 1)\,\mathrm{clip}((|e| / tol - a) / (1 - a), 0, 1)`, ``F = focus``,
    ``a = start``, where the tolerance is checked; the factors are moved into ``q_x``, ``q_p`` so that
    ``r``, ``s`` stay in [0, 1].
    """
    fx = 1.0 + (focus - 1.0) * np.clip((np.abs(e_x) / tol_x - start) / (1.0 - start), 0.0, 1.0) * (weights.r >= 0.5)
    fp = 1.0 + (focus - 1.0) * np.clip((np.abs(e_p) / tol_p - start) / (1.0 - start), 0.0, 1.0) * (weights.s > 0.5)
    top = max(float(fx.max()), float(fp.max()))
    return Weights(q_x=weights.q_x * top, q_p=weights.q_p * top, q_u=weights.q_u,
                   r=weights.r * fx / top, s=weights.s * fp / top)


@dataclass(frozen=True)
class Verdict:
    """What the measured cycle says of the step that produced it (:func:`judge`)."""

    accepted: bool     #: False: J rose beyond the noise: undo the step
    radius: float      #: the trust radius for the next step
    rule: str          #: "first", "trust", "expand", "shrink" or "reject"
    ratio: float       #: actual / predicted decrease (NaN if nothing was predicted)


def judge(J_base: float | None, J_pred: float | None, J_new: float, eta: float, radius: float,
          margin: float = 0.0, min_predicted: float = 0.01) -> Verdict:
    r"""The trust-region test of the last step (Nocedal & Wright, ch. 4), on the machine's measured cost.

    ``J_base`` is the measured cost of the cycle the step started from,
    ``J_pred`` what the model predicted for the step's cycle, ``J_new`` what
    it measured, ``eta`` the step, ``radius`` the trust radius it was chosen
    within, ``margin`` what noise alone can move J by.  The ratio

    .. math:: \rho = \frac{J_{base} - J_{new}}{J_{base} - J_{pred}}

    shrinks the radius below 1/4 and doubles it above 3/4 when the step used
    the whole radius; a step that raised J by more than ``margin`` is
    rejected (undone), and the radius becomes a quarter of it.  A step
    predicted to gain less than ``min_predicted`` × J (or the margin) is
    judged only by the rise: its ratio is noise over noise.
    """
    if J_base is None or J_pred is None or not np.isfinite(J_pred):
        return Verdict(True, radius, "first", float("nan"))
    if J_new > J_base + margin:
        return Verdict(False, max(MIN_RADIUS, 0.25 * eta), "reject", float("nan"))
    predicted = J_base - J_pred
    actual = J_base - J_new
    ratio = actual / predicted if predicted > 0 else (1.0 if actual >= 0 else -np.inf)
    if predicted <= max(margin, min_predicted * J_base):
        # a step predicted to gain (next to) nothing, e.g. the fallback: its ratio is noise over noise;
        # that it helped on the machine says the radius may grow again
        if actual > max(margin, min_predicted * J_base) and radius < 1.0:
            return Verdict(True, min(1.0, 2.0 * radius), "expand", float(ratio))
        return Verdict(True, radius, "trust", float(ratio))
    if ratio < RATIO_SHRINK:
        return Verdict(True, max(MIN_RADIUS, 0.5 * min(radius, eta)), "shrink", float(ratio))
    if ratio > RATIO_EXPAND and eta >= 0.99 * radius and radius < 1.0:
        return Verdict(True, min(1.0, 2.0 * radius), "expand", float(ratio))
    return Verdict(True, radius, "trust", float(ratio))


def noise_margin(e_x: np.ndarray, e_p: np.ndarray, weights: Weights, sigma_x: float, sigma_p: float) -> float:
    r"""How much sensor noise alone moves the measured J between two cycles (three standard deviations).

    For :math:`J = \sum w (s + n)^2` with white :math:`n`, the variance is
    :math:`4 \sigma^2 \sum w^2 s^2 + 2 \sigma^4 \sum w^2` per output; the
    difference of two cycles has twice that.
    """
    var = 0.0
    for w, e, s in ((weights.w_x, e_x, sigma_x), (weights.w_p, e_p, sigma_p)):
        var += 4.0 * s ** 2 * float(w ** 2 @ e ** 2) + 2.0 * s ** 4 * float(np.sum(w ** 2))
    return 3.0 * float(np.sqrt(2.0 * var))


def peak_rise(P0: float, P_pred: float, P: float, prior: float) -> float:
    r"""What the plant's peak pressure rose by against the predicted rise: :math:`\kappa \ge 1`.

    ``P0`` is the peak of the cycle the step started from, ``P_pred`` the
    predicted and ``P`` the measured peak of the step's cycle (Pa).  A rise
    of less than 0.1 bar says nothing (``prior`` stays, relaxing towards 1);
    otherwise :math:`\kappa = \max(1, (P - P_0) / (\hat P - P_0), 1 + 0.7 (\kappa_0 - 1))`: an
    underestimate is learned at once, an overestimate forgotten slowly.
    """
    relaxed = 1.0 + 0.7 * (prior - 1.0)
    if not P_pred - P0 > 1e4:     # 0.1 bar
        return max(1.0, relaxed)
    return float(min(max(1.0, (P - P0) / (P_pred - P0), relaxed), 5.0))


@dataclass(frozen=True)
class StepChoice:
    """What the search sent to the machine, and why."""

    u_next: np.ndarray     #: (N,) 1/s, the next feedforward
    eta: float             #: the first step's η (NaN: no candidate was predicted to lower J)
    etas: tuple            #: the η chosen in each model iteration
    J_last: float          #: the base trial's J (measured)
    J_pred: float          #: the predicted J of u_next (noise-corrected)
    p_peak: float          #: Pa, the predicted peak pressure of u_next
    model_trials: int      #: trials run on the model
    model_trial: TrialResult   #: the model's trial with u_next (the next cycle's base on the model)
    dx_model: np.ndarray   #: (N,) m, the model's change of x(1..N) from the last feedforward to u_next
    dp_model: np.ndarray   #: (N,) Pa, the same for p

    @property
    def found(self) -> bool:
        return bool(self.etas)


class ModelLineSearch:
    """Choose the step within a trust radius by trying candidates on the model (module docstring).

    Parameters
    ----------
    model : Plant
        The learning model's plant (an FMU).
    controller : SwitchedController
        The feedback controller in the loop.
    ref : Reference
        The references and sample grid.
    parameters : mapping
        The model's parameters.
    weights : Weights
        The cost's phase weights.
    candidates : sequence of float
        Steps tried, each in (0, 1]; those above the trust radius are replaced by the radius.
    model_iterations : int
        Most steps on the model per cycle (further ones only while the
        predicted J is above ``J_far``).
    u_limits : (float, float) or None
        Candidates are clipped to these feedforward limits (1/s).
    min_decrease : float
        A step is taken only if it is predicted to lower J by at least this fraction.
    near_floor, floor_eta : float
        Where the best candidate gains less than ``near_floor`` × J, the step
        is the best one of at most ``floor_eta`` (module docstring).
    k_cost : int or None
        The cost's phase switch (sample): a candidate whose model trial leaves
        it for later, where the model's base switches over at it, is refused
        (:meth:`_leaves_cost_switch`); None: no such check.
    """

    def __init__(self, model, controller, ref, parameters, weights: Weights, candidates, model_iterations: int,
                 u_limits: tuple[float, float] | None = None, min_decrease: float = 0.01,
                 near_floor: float = 0.1, floor_eta: float = 0.15, k_cost: int | None = None):
        self.model, self.controller, self.ref, self.parameters = model, controller, ref, parameters
        self.weights = weights
        self.candidates = tuple(sorted({float(c) for c in candidates}, reverse=True))
        self.model_iterations = int(model_iterations)
        self.u_limits = u_limits
        self.min_decrease = float(min_decrease)
        self.near_floor, self.floor_eta = float(near_floor), float(floor_eta)
        self.trials = 0
        self.k_cost = k_cost
        self.peak_rise = 1.0
        #: the factor on the rise of the model's own peak in :meth:`predicted_peak` (0: sample by sample only)
        self.peak_own = 0.0

    def checked_peak(self, p_pred: np.ndarray, p_meas: np.ndarray) -> float:
        r"""Pa: the sample-wise prediction's peak, :math:`P_0 + \kappa (\hat P - P_0)` when the step raises it.

        :math:`P_0` is the last trial's measured peak, :math:`\hat P` the
        peak of the predicted pressure (the measured one plus the model's
        change), :math:`\kappa` = :attr:`peak_rise` what the plant's
        peak rose by against it (learned, :func:`peak_rise`).
        """
        P0, P = float(np.max(p_meas)), float(np.max(p_pred))
        return P if P <= P0 else P0 + self.peak_rise * (P - P0)

    def predicted_peak(self, p_pred: np.ndarray, p_meas: np.ndarray, model_trial: TrialResult, base: TrialResult,
                       gain_p: float = 1.0) -> float:
        r"""Pa: the peak the bound judges, the larger of two predictions, each scaled by what the plant showed.

        Sample by sample (:meth:`checked_peak`), and peak by peak: the
        measured peak plus :math:`\lambda` (= :attr:`peak_own`) times
        the rise of the model's own peak, :math:`P_0 + \lambda \alpha_p
        (\max p_{model}(u_{j+1}) - \max p_{model}(u_j))`.  The first is
        right where the plant differs from the model by what the step does
        not change (a level); the second where the plant answers later or
        rings longer (a slower drive): its peak is then not where the model's
        change is largest, and the sample-wise peak misses it (7.4 bar rise
        measured against 1.6 bar predicted), but it rises about as the
        model's own peak does (9.0 bar).  Both vanish with the step: a small
        step is always allowed.
        """
        P = self.checked_peak(p_pred, p_meas)
        if not self.peak_own > 0:
            return P
        rise = gain_p * (float(np.max(model_trial.p[1:])) - float(np.max(base.p[1:])))
        return max(P, float(np.max(p_meas)) + self.peak_own * rise) if rise > 0 else P

    def model_trial(self, u: np.ndarray) -> TrialResult:
        r = self.ref
        self.trials += 1
        return run_trial(self.model, self.controller, r.t, r.w_x, r.w_p, u, parameters=self.parameters)

    def _J(self, e_x: np.ndarray, e_p: np.ndarray) -> float:
        return float(self.weights.w_x @ e_x ** 2 + self.weights.w_p @ e_p ** 2)

    def base(self, u: np.ndarray) -> TrialResult:
        """The model's trial with the base feedforward ``u``; a :class:`LearningError` if it fails."""
        base = self.model_trial(u)
        if not base.ok:
            raise LearningError(f"eta auto: the learning model failed on the last feedforward ({base.message}); "
                                "the model cannot judge candidate steps: check model.parameters, or set ilc.eta "
                                "to a number")
        return base

    def _leaves_cost_switch(self, base: TrialResult, mt: TrialResult) -> bool:
        """Whether the candidate's model trial ``mt`` switches over after the cost's phase switch where the model's
        base switches over at it: its pressure falls back below sp around the phase switch, and the machine's J
        would come from a switch-over tens of ms later, a regime the cost does not ask for (melt +25 %, drive x1.2:
        J 5.6 there, then 11 as the next step lifted the pressure over sp again)."""
        return at_cost_switch(base.k_switch, self.k_cost) and after_cost_switch(mt.k_switch, self.k_cost)

    def _candidate(self, u, d, eta, base, e_x, e_p, p_meas, gain, keep_switch: bool = True):
        """The step ``eta`` along ``d`` from ``u``, clipped to the input limits, on the model:
        ``(u_next, model_trial, e_x, e_p, p)`` predicted for the plant, or None where the model trial fails or
        (``keep_switch``) leaves the cost's phase switch for later (:meth:`_leaves_cost_switch`)."""
        cand = u + eta * d
        if self.u_limits is not None:
            cand = np.clip(cand, *self.u_limits)
        mt = self.model_trial(cand)
        if not mt.ok or (keep_switch and self._leaves_cost_switch(base, mt)):
            return None
        return (cand, mt, *predicted(e_x, e_p, p_meas, mt, base, gain))

    def choose(self, trial: TrialResult, base: TrialResult, g: np.ndarray | list[np.ndarray],
               step_along: Callable[[TrialResult, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
               radius: float = 1.0, peak_allowed: float | None = None, J_far: float = np.inf,
               bias: float = 0.0, gain: tuple[float, float] = (1.0, 1.0)) -> StepChoice:
        """The next feedforward after ``trial`` (the base: the last accepted cycle) along ``g`` (1/s).

        ``base`` is the model's trial with ``trial.u_ff``.  Candidates are the
        configured steps up to ``radius`` (the radius itself included), tried
        largest first; the search along a direction stops once a candidate
        is predicted worse than a larger one (J is unimodal along a
        direction to first order), so two or three model trials do.  A
        candidate whose predicted peak pressure is above ``peak_allowed``
        (Pa) is refused.  ``step_along(model_trial, e_x, e_p, u, p)`` gives
        a further iteration's step (1/s), taken while the predicted J is
        above ``J_far``.  ``bias`` is the noise correction per unit of step
        (:func:`noise_bias`), ``gain`` the factors on the model's change of
        ``x`` and ``p`` (:func:`gain_correction`).
        """
        trials0 = self.trials
        # the iterations on the model may pass above the bound (only the model sees them): the sent
        # step is the last iterate within it; if none is, the search again with the bound on every candidate
        chain = self._chain(trial, base, g, step_along, radius, None, J_far, bias, gain, peak_goal=peak_allowed)
        ok = [c for c in chain if peak_allowed is None or c[7] <= peak_allowed]
        if peak_allowed is not None and not ok:
            chain = self._chain(trial, base, g, step_along, radius, peak_allowed, J_far, bias, gain)
            ok = chain
        e_x, e_p = errors_eng(trial)
        if ok:
            J, etas, u, mt, p_peak = ok[-1][0], ok[-1][1], ok[-1][2], ok[-1][3], ok[-1][6]
        else:
            J, etas, u, mt, p_peak = self._J(e_x, e_p), (), trial.u_ff.copy(), base, float(np.max(trial.p[1:]))
        return StepChoice(u_next=u, eta=etas[0] if etas else float("nan"), etas=tuple(etas),
                          J_last=self._J(e_x, e_p), J_pred=J, p_peak=p_peak, model_trials=self.trials - trials0,
                          model_trial=mt, dx_model=mt.x[1:] - base.x[1:], dp_model=mt.p[1:] - base.p[1:])

    def _chain(self, trial, base, g, step_along, radius, peak_allowed, J_far, bias, gain,
               peak_goal: float | None = None) -> list[tuple]:
        """The model iterations: ``[(J, etas, u, model_trial, e_x, e_p, peak, checked peak), ...]``, one each.

        With ``peak_goal`` (Pa), up to :data:`EXTRA_ITERATIONS` more while no iterate is within it: the
        iterations converge on the model, the first ones overshoot the pressure (switch 60 bar, cycle 2:
        136, 88, 83.5 bar against a bound of 82.3 bar; no step at all was within it).
        """
        e_x, e_p = errors_eng(trial)
        p_meas = trial.p[1:]
        u, J_cur, p_cur, mt_cur = trial.u_ff.copy(), self._J(e_x, e_p), p_meas, base
        ecx, ecp = e_x, e_p
        etas, total, chain = [], 0.0, []
        directions = list(g) if isinstance(g, (list, tuple)) else [g]
        steps = [c for c in self.candidates if c < radius * (1 - 1e-9)]
        steps = [min(radius, 1.0)] + steps
        for it in range(self.model_iterations + EXTRA_ITERATIONS):
            if it >= self.model_iterations and (peak_goal is None or any(c[7] <= peak_goal for c in chain)):
                break
            if it > 0:
                if not J_cur > J_far:
                    break
                directions = [step_along(mt_cur, ecx, ecp, u, p_cur)]
            best, tried = None, []
            for d in directions:
                prev = None
                for eta in steps:
                    c = self._candidate(u, d, eta, base, e_x, e_p, p_meas, gain)
                    if c is None:
                        continue
                    cand, mt, px, pp, p_pred = c
                    peak = self.predicted_peak(p_pred, p_meas, mt, base, gain[1])
                    if peak_allowed is not None and peak > peak_allowed:
                        continue
                    J = self._J(px, pp) + 2.0 * (total + eta) * bias
                    if J < J_cur * (1.0 - self.min_decrease):
                        tried.append((J, eta, cand, mt, px, pp, p_pred, peak))
                        if best is None or J < best[0]:
                            best = tried[-1]
                    if prev is not None and J > prev and best is not None:
                        break       # past an acceptable minimum along d
                    prev = J
            if best is not None and best[1] > self.floor_eta and J_cur - best[0] < self.near_floor * J_cur:
                small = [c for c in tried if c[1] <= self.floor_eta]
                if not small:     # near the floor: the paper's averaging step, tried now
                    for d in directions:
                        c = self._candidate(u, d, self.floor_eta, base, e_x, e_p, p_meas, gain)
                        peak = None if c is None else self.predicted_peak(c[4], p_meas, c[1], base, gain[1])
                        if c is None or (peak_allowed is not None and peak > peak_allowed):
                            continue
                        J = self._J(c[2], c[3]) + 2.0 * (total + self.floor_eta) * bias
                        if J < J_cur * (1.0 - self.min_decrease):
                            small.append((J, self.floor_eta, c[0], c[1], c[2], c[3], c[4], peak))
                best = min(small, key=lambda c: c[0]) if small else None
            if best is None:
                break
            J_cur, eta, u, mt_cur, ecx, ecp, p_cur, peak = best
            etas.append(eta)
            total += eta
            chain.append((J_cur, tuple(etas), u, mt_cur, ecx, ecp, peak, peak))
        return chain

    def polish(self, trial: TrialResult, base: TrialResult, d: np.ndarray, radius: float,
               peak_allowed: float | None, J_max: float, tol: tuple[float, float],
               gain: tuple[float, float] = (1.0, 1.0), step_along: Callable | None = None):
        """The step along ``d`` (the tolerance-weighted update) with the lowest predicted :func:`tolerance_excess`.

        Candidates are the configured steps up to ``radius`` and :data:`MIN_RADIUS`; one counts only
        if its predicted J is at most ``J_max`` and its predicted peak within ``peak_allowed``.  If
        every candidate is above ``J_max``, one further step ``step_along(model_trial, e_x, e_p, u, p)``
        from the one with the lowest excess is searched the same way (two steps on the model, one sent).
        Returns ``(excess, eta, u, model_trial, J_pred, p_peak)`` or None.
        """
        e_x, e_p = errors_eng(trial)
        steps = sorted({min(radius, 1.0), MIN_RADIUS, *[c for c in self.candidates if c < radius]}, reverse=True)
        best = over = None
        for eta in steps:
            c = self._candidate(trial.u_ff, d, eta, base, e_x, e_p, trial.p[1:], gain)
            if c is None:
                continue
            cand, mt, px, pp, p_pred = c
            peak = self.predicted_peak(p_pred, trial.p[1:], mt, base, gain[1])   # the peak the bound judges
            if peak_allowed is not None and peak > peak_allowed:
                continue
            J = self._J(px, pp)
            E = tolerance_excess(self.weights, px, pp, *tol)
            if J > J_max:
                if over is None or E < over[0]:
                    over = (E, eta, cand, mt, px, pp, p_pred)
                continue
            if best is None or E < best[0]:
                best = (E, eta, cand, mt, J, peak)
        if best is not None or over is None or step_along is None:
            return best
        # every step raised J (the switch-over moving by samples makes J jump): one step further on the model,
        # linearised along its own trial from the lowest-excess one, may come back below J_max
        E1, eta1, u1, mt1, px1, pp1, p1 = over
        d2 = step_along(mt1, px1, pp1, u1, p1)
        for cand, mt, px, pp, J, peak in self._second_steps(trial, base, u1, d2, steps, gain, peak_allowed, J_max):
            E = tolerance_excess(self.weights, px, pp, *tol)
            if best is None or E < best[0]:
                best = (E, eta1, cand, mt, J, peak)
        return best

    def cut(self, trial: TrialResult, base: TrialResult, u: np.ndarray, eta: float, tol: tuple[float, float],
            peak_allowed: float | None, gain: tuple[float, float] = (1.0, 1.0), fractions=(0.5, 0.25)):
        """The step from ``trial.u_ff`` to ``u`` (size ``eta``) cut to the first of ``fractions`` of it whose
        predicted largest error is within the tolerance ``tol`` and predicted peak within ``peak_allowed``:
        ``(eta, u, model_trial, J_pred, p_peak)``, or None where no fraction is."""
        e_x, e_p = errors_eng(trial)
        d = u - trial.u_ff
        for f in fractions:
            c = self._candidate(trial.u_ff, d, f, base, e_x, e_p, trial.p[1:], gain)
            if c is None:
                continue
            cand, mt, px, pp, p_pred = c
            peak = self.predicted_peak(p_pred, trial.p[1:], mt, base, gain[1])
            if (peak_allowed is None or peak <= peak_allowed) and tolerance_excess(self.weights, px, pp, *tol) <= 1.0:
                return f * eta, cand, mt, self._J(px, pp), peak
        return None

    def _second_steps(self, trial: TrialResult, base: TrialResult, u1: np.ndarray, d2: np.ndarray, steps,
                      gain: tuple[float, float], peak_allowed: float | None, J_max: float):
        """The steps ``eta`` along ``d2`` from ``u1`` (a first step's candidate) whose predicted peak is within
        ``peak_allowed`` and predicted J at most ``J_max``: ``(u, model_trial, e_x, e_p, J, peak)`` each."""
        e_x, e_p = errors_eng(trial)
        for eta in steps:
            c = self._candidate(u1, d2, eta, base, e_x, e_p, trial.p[1:], gain)
            if c is None:
                continue
            cand, mt, px, pp, p_pred = c
            peak = self.predicted_peak(p_pred, trial.p[1:], mt, base, gain[1])
            if peak_allowed is not None and peak > peak_allowed:
                continue
            J = self._J(px, pp)
            if J <= J_max:
                yield cand, mt, px, pp, J, peak

    def through(self, trial: TrialResult, base: TrialResult, u1: np.ndarray, mt1: TrialResult,
                step_along: Callable, radius: float, peak_allowed: float | None, J_max: float,
                gain: tuple[float, float] = (1.0, 1.0)):
        """One further step on the model from the candidate ``u1`` (its model trial ``mt1``), predicted to raise J.

        Where the learned pressure grazes ``sp`` just before it crosses it, a step of any size lifts the
        graze over ``sp``: the switch-over moves 15-20 samples earlier and J jumps (switch 60 bar: the
        paper's step of 0.075 predicted at J 10.8 from 1.03, measured 10.8).  A second step, linearised
        along ``mt1`` (the new switch), from the predicted errors, is searched over the configured steps
        up to ``radius``; the best whose J is at most ``J_max`` and whose peak is within ``peak_allowed``
        is sent as one step with the first.  Returns ``(u, model_trial, J_pred, p_peak)`` or None.
        """
        px, pp, p1 = predicted(*errors_eng(trial), trial.p[1:], mt1, base, gain)
        d2 = step_along(mt1, px, pp, u1, p1)
        steps = sorted({min(radius, 1.0), *[c for c in self.candidates if c < radius]}, reverse=True)
        best = None
        for cand, mt, _, _, J, peak in self._second_steps(trial, base, u1, d2, steps, gain, peak_allowed, J_max):
            if best is None or J < best[2]:
                best = (cand, mt, J, peak)
        return best

    def bounded(self, trial: TrialResult, base: TrialResult, d: np.ndarray, eta: float,
                peak_allowed: float | None, gain: tuple[float, float] = (1.0, 1.0), halvings: int = 2,
                smallest: float = 0.0):
        """The step ``eta`` along ``d`` (the fallback), halved while the model predicts it above
        ``peak_allowed`` or raising J, but not below ``smallest`` for J alone.

        Returns ``(eta, u, model_trial, J_pred, p_peak)``; ``eta`` is 0 when
        no halving keeps below the peak bound.
        """
        e_x, e_p = errors_eng(trial)
        J0, last = self._J(e_x, e_p), None
        for _ in range(halvings + 1):
            c = self._candidate(trial.u_ff, d, eta, base, e_x, e_p, trial.p[1:], gain, keep_switch=False)
            if c is not None:
                cand, mt, px, pp, p_pred = c
                peak = self.predicted_peak(p_pred, trial.p[1:], mt, base, gain[1])
                if peak_allowed is None or peak <= peak_allowed:
                    last = (eta, cand, mt, self._J(px, pp), peak)
                    if last[3] <= J0 or eta * 0.5 < smallest:
                        return last
            eta *= 0.5
        if last is not None:
            return last
        return 0.0, trial.u_ff.copy(), base, J0, float(np.max(trial.p[1:]))
