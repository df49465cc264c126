"""What an FMU says about itself: its model description, capabilities, units and variables.

The layer under everything that touches an FMU, and pure: nothing here
instantiates one.  The plant (:mod:`ilc.plant.model_exchange`) binds its roles through it,
and the campaign checks (:mod:`ilc.campaign.checks`) validate names against
it, so both apply the same rules:

* a role or a recorded variable must be a real variable of the FMU, the input
  role ``u`` an input; an element of an array is named ``u[2]`` (FMI 3.0
  arrays, 1-based as in Modelica) and checked against the array's shape;
  FMI 2.0's flattened names (``T[2]``) are plain variables;
* a parameter must have causality ``parameter`` (or ``structuralParameter``);
* an unknown name gets the three closest names of the FMU.

Units.  FMI declares a unit by name, and (``<UnitDefinitions>``) its
``BaseUnit``: exponents of kg, m, s, A, K, mol, cd and rad with a
``factor`` and an ``offset``,

.. math::  v_{base} = factor \\cdot v_{FMU} + offset .

**Our SI differs from FMI's in one place: angles.**  The speed command ``u``
and every rotational speed are in revolutions per second (``1/s``), as the
paper's Table 1 implies (K_sy = 4.16 1/(V s) turns volts into revolutions
per second).  FMI's base unit counts radians, so each ``rad`` exponent is
turned into revolutions (1 rad = 1/(2π) rev): a unit ``rev/min`` declared as
``rad/s`` with factor 2π/60 is 1/60 rev/s per rev/min, not 0.10472.  pint
does the arithmetic (:func:`from_base_unit`, :func:`from_pint`).

Which unit a variable has, in order: the campaign's (``{name, unit}``),
else the FMU's declaration, else -- for FMUs written by our own exporter,
whose Modelica is typed SI but whose casadi export drops the unit
attributes -- SI (:func:`si_by_rule`, the one such rule), else an error
that names the key and shows how to give the unit.
"""

from __future__ import annotations

import difflib
import math
import re
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Mapping, Sequence

from ilc.plant.archive import check_archive
from ilc.errors import FmuError
from ilc.paths import display_path
from ilc.units import registry, revolutions_per_pint, si_conversion

#: causalities that may be set as parameters
PARAMETER_CAUSALITIES = ("parameter", "structuralParameter")
#: FMI types that hold a real number
REAL_TYPES = ("Real", "Float64", "Float32")


@dataclass(frozen=True)
class VarSpec:
    """An FMU variable asked for by name: ``SI value = FMU value * scale``.

    ``scale`` None: from the FMU's unit definition (:func:`resolve`); a
    variable that declares none is then an error, except in FMUs from our
    own exporter (:func:`si_by_rule`).  ``VarSpec(name, 1.0)`` states SI.
    """

    name: str
    scale: float | None = None  #: None: from the FMU's unit definition


@dataclass(frozen=True)
class BoundVariable:
    """A variable found in the FMU: its value reference and unit, ``SI = FMU * scale + offset``.

    ``index`` is the 0-based position of the element in an FMI 3.0 array
    variable of ``size`` elements (None for a scalar), as FMI's Get/Set
    calls move whole arrays.
    """

    name: str
    vr: int
    scale: float
    offset: float = 0.0
    index: int | None = None
    size: int = 1
    unit: str = ""

    def to_si(self, value):
        return value * self.scale + self.offset

    def from_si(self, value):
        return (value - self.offset) / self.scale


def closest_names(name: str, candidates: Sequence[str], n: int = 3) -> list[str]:
    """The ``n`` names in ``candidates`` closest to ``name`` (for error messages)."""
    return difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.3)


#: descriptions read in this process, by the file's identity: a run's checks, plant and model read the
#: same FMU's XML once (about 15 ms each time); a file replaced or touched since is read again
_READ: dict[tuple, object] = {}


def read_model_description(fmu_path: Path | str, require_model_exchange: bool = True):
    """fmpy's model description, with our errors for missing, broken or non-ME FMUs.

    Read once per file version and process (its path, inode, size and mtime): treat it as read-only.
    """
    from fmpy import read_model_description as _read

    fmu_path = Path(fmu_path)
    if not fmu_path.exists():
        raise FmuError(f"{fmu_path}: no such FMU file")
    st = fmu_path.stat()
    key = (str(fmu_path.resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    md = _READ.get(key)
    if md is None:
        check_archive(fmu_path)          # hostile zips: before fmpy opens it
        try:
            md = _read(str(fmu_path), validate=False)
        except Exception as exc:  # fmpy raises plain exceptions for broken zips/XML
            raise FmuError(f"{fmu_path}: cannot read modelDescription.xml: {exc}") from exc
        if len(_READ) > 32:
            _READ.clear()
        _READ[key] = md
    if require_model_exchange:
        require_model_exchange_in(md, fmu_path)
    return md


def require_model_exchange_in(md, fmu_path: Path | str) -> None:
    """An :class:`FmuError` unless the FMU described by ``md`` offers model exchange."""
    if md.modelExchange is None:
        kinds = [k for k in ("coSimulation", "scheduledExecution") if getattr(md, k, None)]
        hint = ("; a co-simulation FMU is stepped by ilc.plant.co_simulation.CoSimPlant (ilc.plant.factory.open_fmu "
                "picks; a campaign does so by itself)" if md.coSimulation is not None
                else ": re-export it with model exchange or co-simulation enabled")
        raise FmuError(f"{fmu_path}: the FMU offers no model exchange (only {', '.join(kinds) or 'nothing'}){hint}")


def interface_flags(fmu_path: Path | str) -> dict[str, dict[str, str]]:
    """The attributes of each interface element (``ModelExchange``, ``CoSimulation``), read from the XML.

    fmpy 0.3.32 does not keep FMI 3.0's ``providesDirectionalDerivatives``
    (plural), so read the attributes ourselves, for both versions.
    """
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return {el.tag: dict(el.attrib) for el in root
            if el.tag in ("ModelExchange", "CoSimulation", "ScheduledExecution")}




def flag(attrs: dict[str, str], *names: str) -> bool:
    """Whether any of the attributes ``names`` (spellings differ between FMI versions) is true."""
    return any(attrs.get(n) in ("true", "1") for n in names)


#: ``u[2]``, ``T[1,3]``: an element of an array, 1-based
_ELEMENT = re.compile(r"^(?P<base>.+)\[(?P<idx>\s*\d+\s*(?:,\s*\d+\s*)*)\]$")


# ------------------------------------------------------------------ units
#: the exponents our SI keeps, in FMI's order; rad is turned into revolutions, a count (dimensionless)
BASE = ("kg", "m", "s", "A", "K", "mol", "cd")
PINT_DIMENSIONS = {"[mass]": "kg", "[length]": "m", "[time]": "s", "[current]": "A",
              "[temperature]": "K", "[substance]": "mol", "[luminosity]": "cd"}
_PINT_UNITS = {"kg": "kilogram", "m": "meter", "s": "second", "A": "ampere", "K": "kelvin",
               "mol": "mole", "cd": "candela"}

#: the generationTool prefix of FMUs from :mod:`ilc.export` (see :func:`si_by_rule`)
ILC_EXPORT_TOOL = "ilc.export"

#: expected dimension of each signal role, as exponents over :data:`BASE`
ROLE_DIMENSIONS = {"u": {"s": -1}, "x": {"m": 1}, "p": {"kg": 1, "m": -1, "s": -2}}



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

    Each ``rad`` exponent r contributes (2π)^-r: angles count in
    revolutions (:func:`ilc.units.revolutions_per_pint`, the one rule).
    """
    dims = {k: int(getattr(base, k, 0) or 0) for k in BASE}
    rad = int(getattr(base, "rad", 0) or 0)
    src = " * ".join([f"{_PINT_UNITS[k]}**{e}" for k, e in dims.items() if e] + ([f"radian**{rad}"] if rad else [])) or "dimensionless"
    per = revolutions_per_pint(registry().Quantity(1.0, src))  # 1 for rad = 0; (2π)^-rad otherwise
    factor = float(base.factor) * per
    offset = float(getattr(base, "offset", 0.0) or 0.0) * per
    return Conversion(name, factor, offset, _dims_tuple(dims))


def _modelica_to_pint(unit: str) -> str:
    """Modelica's unit syntax (``m3``, ``kg.m2``, ``s-1``, ``rev/min``) in pint's (``m**3``, ``kg*m**2``, ...)."""
    s = re.sub(r"(?<![A-Za-z_])rev(?![A-Za-z_])", "revolution", unit)
    s = re.sub(r"([A-Za-z_]+)(-?\d+)", r"\1**\2", s)
    return s.replace(".", "*")


def from_pint(name: str, unit: str, source: str = "campaign") -> Conversion:
    """The conversion of a unit written as text (``'1/min'``, ``'bar'``, ``'rpm'``), by pint.

    Angles count in revolutions (``rpm`` and ``1/min`` are both 1/60 1/s,
    :func:`ilc.units.si_conversion`, the rule campaigns follow too); offsets
    (``degC``) are kept.  Raises :class:`ValueError` if
    pint does not know it.
    """
    try:
        try:
            q = registry().Quantity(1.0, unit)
        except Exception:  # pint raises several types; try Modelica's syntax (what FMUs write)
            unit = _modelica_to_pint(unit)
            q = registry().Quantity(1.0, unit)
        factor, offset = si_conversion(unit)    # the one rule for angles (revolutions)
    except Exception as exc:  # pint raises several types for unknown or malformed units
        raise ValueError(f"pint cannot read the unit {name!r} ({exc})") from None
    dims = {}
    for d, e in q.dimensionality.items():
        if d not in PINT_DIMENSIONS:
            raise ValueError(f"unit {unit!r} has the dimension {d}, which FMI has no base unit for")
        dims[PINT_DIMENSIONS[d]] = int(e)
    return Conversion(name, factor, offset, _dims_tuple(dims), source)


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
                    f"{what}: {variable.name!r} declares no unit and none is given for it; give it: {fix}")
            conv = Conversion("", 1.0, 0.0, _dims_tuple(expected or {}), "si-rule")
    if expected is not None and conv.source != "si-rule" and not conv.matches(expected):
        raise FmuError(
            f"{what}: {variable.name!r} has the unit {conv.unit!r} ({dimension_text(conv.dimensions)}), "
            f"expected a unit of {dimension_text(expected)}")
    return conv


# ------------------------------------------------------------- variables

class FmuDescription:
    """An FMU's model description with the lookups the workbench needs.

    One rule set for names: :meth:`problem` says what is wrong with a name
    in a role, or None; :meth:`bind` raises it as :class:`FmuError`.
    """

    def __init__(self, fmu_path: Path | str, require_model_exchange: bool = True):
        self.path = Path(fmu_path)
        self.md = read_model_description(self.path, require_model_exchange)
        self.variables = {v.name: v for v in self.md.modelVariables}

    @property
    def name(self) -> str:
        """The FMU as messages show it: relative to the working directory when below it."""
        return display_path(self.path)

    @property
    def fmi_version(self) -> str:
        return self.md.fmiVersion

    @property
    def n_states(self) -> int:
        return self.md.numberOfContinuousStates

    @cached_property
    def interfaces(self) -> dict[str, dict[str, str]]:
        return interface_flags(self.path)

    @property
    def flags(self) -> dict[str, bool]:
        me = self.interfaces.get("ModelExchange", {})
        return {k: v in ("true", "1") for k, v in me.items() if v in ("true", "false", "1", "0")}

    @property
    def has_model_exchange(self) -> bool:
        return self.md.modelExchange is not None

    @property
    def cosimulation_only(self) -> bool:
        """Offers co-simulation and no model exchange: stepped by ``doStep`` (:mod:`ilc.plant.co_simulation`)."""
        return self.md.modelExchange is None and self.md.coSimulation is not None

    @property
    def provides_directional(self) -> bool:
        return flag(self.interfaces.get("ModelExchange", {}),
                     "providesDirectionalDerivatives", "providesDirectionalDerivative")

    @property
    def can_save_state(self) -> bool:
        """Whether the interface in use (model exchange, else co-simulation) can get and set its state."""
        attrs = self.interfaces.get("ModelExchange" if self.has_model_exchange else "CoSimulation", {})
        return flag(attrs, "canGetAndSetFMUState", "canGetAndSetFMUstate")

    @property
    def parameter_names(self) -> list[str]:
        return [n for n, v in self.variables.items() if v.causality in PARAMETER_CAUSALITIES]

    @property
    def state_names(self) -> tuple[str, ...]:
        names = []
        for d in self.md.derivatives:
            state = d.variable.derivative
            names.append(state.name if state is not None else d.variable.name)
        return tuple(names)

    # -- names and array elements -------------------------------------------------

    def lookup(self, name: str):
        """``(variable, index, size)`` for ``name`` (``index`` None for a scalar), or a problem text."""
        v = self.variables.get(name)
        if v is not None:
            shape = tuple(getattr(v, "shape", ()) or ())
            if shape:
                first = f"{name}[{','.join('1' * len(shape))}]"
                return (f"found {name!r}, an array of shape {list(shape)}; bind one element, e.g. {first}")
            return v, None, 1
        m = _ELEMENT.match(name)
        if m is None:
            return None
        base, idx = m.group("base"), [int(i) for i in m.group("idx").split(",")]
        arr = self.variables.get(base)
        if arr is None or not getattr(arr, "shape", ()):
            flat = sorted(n for n in self.variables if n.startswith(base + "["))
            if flat:  # FMI 2.0 flattened array: the elements are scalar variables
                return (f"found {name!r}, which it does not have; {base} has the elements "
                        f"{', '.join(flat[:6])}{' ...' if len(flat) > 6 else ''}")
            return None
        shape = tuple(arr.shape)
        if len(idx) != len(shape) or any(not 1 <= i <= n for i, n in zip(idx, shape)):
            return (f"found {name!r}, outside {base}'s shape {list(shape)} "
                    f"(indices 1..{shape[0]}" + (" per dimension" if len(shape) > 1 else "") + ")")
        flat_index = 0
        for i, n in zip(idx, shape):  # row-major, as FMI 3.0 serialises arrays
            flat_index = flat_index * n + (i - 1)
        return arr, flat_index, math.prod(shape)

    def problem(self, name: str, kind: str) -> str | None:
        """What is wrong with ``name`` as ``kind`` ("input", "output", "record", "parameter"), or None.

        Worded ``expected ..., found ...`` with the closest names of the FMU.
        """
        noun = "a parameter" if kind == "parameter" else "an input" if kind == "input" else "a variable"
        hit = self.lookup(name)
        if isinstance(hit, str):
            return f"expected {noun} of {self.name}, {hit}"
        if hit is None:
            pool = self.parameter_names if kind == "parameter" and self.parameter_names else list(self.variables)
            close = closest_names(name, pool)
            hint = f"; closest: {', '.join(close)}" if close else ""
            return f"expected {noun} of {self.name}, found {name!r}, which it does not have{hint}"
        v = hit[0]
        if kind == "parameter":
            if v.causality not in PARAMETER_CAUSALITIES:
                return f"expected a parameter of {self.name}, found {name!r}, which has causality {v.causality!r}"
            return None
        if kind == "input" and v.causality != "input":
            return (f"expected an input of {self.name} for role u, found {name!r}, which has causality "
                    f"{v.causality!r}")
        if v.type not in REAL_TYPES:
            return f"expected a real variable of {self.name}, found {name!r}, which is {v.type}"
        return None

    def fit_problem(self, name: str) -> str | None:
        """What keeps parameter ``name`` from being fitted (``model.fit`` scales it: a real one with a finite,
        non-zero start), or None; a name :meth:`problem` refuses as a parameter is refused with its text."""
        problem = self.problem(name, "parameter")
        v = self.variables.get(name)
        if problem is not None or v is None:     # v None: an element of an array, judged by problem()
            return problem
        if v.type not in REAL_TYPES:
            return f"expected a real parameter of {self.name} to fit, found {name!r}, which is {v.type}"
        start = self.start_si(name)
        if not (math.isfinite(start) and start != 0):
            return (f"expected a parameter of {self.name} with a finite, non-zero start value to fit (the fit scales "
                    f"it), found {name!r} with start {v.start!r}")
        return None

    def unit_of(self, what: str, name: str, campaign_scale: float | None = None,
                expected: dict[str, int] | None = None, how: str = "") -> Conversion:
        """The unit of variable ``name`` for key ``what``: the campaign's scale, else :func:`resolve`."""
        hit = self.lookup(name)
        if not isinstance(hit, tuple):
            raise FmuError(f"{what}: {self.problem(name, 'record')}")
        if campaign_scale is not None:
            return Conversion("", float(campaign_scale), 0.0, (), "campaign")
        return resolve(self.md, hit[0], what, expected=expected,
                       how=how or f"{what}: {{name: {name}, unit: <unit>}}")

    def parameter(self, name: str, parameter_map: Mapping[str, VarSpec] | None = None) -> tuple[int, Conversion, str]:
        """``(vr, Conversion, FMI type)`` of the parameter that campaign name ``name`` maps to.

        ``parameter_map`` renames (a mould written for another FMU) and may
        give a unit; else the FMU's declared unit; a parameter that declares
        none takes the SI value as it is (the campaign checks have matched its
        dimension: :mod:`ilc.campaign.checks`).  :class:`FmuError` names the
        campaign name and the FMU's when it is not a parameter.
        """
        spec = (parameter_map or {}).get(name, VarSpec(name))
        problem = self.problem(spec.name, "parameter")
        if problem is not None:
            what = f"parameter {name}" + (f" (mapped to {spec.name})" if spec.name != name else "")
            raise FmuError(f"{what}: {problem}")
        v = self.variables[spec.name]
        conv = (Conversion("", float(spec.scale), 0.0, (), "campaign") if spec.scale is not None
                else conversion(self.md, v) or Conversion(""))
        return v.valueReference, conv, v.type

    def start_si(self, name: str, parameter_map: Mapping[str, VarSpec] | None = None) -> float:
        """The SI start value of the parameter campaign name ``name`` maps to (:meth:`parameter`); NaN when it has
        none or none that reads as a number."""
        spec = (parameter_map or {}).get(name, VarSpec(name))
        _, conv, _ = self.parameter(name, parameter_map)
        try:
            return float(conv.to_si(float(self.variables[spec.name].start)))
        except (TypeError, ValueError):
            return float("nan")

    def bind(self, what: str, spec: VarSpec, kind: str, role: str | None = None, how: str = "") -> BoundVariable:
        """Find ``spec`` as ``kind`` with its unit; :class:`FmuError` naming ``what`` if it is not there.

        ``role`` ("u", "x", "p") also checks the unit's dimension against the role's.
        """
        problem = self.problem(spec.name, kind)
        if problem is not None:
            raise FmuError(f"{what}: {problem}")
        v, index, size = self.lookup(spec.name)
        how = how or (f"{{name: {spec.name}, unit: <unit>}} in the campaign, "
                      f"or VarSpec({spec.name!r}, scale) with SI = FMU value * scale")
        conv = self.unit_of(what, spec.name, spec.scale, ROLE_DIMENSIONS.get(role) if role else None, how)
        return BoundVariable(spec.name, v.valueReference, conv.factor, conv.offset, index, size, conv.unit)
