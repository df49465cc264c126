"""Nothing unsafe reaches the drive: every feedforward is checked before it is written.

:func:`check_feedforward` refuses (:class:`UnsafeFeedforward`, naming the
limit, the sample and the value) a feedforward that

* is not finite, or has another length than the cycle's N samples;
* leaves the inverter's command range ``controller.u_min .. u_max``;
* changes faster than ``safety.du_max`` (else ``ilc.constraints.du_max``);
* makes the *model* predict a hydraulic pressure above ``safety.p_max``
  (else ``ilc.constraints.p_max``): the model FMU runs the cycle with the
  feedforward and the campaign's controller in the loop, and its peak is
  compared.

The model's prediction is what the learning trusts too; it is no guarantee
of the machine's peak, which is why the limit should sit below what the
machine can take and the machine's own pressure relief stays in place.
"""

from __future__ import annotations

import numpy as np

from ilc.campaign import Campaign
from ilc.errors import MachineError
from ilc.loop.controller import SwitchedController
from ilc.loop.reference import Reference
from ilc.loop.trial import run_trial

#: slack on the input limits: a feedforward projected onto them may sit one rounding beyond
_LIMIT_SLACK = 1e-9


class UnsafeFeedforward(MachineError):
    """A feedforward that must not be written to the machine."""


def limits(campaign: Campaign) -> tuple[float | None, float | None]:
    """``(p_max, du_max)`` in SI: the machine's own safety keys, else the learning's constraints."""
    safety = campaign.plant.safety
    cons = campaign.ilc.constraints
    p_max = safety.p_max if safety.p_max is not None else (cons.p_max if cons else None)
    du_max = safety.du_max if safety.du_max is not None else (cons.du_max if cons else None)
    return p_max, du_max


def check_feedforward(u_ff: np.ndarray, j: int, campaign: Campaign, ref: Reference,
                      controller: SwitchedController, model, parameters=None) -> float | None:
    """Check the feedforward of cycle ``j``; return the model's predicted peak pressure (Pa), if checked.

    ``parameters``: the model's parameters (SI) the prediction runs with: the learner's, fitted to the
    machine's cycle 1 with ``model.fit`` (:attr:`ilc.learning.policy.Learner.model_parameters`); None: the
    campaign's ``model.parameters``."""
    u = np.asarray(u_ff, float)
    to_rpm = 60.0
    where = f"cycle {j}: the feedforward is not written"
    if u.shape != (ref.N,):
        raise UnsafeFeedforward(f"{where}: expected {ref.N} samples, found {u.shape}")
    bad = np.flatnonzero(~np.isfinite(u))
    if bad.size:
        raise UnsafeFeedforward(f"{where}: sample {int(bad[0])} is {u[bad[0]]}")
    c = campaign.controller
    span = _LIMIT_SLACK * max(abs(c.u_min), abs(c.u_max))
    for k, bound, name, op in ((int(np.argmin(u)), c.u_min, "u_min", np.less),
                               (int(np.argmax(u)), c.u_max, "u_max", np.greater)):
        if op(u[k], bound - span if name == "u_min" else bound + span):
            raise UnsafeFeedforward(f"{where}: {u[k] * to_rpm:.6g} 1/min at sample {k} is beyond controller.{name} "
                                    f"= {bound * to_rpm:g} 1/min")
    p_max, du_max = limits(campaign)
    if du_max is not None and u.size > 1:
        rate = np.abs(np.diff(u)) / ref.T_a
        k = int(np.argmax(rate))
        if rate[k] > du_max * (1 + 1e-9):
            raise UnsafeFeedforward(f"{where}: it changes by {rate[k] * to_rpm / 1e3:.4g} 1/min/ms at sample {k + 1}, "
                                    f"faster than du_max = {du_max * to_rpm / 1e3:g} 1/min/ms")
    if p_max is None:
        return None
    trial = run_trial(model, controller, ref.t, ref.w_x, ref.w_p, u,
                      parameters=campaign.model.parameters if parameters is None else parameters)
    if not trial.ok:
        raise UnsafeFeedforward(f"{where}: the model cannot predict its pressure ({trial.message})")
    k = int(np.argmax(trial.p))
    if trial.p[k] > p_max:
        raise UnsafeFeedforward(f"{where}: the model predicts {trial.p[k] / 1e5:.4g} bar at t = {ref.t[k]:.4g} s, "
                                f"above p_max = {p_max / 1e5:g} bar (plant.safety.p_max or ilc.constraints.p_max)")
    return float(trial.p[k])
