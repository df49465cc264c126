"""``ilc inspect FMU``: what an FMU offers, and a ``plant:`` block to start a campaign from.

Reads only the model description (nothing is instantiated): the FMI version
and interfaces, every variable (causality, variability, unit, start,
description), the capabilities that decide how the workbench can use it
(directional derivatives, get/set state, event indicators), and a guessed
role mapping written as a ready-to-paste ``plant:`` block.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from ilc.errors import FmuError
from ilc.plant.description import (ROLE_DIMENSIONS, Conversion, conversion, declared_unit, flag, interface_flags,
                                   read_model_description, si_by_rule)


@dataclass(frozen=True)
class VariableInfo:
    name: str
    type: str
    causality: str
    variability: str
    unit: str
    start: str
    description: str
    shape: tuple[int, ...] = ()
    conversion: Conversion | None = None


@dataclass(frozen=True)
class Interface:
    """One interface element (ModelExchange or CoSimulation) and its capability flags."""

    kind: str
    model_identifier: str
    directional_derivatives: bool
    get_set_state: bool
    flags: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class FmuSummary:
    path: Path
    fmi_version: str
    model_name: str
    generation_tool: str
    interfaces: tuple[Interface, ...]
    n_states: int
    n_event_indicators: int
    variables: tuple[VariableInfo, ...]
    si_by_rule: bool

    def interface(self, kind: str) -> Interface | None:
        return next((i for i in self.interfaces if i.kind == kind), None)


def summarise(fmu_path: Path | str) -> FmuSummary:
    """Read ``fmu_path``'s model description into an :class:`FmuSummary`."""
    fmu_path = Path(fmu_path)
    md = read_model_description(fmu_path, require_model_exchange=False)   # our errors, hostile zips refused
    raw = interface_flags(fmu_path)
    interfaces = tuple(
        Interface(kind, flags.get("modelIdentifier", ""),
                  flag(flags, "providesDirectionalDerivative", "providesDirectionalDerivatives"),
                  flag(flags, "canGetAndSetFMUstate", "canGetAndSetFMUState"), flags)
        for kind, flags in raw.items())
    variables = []
    for v in md.modelVariables:
        try:
            conv = conversion(md, v) if v.type in ("Real", "Float64", "Float32") else None
        except FmuError:
            conv = None
        variables.append(VariableInfo(
            v.name, v.type, v.causality or "local", v.variability or "", declared_unit(v) or "",
            "" if v.start is None else str(v.start), v.description or "",
            tuple(getattr(v, "shape", ()) or ()), conv))
    return FmuSummary(fmu_path, md.fmiVersion, md.modelName or "", md.generationTool or "",
                      interfaces, md.numberOfContinuousStates, md.numberOfEventIndicators or 0,
                      tuple(variables), si_by_rule(md))


# ---------------------------------------------------------------- guessed roles

_NAME_HINTS = {
    "u": re.compile(r"(^u$|cmd|command|speed|^n|set)", re.I),
    "x": re.compile(r"(^x$|pos|stroke|^s|ram)", re.I),
    "p": re.compile(r"(^p$|hyd|press|^p)", re.I),
}


def _score(role: str, var: VariableInfo, si: bool) -> tuple[int, int]:
    dims_ok = var.conversion is not None and var.conversion.matches(ROLE_DIMENSIONS[role])
    undeclared = var.conversion is None
    return (2 if dims_ok else (1 if undeclared else 0), 1 if _NAME_HINTS[role].search(var.name) else 0)


def guess_roles(summary: FmuSummary) -> dict[str, VariableInfo | None]:
    """The likeliest input for ``u`` and outputs for ``x`` and ``p``: by unit dimension, then by name."""
    reals = [v for v in summary.variables if v.type in ("Real", "Float64", "Float32")]
    inputs = [v for v in reals if v.causality == "input"]
    outputs = [v for v in reals if v.causality == "output"]
    out: dict[str, VariableInfo | None] = {}
    best = max(inputs, key=lambda v: _score("u", v, summary.si_by_rule), default=None)
    out["u"] = best
    taken = set()
    for role in ("x", "p"):
        cands = [v for v in outputs if v.name not in taken]
        pick = max(cands, key=lambda v: _score(role, v, summary.si_by_rule), default=None)
        if pick is not None and _score(role, pick, summary.si_by_rule)[0] == 0:
            pick = None  # a unit of the wrong dimension is never the role
        out[role] = pick
        if pick is not None:
            taken.add(pick.name)
    return out


def _yaml(name: str) -> str:
    """``name`` as a YAML scalar that survives pasting (``Zone.T[2]`` needs quotes in a list)."""
    return name if re.fullmatch(r"[A-Za-z_][\w.]*", name) else "'" + name.replace("'", "''") + "'"


def _scalar_name(v: VariableInfo) -> str:
    return _yaml(f"{v.name}[1]" if v.shape else v.name)


def is_internal(v: VariableInfo) -> bool:
    """A variable the exporter made for itself: a derivative ``der(...)`` or a casadi ``_assign_*`` helper."""
    return v.name.startswith(("der(", "_assign_", "__")) or v.causality == "independent"


#: the order variables are listed in: what a campaign binds first
_CAUSALITY_ORDER = {"input": 0, "output": 1, "parameter": 2, "calculatedParameter": 3, "structuralParameter": 3,
                    "local": 4, "independent": 5}


def plant_block(summary: FmuSummary, default: bool = False) -> str:
    """A ``plant:`` block for a campaign file, with the guessed roles and what to check.

    ``default``: the FMU is the shipped model (``plant.fmu: default``), wherever it was built.
    """
    roles = guess_roles(summary)
    fmu_line = ("  fmu: default                    # the shipped model InjectionUnit, built when first needed"
                if default else f"  fmu: {_yaml(summary.path.name)}            # copy it beside the campaign file, "
                                "or give its path (relative to the campaign file)")
    lines = ["plant:", fmu_line]
    me, cs = summary.interface("ModelExchange"), summary.interface("CoSimulation")
    if me is None and cs is not None:
        lines.append("  # co-simulation only: stepped with doStep per sample"
                     + ("; linearised from its saved state: set ilc.linearisation.method: reference"
                        if cs.get_set_state else "; it cannot save its state, so give a model-exchange "
                        "FMU for the linearisation under model:"))
    lines.append("  roles:")
    for role, what in (("u", "speed command"), ("x", "ram position"), ("p", "hydraulic pressure")):
        v = roles[role]
        if v is None:
            lines.append(f"    {role}: <name>          # {what}: no candidate found, pick one from the table")
            continue
        name = _scalar_name(v)
        if v.conversion is None and not summary.si_by_rule:
            unit = {"u": "1/min", "x": "mm", "p": "bar"}[role]
            lines.append(f"    {role}: {{name: {name}, unit: {unit}}}   # {what}: declares no unit; check it")
        else:
            lines.append(f"    {role}: {name}" + (f"              # {what}, {v.unit}" if v.unit else f"   # {what}"))
    chosen = {v.name for v in roles.values() if v is not None}
    rest = [v for v in summary.variables if v.causality == "output" and v.name not in chosen
            and v.type in ("Real", "Float64", "Float32") and not v.shape]
    lines.append(f"  record: [{', '.join(_yaml(v.name) for v in rest)}]")
    params = [v for v in summary.variables if v.causality == "parameter"]
    lines.append(f"  parameters: {{}}              # {len(params)} parameters, see the table")
    lines.append("  # parameter_map: {mould.K_melt: <its name>}   # if the mould's names differ")
    return "\n".join(lines)


def render(summary: FmuSummary, all_variables: bool = False, default: bool = False) -> str:
    """The whole report as text: inputs, outputs and parameters first, then the other variables;
    the exporter's internals (:func:`is_internal`) only with ``all_variables``."""
    lines = [f"{summary.path}", f"  FMI {summary.fmi_version}, model {summary.model_name!r}, "
             f"generated by {summary.generation_tool or '(not stated)'}"]
    for i in summary.interfaces:
        lines.append(f"  {i.kind} ({i.model_identifier}): directional derivatives "
                     f"{'yes' if i.directional_derivatives else 'no'}, get/set state "
                     f"{'yes' if i.get_set_state else 'no'}")
    if not summary.interfaces:
        lines.append("  no interface offered")
    lines.append(f"  continuous states: {summary.n_states}, event indicators: {summary.n_event_indicators}")
    if summary.si_by_rule:
        lines.append("  variables without a unit are SI (an FMU from ilc.export)")
    lines.append("")
    head = ("name", "causality", "variability", "type", "unit", "start", "description")
    shown = [v for v in summary.variables if all_variables or not is_internal(v)]
    shown.sort(key=lambda v: _CAUSALITY_ORDER.get(v.causality, 6))      # stable: the FMU's order within
    rows = [(v.name + (f" {list(v.shape)}" if v.shape else ""), v.causality, v.variability, v.type,
             v.unit, v.start if len(v.start) <= 14 else v.start[:13] + "…", v.description)
            for v in shown]
    widths = [max(len(h), *(len(r[k]) for r in rows)) if rows else len(h) for k, h in enumerate(head)]
    widths[-1] = 0
    for r in (head, *rows):
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
    hidden = len(summary.variables) - len(shown)
    if hidden:
        lines.append(f"  ({hidden} internal variables, der(...) and _assign_*, not shown: --all lists them)")
    lines += ["", "A plant: block to start from (guessed roles; check them):", "",
              plant_block(summary, default=default)]
    return "\n".join(lines)
