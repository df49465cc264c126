"""The switched feedback controller G_r of the paper (Figure 3, section 4).

Before the switch the ram position is controlled, ``u_r = K_px (w_x - x)``;
from the first sample at which the measured pressure reaches ``sp`` on, the
hydraulic pressure is, ``u_r = K_pp (w_p - p)``, latched for the rest of the
cycle.  The applied input is ``u = u_ff + u_r`` limited to the inverter's
command range.  All values SI: gains in (1/s)/m and (1/s)/Pa, speeds in 1/s.
"""

from __future__ import annotations

from dataclasses import dataclass

POSITION, PRESSURE = 0, 1


@dataclass(frozen=True)
class SwitchedController:
    """P position control, switching (latched) to P pressure control at ``p >= sp``."""

    K_px: float   #: (1/s)/m, position gain (paper: 90 (1/min)/mm)
    K_pp: float   #: (1/s)/Pa, pressure gain (paper: 10 (1/min)/bar)
    sp: float     #: Pa, switching pressure (paper: 77 bar)
    u_min: float  #: 1/s, lower limit of the applied input
    u_max: float  #: 1/s, upper limit of the applied input

    def __post_init__(self):
        if not self.u_min < self.u_max:
            raise ValueError(f"controller: u_min ({self.u_min}) must be below u_max ({self.u_max})")

    def feedback(self, mode: int, w_x: float, w_p: float, x: float, p: float) -> float:
        """``u_r`` in the given mode."""
        if mode == POSITION:
            return self.K_px * (w_x - x)
        return self.K_pp * (w_p - p)

    def limit(self, u: float) -> float:
        return min(max(u, self.u_min), self.u_max)

    def gain_row(self, mode: int) -> tuple[float, float]:
        """d u_r / d(x, p) in ``mode``: the feedback seen by the linearisation."""
        return (-self.K_px, 0.0) if mode == POSITION else (0.0, -self.K_pp)
