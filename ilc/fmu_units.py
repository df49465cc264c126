"""An FMU variable's unit, from the FMU's full unit definitions, as a conversion to our SI.

FMI declares a unit by name, and (``<UnitDefinitions>``) its ``BaseUnit``:
exponents of kg, m, s, A, K, mol, cd and rad with a ``factor`` and an
``offset``,

.. math::  v_{base} = factor \\cdot v_{FMU} + offset .

**Our SI differs from FMI's in one place: angles.**  The speed command ``u``
and every rotational speed are in revolutions per second (``1/s``), as the
paper's Table 1 implies (K_sy = 4.16 1/(V s) turns volts into revolutions
per second).  FMI's base unit counts radians, so each ``rad`` exponent is
turned into revolutions (1 rad = 1/(2π) rev): a unit ``rev/min`` declared as
``rad/s`` with factor 2π/60 is 1/60 rev/s per rev/min, not 0.10472.  pint
does the arithmetic (:func:`conversion`).

Which unit a variable has, in order: the campaign's (``{name, unit}``),
else the FMU's declaration, else -- for FMUs written by our own exporter,
whose Modelica is typed SI but whose casadi export drops the unit
attributes -- SI (:func:`si_by_rule`), else an error naming the key.  This
module is to be folded into :mod:`ilc.fmi`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pint

from ilc.errors import FmuError

#: the exponents our SI keeps, in FMI's order; rad is turned into revolutions, a count (dimensionless)
BASE = ("kg", "m", "s", "A", "K", "mol", "cd")
_PINT_DIMS = {"[mass]": "kg", "[length]": "m", "[time]": "s", "[current]": "A",
              "[temperature]": "K", "[substance]": "mol", "[luminosity]": "cd"}
_PINT_UNITS = {"kg": "kilogram", "m": "meter", "s": "second", "A": "ampere", "K": "kelvin",
               "mol": "mole", "cd": "candela"}

#: the generationTool prefix of FMUs from :mod:`ilc.export` (see :func:`si_by_rule`)
ILC_EXPORT_TOOL = "ilc.export"

#: expected dimension of each signal role, as exponents over :data:`BASE`
ROLE_DIMENSIONS = {"u": {"s": -1}, "x": {"m": 1}, "p": {"kg": 1, "m": -1, "s": -2}}
ROLE_SI = {"u": "1/s (revolutions per second)", "x": "m", "p": "Pa"}

_UREG = pint.UnitRegistry()


def dimension_text(dims: dict[str, int]) -> str:
    """``{'kg': 1, 'm': -1, 's': -2}`` -> ``'kg m^-1 s^-2'`` (``'1'`` if dimensionless)."""
    parts = [k if e == 1 else f"{k}^{e}" for k in BASE if (e := dims.get(k, 0))]
    return " ".join(parts) or "1"


@dataclass(frozen=True)
class Conversion:
    """A unit as seen from our SI: ``SI = factor * value + offset``."""

    unit: str                        #: the unit's name as declared ("rev/min", "bar"); "" for none
    factor: float = 1.0
    offset: float = 0.0
    dims: tuple[tuple[str, int], ...] = ()   #: non-zero exponents over :data:`BASE`
    source: str = "declared"         #: "declared" | "campaign" | "si-rule"

    @property
    def dimensions(self) -> dict[str, int]:
        return dict(self.dims)

    def to_si(self, value):
        return value * self.factor + self.offset

    def from_si(self, value):
        return (value - self.offset) / self.factor

    def matches(self, dims: dict[str, int]) -> bool:
        return self.dimensions == {k: e for k, e in dims.items() if e}


def _dims_tuple(d: dict[str, int]) -> tuple[tuple[str, int], ...]:
    return tuple((k, int(d[k])) for k in BASE if d.get(k, 0))


def from_base_unit(name: str, base) -> Conversion:
    """The conversion of a ``<Unit>`` with a ``<BaseUnit>`` (fmpy's BaseUnit), by pint.

    Each ``rad`` exponent r contributes (2π)^-r: pint converts the base
    unit with ``radian**r`` into the same unit with ``revolution**r``.
    """
    dims = {k: int(getattr(base, k, 0) or 0) for k in BASE}
    rad = int(getattr(base, "rad", 0) or 0)
    src = " * ".join([f"{_PINT_UNITS[k]}**{e}" for k, e in dims.items() if e] + ([f"radian**{rad}"] if rad else [])) or "dimensionless"
    dst = " * ".join([f"{_PINT_UNITS[k]}**{e}" for k, e in dims.items() if e] + ([f"revolution**{rad}"] if rad else [])) or "dimensionless"
    per = _UREG.Quantity(1.0, src).to(dst).magnitude  # 1 for rad = 0; (2π)^-rad otherwise
    factor = float(base.factor) * per
    offset = float(getattr(base, "offset", 0.0) or 0.0) * per
    return Conversion(name, factor, offset, _dims_tuple(dims))


def from_pint(name: str, unit: str, source: str = "campaign") -> Conversion:
    """The conversion of a unit written as text (``'1/min'``, ``'bar'``, ``'rpm'``), by pint.

    Angles count in revolutions as above (``rpm`` and ``1/min`` are both
    1/60 1/s); offsets (``degC``) are kept.  Raises :class:`ValueError` if
    pint does not know it.
    """
    try:
        q = _UREG.Quantity(1.0, unit)
        zero = _UREG.Quantity(0.0, unit).to_base_units().magnitude
        root = q.to_root_units()
    except Exception as exc:  # pint raises several types for unknown or malformed units
        raise ValueError(f"pint cannot read the unit {unit!r} ({exc})") from None
    rad = root.units._units.get("radian", 0)
    factor = (q.to_base_units().magnitude - zero) / (2 * math.pi) ** rad
    dims = {}
    for d, e in q.dimensionality.items():
        if d not in _PINT_DIMS:
            raise ValueError(f"unit {unit!r} has the dimension {d}, which FMI has no base unit for")
        dims[_PINT_DIMS[d]] = int(e)
    return Conversion(name, float(factor), float(zero) / (2 * math.pi) ** rad, _dims_tuple(dims), source)


def declared_unit(variable) -> str | None:
    """The unit name a variable declares, itself or through its declared type."""
    unit = getattr(variable, "unit", None)
    if not unit and getattr(variable, "declaredType", None) is not None:
        unit = variable.declaredType.unit
    return unit or None


def si_by_rule(md) -> bool:
    """True for FMUs written by :mod:`ilc.export`: a variable without a unit is SI there.

    The one place where a missing unit is not an error: our exporter writes
    typed-SI Modelica (modelica/README.md) through casadi, which drops the
    unit attributes.  Declared units, once the exporter writes them, win.
    """
    return (getattr(md, "generationTool", None) or "").startswith(ILC_EXPORT_TOOL)


def conversion(md, variable) -> Conversion | None:
    """The variable's declared unit as a :class:`Conversion`, or None if it declares none.

    The unit's ``<BaseUnit>`` when the FMU gives one; else its name read by
    pint; a name pint does not know raises :class:`FmuError` with the fix.
    """
    unit = declared_unit(variable)
    if unit is None:
        return None
    for u in getattr(md, "unitDefinitions", None) or []:
        if u.name == unit and u.baseUnit is not None:
            return from_base_unit(unit, u.baseUnit)
    if unit.strip() in ("1", ""):
        return Conversion(unit)
    try:
        return from_pint(unit, unit, source="declared")
    except ValueError as exc:
        raise FmuError(
            f"variable {variable.name!r} declares the unit {unit!r} without a <BaseUnit>, and {exc}; "
            f"give its unit in the campaign: {{name: {variable.name}, unit: <unit>}}") from None


def resolve(md, variable, what: str, campaign_unit: str | None = None,
            expected: dict[str, int] | None = None, how: str = "") -> Conversion:
    """The conversion for ``variable``: the campaign's unit, else the FMU's, else SI by rule, else an error.

    ``what`` names the key for messages (``"plant.roles.x"``); ``expected``
    the dimension it must have; ``how`` the snippet that gives a unit.
    """
    if campaign_unit is not None:
        try:
            conv = from_pint(campaign_unit, campaign_unit)
        except ValueError as exc:
            raise FmuError(f"{what}: {exc}") from None
    else:
        conv = conversion(md, variable)
        if conv is None:
            if not si_by_rule(md):
                fix = how or f"{{name: {variable.name}, unit: <unit>}}"
                raise FmuError(
                    f"{what}: {variable.name!r} declares no unit and the campaign gives none; "
                    f"give it in the campaign, e.g. {fix}")
            conv = Conversion("", 1.0, 0.0, _dims_tuple(expected or {}), "si-rule")
    if expected is not None and conv.source != "si-rule" and not conv.matches(expected):
        raise FmuError(
            f"{what}: {variable.name!r} has the unit {conv.unit!r} ({dimension_text(conv.dimensions)}), "
            f"expected a unit of {dimension_text(expected)}")
    return conv
