"""Settings and parameters of a run for a report: every SI value back in engineering units, with its unit.

The resolved campaign (``campaign.yaml`` of a run) is SI and bare.  The
unit of a setting is the kind its campaign key is declared with
(:mod:`ilc.campaign.schema`: ``controller.u_min`` is a rotational speed,
``ilc.transition`` a time), shown in the unit the campaign files use
(:data:`SHOWN`); an FMU parameter is shown in the unit the FMU declares
for it, scaled to a readable prefix (``1.5 GPa``).
"""

from __future__ import annotations

import math
import types
from typing import Any, Union, get_args, get_origin

from pydantic import BaseModel

#: kind -> (unit shown, factor SI -> shown); times below 1 s are shown in ms
SHOWN = {
    "time": ("s", 1.0),
    "length": ("mm", 1e3),
    "pressure": ("bar", 1e-5),
    "velocity": ("mm/s", 1e3),
    "speed": ("1/min", 60.0),
    "gain_x": ("1/min/mm", 60.0 / 1e3),
    "gain_p": ("1/min/bar", 60.0 * 1e5),
    "fraction": ("%", 100.0),
    "speed_rate": ("1/min/ms", 60.0 / 1e3),
}
#: what a bare number of a campaign is: dimensionless, or in the paper's scaling (the ILC weights)
BARE = "1"


def _num(v: float) -> str:
    return f"{v:.4g}"


def show(value: Any, kind: str | None) -> tuple[str, str]:
    """``value`` (SI) of ``kind`` as (number, unit): ``("-2496", "1/min")``, ``("20", "ms")``; the unit
    of a bare number is ``"1"``, of a whole number, a word or a flag ``""``."""
    if isinstance(value, bool) or value is None:
        return ("-" if value is None else ("yes" if value else "no")), ""
    if isinstance(value, (list, tuple)):
        shown = [show(v, kind) for v in value]
        return "[" + ", ".join(v for v, _ in shown) + "]", (shown[0][1] if shown else "")
    if not isinstance(value, (int, float)):
        return str(value), ""
    if kind is None:
        return (str(value), "") if isinstance(value, int) else (_num(value), BARE)
    unit, factor = SHOWN[kind]
    if kind == "time" and 0 < abs(value) < 1:
        unit, factor = "ms", 1e3
    return _num(value * factor), unit


def _kind_of(annotation: Any):
    """(quantity kind or None, nested raw model or None) of a raw field's annotation."""
    from ilc.campaign.resolve import _quantity_kind

    q = _quantity_kind(annotation)
    if q is not None:
        return q.kind, None
    args = get_args(annotation) if get_origin(annotation) in (Union, types.UnionType) else (annotation,)
    for a in args:
        if isinstance(a, type) and issubclass(a, BaseModel):
            return None, a
    return None, None


def setting_rows(section: str, raw_model: type[BaseModel], resolved: dict | None) -> list[tuple[str, str, str]]:
    """``(campaign key, value, unit)`` of every setting of a resolved ``section``."""
    from typing import Annotated

    rows: list[tuple[str, str, str]] = []
    if not isinstance(resolved, dict):
        return rows
    # a key this version's schema does not know (a run of another version): shown as stored, in SI
    rows += [(f"{section}.{k}", _num(v) if isinstance(v, float) else str(v), "SI")
             for k, v in resolved.items() if k not in raw_model.model_fields]
    for name, field in raw_model.model_fields.items():
        if name not in resolved:
            continue
        ann = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
        kind, nested = _kind_of(ann)
        value = resolved[name]
        key = f"{section}.{name}"
        if nested is not None and isinstance(value, dict):
            rows += setting_rows(key, nested, value)
        elif isinstance(value, dict):
            rows += [(f"{key}.{k}", *show(v, kind)) for k, v in value.items()]
        else:
            rows.append((key, *show(value, kind)))
    return rows


def parameter_text(value: float, fmu: str | None, name: str, descriptions: dict) -> tuple[str, str, str]:
    """(value, the FMU's unit for it, the FMU's description) of an FMU parameter given in SI."""
    desc = descriptions.get(fmu)
    if desc is None and fmu is not None:
        try:
            from ilc.plant.description import FmuDescription

            desc = FmuDescription(fmu, require_model_exchange=False)
        except Exception:      # the FMU moved or is unreadable: the value is still worth showing
            desc = False
        descriptions[fmu] = desc
    try:
        _, conv, _ = desc.parameter(name)
        about = getattr(desc.variables.get(name), "description", "") or ""
    except Exception:
        return _num(value), "SI", ""
    shown, unit = conv.from_si(value), conv.unit
    if not unit:
        return _num(shown), BARE, about
    try:
        from ilc.units import registry

        q = registry().Quantity(shown, unit.replace("^", "**")).to_compact()
        return _num(q.magnitude), f"{q.units:~P}" or BARE, about
    except Exception:
        return _num(shown), unit, about
