"""Campaign names checked against the FMU's ``modelDescription.xml`` (:func:`validate_campaign`).

The rules are those of :class:`ilc.fmi.FmuDescription`, which the plant
binds with too, so ``ilc validate`` and ``ilc run`` agree.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ilc.errors import FmuError
from ilc.fmi import FmuDescription
from .quantities import ROLE_KINDS
from .schema import RawDrift, RawModel, RawParameterDisturbance, RawPlant
from .sources import KeyPath, _Problems, display_path
from .messages import _valid_fields
from .resolve import _Resolver, _resolve


def validate_campaign(path: str | os.PathLike, check_fmu: bool = True,
                      overrides: dict | None = None) -> list[str]:
    """Every problem of a campaign file, each as ``FILE:LINE: key.path: expected ..., found ...``.

    With ``check_fmu`` the plant's (and the model's) ``modelDescription.xml``
    is read too: the FMU must exist and support model exchange, the role
    ``u`` must be an input, and every role, record and parameter name
    (the mould's and the disturbances' included) must be one of its
    variables.  An empty list means the campaign is good.
    """
    _, resolver = _resolve(path, overrides)
    if check_fmu:
        _check_fmus(resolver)
    return resolver.p.sorted()




def _check_fmus(r: _Resolver) -> None:
    """Check the names against each FMU, for the sections that validated."""
    s = r.sections
    plant = s.get("plant")
    if plant is None:  # check what validated of it
        part = _valid_fields(RawPlant, r.data.get("plant"))
        if "fmu" not in part:
            return
        plant = RawPlant.model_construct(**{k: part.get(k) for k in RawPlant.model_fields})
    mould_params = dict(r.raw_mould.parameters) if r.raw_mould is not None else {}
    disturbed: list[tuple[KeyPath, str]] = []
    for i, d in enumerate(s.get("disturbances", [])):
        if isinstance(d, RawParameterDisturbance):
            disturbed += [(("disturbances", i, "parameters", k), k) for k in d.parameters]
        elif isinstance(d, RawDrift):
            disturbed.append((("disturbances", i, "parameter"), d.parameter))

    def names(sec: dict[str, tuple[Any, KeyPath]]) -> list[tuple[KeyPath, str, str]]:
        roles, roles_at = sec["roles"]
        record, record_at = sec["record"]
        params, params_at = sec["parameters"]
        params = params or {}
        out = [(roles_at + (role,), getattr(roles, role).name, "role " + role)
               for role in ROLE_KINDS if roles is not None]
        out += [(record_at + (i,), v.name, "record") for i, v in enumerate(record or [])]
        out += [(("mould", "parameters", k), k, "parameter") for k in mould_params if k not in params]
        out += [(params_at + (k,), k, "parameter") for k in params]
        return out

    keys = ("fmu", "roles", "record", "parameters")
    plant_sec = {k: (getattr(plant, k), ("plant", k)) for k in keys}
    todo = [(plant_sec, names(plant_sec) + [(at, n, "parameter") for at, n in disturbed])]
    raw_model: RawModel | None = s.get("model")
    if raw_model is not None:
        model_sec = {k: (getattr(raw_model, k), ("model", k)) if getattr(raw_model, k) is not None
                     else plant_sec[k] for k in keys}
        todo.append((model_sec, names(model_sec)))
    descriptions: dict[str, Any] = {}
    for sec, wanted in todo:
        fmu, fmu_at = sec["fmu"]
        path = r.fmu_path(fmu, fmu_at)
        if path not in descriptions:
            descriptions[path] = _read_description(fmu, Path(path), fmu_at, r.p)
        desc = descriptions[path]
        if desc is None:
            continue
        for at, name, what in wanted:
            kind = {"role u": "input", "parameter": "parameter", "record": "record"}.get(what, "output")
            problem = desc.problem(name, kind)
            if problem is not None:
                r.p.add(at, problem)


def _read_description(fmu: str, path: Path, at: KeyPath, problems: _Problems) -> FmuDescription | None:
    if not path.is_file():
        fix = "; run `ilc build-fmu` (or make fmu) first" if fmu == "default" else ""
        what = "the project's FMU" if fmu == "default" else "an FMU"
        problems.add(at, f"expected {what} at {display_path(path)}, found no file{fix}")
        return None
    try:
        desc = FmuDescription(path, require_model_exchange=False)
    except FmuError as exc:
        reason = str(exc).removeprefix(f"{path}: ")
        problems.add(at, f"expected an FMU with a readable modelDescription.xml, found {display_path(path)}: {reason}")
        return None
    if desc.md.modelExchange is None:
        problems.add(at, "expected a model-exchange FMU (the workbench integrates the model itself), "
                         f"found a co-simulation-only FMU {display_path(path)}")
    return desc
