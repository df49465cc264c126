"""The fitted rate of a falling cost: ``J_{j+1} / J_j`` over the exponential part of its curve only.

A run's cost per cycle (eq. 19) typically has three parts: a plateau or a
slow start while the feedforward builds up (cycles 2-15 in the paper's
Figure 7), an exponential fall, and a floor where learning has nothing
left to remove.  A straight line through ``log J`` over all of it misses
the data; the rate that describes learning is the slope of the fall.

:func:`exponential_rate` looks for it: among the ranges of consecutive
usable cycles from cycle 2 up to the first cycle within twice the minimum
(the floor), with at least :data:`MIN_POINTS` cycles and a falling fit,
it takes the longest whose every ``ln J`` stays within :data:`MAX_DEVIATION` of
its least-squares line (ties: the closer fit).  No such range, no rate: a
rate from two or three points says nothing about a curve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the fewest cycles a rate is fitted over
MIN_POINTS = 5
#: the largest deviation of any ln J from the fitted line (0.15: no point off the line by more than ~16 %)
MAX_DEVIATION = 0.15


@dataclass(frozen=True)
class Rate:
    """A fitted rate ``J_{j+1}/J_j`` over cycles ``first..last``, or why there is none (``rate`` None)."""

    rate: float | None
    first: int | None = None
    last: int | None = None
    why_none: str = ""
    #: ``ln J = intercept + j ln(rate)`` over the range: the dotted line of the figure
    intercept: float = float("nan")

    @property
    def cycles_per_decade(self) -> float | None:
        return math.log(0.1) / math.log(self.rate) if self.rate is not None and 0 < self.rate < 1 else None

    def text(self) -> str:
        """``x0.857 per cycle (fitted over cycles 15-41)`` or ``no rate: ...``."""
        if self.rate is None:
            return f"no rate: {self.why_none}"
        return f"x{self.rate:.3f} per cycle (fitted over cycles {self.first}-{self.last})"

    def line(self, cycles: np.ndarray) -> np.ndarray:
        """The fitted ``J`` at ``cycles``."""
        return np.exp(self.intercept + np.asarray(cycles, dtype=float) * math.log(self.rate))


def exponential_rate(J, min_points: int = MIN_POINTS, max_deviation: float = MAX_DEVIATION) -> Rate:
    """The rate of the exponential part of ``J`` (``J[i]`` is cycle ``i + 1``'s cost); see the module."""
    J = np.asarray(J, dtype=float)
    n = len(J)
    good = np.isfinite(J) & (J > 0)
    if good.sum() < min_points:
        return Rate(None, why_none=f"fewer than {min_points} cycles with a cost")
    j_min = float(np.min(J[good]))
    cycles = np.arange(1, n + 1)
    floor = np.flatnonzero(good & (J <= 2 * j_min) & (cycles >= 2))
    end = int(cycles[floor[0]]) if floor.size else n        # the first cycle on the floor, included
    y = np.log(np.where(good, J, 1.0))[1:end]          # cycles 2..end
    ok = good[1:end]
    best: tuple | None = None
    # the longest windows first: the first length with a window on a line is the answer
    for length in range(len(y), min_points - 1, -1):
        win = np.lib.stride_tricks.sliding_window_view(y, length)
        k = np.arange(length, dtype=float)
        kc = k - k.mean()
        mean = win.mean(axis=1)
        slope = (win - mean[:, None]) @ kc / (kc @ kc)
        icpt = mean - slope * k.mean()                     # ln J at the window's first cycle
        dev = np.max(np.abs(win - (icpt[:, None] + slope[:, None] * k)), axis=1)
        valid = np.lib.stride_tricks.sliding_window_view(ok, length).all(axis=1) & (slope < 0) \
            & (dev <= max_deviation)
        if valid.any():
            i = int(np.flatnonzero(valid)[np.argmin(dev[valid])])      # of equal length: the closest fit
            first = 2 + i
            best = (first, first + length - 1, float(slope[i]), float(icpt[i] - slope[i] * first))
            break
    if best is None:
        return Rate(None, why_none=f"no {min_points} or more falling cycles lie on an exponential "
                    f"(every ln J within {max_deviation:g} of a line) before the floor at cycle {end}")
    a, b, slope, icpt = best
    return Rate(float(np.exp(slope)), a, b, intercept=icpt)
