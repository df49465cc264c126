"""Opening a plant: the one place that picks the kind and reads the FMU's description once.

* :func:`open_fmu` -- an FMU by path and role mapping: a
  :class:`~ilc.plant.model_exchange.ModelExchangePlant` if it offers model
  exchange, a :class:`~ilc.plant.co_simulation.CoSimPlant` if it offers
  co-simulation only, either inside an :class:`~ilc.plant.isolated.IsolatedPlant`
  worker with ``isolate``;
* :func:`open_plant` -- the plant of a resolved campaign's ``plant:`` or
  ``model:`` section (:class:`ilc.campaign.PlantSpec`, read here by its fields
  only: the campaign layer sits above this one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Protocol

from ilc.plant.description import FmuDescription, VarSpec
from ilc.plant.protocol import Integrator, Plant


class _Spec(Protocol):
    """The fields of :class:`ilc.campaign.PlantSpec` that :func:`open_plant` reads."""

    fmu: str
    roles: object          # .u, .x, .p: VarSpec
    record: tuple[VarSpec, ...]
    parameter_map: Mapping[str, VarSpec]
    integrator: object     # .method, .substeps, .rtol
    isolate: bool
    timeout: float


def fmu_kind(description: FmuDescription) -> type:
    """The plant class that steps ``description``'s FMU (model exchange wherever it is offered)."""
    if description.cosimulation_only:
        from ilc.plant.co_simulation import CoSimPlant

        return CoSimPlant
    from ilc.plant.model_exchange import ModelExchangePlant

    return ModelExchangePlant


def open_fmu(fmu_path: Path | str, roles: Mapping[str, VarSpec], T_a: float,
             record: Mapping[str, VarSpec] | None = None, integrator: Integrator = Integrator(),
             compiled: bool | None = None, parameter_map: Mapping[str, VarSpec] | None = None,
             isolate: bool = False, timeout: float | None = None) -> Plant:
    """The plant of the FMU at ``fmu_path``, its kind picked from its description (read once).

    ``isolate``: in a worker process (:class:`~ilc.plant.isolated.IsolatedPlant`,
    ``timeout`` seconds per call), which opens it there with this function.
    """
    kwargs = dict(record=record, integrator=integrator, compiled=compiled, parameter_map=parameter_map)
    if isolate:
        from ilc.plant.isolated import IsolatedPlant

        return IsolatedPlant(fmu_path, roles, T_a, timeout=timeout, **kwargs)
    description = FmuDescription(fmu_path, require_model_exchange=False)
    return fmu_kind(description)(fmu_path, roles, T_a, description=description, **kwargs)


def open_plant(spec: _Spec, T_a: float) -> Plant:
    """The plant of a campaign's ``plant:`` or ``model:`` section (in a worker if ``spec.isolate``)."""
    roles = {r: getattr(spec.roles, r) for r in ("u", "x", "p")}
    record = {v.name: v for v in spec.record}
    integ = Integrator(spec.integrator.method, spec.integrator.substeps, spec.integrator.rtol)
    return open_fmu(spec.fmu, roles, T_a, record=record, integrator=integ,
                    parameter_map=dict(spec.parameter_map), isolate=spec.isolate,
                    timeout=spec.timeout if spec.isolate else None)
