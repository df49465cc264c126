r"""Modelica unit strings -> FMI 3.0 unit definitions.

The package's types declare ``unit`` (SI, e.g. ``"Pa"``, ``"m5/(N.s)"``)
and ``displayUnit`` (e.g. ``"bar"``) as Modelica unit strings (Modelica
Language Specification 3.6, section 19.1: ``.`` multiplies, a trailing
integer is an exponent, ``/`` divides once, parentheses group the
denominator).  The FMU declares each unit once in ``<UnitDefinitions>``,
with the exponents of the SI base units and a factor and offset to them,

.. math::

    v_{base} = factor \cdot v_{unit} + offset,

and each display unit with :math:`v_{display} = factor \cdot v_{unit} + offset`
(FMI 3.0, section 2.4.3), so that an importer (and ``ilc validate``) can
check the dimension of a value set on a variable.  pint does the algebra.
"""

from __future__ import annotations

import functools
import math
import re
from xml.etree import ElementTree

from ilc.errors import ModelicaError

#: pint's name of each SI base dimension -> the FMI BaseUnit attribute
_BASE = {"[mass]": "kg", "[length]": "m", "[time]": "s", "[current]": "A",
         "[temperature]": "K", "[substance]": "mol", "[luminosity]": "cd"}
_EXPONENT = re.compile(r"([A-Za-z_]+)(-?\d+)")


@functools.lru_cache(maxsize=1)
def _registry():
    import pint

    return pint.UnitRegistry()


def pint_expression(unit: str) -> str:
    """A Modelica unit string in pint's syntax: ``"m5/(N.s)"`` -> ``"m**5/(N*s)"``."""
    return _EXPONENT.sub(r"\1**\2", unit).replace(".", "*")


def _quantity(unit: str, where: str):
    import pint

    try:
        return _registry().Quantity(1.0, pint_expression(unit))
    # pint raises AssertionError on some malformed strings ("a-"), as well as its own errors
    except (pint.errors.PintError, AssertionError, AttributeError, TypeError, ValueError,
            SyntaxError) as exc:
        raise ModelicaError(f"{where}: unit {unit!r} is not a Modelica unit string the exporter "
                            f"understands ({exc}); write it like \"Pa\", \"m3/s\" or \"N.s/m\"") from exc


def base_unit(unit: str, where: str = "unit") -> tuple[dict[str, int], float]:
    """The SI base-unit exponents of ``unit`` and the factor to them (offset 0)."""
    q = _quantity(unit, where)
    base = q.to_base_units()
    exponents = {}
    for dim, power in q.dimensionality.items():
        if dim not in _BASE or power != int(power):
            raise ModelicaError(f"{where}: unit {unit!r} has the dimension {dim}^{power}, "
                                "which FMI base units cannot express")
        exponents[_BASE[dim]] = int(power)
    return exponents, float(base.magnitude)


def display_factor(unit: str, display: str, where: str = "unit") -> float:
    """The factor from ``unit`` to ``display`` (``"Pa"`` -> ``"bar"``: 1e-5)."""
    q, d = _quantity(unit, where), _quantity(display, where)
    if q.dimensionality != d.dimensionality:
        raise ModelicaError(f"{where}: displayUnit {display!r} is not a {unit!r}: the dimensions "
                            f"differ ({q.dimensionality} against {d.dimensionality})")
    return float(q.to(d.units).magnitude)


def _number(x: float) -> str:
    return repr(float(x)) if not float(x).is_integer() or abs(x) >= 1e16 else str(int(x))


def unit_definitions(units: dict[str, tuple[str, str | None]]) -> ElementTree.Element:
    """``<UnitDefinitions>`` for the ``(unit, displayUnit)`` of each variable, one entry per unit.

    ``units`` maps a variable name to its unit and display unit (None: none).
    """
    displays: dict[str, set[str]] = {}
    for name, (unit, display) in units.items():
        displays.setdefault(unit, set())
        if display and display != unit:
            displays[unit].add(display)
    root = ElementTree.Element("UnitDefinitions")
    for unit in sorted(displays):
        where = f"unit {unit!r}"
        exponents, factor = base_unit(unit, where)
        element = ElementTree.SubElement(root, "Unit", name=unit)
        attrs = {k: str(v) for k, v in exponents.items() if v}
        if not math.isclose(factor, 1.0, rel_tol=0, abs_tol=0):
            attrs["factor"] = _number(factor)
        ElementTree.SubElement(element, "BaseUnit", attrs)
        for display in sorted(displays[unit]):
            ElementTree.SubElement(element, "DisplayUnit", name=display,
                                   factor=_number(display_factor(unit, display, where)))
    return root
