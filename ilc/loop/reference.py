"""The reference trajectories w_x, w_p of a campaign, on its sample grid (paper, Figure 2).

A cycle of ``N`` samples has outputs at ``t_k = k*T_a`` for ``k = 0..N``
(see :mod:`ilc`), so the references have ``N+1`` entries, in SI (m, Pa).

* A piecewise reference starts at ``start`` at t = 0; each segment runs from
  the previous one's ``until`` (or 0) to its own: ``ramp`` rises at its rate,
  ``hold`` stays, ``to`` moves linearly to its value.  It is evaluated as the
  piecewise-linear function through the segments' end points, then, with
  ``smooth > 0``, averaged causally over that width so each corner becomes a
  constant-acceleration blend (a real drive cannot jump in speed).
* A staircase is ``start`` before its first step and a step's ``value`` from
  the first sample with ``t_k >= t`` on; with ``rise > 0`` each step is a
  linear ramp from the previous value over ``[t, t + rise]``.
* A table (CSV) is interpolated linearly onto the grid.

The resolved campaign has been checked (:mod:`ilc.campaign`): segment ends
and step times increase, and the references cover the cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilc.campaign import Campaign, Piecewise, Staircase, Table

#: slack, in samples, when a step time lies on a sample (1.45 s / 1 ms is 1449.9999999999998)
_ON_SAMPLE = 1e-9


@dataclass(frozen=True)
class Reference:
    """The references of one cycle on the sample grid, SI."""

    t: np.ndarray    #: (N+1,) s, t_k = k*T_a
    w_x: np.ndarray  #: (N+1,) m, ram-position reference
    w_p: np.ndarray  #: (N+1,) Pa, hydraulic-pressure reference
    N: int           #: samples per cycle
    T_a: float       #: sample time, s


def references(campaign: Campaign) -> Reference:
    """The campaign's references w_x, w_p on the grid ``t_k = k*T_a``, ``k = 0..N``."""
    tr = campaign.trajectories
    N, T_a = tr.N, tr.T_a
    t = np.arange(N + 1) * T_a
    return Reference(t=t, w_x=_evaluate(tr.x, t, T_a), w_p=_evaluate(tr.p, t, T_a), N=N, T_a=T_a)


def _evaluate(ref: Piecewise | Staircase | Table, t: np.ndarray, T_a: float) -> np.ndarray:
    if isinstance(ref, Table):
        return np.interp(t, np.asarray(ref.t), np.asarray(ref.values))
    if isinstance(ref, Piecewise):
        return _piecewise(ref, t)
    return _staircase(ref, t, T_a)


def _piecewise(ref: Piecewise, t: np.ndarray) -> np.ndarray:
    times, values = [0.0], [ref.start]
    for seg in ref.segments:
        start_t, start_v = times[-1], values[-1]
        if seg.kind == "ramp":
            end = start_v + seg.rate * (seg.until - start_t)
        elif seg.kind == "to":
            end = seg.value
        else:  # hold
            end = start_v
        times.append(seg.until)
        values.append(end)
    w = np.interp(t, times, values)
    return _smooth(w, t, ref.smooth)


def _smooth(w: np.ndarray, t: np.ndarray, width: float) -> np.ndarray:
    """Causal moving average of ``w`` over ``width`` seconds, with ``w(t<0) = w(0)``.

    Averaging a piecewise-linear signal over a window turns each corner into
    a parabola: a constant-acceleration blend of duration ``width``.
    """
    if width <= 0 or len(t) < 2:
        return w
    T_a = t[1] - t[0]
    m = max(1, int(round(width / T_a)))
    padded = np.concatenate([np.full(m, w[0]), w])
    c = np.cumsum(padded)
    # mean of the m+1 samples k-m..k (inclusive), so width 0 samples is the identity
    out = (c[m:] - np.concatenate([[0.0], c[:-m - 1]])) / (m + 1)
    return out


def _staircase(ref: Staircase, t: np.ndarray, T_a: float) -> np.ndarray:
    w = np.full(t.shape, ref.start, dtype=float)
    k = np.arange(t.size)
    previous = ref.start
    for step in ref.steps:
        if ref.rise > 0:
            frac = np.clip((t - step.t) / ref.rise, 0.0, 1.0)
            ramp = previous + (step.value - previous) * frac
            w = np.where(t >= step.t, ramp, w)
        else:
            # the step acts from the first sample at or after t (comparing in samples, with slack)
            w = np.where(k >= np.ceil(step.t / T_a - _ON_SAMPLE), step.value, w)
        previous = step.value
    return w
