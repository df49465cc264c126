"""What accuracy the campaign's integrator gives (:func:`integrator_accuracy`), said once per run.

The same FMU integrated with ``rk4`` and with ``cvode`` can differ by percent
in the costs after many cycles: learning drives the error down towards the
integrator's own error, and each integrator learns its own.  So a run measures
it: cycle 1's trial (the same feedforward, parameters and noise) is integrated
a second time with a tighter integrator -- ``rk4`` with twice the substeps
(half the step; RK4's error falls 16x, so the difference is the error of the
coarser one to 7 %), ``cvode`` with a hundredth of the tolerance -- and the
two are compared:

* ``dx_max_mm``, ``dp_max_bar``: the largest difference of the outputs x and p
  (the integration error of the campaign's integrator on this trial);
* ``J_ex_rel``, ``J_ep_rel``: the relative difference of cycle 1's costs.

The run keeps them in ``integrator.json``; ``ilc run`` prints them, and a
warning when the output error is above :data:`SHARE` of the tolerance the
campaign aims for (``expect.within``, else 0.1 mm and 1 bar): learning can
then not get the error below what the integrator itself gets wrong.

A co-simulation FMU integrates with its own solver, which the workbench
cannot tighten: it is reported as not checked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM
from ilc.units import TO_ENG

#: the integration error allowed, as a share of the tracking tolerance the campaign aims for
SHARE = 0.1
#: the file in the run directory
ACCURACY_FILE = "integrator.json"


def tighter(integrator) -> dict[str, Any]:
    """The fields of a tighter integrator of the same method (module docstring)."""
    if integrator.method == "rk4":
        return {"substeps": 2 * integrator.substeps}
    return {"rtol": max(integrator.rtol / 100.0, 1e-13)}


def describe(integrator) -> str:
    return (f"rk4 with {integrator.substeps} substeps" if integrator.method == "rk4"
            else f"cvode with rtol {integrator.rtol:g}")


def tolerances(campaign) -> tuple[float, float]:
    """The tracking tolerances (mm, bar) the campaign aims for."""
    within = getattr(campaign.expect, "within", None) if campaign.expect is not None else None
    if within is not None:
        return within.x * TO_ENG["x"], within.p * TO_ENG["p"]
    return E_X_TOL_MM, E_P_TOL_BAR


def compare(campaign, trial, fine, metrics, fine_metrics) -> dict[str, Any]:
    """The accuracy record of ``trial`` against ``fine`` (the same trial, integrated more tightly)."""
    spec = campaign.plant.integrator
    n = min(trial.k_end, fine.k_end) + 1
    dx = float(np.max(np.abs(trial.x[:n] - fine.x[:n]))) * TO_ENG["x"]
    dp = float(np.max(np.abs(trial.p[:n] - fine.p[:n]))) * TO_ENG["p"]

    def rel(a: float, b: float) -> float:
        return abs(a - b) / abs(b) if b else (0.0 if a == b else float("inf"))

    tol_x, tol_p = tolerances(campaign)
    record = {
        "checked": True, "integrator": describe(spec),
        "against": describe(spec.model_copy(update=tighter(spec))),
        "dx_max_mm": dx, "dp_max_bar": dp,
        "J_ex_rel": rel(metrics.J_ex, fine_metrics.J_ex), "J_ep_rel": rel(metrics.J_ep, fine_metrics.J_ep),
        "tolerance_mm": tol_x, "tolerance_bar": tol_p, "share": SHARE, "warning": "",
    }
    if dx > SHARE * tol_x or dp > SHARE * tol_p:
        record["warning"] = (
            f"plant.integrator: {describe(spec)} is off by up to {dx:.3g} mm and {dp:.3g} bar on cycle 1 "
            f"(against {record['against']}), more than {SHARE:g} of the tolerance the campaign aims for "
            f"({tol_x:g} mm, {tol_p:g} bar): learning cannot get below the integrator's own error; "
            + ("raise plant.integrator.substeps" if spec.method == "rk4" else "lower plant.integrator.rtol"))
    return record


def line(record: dict[str, Any]) -> str:
    """One line for the end of a run."""
    if not record.get("checked"):
        return f"integrator: {record.get('why', 'not checked')}"
    return (f"integrator: {record['integrator']} against {record['against']} on cycle 1: "
            f"max |dx| {record['dx_max_mm']:.2g} mm, max |dp| {record['dp_max_bar']:.2g} bar, "
            f"J_ex {100 * record['J_ex_rel']:.2g} %, J_ep {100 * record['J_ep_rel']:.2g} %")


def measure(campaign, ref, ctl, trial, metrics, weights, cosimulation: bool | None = None) -> dict[str, Any]:
    """Cycle 1's ``trial`` integrated again with :func:`tighter` and compared (:func:`compare`).

    ``cosimulation``: whether the plant is a co-simulation FMU, as the open plant says (None: read
    from the FMU's description).
    """
    from ilc.errors import FmuError, TrialError
    from ilc.learning.metrics import cycle_metrics
    from ilc.loop.trial import run_trial
    from ilc.plant.description import FmuDescription
    from ilc.runs.runner import noise_for, open_plant, plant_parameters

    spec = campaign.plant
    if getattr(spec, "fmu", None) is None:
        return {"checked": False, "why": "not checked: the plant is a machine, not a simulation"}
    cosim = cosimulation
    if cosim is None:
        try:
            cosim = FmuDescription(spec.fmu, require_model_exchange=False).cosimulation_only
        except FmuError:
            cosim = False
    if cosim:
        return {"checked": False, "why": "not checked: a co-simulation FMU integrates with its own solver"}
    fine_spec = spec.model_copy(update={"integrator": spec.integrator.model_copy(update=tighter(spec.integrator))})
    plant = open_plant(fine_spec, ref.T_a)
    try:
        fine = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, trial.u_ff, parameters=plant_parameters(campaign, 1),
                         noise=noise_for(campaign, 1), cycle=1)
    except (FmuError, TrialError) as exc:
        return {"checked": False, "why": f"not checked: the tighter integration failed ({exc})"}
    finally:
        plant.close()
    if not fine.ok:
        return {"checked": False, "why": f"not checked: the tighter integration failed ({fine.message})"}
    return compare(campaign, trial, fine, metrics, cycle_metrics(fine, weights))
