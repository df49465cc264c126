"""What an FMU says about itself: its model description, capabilities, units and variables.

The layer under everything that touches an FMU, and pure: nothing here
instantiates one.  The plant (:mod:`ilc.plant`) binds its roles through it,
and the campaign checks (:mod:`ilc.campaign.checks`) validate names against
it, so both apply the same rules:

* a role or a recorded variable must be a real variable of the FMU, the input
  role ``u`` an input;
* a parameter must have causality ``parameter`` (or ``structuralParameter``);
* an unknown name gets the three closest names of the FMU.

Units: each bound variable has a ``scale`` with ``SI value = FMU value *
scale``, from the campaign's explicit unit or else from the unit
definitions the FMU declares.
"""

from __future__ import annotations

import difflib
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Sequence

from ilc.errors import FmuError

#: causalities that may be set as parameters
PARAMETER_CAUSALITIES = ("parameter", "structuralParameter")
#: FMI types that hold a real number
REAL_TYPES = ("Real", "Float64", "Float32")


@dataclass(frozen=True)
class VarSpec:
    """An FMU variable asked for by name: ``SI value = FMU value * scale``."""

    name: str
    scale: float | None = None  #: None: from the FMU's unit definition


@dataclass(frozen=True)
class BoundVariable:
    """A variable found in the FMU: its value reference and unit scale."""

    name: str
    vr: int
    scale: float


def closest_names(name: str, candidates: Sequence[str], n: int = 3) -> list[str]:
    """The ``n`` names in ``candidates`` closest to ``name`` (for error messages)."""
    return difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.3)


def read_model_description(fmu_path: Path | str, require_model_exchange: bool = True):
    """fmpy's model description, with our errors for missing, broken or non-ME FMUs."""
    from fmpy import read_model_description as _read

    fmu_path = Path(fmu_path)
    if not fmu_path.exists():
        raise FmuError(f"{fmu_path}: no such FMU file")
    try:
        md = _read(str(fmu_path), validate=False)
    except Exception as exc:  # fmpy raises plain exceptions for broken zips/XML
        raise FmuError(f"{fmu_path}: cannot read modelDescription.xml: {exc}") from exc
    if require_model_exchange and md.modelExchange is None:
        kinds = [k for k in ("coSimulation", "scheduledExecution") if getattr(md, k, None)]
        raise FmuError(
            f"{fmu_path}: the FMU offers no model exchange (only {', '.join(kinds) or 'nothing'}); "
            "the workbench integrates the model itself at the controller's sample time, "
            "so it needs a model-exchange FMU: re-export it with model exchange enabled"
        )
    return md


def model_exchange_flags(fmu_path: Path | str) -> dict[str, bool]:
    """The boolean capability flags of ``<ModelExchange>``, read from the XML.

    fmpy 0.3.32 does not keep FMI 3.0's ``providesDirectionalDerivatives``
    (plural), so read the attributes ourselves, for both versions.
    """
    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    me = root.find("ModelExchange")
    if me is None:
        return {}
    return {k: v in ("true", "1") for k, v in me.attrib.items() if v in ("true", "false", "1", "0")}


def unit_scale(md, variable) -> float:
    """Factor from the variable's declared unit to SI, or 1 if it declares none."""
    unit = getattr(variable, "unit", None) or (
        variable.declaredType.unit if getattr(variable, "declaredType", None) else None
    )
    if not unit:
        return 1.0
    for u in md.unitDefinitions or []:
        if u.name == unit and u.baseUnit is not None:
            if getattr(u.baseUnit, "offset", 0.0):
                raise FmuError(
                    f"unit {unit!r} of {variable.name!r} has an offset to SI; "
                    "map the variable with an explicit unit in the campaign instead"
                )
            return float(u.baseUnit.factor)
    return 1.0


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
        return self.path.name

    @property
    def fmi_version(self) -> str:
        return self.md.fmiVersion

    @property
    def n_states(self) -> int:
        return self.md.numberOfContinuousStates

    @cached_property
    def flags(self) -> dict[str, bool]:
        return model_exchange_flags(self.path)

    @property
    def provides_directional(self) -> bool:
        f = self.flags
        return f.get("providesDirectionalDerivatives", f.get("providesDirectionalDerivative", False))

    @property
    def can_save_state(self) -> bool:
        return self.flags.get("canGetAndSetFMUState", self.flags.get("canGetAndSetFMUstate", False))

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

    def problem(self, name: str, kind: str) -> str | None:
        """What is wrong with ``name`` as ``kind`` ("input", "output", "record", "parameter"), or None.

        Worded ``expected ..., found ...`` with the closest names of the FMU.
        """
        v = self.variables.get(name)
        noun = "a parameter" if kind == "parameter" else "an input" if kind == "input" else "a variable"
        if v is None:
            pool = self.parameter_names if kind == "parameter" and self.parameter_names else list(self.variables)
            close = closest_names(name, pool)
            hint = f"; closest: {', '.join(close)}" if close else ""
            return f"expected {noun} of {self.name}, found {name!r}, which it does not have{hint}"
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

    def bind(self, what: str, spec: VarSpec, kind: str) -> BoundVariable:
        """Find ``spec`` as ``kind``, with its unit scale; :class:`FmuError` naming ``what`` if it is not there."""
        problem = self.problem(spec.name, kind)
        if problem is not None:
            raise FmuError(f"{what}: {problem}")
        v = self.variables[spec.name]
        scale = spec.scale if spec.scale is not None else unit_scale(self.md, v)
        return BoundVariable(spec.name, v.valueReference, float(scale))
