"""A recorded shot, checked before anything learns from it, as a :class:`~ilc.loop.trial.TrialResult`.

What a controller records is not trusted: :func:`check_shot` refuses a shot
(:class:`ShotRejected`, with the reason) whose arrays have the wrong length,
whose time stamps jitter beyond ``checks.time_tolerance`` of the sample
time ``T_a`` (within it, the signals are resampled linearly onto the grid
``k T_a``), that holds NaN or inf, leaves the physical ranges, or that the
controller itself marks as bad (``status != 0``).

The trial follows the workbench's convention (:mod:`ilc.loop.trial`):
outputs ``x, p`` at ``t_k = k T_a`` for ``k = 0..N`` (N+1 values), inputs
``u_ff, u_r, u`` held over each sample (N values).  Where the controller
records no feedback ``u_r`` or applied input ``u``, they are computed from
the recorded ``x, p`` with the campaign's controller exactly as
:func:`ilc.loop.trial.run_trial` does; ``k_switch`` is the first sample with
recorded ``p >= sp`` (the controller's switch rule).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ilc.campaign.resolved import ShotChecks
from ilc.loop.controller import POSITION, PRESSURE, SwitchedController
from ilc.loop.reference import Reference
from ilc.loop.trial import OK, TrialResult


class ShotRejected(Exception):
    """A recorded shot that must not be learned from; ``str()`` is the reason."""


@dataclass(frozen=True)
class RecordedShot:
    """The arrays of one shot as the machine sent them, already in SI (node value × the map's scale)."""

    x: np.ndarray                       #: m, N+1
    p: np.ndarray                       #: Pa, N+1
    u_ff: np.ndarray                    #: 1/s, N: the feedforward the shot ran with
    counter: int                        #: the controller's shot counter
    u: np.ndarray | None = None         #: 1/s, N, the applied input
    u_r: np.ndarray | None = None       #: 1/s, N, the feedback output
    time: np.ndarray | None = None      #: s, N+1, the recorder's time stamps
    status: int | None = None           #: the controller's status, 0 = good
    cycle: int | None = None            #: the request the shot answered (nodes.shot_cycle)
    record: Mapping[str, np.ndarray] = field(default_factory=dict)  #: SI, N+1 each

    def to_json(self) -> dict:
        """A plain record of the shot (for a refused shot kept in the run directory)."""
        arrays = {k: getattr(self, k) for k in ("x", "p", "u_ff", "u", "u_r", "time")}
        out = {k: None if v is None else np.asarray(v, float).tolist() for k, v in arrays.items()}
        return out | {"counter": self.counter, "status": self.status, "cycle": self.cycle,
                      "record": {k: np.asarray(v, float).tolist() for k, v in self.record.items()}}


def _length(name: str, a: np.ndarray, n: int) -> None:
    if a.ndim != 1 or len(a) != n:
        raise ShotRejected(f"{name}: expected {n} samples, found {a.shape[0] if a.ndim else 'a scalar'}")


def _finite(name: str, a: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ShotRejected(f"{name}: expected finite values, found {a[bad[0]]} at sample {int(bad[0])}"
                           + (f" (and {bad.size - 1} more)" if bad.size > 1 else ""))


def _grid(shot: RecordedShot, ref: Reference, tolerance: float) -> RecordedShot:
    """The shot on the grid ``k T_a``: as recorded when its time stamps are on it, else resampled."""
    if shot.time is None:
        return shot
    t = np.asarray(shot.time, float) - float(shot.time[0])   # the recorder may count from any origin
    dev = np.abs(t - ref.t)
    worst = int(np.argmax(dev))
    if dev[worst] <= 1e-9 * ref.T_a:
        return shot
    if not np.all(np.diff(t) > 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ShotRejected(f"time: expected rising time stamps, found {t[k]:.6g} s after {t[k - 1]:.6g} s "
                           f"at sample {k}")
    if dev[worst] > tolerance * ref.T_a:
        raise ShotRejected(f"time: expected the samples within {tolerance:.3g} T_a of the grid k T_a "
                           f"(checks.time_tolerance), found sample {worst} at {t[worst] * 1e3:.4g} ms, "
                           f"{dev[worst] / ref.T_a:.3g} T_a off")
    resample = lambda a: np.interp(ref.t, t, np.asarray(a, float))  # noqa: E731
    return RecordedShot(x=resample(shot.x), p=resample(shot.p), u_ff=shot.u_ff, counter=shot.counter,
                        u=shot.u, u_r=shot.u_r, time=ref.t.copy(), status=shot.status, cycle=shot.cycle,
                        record={k: resample(v) for k, v in shot.record.items()})


def check_shot(shot: RecordedShot, ref: Reference, controller: SwitchedController, checks: ShotChecks,
               request: int) -> TrialResult:
    """The shot that answered ``request`` as a trial, or :class:`ShotRejected` with the first reason it must not be learned."""
    N = ref.N
    if shot.status is not None and shot.status != 0:
        raise ShotRejected(f"status: the controller marks the shot as bad (status {shot.status}, 0 = a good shot)")
    if shot.cycle is not None and shot.cycle != request:
        raise ShotRejected(f"shot_cycle: expected the shot that answered request {request}, found one that "
                           f"answered {shot.cycle}")
    x, p = np.asarray(shot.x, float), np.asarray(shot.p, float)
    for name, a in (("x", x), ("p", p), ("time", shot.time), *[(f"record.{k}", v) for k, v in shot.record.items()]):
        if a is not None:
            _length(name, np.asarray(a, float), N + 1)
    for name, a in (("u_ff", shot.u_ff), ("u", shot.u), ("u_r", shot.u_r)):
        if a is not None:
            _length(name, np.asarray(a, float), N)
    for name, a in (("x", x), ("p", p), ("u_ff", shot.u_ff), ("u", shot.u), ("u_r", shot.u_r), ("time", shot.time),
                    *[(f"record.{k}", v) for k, v in shot.record.items()]):
        if a is not None:
            _finite(name, np.asarray(a, float))
    shot = _grid(shot, ref, checks.time_tolerance)
    x, p = np.asarray(shot.x, float), np.asarray(shot.p, float)
    for name, a, (lo, hi), unit, scale in (("x", x, checks.x, "mm", 1e3), ("p", p, checks.p, "bar", 1e-5)):
        if lo is not None and a.min() < lo:
            k = int(np.argmin(a))
            raise ShotRejected(f"{name}: expected >= {lo * scale:g} {unit} (checks.{name}.min), found "
                               f"{a[k] * scale:.4g} {unit} at sample {k}")
        if hi is not None and a.max() > hi:
            k = int(np.argmax(a))
            raise ShotRejected(f"{name}: expected <= {hi * scale:g} {unit} (checks.{name}.max), found "
                               f"{a[k] * scale:.4g} {unit} at sample {k}")
    u_ff = np.asarray(shot.u_ff, float)
    u_r, u, k_switch = _feedback(controller, ref, x, p, u_ff)
    if shot.u_r is not None:
        u_r = np.asarray(shot.u_r, float)
    if shot.u is not None:
        u = np.asarray(shot.u, float)
    return TrialResult(t=ref.t.copy(), w_x=ref.w_x.copy(), w_p=ref.w_p.copy(), x=x, p=p, u_ff=u_ff.copy(),
                       u_r=u_r, u=u, k_switch=k_switch, extras={k: np.asarray(v, float) for k, v in shot.record.items()},
                       status=OK, message="", k_end=N)


def _feedback(controller: SwitchedController, ref: Reference, x: np.ndarray, p: np.ndarray,
              u_ff: np.ndarray) -> tuple[np.ndarray, np.ndarray, int | None]:
    """``u_r``, ``u`` and the switch from the recorded outputs, as :func:`ilc.loop.trial.run_trial` computes them."""
    N = ref.N
    u_r, u = np.empty(N), np.empty(N)
    mode, k_switch = POSITION, None
    for k in range(N):
        if mode == POSITION and p[k] >= controller.sp:
            mode, k_switch = PRESSURE, k
        u_r[k] = controller.feedback(mode, ref.w_x[k], ref.w_p[k], x[k], p[k])
        u[k] = controller.limit(u_ff[k] + u_r[k])
    return u_r, u, k_switch
