"""One trial (cycle): the plant stepped at the sample time with the switched
feedback controller G_r in the loop (paper, Figure 3).

Index convention (see :mod:`ilc`): a trial of ``N`` samples applies
``u(0..N-1)``, each held over one sample, and records the outputs at
``t_k = k*T_a`` for ``k = 0..N``.  Output arrays therefore have ``N+1``
entries, input arrays ``N``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ilc.errors import FmuError, NonFiniteError

#: how a trial ended
OK, INTEGRATION_FAILED, NOT_FINITE = "ok", "integration_failed", "not_finite"

#: the SI unit of each trajectory: outputs (N+1 values), inputs (N values); extras are SI too
OUTPUT_UNITS = {"t": "s", "w_x": "m", "w_p": "Pa", "x": "m", "p": "Pa"}
INPUT_UNITS = {"u_ff": "1/s", "u_r": "1/s", "u": "1/s"}
#: SI unit of extras whose name says what they are (n: motor speed)
EXTRA_UNITS = {"n": "1/s"}


@dataclass(frozen=True)
class TrialResult:
    """Everything one trial produced, in SI units.

    ``k_switch`` is the first sample ``k`` at which the measured pressure was
    ``>= sp``; the pressure controller acted from that sample on (latched).
    ``None`` if the pressure never reached ``sp``.  ``k_end`` is the number of
    samples actually applied (``N`` unless the trial ended early); outputs
    after ``k_end`` are NaN.
    """

    t: np.ndarray                 #: (N+1,) s
    w_x: np.ndarray               #: (N+1,) m, position reference
    w_p: np.ndarray               #: (N+1,) Pa, pressure reference
    x: np.ndarray                 #: (N+1,) m, ram position
    p: np.ndarray                 #: (N+1,) Pa, hydraulic pressure
    u_ff: np.ndarray              #: (N,) 1/s, feedforward (the ILC's signal)
    u_r: np.ndarray               #: (N,) 1/s, feedback controller output
    u: np.ndarray                 #: (N,) 1/s, applied input after the limit
    k_switch: int | None
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)  #: (N+1,) each, SI
    status: str = OK
    message: str = ""
    k_end: int = -1

    @property
    def N(self) -> int:
        return len(self.u)

    @property
    def ok(self) -> bool:
        return self.status == OK

    def to_frame(self):
        """The trajectories as a DataFrame of ``N+1`` rows (SI): ``k, t, w_x, w_p, x, p, u_ff, u_r, u``
        and the extras; the inputs are NaN on the last row (``u(k)`` is held over ``[t_k, t_{k+1})``).
        ``df.attrs["units"]`` maps each column to its SI unit (:data:`OUTPUT_UNITS`, :data:`INPUT_UNITS`)."""
        import pandas as pd

        last = np.array([np.nan])
        cols = {"k": np.arange(self.N + 1), "t": self.t, "w_x": self.w_x, "w_p": self.w_p, "x": self.x, "p": self.p}
        cols |= {name: np.concatenate([np.asarray(getattr(self, name), float), last])
                 for name in ("u_ff", "u_r", "u")}
        cols |= {name: np.asarray(v) for name, v in self.extras.items()}
        df = pd.DataFrame(cols)
        df.attrs["units"] = {**OUTPUT_UNITS, **INPUT_UNITS,
                             **{name: EXTRA_UNITS.get(name, "SI") for name in self.extras}}
        return df


@dataclass(frozen=True)
class Noise:
    """White measurement noise on the measured ``x`` and ``p`` (standard deviations, SI)."""

    sigma_x: float = 0.0
    sigma_p: float = 0.0
    seed: int = 0

    def rng(self, cycle: int) -> np.random.Generator:
        # one independent stream per cycle, so a resumed run draws the same noise
        return np.random.default_rng([self.seed, cycle])


def run_trial(plant, controller, t: np.ndarray, w_x: np.ndarray, w_p: np.ndarray,
              u_ff: np.ndarray, parameters: Mapping[str, float] | None = None,
              noise: Noise | None = None, cycle: int = 0,
              force_switch: int | None = None) -> TrialResult:
    """Run one cycle of ``N = len(u_ff)`` samples in closed loop.

    At each sample ``k`` the outputs are measured (plus noise), the
    controller computes ``u_r(k)`` in its current mode, ``u(k) = limit(u_ff(k)
    + u_r(k))`` is held over the sample.  The mode switches at the first
    ``k`` with measured ``p(k) >= sp``, or exactly at ``force_switch`` when
    given (the reference linearisation fixes the mode schedule that way).

    A failing integration or a non-finite state ends the trial early with
    ``status`` and a message naming the sample and time; outputs from there
    on are NaN.  It never raises for the plant's numerical failures.
    """
    N = len(u_ff)
    if not (len(t) == len(w_x) == len(w_p) == N + 1):
        raise ValueError(f"run_trial: references need N+1 = {N + 1} samples, "
                         f"got t {len(t)}, w_x {len(w_x)}, w_p {len(w_p)}")
    nrec = len(plant.record_names)
    draw = noise is not None and (noise.sigma_x or noise.sigma_p)
    eps = noise.rng(cycle).normal(0.0, 1.0, (N + 1, 2)) * (noise.sigma_x, noise.sigma_p) if draw else None
    try:
        plant.reset(parameters)
        if getattr(plant, "compiled", False):
            out = plant.closed_loop(controller, t, w_x, w_p, u_ff, eps, force_switch)
            x, p, xt, pt, u_r, u = (out[k] for k in ("x", "p", "x_true", "p_true", "u_r", "u"))
            rec, k_switch, k_end = out["rec"][:, :nrec], out["k_switch"], out["k_end"]
            status, message = _kernel_status(out["status"], k_end, t, N, plant.T_a, out.get("detail", ""))
        else:
            x, p, xt, pt, rec, u_r, u, k_switch, k_end, status, message = _python_loop(
                plant, controller, t, w_x, w_p, u_ff, eps, force_switch)
    except FmuError as exc:  # the FMU failed outside a sample (reset), or its worker process died
        nan = np.full(N + 1, np.nan)
        x, p, xt, pt, rec = nan, nan.copy(), nan.copy(), nan.copy(), np.full((N + 1, nrec), np.nan)
        u_r, u, k_switch, k_end = np.full(N, np.nan), np.full(N, np.nan), None, 0
        status, message = INTEGRATION_FAILED, f"the plant failed: {exc}"
    extras = {name: rec[:, i] for i, name in enumerate(plant.record_names)}
    if eps is not None:
        extras["x_true"], extras["p_true"] = xt, pt
    return TrialResult(t=np.asarray(t, float), w_x=np.asarray(w_x, float), w_p=np.asarray(w_p, float),
                       x=x, p=p, u_ff=np.asarray(u_ff, float).copy(), u_r=u_r, u=u, k_switch=k_switch,
                       extras=extras, status=status, message=message, k_end=k_end)


def _kernel_status(code: int, k_end: int, t, N: int, T_a: float, detail: str = "") -> tuple[str, str]:
    """The kernel's status code as the trial's status and message (as the Python loop words them)."""
    from ilc.plant.kernel import NOT_FINITE as K_NOT_FINITE, OK as K_OK, kernel_message

    if code == K_OK:
        return OK, ""
    where = f"sample {k_end} (t = {t[min(k_end, N)]:.4f} s to {t[min(k_end, N)] + T_a:.4f} s)"
    if code != K_NOT_FINITE:  # an FMI call failed (detail: which), or the event handling refused
        return INTEGRATION_FAILED, f"integration failed in {where}: {detail or kernel_message(code)}"
    return NOT_FINITE, f"the state or the outputs became non-finite in {where}"


def _python_loop(plant, controller, t, w_x, w_p, u_ff, eps, force_switch):
    """The reference implementation of the closed loop (the kernel does the same in C)."""
    from ilc.loop.controller import POSITION, PRESSURE

    N = len(u_ff)
    nrec = len(plant.record_names)
    x = np.full(N + 1, np.nan); p = np.full(N + 1, np.nan)
    xt = np.full(N + 1, np.nan); pt = np.full(N + 1, np.nan)
    rec = np.full((N + 1, nrec), np.nan)
    u_r = np.full(N, np.nan); u = np.full(N, np.nan)
    mode, k_switch = POSITION, None
    status, message, k_end = OK, "", N
    for k in range(N + 1):
        y = plant.measure()
        if not np.all(np.isfinite(y)):
            status, k_end = NOT_FINITE, k
            message = f"the state or the outputs became non-finite in sample {k} (t = {t[k]:.4f} s)"
            break
        xt[k], pt[k] = y
        if nrec:
            rec[k] = plant.record()
        if eps is not None:
            y = y + eps[k]
        x[k], p[k] = y
        if k == N:
            break
        if mode == POSITION and (k == force_switch if force_switch is not None else y[1] >= controller.sp):
            mode, k_switch = PRESSURE, k
        u_r[k] = controller.feedback(mode, w_x[k], w_p[k], y[0], y[1])
        u[k] = controller.limit(u_ff[k] + u_r[k])
        try:
            plant.step(u[k])
        except FmuError as exc:
            nonfinite = isinstance(exc, NonFiniteError)
            status, k_end = (NOT_FINITE if nonfinite else INTEGRATION_FAILED), k
            message = (f"the state or the outputs became non-finite in sample {k} "
                       f"(t = {t[k]:.4f} s to {t[k] + plant.T_a:.4f} s)" if nonfinite else
                       f"integration failed in sample {k} (t = {t[k]:.4f} s to {t[k] + plant.T_a:.4f} s): {exc}")
            break
    return x, p, xt, pt, rec, u_r, u, k_switch, k_end, status, message
