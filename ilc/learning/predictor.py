r"""What the machine will show for a candidate feedforward: the step control's one model (``eta: auto``).

A :class:`Predictor` is built once per cycle around the *base*, the last
measured trial the next step starts from, and answers :meth:`Predictor.predict`
for any candidate feedforward ``u``.  The prediction is the measured base
corrected by the model's change (modifier adaptation, Marchetti et al. 2016):

.. math::

    \hat y_{j+1}(u) = y_b + \alpha \odot \bigl(y_{model}(u) - y_{model}(u_b)\bigr) + d,

* zeroth order: the model's absolute output is never trusted, only its
  *change*; the measured base carries what the model gets wrong (eq. 2's
  :math:`y_r`), and ``d`` is the machine's own change per cycle
  (:attr:`Correction.trend`, zero unless the machine drifts);
* first order: :math:`\alpha = (\alpha_x, \alpha_p)` scales the model's change
  by what the last steps showed (:func:`ilc.learning.correction.gain_correction`).

Everything a candidate is judged by comes from here, in one place: the
clipping to the input limits, the predicted errors and ``J`` (eq. 19, plus the
noise a step of size ``eta`` learns, :func:`ilc.learning.correction.noise_bias`),
the largest error relative to the tolerance, the peak pressure the bound
judges, and the feasibility tests (the model trial ran, the peak is within the
bound, the rate of change within its limit) and whether the switch-over is
kept at the cost's phase switch.

Two predictors implement it: :class:`ModelPredictor` runs the learning model
(an FMU) in closed loop; :class:`LinearPredictor` uses lifted matrices in numpy
(tests, and the fixed step's judgement, where the change is the linearisation's).
Units: errors in mm and bar (the cost's), pressures and feedforwards in SI.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Protocol

import numpy as np

from ilc.learning.correction import after_cost_switch, at_cost_switch, tolerance_excess
from ilc.update.norm_optimal import Weights
from ilc.loop.trial import TrialResult
from ilc.units import TO_ENG


@dataclass(frozen=True)
class Correction:
    """The model correction in force (modifier adaptation): gain on the model's change, peak factors, trend."""

    gain: tuple[float, float] = (1.0, 1.0)   #: (alpha_x, alpha_p): the first-order modifier
    #: the plant's peak rise over the predicted one (>= 1, :func:`ilc.learning.correction.peak_rise`)
    kappa: float = 1.0
    #: the factor on the rise of the model's own peak, judged peak by peak too (0: sample by sample only)
    peak_own: float = 0.0
    #: (e_x, e_p) mm, bar: the machine's own change of the errors per cycle (a drift), or None
    trend: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Bounds:
    """What a candidate must keep to (SI)."""

    peak: float | None = None                       #: Pa, the largest predicted peak pressure; None: none
    u_clip: tuple[float, float] | None = None       #: 1/s, every candidate is clipped to these
    du_max: float | None = None                     #: 1/s per sample, the largest change between samples
    k_cost: int | None = None                       #: the cost's phase switch (sample), for the switch test


@dataclass(frozen=True)
class Prediction:
    """What the machine is predicted to show after a candidate feedforward."""

    u: np.ndarray            #: (N,) 1/s, the candidate as it would be sent (clipped)
    e_x: np.ndarray          #: (N,) mm, predicted position error over samples 1..N
    e_p: np.ndarray          #: (N,) bar, predicted pressure error over samples 1..N
    p: np.ndarray            #: (N,) Pa, predicted pressure over samples 1..N
    J: float                 #: predicted J (eq. 19) plus the noise the step learns
    excess: float            #: predicted largest error over the tolerance (<= 1: within)
    peak: float              #: Pa, the peak pressure the bound judges
    feasible: bool
    why: str = ""            #: why not feasible
    model_trial: TrialResult | None = None   #: the model's trial with ``u`` (ModelPredictor)
    #: False where the machine and the model switched over at the cost's phase switch with the base and the
    #: candidate's model trial does so later (ModelPredictor)
    keeps_switch: bool = True


class Predictor(Protocol):
    """The step control's model of the machine around one base trial (module docstring)."""

    def predict(self, u: np.ndarray, eta: float) -> Prediction:
        """The prediction for feedforward ``u`` (1/s), reached by a step of size ``eta`` (for the noise term)."""


class _Corrected:
    """The correction shared by both predictors: from the model's change of ``x`` and ``p`` to a Prediction."""

    def __init__(self, base: TrialResult, weights: Weights, tol: tuple[float, float], correction: Correction,
                 bounds: Bounds, bias: float = 0.0):
        self.base, self.weights, self.tol, self.corr, self.bounds, self.bias = \
            base, weights, tol, correction, bounds, float(bias)
        self.e_x = (base.w_x[1:] - base.x[1:]) * TO_ENG["x"]
        self.e_p = (base.w_p[1:] - base.p[1:]) * TO_ENG["p"]
        self.p_base = base.p[1:]
        if correction.trend is not None:      # where the machine goes by itself in one cycle
            self.e_x, self.e_p = self.e_x + correction.trend[0], self.e_p + correction.trend[1]
            self.p_base = self.p_base - correction.trend[1] / TO_ENG["p"]
        self.trials = 0

    def J(self, e_x: np.ndarray, e_p: np.ndarray) -> float:
        return float(self.weights.w_x @ e_x ** 2 + self.weights.w_p @ e_p ** 2)

    def clip(self, u: np.ndarray) -> np.ndarray:
        return np.clip(u, *self.bounds.u_clip) if self.bounds.u_clip is not None else np.asarray(u, dtype=float)

    def _peak(self, p: np.ndarray, own_rise: float) -> float:
        r"""Pa: the larger of the sample-wise peak, :math:`P_0 + \kappa (\hat P - P_0)` where it rises, and the
        peak-by-peak one, :math:`P_0 + \lambda\, \alpha_p\, \Delta \max p_{model}` (a plant that rings longer
        than the model peaks where the model's change is small)."""
        P0, P = float(np.max(self.base.p[1:])), float(np.max(p))
        peak = P if P <= P0 else P0 + self.corr.kappa * (P - P0)
        rise = self.corr.gain[1] * own_rise
        return max(peak, P0 + self.corr.peak_own * rise) if self.corr.peak_own > 0 and rise > 0 else peak

    def _prediction(self, u, eta, dx_mm, dp_bar, own_rise=0.0, model_trial=None, why="") -> Prediction:
        a_x, a_p = self.corr.gain
        e_x, e_p = self.e_x - a_x * dx_mm, self.e_p - a_p * dp_bar
        p = self.p_base + a_p * dp_bar / TO_ENG["p"]
        peak = self._peak(p, own_rise)
        rate = float(np.max(np.abs(np.diff(u)))) if u.size > 1 else 0.0
        if not why and self.bounds.du_max is not None and rate > self.bounds.du_max * (1 + 1e-6):
            why = f"a rate of {rate * TO_ENG['u']:.4g} 1/min per sample above the limit"
        if not why and self.bounds.peak is not None and peak > self.bounds.peak:
            why = f"predicted peak {peak * TO_ENG['p']:.2f} bar above the bound {self.bounds.peak * TO_ENG['p']:.2f} bar"
        return Prediction(u=u, e_x=e_x, e_p=e_p, p=p, J=self.J(e_x, e_p) + 2.0 * eta * self.bias,
                          excess=tolerance_excess(self.weights, e_x, e_p, *self.tol), peak=peak,
                          feasible=not why, why=why, model_trial=model_trial)


class ModelPredictor(_Corrected):
    """Predictions from the learning model's closed-loop trials (``model_trial(u)``, an FMU).

    ``base_model`` is the model's trial with the base's feedforward.  A candidate
    is infeasible where the model trial fails.  It does not keep the switch
    (:attr:`Prediction.keeps_switch`) where the machine and the model both
    switched over at the cost's phase switch with the base and the candidate's
    model trial does so later: its pressure falls back below sp there, a
    regime the cost does not ask for, where J jumps with the sample.  That is
    a preference of the selector, not a bound: a model the machine drifted
    away from sees it in every step.
    """

    def __init__(self, model_trial: Callable[[np.ndarray], TrialResult], base: TrialResult, base_model: TrialResult,
                 weights: Weights, tol, correction: Correction, bounds: Bounds, bias: float = 0.0):
        super().__init__(base, weights, tol, correction, bounds, bias)
        self.model_trial, self.base_model = model_trial, base_model
        self._seen: dict[bytes, TrialResult] = {base.u_ff.tobytes(): base_model}   # a model trial per candidate

    def predict(self, u: np.ndarray, eta: float) -> Prediction:
        u = self.clip(u)
        mt = self._seen.get(u.tobytes())
        if mt is None:
            mt = self._seen[u.tobytes()] = self.model_trial(u)
            self.trials += 1
        bm, N = self.base_model, len(u)
        if not mt.ok:
            nan = np.full(N, np.nan)
            return Prediction(u, nan, nan, nan, np.inf, np.inf, np.inf, False, f"the model trial failed: {mt.message}",
                              mt)
        k = self.bounds.k_cost
        keeps = not (at_cost_switch(self.base.k_switch, k) and at_cost_switch(bm.k_switch, k)
                     and after_cost_switch(mt.k_switch, k))
        dx, dp = (mt.x[1:] - bm.x[1:]) * TO_ENG["x"], (mt.p[1:] - bm.p[1:]) * TO_ENG["p"]
        own = float(np.max(mt.p[1:])) - float(np.max(bm.p[1:]))
        return replace(self._prediction(u, eta, dx, dp, own, mt), keeps_switch=keeps)


class LinearPredictor(_Corrected):
    r"""Predictions from lifted matrices: the change is :math:`M_x (u - u_b)`, :math:`M_p (u - u_b)`.

    ``M_x``, ``M_p`` map the feedforward (1/min) to the shifted outputs
    ``x(1..N)`` (mm) and ``p(1..N)`` (bar): the cost's units, as eq. (9).
    """

    def __init__(self, M_x: np.ndarray, M_p: np.ndarray, base: TrialResult, weights: Weights, tol,
                 correction: Correction = Correction(), bounds: Bounds = Bounds(), bias: float = 0.0):
        super().__init__(base, weights, tol, correction, bounds, bias)
        self.M_x, self.M_p = np.asarray(M_x, dtype=float), np.asarray(M_p, dtype=float)

    def predict(self, u: np.ndarray, eta: float) -> Prediction:
        u = self.clip(u)
        du = (u - self.base.u_ff) * TO_ENG["u"]
        self.trials += 1
        dp = self.M_p @ du
        return self._prediction(u, eta, self.M_x @ du, dp)
