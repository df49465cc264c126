"""How well a cycle tracked, and how fast learning goes, in the paper's units.

* :func:`errors_eng`: the errors of the shifted outputs, ``e_x`` in mm and
  ``e_p`` in bar (eq. 3);
* :func:`cycle_metrics`: ``J_ex``, ``J_ep`` (eq. 19) and the largest errors
  before and after the cost's phase switch;
* :func:`fit_rate`: the per-cycle factor of an exponentially falling cost
  (paper, Figure 7);
* :func:`first_within_tolerance`: the first cycle within the paper's target
  (section 5: 0.1 mm and 1 bar).
"""

from __future__ import annotations

from dataclasses import dataclass

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

from ilc.loop.trial import TrialResult
from ilc.units import TO_ENG
from ilc.update.norm_optimal import Weights

#: the paper's tracking target (section 5)
E_X_TOL_MM = 0.1
E_P_TOL_BAR = 1.0


@dataclass(frozen=True)
class CycleMetrics:
    """How well cycle ``j`` tracked, in the paper's units (mm, bar)."""

    J_ex: float      #: e_x^T Q_x e_x (eq. 19), e_x in mm
    J_ep: float      #: e_p^T Q_p e_p (eq. 19), e_p in bar
    e_x_max: float   #: mm, largest |e_x| before the cost's switch
    e_p_max: float   #: bar, largest |e_p| from the cost's switch on

    @property
    def J(self) -> float:
        return self.J_ex + self.J_ep


def errors_eng(trial: TrialResult) -> tuple[np.ndarray, np.ndarray]:
    """``(e_x, e_p)`` over the shifted outputs ``k = 1..N``, in mm and bar."""
    e_x = (trial.w_x[1:] - trial.x[1:]) * TO_ENG["x"]
    e_p = (trial.w_p[1:] - trial.p[1:]) * TO_ENG["p"]
    return e_x, e_p


def cycle_metrics(trial: TrialResult, weights: Weights) -> CycleMetrics:
    e_x, e_p = errors_eng(trial)
    before, after = weights.r >= 0.5, weights.s > 0.5
    return CycleMetrics(
        J_ex=float(np.sum(weights.w_x * e_x ** 2)),
        J_ep=float(np.sum(weights.w_p * e_p ** 2)),
        e_x_max=float(np.max(np.abs(e_x[before]))) if before.any() else 0.0,
        e_p_max=float(np.max(np.abs(e_p[after]))) if after.any() else 0.0,
    )


def fit_rate(J: np.ndarray) -> tuple[float, int, int]:
    """The per-cycle factor of an exponentially decreasing cost.

    ``J[i]`` is the cost of cycle ``i+1``.  The fit is least squares of
    ``log J_j = a + j log r`` over the decreasing part: from cycle 2 (cycle 1
    has no learned feedforward yet) to the first cycle within 2x the minimum,
    where learning stops.  If that part has fewer than two cycles (a cost
    that never decreases), it is widened to all cycles from 2 (from 1 if
    there are only two), so a diverging run shows a rate > 1.  Cycles with a
    non-finite or non-positive cost are left out of the fit.

    Returns ``(r, first, last)``: ``r = J_{j+1}/J_j`` (NaN if fewer than two
    usable cycles) and the first and last cycle (1-based, inclusive) of the
    range used.
    """
    J = np.asarray(J, dtype=float)
    n = len(J)
    good = np.isfinite(J) & (J > 0)
    if n == 0 or not good.any():
        return float("nan"), 1, max(n, 1)
    first = 2 if n >= 3 else 1
    j_min = float(np.min(J[good]))
    within = np.flatnonzero(good & (J <= 2 * j_min) & (np.arange(1, n + 1) >= first))
    last = int(within[0]) + 1 if within.size else n
    cycles = np.arange(1, n + 1)
    use = good & (cycles >= first) & (cycles <= last)
    if use.sum() < 2:
        first = 2 if n >= 3 else 1
        last = n
        use = good & (cycles >= first)
    if use.sum() < 2:
        return float("nan"), first, last
    slope = np.polyfit(cycles[use].astype(float), np.log(J[use]), 1)[0]
    return float(np.exp(slope)), first, last


def first_within_tolerance(df: pd.DataFrame, e_x_tol: float = E_X_TOL_MM,
                           e_p_tol: float = E_P_TOL_BAR) -> int | None:
    """The first cycle with ``e_x_max <= e_x_tol`` (mm) and ``e_p_max <= e_p_tol``
    (bar), or None.  A missing (NaN) error does not count as within tolerance."""
    if df.empty or "e_x_max" not in df or "e_p_max" not in df:
        return None
    ok = (df["e_x_max"] <= e_x_tol) & (df["e_p_max"] <= e_p_tol)
    hits = df.loc[ok.fillna(False).astype(bool), "cycle"]
    return int(hits.iloc[0]) if len(hits) else None
