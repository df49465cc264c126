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

**The pressure ceiling.**  A candidate whose predicted peak pressure is
above ``max(p_max, the last trial's peak)`` is refused, whatever the QP
(linear) predicted for it.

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

__all__ = ["StepChoice", "ModelLineSearch", "noise_sigma", "noise_bias", "gain_correction"]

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


@dataclass(frozen=True)
class StepChoice:
    """What the line search sent to the machine, and why."""

    u_next: np.ndarray     #: (N,) 1/s, the next feedforward
    eta: float             #: the first step's η (0: no candidate was predicted to lower J; u kept)
    etas: tuple            #: the η chosen in each model iteration
    J_last: float          #: the last trial's J (measured)
    J_pred: float          #: the predicted J of u_next (noise-corrected)
    p_peak: float          #: Pa, the predicted peak pressure of u_next
    model_trials: int      #: trials run on the model
    dx_model: np.ndarray   #: (N,) m, the model's change of x(1..N) from the last feedforward to u_next
    dp_model: np.ndarray   #: (N,) Pa, the same for p


class ModelLineSearch:
    """Choose the step by trying candidates on the model (module docstring).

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
        The cost's phase weights (``eta`` unused).
    candidates : sequence of float
        Steps tried, each in (0, 1].
    model_iterations : int
        Steps on the model per cycle.
    u_limits : (float, float) or None
        Candidates are clipped to these feedforward limits (1/s).
    p_max : float or None
        Pa; a candidate whose predicted peak pressure exceeds
        ``max(p_max, last trial's peak)`` is refused (never raise the peak above the ceiling).
    min_decrease : float
        A step is taken only if it is predicted to lower J by at least this
        fraction: smaller gains are within what the prediction cannot see
        (the switch moving by a whole sample, the model's error), and
        risking a worse cycle for them does not pay.
    near_floor, floor_eta : float
        Where the best candidate gains less than ``near_floor`` × J, the step
        is the best one of at most ``floor_eta`` (module docstring).
    """

    def __init__(self, model, controller, ref, parameters, weights: Weights, candidates, model_iterations: int,
                 u_limits: tuple[float, float] | None = None, p_max: float | None = None,
                 min_decrease: float = 0.01, near_floor: float = 0.1, floor_eta: float = 0.15):
        self.model, self.controller, self.ref, self.parameters = model, controller, ref, parameters
        self.weights = weights
        self.candidates = tuple(float(c) for c in candidates)
        self.model_iterations = int(model_iterations)
        self.u_limits, self.p_max = u_limits, p_max
        self.min_decrease = float(min_decrease)
        self.near_floor, self.floor_eta = float(near_floor), float(floor_eta)

    def _model_trial(self, u: np.ndarray) -> TrialResult:
        r = self.ref
        return run_trial(self.model, self.controller, r.t, r.w_x, r.w_p, u, parameters=self.parameters)

    def _J(self, e_x: np.ndarray, e_p: np.ndarray) -> float:
        return float(self.weights.w_x @ e_x ** 2 + self.weights.w_p @ e_p ** 2)

    def choose(self, trial: TrialResult, g: np.ndarray | list[np.ndarray],
               step_along: Callable[[TrialResult, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray],
               bias: float = 0.0, gain: tuple[float, float] = (1.0, 1.0)) -> StepChoice:
        """The next feedforward after ``trial`` along the learning step ``g`` (1/s), or the best of several.

        ``step_along(model_trial, e_x, e_p, u, p)`` gives the next model
        iteration's step (1/s) from the model's trial with feedforward ``u``,
        the predicted errors (mm, bar) and the predicted pressure (Pa, 1..N).
        ``bias`` is the noise correction per unit of step (:func:`noise_bias`),
        ``gain`` the factors on the model's change of ``x`` and ``p``
        (:func:`gain_correction`).
        """
        base = self._model_trial(trial.u_ff)
        if not base.ok:
            raise LearningError(f"eta auto: the learning model failed on the last feedforward ({base.message}); "
                                "the model cannot judge candidate steps: check model.parameters, or set ilc.eta "
                                "to a number")
        sx, sp = TO_ENG["x"], TO_ENG["p"]
        e_x, e_p = errors_eng(trial)
        p_meas = trial.p[1:]
        peak_allowed = None if self.p_max is None else max(self.p_max, float(np.max(p_meas)))
        u, J_cur, p_cur, mt_cur = trial.u_ff.copy(), self._J(e_x, e_p), p_meas, base
        ecx, ecp = e_x, e_p
        J_last, etas, total, trials = J_cur, [], 0.0, 1
        directions = list(g) if isinstance(g, (list, tuple)) else [g]
        for it in range(self.model_iterations):
            if it > 0:
                directions = [step_along(mt_cur, ecx, ecp, u, p_cur)]
            best, tried = None, []
            for eta, d in ((eta, d) for d in directions for eta in self.candidates):
                cand = u + eta * d
                if self.u_limits is not None:
                    cand = np.clip(cand, *self.u_limits)
                mt = self._model_trial(cand)
                trials += 1
                if not mt.ok:
                    continue
                px = e_x - gain[0] * (mt.x[1:] - base.x[1:]) * sx
                pp = e_p - gain[1] * (mt.p[1:] - base.p[1:]) * sp
                p_pred = p_meas + gain[1] * (mt.p[1:] - base.p[1:])
                if peak_allowed is not None and float(np.max(p_pred)) > peak_allowed:
                    continue
                J = self._J(px, pp) + 2.0 * (total + eta) * bias
                if J < J_cur * (1.0 - self.min_decrease):
                    tried.append((J, eta, cand, mt, px, pp, p_pred))
                    if best is None or J < best[0]:
                        best = tried[-1]
            if best is not None and best[1] > self.floor_eta and J_cur - best[0] < self.near_floor * J_cur:
                small = [c for c in tried if c[1] <= self.floor_eta]
                best = min(small, key=lambda c: c[0]) if small else None
            if best is None:
                break
            J_cur, eta, u, mt_cur, ecx, ecp, p_cur = best
            etas.append(eta)
            total += eta
        return StepChoice(u_next=u, eta=etas[0] if etas else 0.0, etas=tuple(etas), J_last=J_last, J_pred=J_cur,
                          p_peak=float(np.max(p_cur)), model_trials=trials,
                          dx_model=mt_cur.x[1:] - base.x[1:], dp_model=mt_cur.p[1:] - base.p[1:])

    def model_change(self, u_from: np.ndarray, u_to: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's change of ``(x, p)`` over samples 1..N from feedforward ``u_from`` to ``u_to`` (SI)."""
        a, b = self._model_trial(u_from), self._model_trial(u_to)
        if not (a.ok and b.ok):
            raise LearningError(f"eta auto: the learning model failed ({a.message or b.message})")
        return b.x[1:] - a.x[1:], b.p[1:] - a.p[1:]
