"""Build the event test FMUs (FMI 2.0 and 3.0 model exchange) from C with gcc.

One C file per model family in ``events/`` implements ``events/model.h``;
``events/fmi2.c`` or ``events/fmi3.c`` wraps it into the FMI API.  Every
variable is a Real/Float64 stored at its value reference, so the tables
below must match the ``enum`` at the top of each model's C file.

Models (all small and exact, so analytic answers exist):

``ball``        bouncing ball, one state event (indicator ``h``), restitution ``e``,
                input ``u`` an extra acceleration; at rest (final) once a rebound is
                slower than ``v_min``
``endstop``     a mass behind a force lag ``tau der(F) = u - F`` against a hard stop at
                ``x_stop``: plastic impact, held there while ``F > 0``, released when
                ``F <= 0`` (two indicators); outputs ``x`` and ``p = F / area``
``staircase``   time events (nextEventTime) every ``period``; ``count`` and
                ``der(x) = count``
``hysteresis``  step events from completedIntegratorStep: a relay oscillator
``decay``       smooth ``der(x) = -k x``; its derivative is NaN after ``nan_after``

Every model has the parameter ``nan_after`` (start 1e300, decay 0.5 s).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

HERE = Path(__file__).resolve().parent / "events"
VR_NAN_AFTER = 23
VR_Z = 19
VR_TIME = 18


@dataclass(frozen=True)
class Var:
    name: str
    vr: int
    causality: str = "local"         # parameter | input | output | local
    variability: str = "continuous"  # fixed | tunable | discrete | continuous
    start: float | None = None
    derivative: str | None = None    # name of the state this is the derivative of


def _p(name, vr, start):
    return Var(name, vr, "parameter", "fixed", start)


#: (variables, number of event indicators, needs completedIntegratorStep); see the C files
MODELS: dict[str, tuple[list[Var], int, bool]] = {
    "ball": ([
        Var("h", 0, start=1.0), Var("v", 1, start=0.0),
        Var("der(h)", 2, derivative="h"), Var("der(v)", 3, derivative="v"),
        _p("g", 4, 9.81), _p("e", 5, 0.7), Var("u", 6, "input", start=0.0), _p("v_min", 7, 0.5),
        Var("resting", 8, "output", "discrete"),
    ], 1, False),
    "endstop": ([
        Var("x", 0, "output", start=0.0), Var("v", 1, start=0.0), Var("F", 2, start=0.0),
        Var("der(x)", 3, derivative="x"), Var("der(v)", 4, derivative="v"), Var("der(F)", 5, derivative="F"),
        Var("u", 6, "input", start=0.0), _p("m", 7, 1.0), _p("c", 8, 10.0), _p("tau", 9, 0.05),
        _p("x_stop", 10, 0.05), _p("area", 11, 1e-3), Var("p", 12, "output"), Var("F_contact", 13, "output"),
        Var("stuck", 14, "output", "discrete"),
    ], 2, False),
    "staircase": ([
        Var("x", 0, "output", start=0.0), Var("der(x)", 1, derivative="x"),
        Var("count", 2, "output", "discrete"), _p("period", 3, 0.025),
        Var("u", 4, "input", start=0.0),  # unused: the plant needs an input to bind
    ], 0, False),
    "hysteresis": ([
        Var("x", 0, "output", start=0.0), Var("der(x)", 1, derivative="x"),
        Var("s", 2, "output", "discrete"), _p("rate", 3, 1.0), _p("hi", 4, 0.101), _p("lo", 5, -0.101),
        Var("u", 6, "input", start=0.0),  # unused
    ], 0, True),
    "decay": ([
        Var("x", 0, start=1.0), Var("der(x)", 1, derivative="x"), _p("k", 2, 1.0),
        Var("y", 3, "output"), Var("u", 4, "input", start=0.0),  # u unused
    ], 0, False),
}
NAN_AFTER_START = {"decay": 0.5}


def variables(model: str) -> list[Var]:
    """The model's variables in modelDescription order (its own, the indicators, nan_after)."""
    own, nz, _ = MODELS[model]
    ind = [Var(f"indicator_{j + 1}", VR_Z + j) for j in range(nz)]
    return own + ind + [_p("nan_after", VR_NAN_AFTER, NAN_AFTER_START.get(model, 1e300))]


def _include_dir() -> Path:
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi3Functions.h").is_file():
        raise FileNotFoundError(f"fmi3Functions.h not found in {d}")
    return d


def compile_model(model: str, version: int, out_file: Path) -> Path:
    """gcc the wrapper of FMI ``version`` (2 or 3) and ``<model>.c`` into a shared library."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found on PATH; it is needed to build the event test FMUs")
    out_file.parent.mkdir(parents=True, exist_ok=True)
    cmd = [gcc, "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-std=c99", f"-I{_include_dir()}",
           str(HERE / f"fmi{version}.c"), str(HERE / f"{model}.c"), "-o", str(out_file), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling {model} for FMI {version} failed ({' '.join(cmd)}):\n{res.stderr}")
    return out_file


def _fmt(x: float) -> str:
    return repr(float(x))


def model_description(model: str, version: int, name: str, can_get_set_state: bool = True) -> str:
    """modelDescription.xml of ``model`` for FMI 2.0 or 3.0."""
    vs = variables(model)
    _, nz, needs_cis = MODELS[model]
    by_name = {v.name: v for v in vs}
    states = [by_name[v.derivative] for v in vs if v.derivative]
    ders = [v for v in vs if v.derivative]
    outputs = [v for v in vs if v.causality == "output"]
    gs = "true" if can_get_set_state else "false"
    if version == 2:
        index = {v.name: k for k, v in enumerate(vs, start=1)}
        out = ['<?xml version="1.0" encoding="UTF-8"?>',
               f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(name)} '
               f'guid="{{e7e7e7e7-0000-4000-8000-{zlib.crc32(model.encode()):012d}}}" '
               f'generationTool="tests/fmus/events_build.py" numberOfEventIndicators="{nz}">',
               f'  <ModelExchange modelIdentifier={quoteattr(name)} canGetAndSetFMUstate="{gs}" '
               f'canSerializeFMUstate="{gs}" completedIntegratorStepNotNeeded="{str(not needs_cis).lower()}"/>',
               '  <DefaultExperiment startTime="0" stopTime="3"/>', "  <ModelVariables>"]
        for v in vs:
            attrs = f'name={quoteattr(v.name)} valueReference="{v.vr}" causality="{v.causality}" ' \
                    f'variability="{v.variability}"'
            if v.causality == "parameter":
                attrs += ' initial="exact"'
            elif v.start is not None and v.causality != "input":
                attrs += ' initial="exact"'
            real = []
            if v.start is not None:
                real.append(f'start="{_fmt(v.start)}"')
            if v.derivative:
                real.append(f'derivative="{index[v.derivative]}"')
            out.append(f"    <ScalarVariable {attrs}><Real {' '.join(real)}/></ScalarVariable>")
        out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
        out += [f'      <Unknown index="{index[v.name]}"/>' for v in outputs]
        out += ["    </Outputs>", "    <Derivatives>"]
        out += [f'      <Unknown index="{index[v.name]}"/>' for v in ders]
        out += ["    </Derivatives>", "  </ModelStructure>", "</fmiModelDescription>", ""]
        return "\n".join(out)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="3.0" modelName={quoteattr(name)} '
           f'instantiationToken="{{e7e7e7e7-0000-4000-8000-{zlib.crc32(model.encode()):012d}}}" '
           'generationTool="tests/fmus/events_build.py">',
           f'  <ModelExchange modelIdentifier={quoteattr(name)} canGetAndSetFMUState="{gs}" '
           f'canSerializeFMUState="{gs}" needsCompletedIntegratorStep="{str(needs_cis).lower()}"/>',
           '  <DefaultExperiment startTime="0" stopTime="3"/>', "  <ModelVariables>",
           f'    <Float64 name="time" valueReference="{VR_TIME}" causality="independent" variability="continuous"/>']
    for v in vs:
        attrs = f'name={quoteattr(v.name)} valueReference="{v.vr}" causality="{v.causality}" ' \
                f'variability="{v.variability}"'
        if v.causality == "parameter" or (v.start is not None and v.causality != "input"):
            attrs += ' initial="exact"'
        if v.start is not None:
            attrs += f' start="{_fmt(v.start)}"'
        if v.derivative:
            attrs += f' derivative="{by_name[v.derivative].vr}"'
        out.append(f"    <Float64 {attrs}/>")
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    out += [f'    <Output valueReference="{v.vr}"/>' for v in outputs]
    out += [f'    <ContinuousStateDerivative valueReference="{v.vr}"/>' for v in ders]
    out += [f'    <EventIndicator valueReference="{VR_Z + j}"/>' for j in range(nz)]
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    assert len(states) == len(ders)
    return "\n".join(out)


def build_event_fmu(out_dir: Path, model: str, version: int, *, can_get_set_state: bool = True,
                    library: Path | None = None) -> Path:
    """``<out_dir>/<Model>_fmi<version>[_nostate].fmu``; ``library``: an already compiled binary."""
    if model not in MODELS:
        raise ValueError(f"model: expected one of {', '.join(MODELS)}, found {model!r}")
    if version not in (2, 3):
        raise ValueError(f"version: expected 2 or 3, found {version!r}")
    name = f"{model.capitalize()}_fmi{version}" + ("" if can_get_set_state else "_nostate")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    platform = "linux64" if version == 2 else "x86_64-linux"
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        so = Path(library) if library is not None else compile_model(model, version, Path(tmp) / f"{name}.so")
        fmu = out_dir / f"{name}.fmu"
        with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("modelDescription.xml", model_description(model, version, name, can_get_set_state))
            zf.write(so, f"binaries/{platform}/{name}.so")
            for src in ("model.h", "core.h", f"fmi{version}.c", f"{model}.c"):
                zf.write(HERE / src, f"sources/{src}")
    return fmu
