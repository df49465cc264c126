"""Explicit ODE → FMI 3.0 model-exchange FMU (casadi ``DaeBuilder`` + gcc).

``DaeBuilder.export_fmu`` writes the C sources and ``modelDescription.xml``;
this module fixes what casadi 3.8.2 gets wrong for fmpy (``fmus/README.md``,
"Traps handled"), compiles with gcc itself and zips the archive:

* every state gets ``initial="exact"`` and its start, otherwise casadi
  exports it as calculated without a start and fmpy refuses to set it;
* ``fmi3GetEventIndicators`` returns ``fmi3Fatal`` when the model has no
  event indicators, which kills fmpy's fixed-step solvers: patched to OK;
* casadi's own ``compile_fmu`` omits ``-lm`` and optimisation: gcc is run
  here with ``-O3 ... -lm``;
* casadi declares helper variables ``__assign__der(x)__``, illegal under the
  structured naming convention, and lists outputs that are states with
  ``initial="exact"`` as initial unknowns: both are fixed in the XML so that
  ``fmpy.validation`` passes;
* the source hash is written to ``resources/ilc_source_hash.txt`` and into
  ``generationTool`` so that :mod:`ilc.export.build` can skip rebuilds;
* casadi writes no units: each variable gets the ``unit`` and
  ``displayUnit`` of its Modelica type, and ``<UnitDefinitions>`` declares
  them (:mod:`ilc.export.units`), so that a campaign's parameters can be
  checked against the FMU's dimensions.

Not provided by the FMU: ``getFMUState`` (save and restore ``t, x, u`` with
setTime/setContinuousStates; complete for a model without discrete states).
"""

from __future__ import annotations

import contextlib
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import casadi as ca

from ilc.errors import ModelicaError

from .build import HASH_RESOURCE    # one home: where build_fmu reads it back
from .explicit import ExplicitOde
from .units import unit_definitions

GENERATION_TOOL = "ilc.export (pymoca + casadi DaeBuilder)"

_NO_EVENTS_FATAL = "  // No zero crossings\n  return fmi3Fatal;"
_NO_EVENTS_OK = ("  // No zero crossings: nothing to report (patched by ilc.export; casadi "
                 "returned fatal)\n  (void)instance; (void)eventIndicators;\n  return fmi3OK;")


def model_identifier(model_name: str) -> str:
    """A C identifier for the FMU from the dotted Modelica name."""
    ident = re.sub(r"\W", "_", model_name)
    return ident if ident[:1].isalpha() else "m_" + ident


def _dae_builder(ode: ExplicitOde, identifier: str) -> ca.DaeBuilder:
    """The DaeBuilder with the flattened Modelica names as FMU variable names."""
    d = ca.DaeBuilder(identifier)
    t = d.add("time", "independent")
    p = [d.add(n, "parameter", "tunable", {"start": v}) for n, v in zip(ode.parameters, ode.p0)]
    u = [d.add(n, "input", {"start": v}) for n, v in zip(ode.inputs, ode.u0)]
    x = [d.add(n, {"initial": "exact", "start": v}) for n, v in zip(ode.states, ode.x0)]
    # Only outputs among the algebraic variables: casadi's wrapper evaluates
    # state derivatives and outputs only, so a local would read as a stale 0.
    alg_names = [n for n in ode.algebraics if n in set(ode.outputs)]
    # One SX function for everything: the C code evaluates it as one flat
    # block and casadi derives the directional derivatives through it.
    f = ca.Function("ilc_model", [ode.time, ode.x, ode.u, ode.p],
                    [ca.vertcat(ode.ode, *[ode.algebraics[n] for n in alg_names])])
    out = f(t, ca.vertcat(*x) if x else ca.MX(0, 1), ca.vertcat(*u) if u else ca.MX(0, 1),
            ca.vertcat(*p) if p else ca.MX(0, 1))
    for i, xi in enumerate(x):
        d.eq(d.der(xi), out[i])
    for k, n in enumerate(alg_names):
        d.eq(d.add(n, "output"), out[len(x) + k])
    for n in ode.outputs:
        if n in ode.states:
            d.set_causality(n, "output")
        elif n not in ode.algebraics:
            raise ModelicaError(f"output '{n}' is neither a state nor an algebraic variable "
                                "of the model; outputs must be Real variables")
    return d


def _patch_wrapper(path: Path) -> None:
    text = path.read_text()
    if _NO_EVENTS_FATAL in text:
        text = text.replace(_NO_EVENTS_FATAL, _NO_EVENTS_OK)
    elif "return fmi3Fatal;\n#endif\n}" in text:
        raise ModelicaError(f"{path}: casadi's fmi3GetEventIndicators changed; update the patch "
                            "in ilc/export/fmu.py")
    path.write_text(text)


def _add_units(root, units: dict[str, tuple[str, str | None]]) -> None:
    """Give each variable its unit (and display unit) and declare them in ``<UnitDefinitions>``."""
    used = {}
    for var in root.find("ModelVariables"):
        name = var.get("name")
        if var.tag == "Float64" and name in units:
            unit, display = units[name]
            var.set("unit", unit)
            if display and display != unit:
                var.set("displayUnit", display)
            used[name] = (unit, display)
    if not used:
        return
    # schema order: ModelExchange / CoSimulation first, then UnitDefinitions
    position = max(i for i, child in enumerate(root)
                   if child.tag in ("ModelExchange", "CoSimulation", "ScheduledExecution")) + 1
    root.insert(position, unit_definitions(used))


def _fix_model_description(path: Path, source_hash: str, description: str,
                           units: dict[str, tuple[str, str | None]] | None = None,
                           descriptions: dict[str, str] | None = None) -> None:
    tree = ElementTree.parse(path)
    root = tree.getroot()
    root.set("generationTool", GENERATION_TOOL)
    root.set("description", f"{description} [ilc source sha256 {source_hash}]")
    _add_units(root, units or {})
    exact = set()
    for var in root.find("ModelVariables"):
        name = var.get("name")
        if descriptions and name in descriptions and not var.get("description"):
            var.set("description", descriptions[name])   # the Modelica description string
        if name.startswith("__assign__"):
            # casadi-internal helper; only the name is illegal, the vr stays.
            var.set("name", "_assign_" + re.sub(r"\W", "_", name[len("__assign__"):]).strip("_"))
        if var.get("initial") == "exact":
            exact.add(var.get("valueReference"))
    structure = root.find("ModelStructure")
    for unknown in list(structure.findall("InitialUnknown")):
        if unknown.get("valueReference") in exact:
            structure.remove(unknown)
    ElementTree.indent(tree, "    ")
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def _fmi3_include_dir() -> Path:
    import fmpy

    inc = Path(fmpy.__file__).parent / "c-code"
    if not (inc / "fmi3Functions.h").is_file():
        raise ModelicaError(f"{inc}: FMI 3 headers (fmi3Functions.h) not found in fmpy; "
                            "reinstall fmpy==0.3.32")
    return inc


def _compile(build: Path, identifier: str, sources: list[str]) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise ModelicaError("no C compiler (gcc) on PATH; install gcc to build FMUs")
    lib = build / f"{identifier}.so"
    cmd = [cc, "-O3", "-fPIC", "-shared", "-I", str(_fmi3_include_dir()),
           *[str(build / s) for s in sources], "-o", str(lib), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ModelicaError(f"gcc failed on the generated FMU sources in {build}:\n{proc.stderr}")
    return lib


def write_fmu(ode: ExplicitOde, model_name: str, build: Path, fmu_path: Path,
              source_hash: str, description: str = "",
              units: dict[str, tuple[str, str | None]] | None = None,
              descriptions: dict[str, str] | None = None) -> Path:
    """Export ``ode`` as an FMU at ``fmu_path``, using the empty directory ``build``.

    ``units`` maps variable names to ``(unit, displayUnit)``
    (:func:`ilc.export.parse.variable_units`); without it the FMU declares none.
    """
    if sys.platform != "linux":
        raise ModelicaError(f"FMU export builds linux binaries only, this is {sys.platform}")
    identifier = model_identifier(model_name)
    d = _dae_builder(ode, identifier)
    with contextlib.chdir(build):  # export_fmu writes into the working directory
        files = d.export_fmu({"no_warning": True, "with_serialization": False})
    _patch_wrapper(build / f"{identifier}_wrap.c")
    _fix_model_description(build / "modelDescription.xml", source_hash,
                           description or f"{model_name}, exported from Modelica", units, descriptions)
    lib = _compile(build, identifier, [f for f in files if f.endswith(".c")])
    (build / "ilc_source_hash.txt").write_text(source_hash + "\n")
    files = {**files, lib.name: f"binaries/x86_64-linux/{lib.name}",
             "ilc_source_hash.txt": HASH_RESOURCE}
    with zipfile.ZipFile(fmu_path, "w", zipfile.ZIP_DEFLATED) as z:
        for local, arc in files.items():
            z.write(build / local, arc.removeprefix("./"))
    return fmu_path
