"""Quantities in campaign files: one pint registry, the kinds a key expects, SI conversion.

A bare number where a dimensioned quantity is expected is an error, because
its scale is unknown.  Angles are refused for rotational speeds: pint counts
rpm and rev in radians, our speeds are revolutions per second.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from typing import Annotated, Any, Union

import yaml
from pydantic import BeforeValidator
from pydantic_core import PydanticCustomError

from ilc.units import pint_module, registry, si_conversion

pint = pint_module()    # without its dask support (ilc.units.pint_module)

#: the one unit registry of the workbench; never mutated after creation
UREG = registry()


@dataclass(frozen=True)
class Kind:
    """A physical kind of quantity a key expects."""

    noun: str        #: for messages: "expected a time"
    dim: str | None  #: pint dimensionality, None = dimensionless
    si: str          #: the SI unit the resolved campaign uses
    example: str     #: an example written with a unit


KINDS: dict[str, Kind] = {
    "time": Kind("a time", "[time]", "s", "1 ms"),
    "length": Kind("a length", "[length]", "m", "10 mm"),
    "pressure": Kind("a pressure", "[pressure]", "Pa", "77 bar"),
    "velocity": Kind("a velocity", "[length]/[time]", "m/s", "55 mm/s"),
    "speed": Kind("a rotational speed", "1/[time]", "1/s", "2496 1/min"),
    "gain_x": Kind("a gain in speed per length", "1/[time]/[length]", "(1/s)/m", "90 1/min/mm"),
    "gain_p": Kind("a gain in speed per pressure", "1/[time]/[pressure]", "(1/s)/Pa", "10 1/min/bar"),
    "fraction": Kind("a dimensionless number", None, "1", "0.2 %"),
    "speed_rate": Kind("a rate of change of a rotational speed", "1/[time]**2", "1/s^2", "50 1/min/ms"),
}

#: the kind of each signal role
ROLE_KINDS = {"u": "speed", "x": "length", "p": "pressure"}

_STARTS_WITH_NUMBER = re.compile(r"^\s*[-+]?(\d|\.\d|inf\b|nan\b)", re.IGNORECASE)


class QuantityProblem(ValueError):
    """A quantity could not be read; the message is 'expected ..., found ...'."""


def show_quantity(value: Any) -> str:
    """A value as the user wrote it, short: strings unquoted, YAML spelling otherwise."""
    if isinstance(value, str):
        return value if value.strip() else repr(value)
    try:
        text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    except yaml.YAMLError:
        text = repr(value)
    if text.endswith("\n..."):
        text = text[:-4]
    text = text.removesuffix("...").strip()
    return text if len(text) <= 80 else text[:77] + "..."


def quantity_to_si(value: Any, kind: str | None) -> float:
    """Read a quantity (``'77 bar'``, or a bare number where dimensionless) as an SI float.

    ``kind`` is a key of :data:`KINDS`, or None for any dimension (FMU
    parameters), converted to pint's SI base units.  Raises
    :class:`QuantityProblem`.
    """
    if isinstance(value, str):   # pint's parser is most of a campaign's load time; a sweep reads one text often
        return _text_to_si(value, kind)
    return _quantity_to_si(value, kind)


@functools.lru_cache(maxsize=4096)
def _text_to_si(value: str, kind: str | None) -> float:
    return _quantity_to_si(value, kind)


def _quantity_to_si(value: Any, kind: str | None) -> float:
    k = KINDS[kind] if kind else None
    noun = k.noun if k else "a quantity"
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise QuantityProblem(f"expected {noun}, found {show_quantity(value)}")
    if isinstance(value, (int, float)):
        if k is None or k.dim is None:
            return float(value)
        raise QuantityProblem(
            f"expected {noun} with a unit (e.g. {k.example}), found the bare number {show_quantity(value)}")
    if not _STARTS_WITH_NUMBER.match(value):
        raise QuantityProblem(f"expected {noun} as a number with a unit, found {show_quantity(value)}")
    try:
        q = UREG.Quantity(value)
    except Exception as exc:  # pint raises several types (and AssertionError on bad syntax)
        raise QuantityProblem(f"expected {noun}, found {show_quantity(value)} ({_pint_reason(exc)})") from None
    if not isinstance(q, pint.Quantity):  # a plain number came back
        q = UREG.Quantity(float(q))
    if k is not None and k.dim is not None and q.dimensionless:
        raise QuantityProblem(
            f"expected {noun} with a unit (e.g. {k.example}), found the bare number {show_quantity(value)}")
    if k is not None and not (q.dimensionless if k.dim is None else q.check(k.dim)):
        raise QuantityProblem(f"expected {noun}, found {show_quantity(value)}")
    try:
        factor, offset = si_conversion(q.units)
    except Exception as exc:
        raise QuantityProblem(f"expected {noun}, found {show_quantity(value)} ({_pint_reason(exc)})") from None
    if offset != 0.0:
        raise QuantityProblem(f"expected {noun}, found {show_quantity(value)} (units with an offset are not supported)")
    return float(q.magnitude) * factor


def unit_scale(unit: Any, kind: str | None) -> float:
    """The factor that turns a value in ``unit`` into SI (``1/min`` and ``rpm`` → 1/60: angles count
    in revolutions, :func:`ilc.units.si_conversion`, as in FMU unit definitions)."""
    k = KINDS[kind] if kind else None
    noun = f"a unit of {k.noun}" if k else "a unit"
    if not isinstance(unit, str) or not unit.strip():
        raise QuantityProblem(f"expected {noun}, found {show_quantity(unit)}")
    try:
        q = UREG.Quantity(1.0, unit)
    except Exception as exc:
        raise QuantityProblem(f"expected {noun}, found {show_quantity(unit)} ({_pint_reason(exc)})") from None
    if k is not None and not (q.dimensionless if k.dim is None else q.check(k.dim)):
        raise QuantityProblem(f"expected {noun}, found {show_quantity(unit)}")
    factor, offset = si_conversion(unit)
    if offset != 0.0:
        raise QuantityProblem(f"expected {noun}, found {show_quantity(unit)} (units with an offset are not supported)")
    return factor


def _pint_reason(exc: Exception) -> str:
    if isinstance(exc, pint.UndefinedUnitError):
        return f"unknown unit {', '.join(map(repr, exc.unit_names))}" if exc.unit_names else "unknown unit"
    text = str(exc).strip()
    return text or "not a quantity pint can read"


def _custom(msg: str) -> PydanticCustomError:
    # the message goes in through the context so that braces in user input are harmless
    return PydanticCustomError("campaign", "{msg}", {"msg": msg})


@dataclass(frozen=True)
class _Q:
    """Marks a raw field as a quantity of a kind (read by :func:`describe_schema`)."""

    kind: str | None
    bound: str = ""


def _quantity(kind: str | None, bound: str = ""):
    """A raw quantity field: kept as written, checked for dimension and sign."""

    def check(value: Any) -> Any:
        try:
            si = quantity_to_si(value, kind)
        except QuantityProblem as exc:
            raise _custom(str(exc)) from None
        noun = KINDS[kind].noun if kind else "a quantity"
        if bound == ">0" and not si > 0:
            raise _custom(f"expected {noun} > 0, found {show_quantity(value)}")
        if bound == ">=0" and not si >= 0:
            raise _custom(f"expected {noun} >= 0, found {show_quantity(value)}")
        if not math.isfinite(si):
            raise _custom(f"expected a finite {noun[2:] if noun.startswith('a ') else noun}, found {show_quantity(value)}")
        return value

    return Annotated[Union[str, float], BeforeValidator(check), _Q(kind, bound)]


Time = _quantity("time")
PositiveTime = _quantity("time", ">0")
NonNegativeTime = _quantity("time", ">=0")
Length = _quantity("length")
NonNegativeLength = _quantity("length", ">=0")
Pressure = _quantity("pressure")
PositivePressure = _quantity("pressure", ">0")
NonNegativePressure = _quantity("pressure", ">=0")
Velocity = _quantity("velocity")
Speed = _quantity("speed")
GainX = _quantity("gain_x", ">0")
GainP = _quantity("gain_p", ">0")
Fraction = _quantity("fraction")
PositiveSpeedRate = _quantity("speed_rate", ">0")
ParameterValue = _quantity(None)

_NAME = re.compile(r"^[a-z0-9_-]+$")


def _check_name(value: Any) -> Any:
    if not isinstance(value, str) or not _NAME.match(value):
        raise _custom(f"expected a name of lower-case letters, digits, '_' or '-', found {show_quantity(value)}")
    return value


Name = Annotated[str, BeforeValidator(_check_name)]


def _check_cycle(value: Any) -> Any:
    if isinstance(value, int) and not isinstance(value, bool):
        if value >= 1:
            return value
    elif isinstance(value, str):
        m = re.match(r"^\s*(\d+)\s*-\s*(\d+)\s*$", value)
        if m and 1 <= int(m.group(1)) <= int(m.group(2)):
            return value
    raise _custom(f"expected a cycle number >= 1 or a range 'a-b' with a <= b, found {show_quantity(value)}")


CycleItem = Annotated[Union[int, str], BeforeValidator(_check_cycle)]


def expand_cycles(items: list[int | str]) -> tuple[int, ...]:
    """``[45, '50-52']`` → ``(45, 50, 51, 52)``, sorted, without repeats."""
    out: set[int] = set()
    for item in items:
        if isinstance(item, int):
            out.add(item)
        else:
            a, b = (int(s) for s in item.split("-"))
            out.update(range(a, b + 1))
    return tuple(sorted(out))


def _check_cost(value: Any) -> Any:
    if value == "auto":
        return value
    try:
        si = quantity_to_si(value, "time")
    except QuantityProblem as exc:
        raise _custom(f"expected 'auto' or a time, found {show_quantity(value)}"
                      + (f" ({exc})" if "bare" in str(exc) else "")) from None
    if si < 0:
        raise _custom(f"expected 'auto' or a time >= 0, found {show_quantity(value)}")
    return value


def _shorthand(value: Any) -> Any:
    """``x`` is short for ``{name: x}`` (a variable in SI units)."""
    return {"name": value} if isinstance(value, str) else value
