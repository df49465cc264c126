"""Campaign files: the YAML that sets up one learning campaign, and its resolved SI form.

Two layers, as in the rest of the workbench:

* the **raw schema** (:class:`RawCampaign` and its parts) is what a campaign
  file may say: quantities are strings with units (``77 bar``, ``55 mm/s``),
  every mapping is strict (unknown keys are refused) and every key has a
  default except ``name`` and ``trajectories``;
* the **resolved** :class:`Campaign` is what the rest of the workbench reads:
  frozen, every quantity a float in SI (m, Pa, s, 1/s for rotational speeds,
  (1/s)/m and (1/s)/Pa for the controller gains), ``extends`` chains merged,
  the mould's parameters merged into the plant's and the model's, FMU and CSV
  paths absolute and CSV references read into arrays.  A campaign run is a
  pure function of its resolved campaign: ``Campaign.model_dump(mode="json")``
  round-trips through ``Campaign.model_validate`` (a run directory stores it
  to resume; a Dask worker receives it).

Units are converted once, here, with one pint registry (:data:`UREG`).  A
bare number where a dimensioned quantity is expected is an error, because
its scale is unknown.  The ILC weights ``q_x``, ``q_p``, ``q_u`` are the
exception: they are bare numbers by definition, meant for errors in mm and
bar and a feedforward in 1/min (the paper's scaling, see :mod:`ilc.units`).

Every problem is reported at once, as ``FILE:LINE: key.path: expected ...,
found ...``.  Line numbers come from PyYAML's composed node tree: each file
is composed once, every key path is mapped to the line of its key, and when
files are merged (``extends``, overrides) each path keeps the line of the
file that defined its value.  :func:`load_campaign` raises
:class:`~ilc.errors.CampaignError` with the list; :func:`validate_campaign`
returns it and can also check the names against the FMU's
``modelDescription.xml``.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import pint
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
)
from pydantic_core import PydanticCustomError

from .errors import CampaignError
from .fmi import closest_names

#: repository root (the parent of the ``ilc`` package)
ROOT = Path(__file__).resolve().parents[1]
#: the FMU that ``plant.fmu: default`` means, and the Modelica it is built from
DEFAULT_FMU = ROOT / "fmus" / "InjectionUnit.fmu"
DEFAULT_PACKAGE = ROOT / "modelica" / "InjectionMoulding"
DEFAULT_MODEL = "InjectionMoulding.InjectionUnit"
#: where a mould name is looked up when there is no ``moulds/`` folder beside the campaign file
PROJECT_MOULDS = ROOT / "campaigns" / "moulds"

#: the one unit registry of the workbench; never mutated after creation
UREG = pint.UnitRegistry()

__all__ = [
    "load_campaign", "validate_campaign", "describe_schema",
    "Campaign", "PlantSpec", "Roles", "FmuVariable", "Integrator", "Mould", "Trajectories",
    "Piecewise", "Segment", "Staircase", "Step", "Table", "Switch", "Controller", "IlcSettings",
    "Linearisation", "ParameterDisturbance", "NoiseDisturbance", "DriftDisturbance",
    "RawCampaign", "quantity_to_si", "unit_scale", "DEFAULT_FMU", "UREG",
]


# ---------------------------------------------------------------------------
# quantities
# ---------------------------------------------------------------------------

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
}

#: the kind of each signal role
ROLE_KINDS = {"u": "speed", "x": "length", "p": "pressure"}

_STARTS_WITH_NUMBER = re.compile(r"^\s*[-+]?(\d|\.\d|inf\b|nan\b)", re.IGNORECASE)
_ANGLE_HINT = ("pint counts rpm, rev and rad in radians; write rotational speeds in 1/min "
               "(revolutions per minute) or 1/s")


class QuantityProblem(ValueError):
    """A quantity could not be read; the message is 'expected ..., found ...'."""


def _show(value: Any) -> str:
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


def _is_angular(q: pint.Quantity) -> bool:
    return "radian" in q.to_root_units()._units


def quantity_to_si(value: Any, kind: str | None) -> float:
    """Read a quantity (``'77 bar'``, or a bare number where dimensionless) as an SI float.

    ``kind`` is a key of :data:`KINDS`, or None for any dimension (FMU
    parameters), converted to pint's SI base units.  Raises
    :class:`QuantityProblem`.
    """
    k = KINDS[kind] if kind else None
    noun = k.noun if k else "a quantity"
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise QuantityProblem(f"expected {noun}, found {_show(value)}")
    if isinstance(value, (int, float)):
        if k is None or k.dim is None:
            return float(value)
        raise QuantityProblem(
            f"expected {noun} with a unit (e.g. {k.example}), found the bare number {_show(value)}")
    if not _STARTS_WITH_NUMBER.match(value):
        raise QuantityProblem(f"expected {noun} as a number with a unit, found {_show(value)}")
    try:
        q = UREG.Quantity(value)
    except Exception as exc:  # pint raises several types (and AssertionError on bad syntax)
        raise QuantityProblem(f"expected {noun}, found {_show(value)} ({_pint_reason(exc)})") from None
    if not isinstance(q, pint.Quantity):  # a plain number came back
        q = UREG.Quantity(float(q))
    if _is_angular(q):
        raise QuantityProblem(f"expected {noun}, found {_show(value)} ({_ANGLE_HINT})")
    if k is not None and k.dim is not None and q.dimensionless:
        raise QuantityProblem(
            f"expected {noun} with a unit (e.g. {k.example}), found the bare number {_show(value)}")
    if k is not None and not (q.dimensionless if k.dim is None else q.check(k.dim)):
        raise QuantityProblem(f"expected {noun}, found {_show(value)}")
    try:
        base = q.to_base_units()
    except Exception as exc:
        raise QuantityProblem(f"expected {noun}, found {_show(value)} ({_pint_reason(exc)})") from None
    zero = UREG.Quantity(0.0, q.units).to_base_units().magnitude
    if zero != 0.0:
        raise QuantityProblem(f"expected {noun}, found {_show(value)} (units with an offset are not supported)")
    return float(base.magnitude)


def unit_scale(unit: Any, kind: str | None) -> float:
    """The factor that turns a value in ``unit`` into SI (``1/min`` → 1/60)."""
    k = KINDS[kind] if kind else None
    noun = f"a unit of {k.noun}" if k else "a unit"
    if not isinstance(unit, str) or not unit.strip():
        raise QuantityProblem(f"expected {noun}, found {_show(unit)}")
    try:
        q = UREG.Quantity(1.0, unit)
    except Exception as exc:
        raise QuantityProblem(f"expected {noun}, found {_show(unit)} ({_pint_reason(exc)})") from None
    if _is_angular(q):
        raise QuantityProblem(f"expected {noun}, found {_show(unit)} ({_ANGLE_HINT})")
    if k is not None and not (q.dimensionless if k.dim is None else q.check(k.dim)):
        raise QuantityProblem(f"expected {noun}, found {_show(unit)}")
    if UREG.Quantity(0.0, unit).to_base_units().magnitude != 0.0:
        raise QuantityProblem(f"expected {noun}, found {_show(unit)} (units with an offset are not supported)")
    return float(q.to_base_units().magnitude)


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
            raise _custom(f"expected {noun} > 0, found {_show(value)}")
        if bound == ">=0" and not si >= 0:
            raise _custom(f"expected {noun} >= 0, found {_show(value)}")
        if not math.isfinite(si):
            raise _custom(f"expected a finite {noun[2:] if noun.startswith('a ') else noun}, found {_show(value)}")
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
ParameterValue = _quantity(None)

_NAME = re.compile(r"^[a-z0-9_-]+$")


def _check_name(value: Any) -> Any:
    if not isinstance(value, str) or not _NAME.match(value):
        raise _custom(f"expected a name of lower-case letters, digits, '_' or '-', found {_show(value)}")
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
    raise _custom(f"expected a cycle number >= 1 or a range 'a-b' with a <= b, found {_show(value)}")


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
        raise _custom(f"expected 'auto' or a time, found {_show(value)}"
                      + (f" ({exc})" if "bare" in str(exc) else "")) from None
    if si < 0:
        raise _custom(f"expected 'auto' or a time >= 0, found {_show(value)}")
    return value


def _shorthand(value: Any) -> Any:
    """``x`` is short for ``{name: x}`` (a variable in SI units)."""
    return {"name": value} if isinstance(value, str) else value


# ---------------------------------------------------------------------------
# raw schema: what a campaign file may say
# ---------------------------------------------------------------------------

class _Raw(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class RawVariable(_Raw):
    """An FMU variable, and the unit the FMU uses for it."""

    name: str
    """Name of the variable in the FMU's modelDescription.xml."""
    unit: str | None = None
    """Unit of the FMU's value (e.g. ``1/min``, ``bar``); absent = SI."""


Variable = Annotated[RawVariable, BeforeValidator(_shorthand)]


class RawRoles(_Raw):
    """Which FMU variable plays which signal role (paper, Figure 3)."""

    u: Variable = RawVariable(name="u")
    """The input: servo-motor speed command (rotational speed; SI 1/s)."""
    x: Variable = RawVariable(name="x")
    """The ram position output (length; SI m)."""
    p: Variable = RawVariable(name="p")
    """The hydraulic pressure output (pressure; SI Pa)."""


class RawIntegrator(_Raw):
    """How the model-exchange FMU is integrated over one sample."""

    method: Literal["rk4", "cvode"] = "rk4"
    """``rk4``: fixed-step Runge-Kutta; ``cvode``: SUNDIALS CVODE (variable step)."""
    substeps: int = Field(4, ge=1)
    """rk4: fixed steps per sample time T_a."""
    rtol: float = Field(1e-6, gt=0, lt=1)
    """cvode: relative tolerance."""


_DEFAULT_RECORD = ("n", "p_melt", "p_cav", "V_fill")


class RawPlant(_Raw):
    """The simulated machine: an FMU, its role mapping, parameters and integrator."""

    fmu: str = "default"
    """``default`` = the project's ``fmus/InjectionUnit.fmu``; else a path relative to the campaign file."""
    roles: RawRoles = RawRoles()
    """Role → FMU variable; ``x: x`` means SI units, ``{name: nCmd, unit: 1/min}`` a vendor's unit."""
    record: list[Variable] = Field(default_factory=lambda: [RawVariable(name=n) for n in _DEFAULT_RECORD])
    """Extra FMU variables recorded each sample (SI assumed unless ``{name, unit}``)."""
    parameters: dict[str, ParameterValue] = Field(default_factory=dict)
    """FMU parameter → quantity with unit (e.g. ``mould.K_melt: 1.8 GPa``); dimensionless may be bare. Overrides the mould's."""
    integrator: RawIntegrator = RawIntegrator()
    """``{method: rk4, substeps: 4}`` or ``{method: cvode, rtol: 1e-6}``."""
    isolate: bool = False
    """Run the FMU in a worker process, so that a crashing (vendor) FMU ends the trial with a message instead of taking the campaign down."""


class RawModel(_Raw):
    """The ILC's own model for linearisation; every key absent = the plant's."""

    fmu: str | None = None
    """As plant.fmu; absent = the plant's FMU."""
    roles: RawRoles | None = None
    """As plant.roles; absent = the plant's roles."""
    record: list[Variable] | None = None
    """As plant.record; absent = the plant's."""
    parameters: dict[str, ParameterValue] | None = None
    """As plant.parameters (over the mould's), replacing the plant's; absent = the plant's. ``{}`` = the mould's nominal values."""
    integrator: RawIntegrator | None = None
    """As plant.integrator; absent = the plant's."""
    isolate: bool | None = None
    """As plant.isolate; absent = the plant's."""


class RawMould(_Raw):
    """A mould: the cavity the melt is injected into (campaigns/moulds/<name>.yaml, or inline)."""

    name: Name
    """Name of the mould, ``[a-z0-9_-]+``."""
    description: str = ""
    """Free text."""
    parameters: dict[str, ParameterValue] = Field(default_factory=dict)
    """FMU parameter → quantity with unit; applied to plant and model (their own parameters override)."""


def _mould_tag(v: Any) -> str | None:
    if isinstance(v, str):
        return "<file>"
    if isinstance(v, (dict, RawMould)):
        return "<inline>"
    return None


MouldField = Annotated[
    Union[Annotated[Name, Tag("<file>")], Annotated[RawMould, Tag("<inline>")]],
    Discriminator(_mould_tag, custom_error_type="campaign",
                  custom_error_message="expected a mould name or a mapping {name, parameters}"),
]


class RawSegment(_Raw):
    """One piece of the position reference, from the previous ``until`` (or 0) to its own."""

    ramp: Velocity | None = None
    """Rise at this rate (e.g. ``55 mm/s``)."""
    hold: bool | None = None
    """``true``: stay at the current value."""
    to: Length | None = None
    """Move linearly to this value, reached at ``until``."""
    until: Time
    """End time of the segment (from the start of the cycle)."""


class RawPiecewise(_Raw):
    """Ram-position reference w_x: piecewise segments from a start value."""

    start: Length = "0 mm"
    """Value at t = 0."""
    segments: list[RawSegment]
    """Segments in time order: ``{ramp: <rate>, until: <t>}``, ``{hold: true, until: <t>}``, ``{to: <value>, until: <t>}``; the last must reach the cycle's duration."""
    smooth: NonNegativeTime = "0 ms"
    """Width of a causal moving average applied to the piecewise-linear reference: every corner becomes a constant-acceleration blend of this duration (a ramp from rest then reaches its rate after ``smooth`` with acceleration rate/smooth) and the reference lags the sharp one by ``smooth/2``. A sharp ramp from rest asks for infinite acceleration, which no drive delivers; 0 keeps the corners."""


class RawStep(_Raw):
    """One step of the staircase."""

    t: Time
    """Time of the step (from the start of the cycle)."""
    value: Pressure
    """Value from this time on."""


class RawStaircase(_Raw):
    """Hydraulic-pressure reference w_p: a staircase."""

    start: Pressure = "0 bar"
    """Value before the first step."""
    steps: list[RawStep] = Field(default_factory=list)
    """Steps ``{t, value}``, strictly increasing in t, within the cycle."""
    rise: NonNegativeTime = "0 ms"
    """Each step is a linear ramp over this time (0 = a jump at the sample of the step)."""


class RawCsv(_Raw):
    """A reference read from a CSV table, linearly interpolated onto the sample grid."""

    csv: str
    """Path of the CSV file, relative to the campaign file."""
    time_column: str = "t"
    """Column holding the time."""
    time_unit: str
    """Unit of the time column (e.g. ``s``, ``ms``)."""
    column: str
    """Column holding the reference."""
    unit: str
    """Unit of the reference column (e.g. ``mm``, ``bar``)."""


def _x_tag(v: Any) -> str | None:
    if isinstance(v, RawCsv) or (isinstance(v, dict) and "csv" in v):
        return "<csv>"
    return "<piecewise>" if isinstance(v, (dict, RawPiecewise)) else None


def _p_tag(v: Any) -> str | None:
    if isinstance(v, RawCsv) or (isinstance(v, dict) and "csv" in v):
        return "<csv>"
    return "<staircase>" if isinstance(v, (dict, RawStaircase)) else None


XReference = Annotated[
    Union[Annotated[RawPiecewise, Tag("<piecewise>")], Annotated[RawCsv, Tag("<csv>")]],
    Discriminator(_x_tag, custom_error_type="campaign",
                  custom_error_message="expected a mapping {start, segments} or {csv, column, unit, ...}"),
]
PReference = Annotated[
    Union[Annotated[RawStaircase, Tag("<staircase>")], Annotated[RawCsv, Tag("<csv>")]],
    Discriminator(_p_tag, custom_error_type="campaign",
                  custom_error_message="expected a mapping {start, steps, rise} or {csv, column, unit, ...}"),
]


class RawTrajectories(_Raw):
    """Sample time, cycle length and the references w_x, w_p (paper, Figure 2)."""

    T_a: PositiveTime = "1 ms"
    """Sample time."""
    duration: PositiveTime = "4 s"
    """Cycle length; N = round(duration / T_a) samples."""
    x: XReference
    """Ram-position reference: ``{start, segments}`` or a CSV table ``{csv, time_column, time_unit, column, unit}``."""
    p: PReference
    """Hydraulic-pressure reference: ``{start, steps, rise}`` or a CSV table."""


class RawSwitch(_Raw):
    """The switch from position to pressure control, and of the cost's phases."""

    sp: PositivePressure = "77 bar"
    """Switching point: pressure control from the first sample with p >= sp (paper, section 5: 80 % of the pressure after the switch)."""
    cost: Annotated[Union[str, float], BeforeValidator(_check_cost)] = "auto"
    """Where the cost's weights switch phase (eq. 8): ``auto`` = the sample at which the reference w_x reaches the ram position where the linearised trial switched (the switch-over position; the trial's own switch time lags while the ram lags the ramp), or a time like ``1.38 s``."""


class RawController(_Raw):
    """The switched P controller G_r of the first cycle, kept in the loop (paper, section 4)."""

    K_px: GainX = "90 1/min/mm"
    """Position-phase gain K_{p,x}."""
    K_pp: GainP = "10 1/min/bar"
    """Pressure-phase gain K_{p,p}."""
    u_min: Speed = "-2496 1/min"
    """Lower limit of the applied speed command."""
    u_max: Speed = "2496 1/min"
    """Upper limit of the applied speed command."""


class RawLinearisation(_Raw):
    """How the time-varying linear model of eq. (2) is obtained."""

    method: Literal["fast", "directional", "reference"] = "fast"
    """``fast``, ``directional`` or ``reference`` (see :mod:`ilc.lifted`)."""
    central: bool = False
    """Central instead of forward differences."""
    rel_step: float = Field(1e-6, gt=0)
    """Relative finite-difference step."""


class RawIlc(_Raw):
    """The norm-optimal ILC: cost weights (eq. 8), learning gain (eq. 10), schedule."""

    q_x: float = Field(1.0, ge=0)
    """Weight of the squared position error, for errors in mm (bare number, eq. 8)."""
    q_p: float = Field(0.1, ge=0)
    """Weight of the squared pressure error, for errors in bar (bare number, eq. 8)."""
    q_u: float = Field(1e-6, ge=0)
    """Weight of the squared change of the feedforward, in 1/min (bare number, eq. 8)."""
    eta: float = Field(0.15, gt=0)
    """Learning gain η of eq. (10) (typically <= 1)."""
    transition: NonNegativeTime = "20 ms"
    """Width of the smoothing of the phase weights at the switch."""
    cycles: int = Field(100, ge=1)
    """Number of cycles (trials) to run."""
    relinearise: int = Field(5, ge=0)
    """0 = linearise once (after cycle 1); k > 0 = every k cycles, along the latest learned cycle (the plant is nonlinear: the paper linearises along the desired trajectory, which the learned trials approach)."""
    solver: Literal["lifted", "riccati"] = "riccati"
    """``lifted``: the lifted solve of eqs. 13-14 (Cholesky of an N x N matrix, O(N^3)); ``riccati``: the same minimiser by a backward Riccati recursion, O(N) (equal to 1e-8 relative or cond(H)*eps)."""
    linearisation: RawLinearisation = RawLinearisation()
    """``{method, central, rel_step}``."""
    reject: float | None = Field(None, gt=1)
    """A cycle whose J exceeds reject × the median J of the last 5 learned cycles is not learned from; null = learn from every cycle."""
    divergence: float = Field(10.0, gt=1)
    """Stop when J exceeds divergence × the best J so far."""


class RawParameterDisturbance(_Raw):
    """FMU parameters set to other values in some cycles (e.g. a frozen sprue: ``mould.open: 0``)."""

    kind: Literal["parameters"]
    """``parameters``."""
    cycles: list[CycleItem]
    """Cycles (1-based) affected: integers or ``'a-b'`` ranges."""
    parameters: dict[str, ParameterValue]
    """FMU parameter → quantity with unit in those cycles."""


class RawNoise(_Raw):
    """White measurement noise on the measured x and p (the controller and the ILC see it)."""

    kind: Literal["noise"]
    """``noise``."""
    x: NonNegativeLength = "0 mm"
    """Standard deviation on the measured ram position."""
    p: NonNegativePressure = "0 bar"
    """Standard deviation on the measured hydraulic pressure."""
    seed: int = Field(0, ge=0)
    """Seed of the random generator (a run is reproducible)."""
    cycles: list[CycleItem] | None = None
    """Cycles affected; absent = every cycle."""


class RawDrift(_Raw):
    """A parameter that drifts by a fixed fraction per cycle."""

    kind: Literal["drift"]
    """``drift``."""
    parameter: str
    """FMU parameter that drifts (relative to its value in the plant)."""
    per_cycle: Fraction
    """Relative change per cycle, e.g. ``0.2 %``."""
    from_cycle: int = Field(1, ge=1)
    """First cycle (1-based) that is changed."""


def _disturbance_tag(v: Any) -> str | None:
    if isinstance(v, BaseModel):
        v = {"kind": getattr(v, "kind", None)}
    if isinstance(v, dict) and v.get("kind") in ("parameters", "noise", "drift"):
        return f"<{v['kind']}>"
    return None


Disturbance = Annotated[
    Union[
        Annotated[RawParameterDisturbance, Tag("<parameters>")],
        Annotated[RawNoise, Tag("<noise>")],
        Annotated[RawDrift, Tag("<drift>")],
    ],
    Discriminator(_disturbance_tag, custom_error_type="campaign",
                  custom_error_message="expected a mapping with kind: parameters, noise or drift"),
]


class RawCampaign(_Raw):
    """A campaign file as written (after ``extends`` and overrides are merged)."""

    name: Name
    """Name of the campaign, ``[a-z0-9_-]+`` (required)."""
    description: str = ""
    """Free text."""
    extends: str | None = None
    """A campaign file this one is based on, relative to this file; deep-merged (mappings merge, lists and scalars replace; a reference that changes form to or from a CSV table replaces); chains allowed."""
    plant: RawPlant = RawPlant()
    """The simulated machine."""
    model: RawModel | None = None
    """The ILC's own model for linearisation, each key defaulting to the plant's; absent = the plant."""
    mould: MouldField = "technical_part"
    """Name of ``moulds/<name>.yaml`` beside the campaign file (else the project's ``campaigns/moulds/``), or inline ``{name, parameters}``; its parameters apply to plant and model."""
    trajectories: RawTrajectories
    """Sample time, cycle length, references (required)."""
    switch: RawSwitch = RawSwitch()
    """Switching point and the cost's phase switch."""
    controller: RawController = RawController()
    """Feedback controller gains and the input limits."""
    ilc: RawIlc = RawIlc()
    """Learning settings."""
    disturbances: list[Disturbance] = Field(default_factory=list)
    """Disturbances: ``{kind: parameters, ...}``, ``{kind: noise, ...}``, ``{kind: drift, ...}``."""


#: each top-level section's type, to validate the sections one by one
_SECTION_TYPES = {
    "name": Name,
    "description": str,
    "extends": Union[str, None],
    "plant": RawPlant,
    "model": Union[RawModel, None],
    "mould": MouldField,
    "trajectories": RawTrajectories,
    "switch": RawSwitch,
    "controller": RawController,
    "ilc": RawIlc,
    "disturbances": list[Disturbance],
}
_SECTION_ADAPTERS = {k: TypeAdapter(t) for k, t in _SECTION_TYPES.items()}
_MOULD_ADAPTER = TypeAdapter(RawMould)


# ---------------------------------------------------------------------------
# resolved campaign: SI floats, everything a run needs
# ---------------------------------------------------------------------------

class _Resolved(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class FmuVariable(_Resolved):
    """An FMU variable and its unit scale."""

    name: str
    """Name in the FMU."""
    scale: float
    """FMU value × scale = SI value (1 for SI; 1/60 for 1/min)."""


class Roles(_Resolved):
    """Role → FMU variable."""

    u: FmuVariable
    """Input, speed command; SI 1/s."""
    x: FmuVariable
    """Ram position; SI m."""
    p: FmuVariable
    """Hydraulic pressure; SI Pa."""


class Integrator(_Resolved):
    """How the FMU is integrated over one sample."""

    method: Literal["rk4", "cvode"]
    """``rk4`` (fixed step) or ``cvode``."""
    substeps: int
    """rk4 steps per sample."""
    rtol: float
    """cvode relative tolerance."""


class PlantSpec(_Resolved):
    """An FMU with everything needed to simulate it (used for the plant and the model)."""

    fmu: str
    """Absolute path of the FMU."""
    roles: Roles
    """Signal roles."""
    record: tuple[FmuVariable, ...]
    """Extra variables recorded each sample."""
    parameters: dict[str, float]
    """FMU parameter → SI value, the mould's merged under this section's own."""
    integrator: Integrator
    """Integrator settings."""
    isolate: bool = False
    """Whether the FMU runs in a worker process."""


class Mould(_Resolved):
    """The mould the campaign uses."""

    name: str
    """Mould name."""
    source: str | None
    """Absolute path of the mould file; None if written inline."""
    description: str
    """Free text."""
    parameters: dict[str, float]
    """The mould's FMU parameters, SI (already merged into plant and model)."""


class Segment(_Resolved):
    """One piece of the piecewise position reference."""

    kind: Literal["ramp", "hold", "to"]
    """``ramp`` (rate), ``hold`` or ``to`` (value)."""
    until: float
    """End time, s."""
    rate: float | None = None
    """ramp: slope, m/s."""
    value: float | None = None
    """to: value reached at ``until``, m."""


class Piecewise(_Resolved):
    """Piecewise reference, m."""

    kind: Literal["piecewise"] = "piecewise"
    """``piecewise``."""
    start: float
    """Value at t = 0, m."""
    segments: tuple[Segment, ...]
    """Segments in time order."""
    smooth: float = 0.0
    """Width of the corner-rounding moving average, s."""


class Step(_Resolved):
    """One step of a staircase."""

    t: float
    """Time, s."""
    value: float
    """Value from t on, Pa."""


class Staircase(_Resolved):
    """Staircase reference, Pa."""

    kind: Literal["staircase"] = "staircase"
    """``staircase``."""
    start: float
    """Value before the first step, Pa."""
    steps: tuple[Step, ...]
    """Steps, strictly increasing in t."""
    rise: float
    """Ramp time of each step, s (0 = jump)."""


class Table(_Resolved):
    """A reference read from a CSV file, SI, interpolated linearly onto the sample grid."""

    kind: Literal["table"] = "table"
    """``table``."""
    source: str
    """Absolute path of the CSV file it was read from (provenance only)."""
    column: str
    """Column it was read from."""
    t: tuple[float, ...]
    """Times, s, strictly increasing, covering [0, duration]."""
    values: tuple[float, ...]
    """Values, SI (m or Pa)."""


class Trajectories(_Resolved):
    """Sample grid and references."""

    T_a: float
    """Sample time, s."""
    duration: float
    """Cycle length, s."""
    x: Annotated[Union[Piecewise, Table], Field(discriminator="kind")]
    """Position reference w_x, m."""
    p: Annotated[Union[Staircase, Table], Field(discriminator="kind")]
    """Pressure reference w_p, Pa."""

    @property
    def N(self) -> int:
        """Number of samples per cycle, round(duration / T_a)."""
        return round(self.duration / self.T_a)


class Switch(_Resolved):
    """Switching point."""

    sp: float
    """Switching pressure, Pa."""
    cost: Union[Literal["auto"], float]
    """``auto`` or the time of the cost's phase switch, s."""


class Controller(_Resolved):
    """Feedback controller."""

    K_px: float
    """Position gain, (1/s)/m."""
    K_pp: float
    """Pressure gain, (1/s)/Pa."""
    u_min: float
    """Lower input limit, 1/s."""
    u_max: float
    """Upper input limit, 1/s."""


class Linearisation(_Resolved):
    """Linearisation settings."""

    method: Literal["fast", "directional", "reference"]
    """Method."""
    central: bool
    """Central differences."""
    rel_step: float
    """Relative step."""


class IlcSettings(_Resolved):
    """Learning settings.  The weights stay in the paper's engineering scaling."""

    q_x: float
    """Position-error weight, for errors in mm."""
    q_p: float
    """Pressure-error weight, for errors in bar."""
    q_u: float
    """Feedforward-change weight, for u in 1/min."""
    eta: float
    """Learning gain of eq. (10)."""
    transition: float
    """Width of the smoothing of the phase weights, s."""
    cycles: int
    """Number of cycles."""
    relinearise: int
    """0 = once after cycle 1; k = every k cycles."""
    solver: Literal["lifted", "riccati"]
    """Solver."""
    linearisation: Linearisation
    """Linearisation settings."""
    reject: float | None
    """Rejection factor on J, or None."""
    divergence: float
    """Divergence factor on J."""


class ParameterDisturbance(_Resolved):
    """Parameters set in some cycles."""

    kind: Literal["parameters"] = "parameters"
    """``parameters``."""
    cycles: tuple[int, ...]
    """Cycles affected, 1-based, sorted."""
    parameters: dict[str, float]
    """FMU parameter → SI value."""


class NoiseDisturbance(_Resolved):
    """White measurement noise."""

    kind: Literal["noise"] = "noise"
    """``noise``."""
    x: float
    """Standard deviation on x, m."""
    p: float
    """Standard deviation on p, Pa."""
    seed: int
    """Random seed."""
    cycles: tuple[int, ...] | None
    """Cycles affected, or None for all."""


class DriftDisturbance(_Resolved):
    """Relative drift of a parameter."""

    kind: Literal["drift"] = "drift"
    """``drift``."""
    parameter: str
    """FMU parameter."""
    per_cycle: float
    """Relative change per cycle (0.002 = 0.2 %)."""
    from_cycle: int
    """First cycle changed, 1-based."""


class Campaign(_Resolved):
    """A resolved campaign: everything a run needs, in SI.  See the module docstring."""

    name: str
    """Campaign name."""
    description: str
    """Free text."""
    source: str
    """Absolute path of the campaign file."""
    sources: tuple[str, ...]
    """Every file that contributed: the campaign file, then what it extends, then the mould file."""
    plant: PlantSpec
    """The simulated machine."""
    model: PlantSpec
    """The ILC's model for linearisation."""
    mould: Mould
    """The mould."""
    trajectories: Trajectories
    """Sample grid and references."""
    switch: Switch
    """Switching point."""
    controller: Controller
    """Feedback controller."""
    ilc: IlcSettings
    """Learning settings."""
    disturbances: tuple[
        Annotated[Union[ParameterDisturbance, NoiseDisturbance, DriftDisturbance],
                  Field(discriminator="kind")], ...]
    """Disturbances."""


# ---------------------------------------------------------------------------
# YAML with line numbers
# ---------------------------------------------------------------------------

KeyPath = tuple  # of str (mapping keys) and int (list indices)


@dataclass(frozen=True)
class _Loc:
    """Where a key was written."""

    file: str           # as displayed
    line: int | None    # 1-based; None for overrides
    path: Path | None   # absolute path of the file (relative paths in it are relative to it)


def _display(path: Path) -> str:
    """A path as the user would like to read it: relative to the cwd when below it."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return str(path)
    return str(path) if rel.startswith("..") else rel


def format_path(path: KeyPath) -> str:
    """``('trajectories', 'p', 'steps', 1, 't')`` → ``trajectories.p.steps[1].t``."""
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        elif re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", str(part)):
            out += f".{part}" if out else str(part)
        else:
            out += f'["{part}"]'
    return out


class _Problems:
    """Collects problems as ``FILE:LINE: key.path: message``, each once."""

    def __init__(self, locs: dict[KeyPath, _Loc]):
        self.locs = locs
        self.items: list[str] = []
        self._order: dict[str, tuple[int, int]] = {}  # text -> (file's first appearance, line)
        self._files: dict[str, int] = {}

    def sorted(self) -> list[str]:
        """The problems by file (in the order files were read) and line."""
        return sorted(self.items, key=lambda t: self._order.get(t, (len(self._files), 0)))

    def loc(self, path: KeyPath, locs: dict | None = None) -> _Loc:
        """The location of ``path``, or of its nearest ancestor that was written."""
        locs = self.locs if locs is None else locs
        p = tuple(path)
        while p and p not in locs:
            p = p[:-1]
        return locs[p]

    def add(self, path: KeyPath, msg: str, locs: dict | None = None) -> None:
        loc = self.loc(path, locs)
        where = f"{loc.file}:{loc.line}" if loc.line is not None else loc.file
        text = f"{where}: {format_path(path)}: {msg}" if path else f"{where}: {msg}"
        self._order.setdefault(text, (self._files.setdefault(loc.file, len(self._files)), loc.line or 0))
        self.raw(text)

    def raw(self, text: str, file: str | None = None, line: int = 0) -> None:
        if file is not None:
            self._order.setdefault(text, (self._files.setdefault(file, len(self._files)), line))
        if text not in self.items:
            self.items.append(text)


def _read_yaml(path: Path, problems: _Problems) -> tuple[dict, dict] | None:
    """Compose and construct one YAML file; map every key path to the line of its key."""
    display = _display(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = "no such file" if isinstance(exc, FileNotFoundError) else str(exc)
        problems.raw(f"{display}: expected a readable YAML file, found {reason}")
        return None
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 1
        problems.raw(f"{display}:{line}: expected valid YAML, found a syntax error: {exc.problem}", display, line)
        return None
    except yaml.YAMLError as exc:
        problems.raw(f"{display}: expected valid YAML, found {exc}")
        return None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        problems.raw(f"{display}:1: expected a mapping of keys, found {_show(data)}")
        return None
    locs: dict[KeyPath, _Loc] = {(): _Loc(display, 1, path)}

    def walk(n: yaml.Node, p: KeyPath) -> None:
        if isinstance(n, yaml.MappingNode):
            seen: set[str] = set()
            for k, v in n.value:
                key = k.value if isinstance(k, yaml.ScalarNode) else None
                if key is None or key == "<<":
                    continue
                if key in seen:
                    problems.raw(f"{display}:{k.start_mark.line + 1}: {format_path(p + (key,))}: "
                                 "expected each key once, found it again (the last one would win)",
                                 display, k.start_mark.line + 1)
                seen.add(key)
                locs[p + (key,)] = _Loc(display, k.start_mark.line + 1, path)
                walk(v, p + (key,))
        elif isinstance(n, yaml.SequenceNode):
            for i, item in enumerate(n.value):
                locs[p + (i,)] = _Loc(display, item.start_mark.line + 1, path)
                walk(item, p + (i,))

    walk(node, ())
    return data, locs


def _merge(base: Any, locs: dict, over: Any, over_locs: dict, prefix: KeyPath = ()) -> Any:
    """Deep-merge ``over`` into ``base``: mappings merge, lists and scalars replace.

    A reference that changes form (a CSV table over a staircase or segments,
    or back) replaces the other: their keys do not mix.

    ``locs`` (the locations of ``base``) is updated in place, so that every
    path keeps the location of the file that defined its value.
    """
    if isinstance(base, dict) and isinstance(over, dict) and ("csv" in base) == ("csv" in over):
        out = dict(base)
        for key, value in over.items():
            p = prefix + (key,)
            out[key] = _merge(base[key], locs, value, over_locs, p) if key in base else \
                _replace(locs, over_locs, p, value)
            if p in over_locs:
                locs[p] = over_locs[p]
        return out
    return _replace(locs, over_locs, prefix, over)


def _replace(locs: dict, over_locs: dict, prefix: KeyPath, value: Any) -> Any:
    """``value`` replaces whatever was at ``prefix``: so do its locations."""
    n = len(prefix)
    for p in [p for p in locs if len(p) > n and p[:n] == prefix]:
        del locs[p]
    locs.update({p: loc for p, loc in over_locs.items() if len(p) >= n and p[:n] == prefix})
    return value


def _override_locs(data: Any, p: KeyPath = ()) -> dict:
    """Locations for overrides given in Python: no file, no line."""
    out = {p: _Loc("overrides", None, None)} if p else {}
    if isinstance(data, dict):
        for k, v in data.items():
            out.update(_override_locs(v, p + (k,)))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out.update(_override_locs(v, p + (i,)))
    return out


def _load_chain(path: Path, problems: _Problems, chain: list[Path]) -> tuple[dict, dict] | None:
    """A campaign file with the files it ``extends`` merged under it (nearest file wins)."""
    read = _read_yaml(path, problems)
    if read is None:
        return None
    data, locs = read
    chain.append(path)
    ext = data.get("extends")
    if ext is None:
        return data, locs
    if not isinstance(ext, str) or not ext.strip():
        problems.add(("extends",), f"expected a path to a campaign file, found {_show(ext)}", locs)
        return data, locs
    parent = (path.parent / ext).resolve()
    if parent in chain:
        cycle = " → ".join(_display(p) for p in chain[chain.index(parent):] + [parent])
        problems.add(("extends",), f"expected a chain of files without cycles, found {cycle}", locs)
        return data, locs
    if not parent.is_file():
        problems.add(("extends",), f"expected a campaign file, found no file at {_display(parent)}", locs)
        return data, locs
    inner = _load_chain(parent, problems, chain)
    if inner is None:
        return data, locs
    pdata, plocs = inner
    return _merge(pdata, plocs, data, locs), plocs


# ---------------------------------------------------------------------------
# pydantic errors → problems
# ---------------------------------------------------------------------------

def _strip_tags(loc: tuple) -> KeyPath:
    """Drop the union tags ('<csv>') and dict-key markers pydantic puts in a loc."""
    return tuple(p for p in loc if not (isinstance(p, str) and (p.startswith("<") or p == "[key]")))


def _is_union(tp: Any) -> bool:
    return get_origin(tp) in (Union, types.UnionType)


def _unwrap(tp: Any) -> Any:
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _descend(tp: Any, key: Any) -> Any:
    """The type found at ``key`` inside type ``tp`` (a tag picks a union member)."""
    tp = _unwrap(tp)
    if _is_model(tp):
        f = tp.model_fields.get(key)
        return f.annotation if f else None
    origin = get_origin(tp)
    if origin in (list, tuple):
        return get_args(tp)[0]
    if origin is dict:
        return get_args(tp)[1]
    if _is_union(tp):
        members = [m for m in get_args(tp) if m is not type(None)]
        if isinstance(key, str) and key.startswith("<"):
            for m in members:
                if get_origin(m) is Annotated and any(isinstance(a, Tag) and a.tag == key
                                                      for a in get_args(m)[1:]):
                    return m
        for m in members:
            found = _descend(m, key)
            if found is not None:
                return found
    return None


def _allowed_keys(loc: tuple) -> list[str]:
    """The keys the mapping at ``loc`` (with tags) may have."""
    tp: Any = RawCampaign
    for part in loc:
        if part == "[key]":
            continue
        tp = _descend(tp, part)
        if tp is None:
            return []
    tp = _unwrap(tp)
    if _is_union(tp):
        tp = next((_unwrap(m) for m in get_args(tp) if _is_model(_unwrap(m))), tp)
    return list(tp.model_fields) if _is_model(tp) else []


def _error_message(err: dict, schema_loc: tuple) -> str:
    """One pydantic error as 'expected ..., found ...'."""
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "campaign":
        return msg if "found" in msg else f"{msg}, found {_show(value)}"
    if kind == "extra_forbidden":
        key = str(schema_loc[-1])
        allowed = _allowed_keys(schema_loc[:-1])
        close = difflib.get_close_matches(key, allowed, n=3)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        return f"expected one of the keys {', '.join(allowed)}, found unknown key {key!r}{hint}"
    if kind == "missing":
        return "expected a value (this key is required), found nothing"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a mapping, found {_show(value)}"
    if kind in ("list_type", "tuple_type"):
        return f"expected a list, found {_show(value)}"
    if msg.startswith("Input should be "):
        msg = "expected " + msg[len("Input should be "):].split(", ")[0]
        msg = re.sub(r"^expected (greater|less)", r"expected a value \1", msg)
    return f"{msg}, found {_show(value)}"


def _report(exc: ValidationError, problems: _Problems, prefix: KeyPath = (), schema_prefix: tuple = ()) -> None:
    for err in exc.errors():
        problems.add(prefix + _strip_tags(err["loc"]), _error_message(err, schema_prefix + tuple(err["loc"])))


_FIELD_ADAPTERS: dict[tuple[type, str], TypeAdapter] = {}


def _valid_fields(model: type[BaseModel], data: Any) -> dict[str, Any]:
    """The fields of ``model`` that validate on their own (defaults for absent ones).

    Used when a section as a whole is invalid, so that the checks that need
    only some of its keys still run and report their problems too.
    """
    if not isinstance(data, dict):
        return {}
    out = {}
    for name, field in model.model_fields.items():
        if name not in data:
            if not field.is_required():
                out[name] = field.get_default(call_default_factory=True)
            continue
        key = (model, name)
        if key not in _FIELD_ADAPTERS:
            tp = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
            _FIELD_ADAPTERS[key] = TypeAdapter(tp)
        try:
            out[name] = _FIELD_ADAPTERS[key].validate_python(data[name])
        except ValidationError:
            pass
    return out


# ---------------------------------------------------------------------------
# resolution
# ---------------------------------------------------------------------------

class _Resolver:
    """Turns merged raw data into a :class:`Campaign`, collecting every problem on the way.

    Each top-level section is validated and resolved on its own, so that a
    problem in one does not hide the problems of the others.
    """

    def __init__(self, data: dict, top: Path, problems: _Problems, chain: list[Path]):
        self.data, self.top, self.p, self.chain = data, top, problems, chain
        self.sections: dict[str, Any] = {}
        self.raw_mould: RawMould | None = None
        self.mould_source: Path | None = None

    def base_dir(self, path: KeyPath) -> Path:
        """The directory a relative path written at ``path`` is relative to: its file's."""
        loc = self.p.loc(path)
        if loc.path is None:  # an override: relative to the working directory
            return Path.cwd()
        return loc.path.parent

    def fmu_path(self, fmu: str, at: KeyPath) -> str:
        return str(DEFAULT_FMU) if fmu == "default" else str((self.base_dir(at) / fmu).resolve())

    def mould_file(self, name: str) -> Path:
        """``moulds/<name>.yaml`` beside the file that named it, else the project's ``campaigns/moulds/``."""
        here = (self.base_dir(("mould",)) / "moulds" / f"{name}.yaml").resolve()
        project = PROJECT_MOULDS / f"{name}.yaml"
        return here if here.is_file() or not project.is_file() else project

    # -- sections ---------------------------------------------------------
    def validate_sections(self) -> None:
        bad: set = set()
        try:
            RawCampaign.model_validate(self.data)
        except ValidationError as exc:
            _report(exc, self.p)
            bad = {e["loc"][0] for e in exc.errors() if e["loc"]}
        for key, adapter in _SECTION_ADAPTERS.items():
            if key in bad:
                continue
            if key in self.data:
                self.sections[key] = adapter.validate_python(self.data[key])
            elif not RawCampaign.model_fields[key].is_required():
                self.sections[key] = RawCampaign.model_fields[key].get_default(call_default_factory=True)

    def resolve(self) -> Campaign | None:
        self.validate_sections()
        s = self.sections
        mould = self.mould(s["mould"]) if "mould" in s else None
        plant = model = None
        if "plant" in s and mould is not None:
            plant = self.plant(s["plant"], mould)
            if "model" in s:
                model = self.model(s["model"], s["plant"], mould)
        if "plant" not in s:  # still check the units of the roles and records that validated
            part = _valid_fields(RawPlant, self.data.get("plant"))
            if "roles" in part:
                for role in ROLE_KINDS:
                    self.variable(getattr(part["roles"], role), ROLE_KINDS[role], ("plant", "roles", role))
            for i, v in enumerate(part.get("record", [])):
                self.variable(v, None, ("plant", "record", i))
        if "trajectories" in s:
            traj = self.trajectories(s["trajectories"])
        else:  # still check the references that validated, against what is known of the cycle
            traj = None
            part = _valid_fields(RawTrajectories, self.data.get("trajectories"))
            duration = quantity_to_si(part["duration"], "time") if "duration" in part else math.inf
            if isinstance(part.get("x"), RawPiecewise):
                self.piecewise(part["x"], duration, 0.0)
            elif isinstance(part.get("x"), RawCsv):
                self.table(part["x"], ("trajectories", "x"), "length", duration, 0.0)
            if isinstance(part.get("p"), RawStaircase):
                self.staircase(part["p"], duration)
            elif isinstance(part.get("p"), RawCsv):
                self.table(part["p"], ("trajectories", "p"), "pressure", duration, 0.0)
        parts = dict(
            plant=plant, model=model, mould=mould, trajectories=traj,
            switch=self.switch(s["switch"], traj) if "switch" in s else None,
            controller=self.controller(s["controller"]) if "controller" in s else None,
            ilc=self.ilc(s["ilc"]) if "ilc" in s else None,
            disturbances=tuple(self.disturbances(s["disturbances"])) if "disturbances" in s else None,
        )
        if self.p.items or "name" not in s or any(v is None for v in parts.values()):
            return None
        sources = [str(p) for p in self.chain] + ([str(self.mould_source)] if self.mould_source else [])
        return Campaign(name=s["name"], description=s.get("description", ""), source=str(self.top),
                        sources=tuple(sources), **parts)

    def mould(self, raw: str | RawMould) -> Mould | None:
        if isinstance(raw, str):
            path = self.mould_file(raw)
            if not path.is_file():
                here = sorted({q.stem for d in (path.parent, PROJECT_MOULDS) if d.is_dir() for q in d.glob("*.yaml")})
                close = difflib.get_close_matches(raw, here, n=3)
                hint = (f" (did you mean {', '.join(map(repr, close))}?)" if close
                        else f" (available: {', '.join(here)})" if here else "")
                self.p.add(("mould",), f"expected a mould file {_display(path)}, found no such file{hint}")
                return None
            read = _read_yaml(path, self.p)
            if read is None:
                return None
            data, locs = read
            # the mould file's keys appear under 'mould' in messages, with the mould file's lines
            self.p.locs.update({("mould",) + k: loc for k, loc in locs.items() if k})
            try:
                raw = _MOULD_ADAPTER.validate_python(data)
            except ValidationError as exc:
                _report(exc, self.p, ("mould",), ("mould", "<inline>"))
                return None
            self.mould_source = path
        self.raw_mould = raw
        return Mould(name=raw.name, source=str(self.mould_source) if self.mould_source else None,
                     description=raw.description,
                     parameters={k: quantity_to_si(v, None) for k, v in raw.parameters.items()})

    def variable(self, raw: RawVariable, kind: str | None, at: KeyPath) -> FmuVariable | None:
        if raw.unit is None:
            return FmuVariable(name=raw.name, scale=1.0)
        try:
            return FmuVariable(name=raw.name, scale=unit_scale(raw.unit, kind))
        except QuantityProblem as exc:
            self.p.add(at + ("unit",), str(exc))
            return None

    def spec(self, fmu: tuple[str, KeyPath], roles: tuple[RawRoles, KeyPath],
             record: tuple[list[RawVariable], KeyPath], parameters: dict[str, float],
             integrator: RawIntegrator, isolate: bool = False) -> PlantSpec | None:
        """A plant or model; each part comes with the key path it was written at."""
        r = {role: self.variable(getattr(roles[0], role), ROLE_KINDS[role], roles[1] + (role,))
             for role in ROLE_KINDS}
        rec = [self.variable(v, None, record[1] + (i,)) for i, v in enumerate(record[0])]
        if any(v is None for v in r.values()) or any(v is None for v in rec):
            return None
        return PlantSpec(fmu=self.fmu_path(*fmu), roles=Roles(**r), record=tuple(rec),
                         parameters=parameters, integrator=Integrator(**integrator.model_dump()),
                         isolate=isolate)

    def plant(self, raw: RawPlant, mould: Mould) -> PlantSpec | None:
        params = mould.parameters | {k: quantity_to_si(v, None) for k, v in raw.parameters.items()}
        return self.spec((raw.fmu, ("plant", "fmu")), (raw.roles, ("plant", "roles")),
                         (raw.record, ("plant", "record")), params, raw.integrator, raw.isolate)

    def model(self, raw: RawModel | None, plant: RawPlant, mould: Mould) -> PlantSpec | None:
        raw = raw or RawModel()

        def pick(key: str):  # the model's own value and where it was written, else the plant's
            own = getattr(raw, key)
            return (own, ("model", key)) if own is not None else (getattr(plant, key), ("plant", key))

        params, _ = pick("parameters")
        params = mould.parameters | {k: quantity_to_si(v, None) for k, v in params.items()}
        return self.spec(pick("fmu"), pick("roles"), pick("record"), params, pick("integrator")[0],
                         pick("isolate")[0])

    def trajectories(self, raw: RawTrajectories) -> Trajectories | None:
        T_a, duration = quantity_to_si(raw.T_a, "time"), quantity_to_si(raw.duration, "time")
        ok = True
        n = duration / T_a
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            self.p.add(("trajectories", "duration"),
                       f"expected a whole number (>= 1) of sample times T_a = {_show(raw.T_a)}, "
                       f"found {_show(raw.duration)} = {n:.6g} samples")
            ok = False
        tol = 1e-9 * duration  # float slack on "covers the cycle"
        x = (self.piecewise(raw.x, duration, tol) if isinstance(raw.x, RawPiecewise)
             else self.table(raw.x, ("trajectories", "x"), "length", duration, tol))
        p = (self.staircase(raw.p, duration) if isinstance(raw.p, RawStaircase)
             else self.table(raw.p, ("trajectories", "p"), "pressure", duration, tol))
        if not ok or x is None or p is None:
            return None
        return Trajectories(T_a=T_a, duration=duration, x=x, p=p)

    def piecewise(self, raw: RawPiecewise, duration: float, tol: float) -> Piecewise | None:
        base = ("trajectories", "x", "segments")
        if not raw.segments:
            self.p.add(base, "expected at least one segment, found none")
            return None
        out, ok, prev = [], True, 0.0
        for i, seg in enumerate(raw.segments):
            given = [k for k in ("ramp", "hold", "to") if getattr(seg, k) is not None]
            until = quantity_to_si(seg.until, "time")
            if len(given) != 1:
                self.p.add(base + (i,), "expected exactly one of ramp, hold or to, found "
                           + (" and ".join(given) if given else "none"))
                ok = False
            elif seg.hold is False:
                self.p.add(base + (i, "hold"), "expected true (or use ramp or to), found false")
                ok = False
            if not until > prev:
                self.p.add(base + (i, "until"), f"expected a time after the previous segment's end "
                           f"({prev:g} s), found {_show(seg.until)}")
                ok = False
            prev = max(prev, until)
            if ok:
                kind = given[0]
                out.append(Segment(
                    kind=kind, until=until,
                    rate=quantity_to_si(seg.ramp, "velocity") if kind == "ramp" else None,
                    value=quantity_to_si(seg.to, "length") if kind == "to" else None))
        if math.isfinite(duration) and prev < duration - tol:
            self.p.add(base + (len(raw.segments) - 1, "until"),
                       f"expected the segments to cover the cycle (until >= duration = {duration:g} s), "
                       f"found the last one ending at {prev:g} s")
            ok = False
        return (Piecewise(start=quantity_to_si(raw.start, "length"), segments=tuple(out),
                          smooth=quantity_to_si(raw.smooth, "time")) if ok else None)

    def staircase(self, raw: RawStaircase, duration: float) -> Staircase | None:
        base = ("trajectories", "p", "steps")
        ok, steps = True, []
        rise = quantity_to_si(raw.rise, "time")
        prev: float | None = None
        rise_reported = False
        for i, step in enumerate(raw.steps):
            t = quantity_to_si(step.t, "time")
            if not 0.0 <= t < duration:
                self.p.add(base + (i, "t"), f"expected a time within the cycle [0 s, {duration:g} s), "
                           f"found {_show(step.t)}")
                ok = False
            if prev is not None and not t > prev:
                self.p.add(base + (i, "t"), f"expected a time after the previous step's ({prev:g} s), "
                           f"found {_show(step.t)}")
                ok = False
            elif prev is not None and rise > t - prev and not rise_reported:
                rise_reported = True
                self.p.add(("trajectories", "p", "rise"),
                           f"expected a rise no longer than the gap between steps "
                           f"({t - prev:g} s before steps[{i}]), found {_show(raw.rise)}")
                ok = False
            prev = t if prev is None else max(prev, t)
            steps.append(Step(t=t, value=quantity_to_si(step.value, "pressure")))
        if not ok:
            return None
        return Staircase(start=quantity_to_si(raw.start, "pressure"), steps=tuple(steps), rise=rise)

    def table(self, raw: RawCsv, at: KeyPath, kind: str, duration: float, tol: float) -> Table | None:
        import numpy as np
        import pandas as pd

        scales = {}
        for key, unit, k in (("time_unit", raw.time_unit, "time"), ("unit", raw.unit, kind)):
            try:
                scales[key] = unit_scale(unit, k)
            except QuantityProblem as exc:
                self.p.add(at + (key,), str(exc))
        path = (self.base_dir(at + ("csv",)) / raw.csv).resolve()
        name = _display(path)
        try:
            frame = pd.read_csv(path, skipinitialspace=True)
        except FileNotFoundError:
            self.p.add(at + ("csv",), f"expected a CSV file, found no file at {name}")
            return None
        except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            self.p.add(at + ("csv",), f"expected a readable CSV file, found {name}: {reason}")
            return None
        frame.columns = [str(c).strip() for c in frame.columns]
        columns = list(frame.columns)
        arrays = {}
        for key, col in (("time_column", raw.time_column), ("column", raw.column)):
            if col not in columns:
                close = difflib.get_close_matches(col, columns, n=3)
                hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
                self.p.add(at + (key,), f"expected a column of {name} ({', '.join(columns)}), "
                           f"found {col!r}{hint}")
                continue
            values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                row = int(bad[0])
                self.p.add(at + (key,), f"expected numbers in column {col!r} of {name}, found "
                           f"{_show(frame[col].iloc[row])} on line {row + 2}")
                continue
            arrays[key] = values
        if len(arrays) < 2 or len(scales) < 2:
            return None
        t = arrays["time_column"] * scales["time_unit"]
        v = arrays["column"] * scales["unit"]
        if len(t) < 2:
            self.p.add(at + ("csv",), f"expected at least 2 rows in {name}, found {len(t)}")
            return None
        if not np.all(np.diff(t) > 0):
            row = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            self.p.add(at + ("time_column",), f"expected strictly increasing times in {raw.time_column!r} "
                       f"of {name}, found {arrays['time_column'][row]:g} after "
                       f"{arrays['time_column'][row - 1]:g} on line {row + 2}")
            return None
        if t[0] > tol or t[-1] < duration - tol:
            self.p.add(at + ("csv",), f"expected times covering the cycle [0 s, {duration:g} s] in "
                       f"{name}, found [{t[0]:g} s, {t[-1]:g} s]")
            return None
        return Table(source=str(path), column=raw.column, t=tuple(t.tolist()), values=tuple(v.tolist()))

    def switch(self, raw: RawSwitch, traj: Trajectories | None) -> Switch | None:
        cost = "auto" if raw.cost == "auto" else quantity_to_si(raw.cost, "time")
        if cost != "auto" and traj is not None and cost > traj.duration:
            self.p.add(("switch", "cost"), f"expected 'auto' or a time within the cycle "
                       f"(<= {traj.duration:g} s), found {_show(raw.cost)}")
            return None
        return Switch(sp=quantity_to_si(raw.sp, "pressure"), cost=cost)

    def controller(self, raw: RawController) -> Controller | None:
        c = Controller(K_px=quantity_to_si(raw.K_px, "gain_x"), K_pp=quantity_to_si(raw.K_pp, "gain_p"),
                       u_min=quantity_to_si(raw.u_min, "speed"), u_max=quantity_to_si(raw.u_max, "speed"))
        if not c.u_min < c.u_max:
            self.p.add(("controller", "u_max"),
                       f"expected more than u_min ({_show(raw.u_min)}), found {_show(raw.u_max)}")
            return None
        return c

    def ilc(self, raw: RawIlc) -> IlcSettings:
        d = raw.model_dump()
        d["transition"] = quantity_to_si(raw.transition, "time")
        return IlcSettings(**d)

    def disturbances(self, raw: list) -> list:
        out = []
        for d in raw:
            if isinstance(d, RawParameterDisturbance):
                out.append(ParameterDisturbance(
                    cycles=expand_cycles(d.cycles),
                    parameters={k: quantity_to_si(v, None) for k, v in d.parameters.items()}))
            elif isinstance(d, RawNoise):
                out.append(NoiseDisturbance(
                    x=quantity_to_si(d.x, "length"), p=quantity_to_si(d.p, "pressure"), seed=d.seed,
                    cycles=expand_cycles(d.cycles) if d.cycles is not None else None))
            else:
                out.append(DriftDisturbance(parameter=d.parameter, from_cycle=d.from_cycle,
                                            per_cycle=quantity_to_si(d.per_cycle, "fraction")))
        return out


def _resolve(path: str | os.PathLike, overrides: dict | None) -> tuple[Campaign | None, _Resolver]:
    top = Path(path).resolve()
    problems = _Problems({(): _Loc(_display(top), 1, top)})
    chain: list[Path] = []
    loaded = _load_chain(top, problems, chain)
    data, locs = loaded if loaded is not None else ({}, problems.locs)
    if overrides:
        if not isinstance(overrides, dict):
            raise TypeError("overrides must be a mapping such as {'ilc': {'cycles': 5}}")
        data = _merge(data, locs, overrides, _override_locs(overrides))
    data.pop("extends", None)  # already applied
    problems.locs = locs
    resolver = _Resolver(data, top, problems, chain)
    if loaded is None:
        return None, resolver
    return resolver.resolve(), resolver


def load_campaign(path: str | os.PathLike, overrides: dict | None = None) -> Campaign:
    """Read, merge (``extends``, then ``overrides``), check and resolve a campaign file.

    ``overrides`` is deep-merged last, e.g. ``{"ilc": {"cycles": 5}}``;
    relative paths in it are relative to the working directory.  Raises
    :class:`~ilc.errors.CampaignError` listing every problem.  The FMU's
    variable names are not checked here (:func:`validate_campaign` does; the
    runner does when it opens the FMU).
    """
    campaign, resolver = _resolve(path, overrides)
    if campaign is None:
        raise CampaignError(_display(Path(path).resolve()), resolver.p.sorted())
    return campaign


# ---------------------------------------------------------------------------
# validation against the FMU
# ---------------------------------------------------------------------------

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


_PARAMETER_CAUSALITIES = ("parameter", "structuralParameter")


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
        md = descriptions[path]
        if md is None:
            continue
        shown = _display(Path(path))
        variables = {v.name: v for v in md.modelVariables}
        parameters = [n for n, v in variables.items() if v.causality in _PARAMETER_CAUSALITIES]
        for at, name, what in wanted:
            v = variables.get(name)
            if v is None:
                pool = parameters if what == "parameter" and parameters else list(variables)
                close = closest_names(name, pool)
                hint = f"; closest: {', '.join(close)}" if close else ""
                noun = "a parameter" if what == "parameter" else "a variable"
                r.p.add(at, f"expected {noun} of {shown}, found {name!r}, which it does not have{hint}")
            elif what == "parameter" and v.causality not in _PARAMETER_CAUSALITIES:
                r.p.add(at, f"expected a parameter of {shown}, found {name!r}, which has causality "
                            f"{v.causality!r}")
            elif what == "role u" and v.causality != "input":
                r.p.add(at, f"expected an input of {shown} for role u, found {name!r}, which has causality "
                            f"{v.causality!r}")


def _read_description(fmu: str, path: Path, at: KeyPath, problems: _Problems):
    from fmpy import read_model_description

    if not path.is_file():
        fix = "; run `ilc build-fmu` (or make fmu) first" if fmu == "default" else ""
        what = "the project's FMU" if fmu == "default" else "an FMU"
        problems.add(at, f"expected {what} at {_display(path)}, found no file{fix}")
        return None
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises many kinds (zip, XML, schema)
        problems.add(at, f"expected an FMU with a readable modelDescription.xml, found {_display(path)}: {exc}")
        return None
    if md.modelExchange is None:
        problems.add(at, "expected a model-exchange FMU (the workbench integrates the model itself), "
                         f"found a co-simulation-only FMU {_display(path)}")
    return md


# ---------------------------------------------------------------------------
# the table of keys, for the README
# ---------------------------------------------------------------------------

def _validator_funcs(meta: tuple) -> list:
    return [getattr(m, "func", None) for m in meta]


def _type_label(tp: Any) -> str:
    """What a raw field takes, in a few words."""
    meta = get_args(tp)[1:] if get_origin(tp) is Annotated else ()
    for m in meta:
        if isinstance(m, _Q):
            if m.kind is None:
                return "quantity (any unit, SI inside; bare if dimensionless)"
            k = KINDS[m.kind]
            bound = {">0": " > 0", ">=0": " >= 0"}.get(m.bound, "")
            return f"{k.noun.removeprefix('a ')}{bound} [SI: {k.si}]"
    funcs = _validator_funcs(meta)
    if _check_name in funcs:
        return "name [a-z0-9_-]+"
    if _check_cost in funcs:
        return "auto | time [SI: s]"
    if _check_cycle in funcs:
        return "cycle number or 'a-b' range"
    bounds = "".join(f", {op} {getattr(m, attr)}" for m in meta for attr, op in
                     (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")) if hasattr(m, attr))
    return _type_label_plain(_unwrap(tp), tp) + bounds


def _type_label_plain(base: Any, tp: Any) -> str:
    origin = get_origin(base)
    if origin is Literal:
        return " | ".join(str(a) for a in get_args(base))
    if _is_union(base):
        labels = []
        for m in get_args(base):
            if m is type(None):
                continue
            tags = [a.tag.strip("<>") for a in (get_args(m)[1:] if get_origin(m) is Annotated else ())
                    if isinstance(a, Tag)]
            labels.append(f"mapping ({tags[0]})" if tags and _is_model(_unwrap(m)) else _type_label(m))
        label = " or ".join(dict.fromkeys(labels))
        return label + (" or null" if type(None) in get_args(base) else "")
    if origin is list:
        return f"list of {_type_label(get_args(base)[0])}"
    if origin is dict:
        return f"mapping: name → {_type_label(get_args(base)[1])}"
    if base is RawVariable:
        return "FMU variable name, or {name, unit}"
    if _is_model(base):
        return "mapping"
    return {str: "string", int: "integer", float: "number (bare)", bool: "boolean"}.get(base, str(base))


def _default_text(field) -> str:
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel) and type(value) is not RawVariable:
        return "see its keys"

    def plain(v: Any) -> Any:
        if isinstance(v, RawVariable) and v.unit is None:
            return v.name
        return v.model_dump(exclude_none=True) if isinstance(v, BaseModel) else v

    value = [plain(v) for v in value] if isinstance(value, list) else plain(value)
    if isinstance(value, dict):
        value = {k: plain(v) for k, v in value.items()}
        value = {k: (v["name"] if isinstance(v, dict) and list(v) == ["name"] else v) for k, v in value.items()}
    return "null" if value is None else _show(value)


def _nested(tp: Any) -> list[tuple[type[BaseModel], str]]:
    """The models a field holds, each with the key-path suffix that leads into it."""
    base = _unwrap(tp)
    if base is RawVariable:
        return []
    if _is_model(base):
        return [(base, ".")]
    if get_origin(base) is list:
        return [(m, s if s.startswith("[kind") else "[]" + s) for m, s in _nested(get_args(base)[0])]
    if _is_union(base):
        out = []
        for m in get_args(base):
            um = _unwrap(m)
            if _is_model(um) and um is not RawVariable:
                kind = um.model_fields.get("kind")
                if kind is not None and get_origin(kind.annotation) is Literal:
                    out.append((um, f"[kind={get_args(kind.annotation)[0]}]."))
                else:
                    out.append((um, "."))
        return out
    return []


def describe_schema() -> list[tuple[str, str, str, str]]:
    """Every key a campaign file may have, as ``(key_path, unit_or_type, default, description)``.

    Key paths use ``.`` for nesting, ``[]`` for the items of a list and
    ``[kind=noise]`` for the variants of a disturbance; ``trajectories.x``
    and ``trajectories.p`` list the keys of both of their forms.  Defaults
    are written as a campaign file would write them ("required" if none).
    """
    rows: list[tuple[str, str, str, str]] = []

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, field in model.model_fields.items():
            tp = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
            path = prefix + name
            rows.append((path, _type_label(tp), _default_text(field), " ".join((field.description or "").split())))
            for sub, suffix in _nested(field.annotation):
                walk(sub, path + suffix)

    walk(RawCampaign, "")
    return rows
