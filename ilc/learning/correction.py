r"""The model correction's pieces for the step control (:mod:`ilc.learning.stepcontrol`).

* :func:`gain_correction`: the first-order modifier, the factor on the model's
  change that the machine's measured change shows;
* :func:`peak_rise`: the same for the peak pressure;
* :func:`noise_sigma`, :func:`noise_bias`, :func:`noise_margin`: what sensor
  noise does to a measured J and to a step learned from it (a step learns the
  noise, :math:`g = L e`, and its prediction rewards that, although the next
  trial draws it anew: to first order the predicted cost is low by
  :math:`2 \eta\, E[n^T W M L n]`);
* :func:`tolerance_excess`, :func:`tolerance_weights`: the largest error over
  the tolerance, and the cost's weights raised where the error nears it (the
  tolerance proposal's direction: reweighted least squares towards the max-norm);
* :func:`at_cost_switch`, :func:`after_cost_switch`: where a switch-over lies
  against the cost's phase switch (the predictor's switch test).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ilc.update.norm_optimal import Weights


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



#: samples a switch-over may lie from the cost's phase switch and still be at it (:func:`at_cost_switch`)
SWITCH_LEAD = 5


def at_cost_switch(k_switch: int | None, k_cost: int | None) -> bool:
    """Whether a trial's switch-over (sample) is at the cost's phase switch, within :data:`SWITCH_LEAD`."""
    return k_switch is not None and k_cost is not None and abs(k_switch - k_cost) <= SWITCH_LEAD


def after_cost_switch(k_switch: int | None, k_cost: int | None) -> bool:
    """Whether a trial switched over more than :data:`SWITCH_LEAD` samples after the cost's phase switch (or never):
    the stroke has ended and the pressure dipped below sp, on samples the cost counts as packing."""
    return k_cost is not None and (k_switch is None or k_switch - k_cost > SWITCH_LEAD)



#: a rise of J by more than this fraction is a rise (issue 17: "J never up by more than 1 % without noise")
RISE = 0.01


#: the tolerance step's weights (:func:`tolerance_weights`): up to POLISH_FOCUS times the cost's where the error
#: reaches the tolerance, rising from POLISH_FROM x the tolerance (below it they are the cost's own)
POLISH_FOCUS, POLISH_FROM = 30.0, 0.5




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




