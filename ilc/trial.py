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

#: how a trial ended
OK, INTEGRATION_FAILED, NOT_FINITE = "ok", "integration_failed", "not_finite"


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
