"""Build FMI 2.0 test FMUs of a linear time-invariant system from C source.

    dx/dt = A x + B u,   y = C x,   x(t0) = x0,   1 <= n <= 8, 1 <= q <= 4

One C file (``linear_fmi2/linear.c``) serves every (n, q): A, B, C, x0 are
parameters, and n, q default to the values encoded in the GUID of the
generated ``modelDescription.xml``.

Variable names and value references (Real unless noted; independent of n):

    u           1                        input, start 0
    nan_after   2                        parameter, start 1e300: der(x) is NaN
                                         while time > nan_after
    n, q        3, 4                     Integer parameters (structural)
    y<j>        10 + (j-1)               outputs, y = C x
    x<i>        20 + (i-1)               continuous states
    der(x<i>)   30 + (i-1)               state derivatives
    x0_<i>      40 + (i-1)               parameters, initial state (start 0)
    b_<i>       50 + (i-1)               parameters, B (start 1)
    a_<i><j>    100 + 8*(i-1) + (j-1)    parameters, A (start -I)
    c_<i><j>    200 + 8*(i-1) + (j-1)    parameters, C (start [I 0])

Indices are 1-based in names; all parameters have variability="fixed", so
they may be set in the instantiated state or in initialization mode only.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path
from typing import Mapping, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "linear_fmi2" / "linear.c"

NMAX = 8
QMAX = 4

# keep in sync with linear.c
VR_U = 1
VR_NAN_AFTER = 2
VR_CRASH_AFTER = 5
VR_HANG_AFTER = 6
VR_INT_N = 3
VR_INT_Q = 4
VR_Y = 10
VR_X = 20
VR_DER = 30
VR_X0 = 40
VR_B = 50
VR_A = 100
VR_C = 200

NAN_AFTER_DEFAULT = 1e300
GUID_PREFIX = "{6c696e65-6172-4632-a"  # "line" "ar" ... ; see linear.c


# ----------------------------------------------------------------- names / vrs


def vr_y(j: int) -> int:
    """Value reference of output y<j> (1-based)."""
    return VR_Y + j - 1


def vr_x(i: int) -> int:
    return VR_X + i - 1


def vr_der(i: int) -> int:
    return VR_DER + i - 1


def vr_x0(i: int) -> int:
    return VR_X0 + i - 1


def vr_b(i: int) -> int:
    return VR_B + i - 1


def vr_a(i: int, j: int) -> int:
    return VR_A + NMAX * (i - 1) + (j - 1)


def vr_c(i: int, j: int) -> int:
    return VR_C + NMAX * (i - 1) + (j - 1)


def guid(n: int, q: int) -> str:
    """GUID of the (n, q) model description; linear.c reads n, q from it."""
    return f"{GUID_PREFIX}{n:03x}-{q:012x}}}"


def _check_dims(n: int, q: int) -> None:
    if not (isinstance(n, int) and 1 <= n <= NMAX):
        raise ValueError(f"n must be an int in 1..{NMAX}, got {n!r}")
    if not (isinstance(q, int) and 1 <= q <= QMAX):
        raise ValueError(f"q must be an int in 1..{QMAX}, got {q!r}")


def _variables(n: int, q: int) -> list[dict]:
    """ScalarVariables in modelDescription order (dicts of XML attributes + type)."""
    v: list[dict] = []

    def par(name, vr, start, description, type_="Real"):
        v.append(dict(name=name, valueReference=vr, causality="parameter", variability="fixed",
                      initial="exact", type=type_, start=start, description=description))

    par("n", VR_INT_N, n, "number of states (structural; must match the model description)", "Integer")
    par("q", VR_INT_Q, q, "number of outputs (structural; must match the model description)", "Integer")
    v.append(dict(name="u", valueReference=VR_U, causality="input", variability="continuous",
                  type="Real", start=0.0, description="input"))
    par("nan_after", VR_NAN_AFTER, NAN_AFTER_DEFAULT, "der(x) returns NaN while time > nan_after")
    par("crash_after", VR_CRASH_AFTER, NAN_AFTER_DEFAULT, "the process aborts when der(x) is asked for after this time")
    par("hang_after", VR_HANG_AFTER, NAN_AFTER_DEFAULT, "der(x) never returns (spins) when asked for after this time")
    for i in range(1, n + 1):
        for j in range(1, n + 1):
            par(f"a_{i}{j}", vr_a(i, j), -1.0 if i == j else 0.0, f"A[{i},{j}]")
    for i in range(1, n + 1):
        par(f"b_{i}", vr_b(i), 1.0, f"B[{i}]")
    for i in range(1, q + 1):
        for j in range(1, n + 1):
            par(f"c_{i}{j}", vr_c(i, j), 1.0 if i == j else 0.0, f"C[{i},{j}]")
    for i in range(1, n + 1):
        par(f"x0_{i}", vr_x0(i), 0.0, f"initial value of x{i}")
    for i in range(1, n + 1):
        v.append(dict(name=f"x{i}", valueReference=vr_x(i), causality="local", variability="continuous",
                      initial="calculated", type="Real", description=f"state {i} (initialised to x0_{i})"))
    for i in range(1, n + 1):
        v.append(dict(name=f"der(x{i})", valueReference=vr_der(i), causality="local",
                      variability="continuous", initial="calculated", type="Real",
                      derivative=f"x{i}", description=f"derivative of x{i}"))
    for j in range(1, q + 1):
        v.append(dict(name=f"y{j}", valueReference=vr_y(j), causality="output", variability="continuous",
                      initial="calculated", type="Real", description=f"output {j}"))
    return v


def variable_names(n: int, q: int) -> dict[str, int]:
    """Map of every variable name in the (n, q) model description to its value reference."""
    _check_dims(n, q)
    return {v["name"]: v["valueReference"] for v in _variables(n, q)}


def default_start_values(n: int, q: int) -> dict[str, float]:
    """Start values declared in the model description (= the C defaults)."""
    _check_dims(n, q)
    return {v["name"]: v["start"] for v in _variables(n, q) if "start" in v}


def _fmt(x) -> str:
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    return repr(float(x))


# ----------------------------------------------------------- model description


def model_description_xml(n: int, q: int, name: str = "Linear", kind: str = "ModelExchange") -> str:
    """The FMI 2.0 modelDescription.xml for an (n, q) system.

    kind: "ModelExchange" (the normal case) or "CoSimulation" (a
    co-simulation-only description of the same binary).
    """
    _check_dims(n, q)
    if kind not in ("ModelExchange", "CoSimulation"):
        raise ValueError(f"kind must be 'ModelExchange' or 'CoSimulation', got {kind!r}")
    variables = _variables(n, q)
    index = {v["name"]: k for k, v in enumerate(variables, start=1)}  # 1-based, as in ModelStructure

    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription",
        '  fmiVersion="2.0"',
        f"  modelName={quoteattr(name)}",
        f'  guid="{guid(n, q)}"',
        f'  description="LTI test system dx/dt = A x + B u, y = C x (n={n}, q={q})"',
        '  generationTool="tests/fmus/build.py"',
        '  variableNamingConvention="structured"',
        '  numberOfEventIndicators="0">',
        "",
    ]
    caps = ('canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
            'providesDirectionalDerivative="true"')
    if kind == "ModelExchange":
        lines.append(f"  <ModelExchange modelIdentifier={quoteattr(name)} {caps}/>")
    else:
        lines.append(f"  <CoSimulation modelIdentifier={quoteattr(name)} "
                     f'canHandleVariableCommunicationStepSize="true" {caps}/>')
    lines += [
        "",
        "  <LogCategories>",
        '    <Category name="logStatusError" description="errors (always reported)"/>',
        '    <Category name="logAll" description="everything else"/>',
        "  </LogCategories>",
        "",
        '  <DefaultExperiment startTime="0" stopTime="10" tolerance="1e-6"/>',
        "",
        "  <ModelVariables>",
    ]
    for k, v in enumerate(variables, start=1):
        attrs = [f'name={quoteattr(v["name"])}', f'valueReference="{v["valueReference"]}"',
                 f'description={quoteattr(v["description"])}',
                 f'causality="{v["causality"]}"', f'variability="{v["variability"]}"']
        if "initial" in v:
            attrs.append(f'initial="{v["initial"]}"')
        type_attrs = []
        if "start" in v:
            type_attrs.append(f'start="{_fmt(v["start"])}"')
        if "derivative" in v:
            type_attrs.append(f'derivative="{index[v["derivative"]]}"')
        lines.append(f"    <!-- index {k} -->")
        lines.append(f"    <ScalarVariable {' '.join(attrs)}>")
        lines.append(f"      <{v['type']}{''.join(' ' + a for a in type_attrs)}/>")
        lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")

    states = " ".join(str(index[f"x{i}"]) for i in range(1, n + 1))
    lines += ["", "  <ModelStructure>", "    <Outputs>"]
    for j in range(1, q + 1):  # y = C x: depends on the states only
        lines.append(f'      <Unknown index="{index[f"y{j}"]}" dependencies="{states}"/>')
    lines += ["    </Outputs>", "    <Derivatives>"]
    for i in range(1, n + 1):  # der(x) = A x + B u
        lines.append(f'      <Unknown index="{index[f"der(x{i})"]}" dependencies="{states} {index["u"]}"/>')
    lines += ["    </Derivatives>", "    <InitialUnknowns>"]
    # x, der(x) and y are calculated during initialisation; no dependencies
    # attribute = depends on all knowns (parameters and u).  Ascending index.
    initial_unknowns = sorted(index[v["name"]] for v in variables
                              if v.get("initial") == "calculated")
    for k in initial_unknowns:
        lines.append(f'      <Unknown index="{k}"/>')
    lines += ["    </InitialUnknowns>", "  </ModelStructure>", "", "</fmiModelDescription>", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- compilation


def fmi2_include_dir() -> Path:
    """Directory with fmi2Functions.h & co. (shipped by fmpy)."""
    import fmpy

    d = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise FileNotFoundError(f"fmi2Functions.h not found in {d}")
    return d


def compile_linear(out_file: Path) -> Path:
    """Compile linear.c into the shared library out_file (gcc -shared -fPIC -O2 -lm)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("gcc not found on PATH; it is needed to build the FMI 2.0 test FMUs")
    out_file = Path(out_file)
    out_file.parent.mkdir(parents=True, exist_ok=True)
    cmd = [gcc, "-shared", "-fPIC", "-O2", "-Wall", "-Wextra", "-std=c99",
           f"-I{fmi2_include_dir()}", str(SOURCE), "-o", str(out_file), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling {SOURCE} failed ({' '.join(cmd)}):\n{res.stdout}{res.stderr}")
    return out_file


def _check_name(name: str) -> None:
    if not name.isidentifier():
        raise ValueError(f"name (= modelIdentifier) must be a C identifier, got {name!r}")


def _zip_fmu(fmu_path: Path, xml: str, so_file: Path, name: str) -> Path:
    fmu_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = fmu_path.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", xml)
        zf.write(so_file, f"binaries/linux64/{name}.so")
        zf.write(SOURCE, "sources/linear.c")
    tmp.replace(fmu_path)
    return fmu_path


def _build(out_dir: Path, n: int, q: int, name: str, kind: str, library: Path | None) -> Path:
    _check_dims(n, q)
    _check_name(name)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    xml = model_description_xml(n, q, name=name, kind=kind)
    if library is not None:
        return _zip_fmu(out_dir / f"{name}.fmu", xml, Path(library), name)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        so_file = compile_linear(Path(tmp) / f"{name}.so")
        return _zip_fmu(out_dir / f"{name}.fmu", xml, so_file, name)


def build_linear_fmi2(out_dir: Path, n: int, q: int, name: str = "Linear", *,
                      library: Path | None = None) -> Path:
    """Build <out_dir>/<name>.fmu, an FMI 2.0 Model Exchange FMU of an (n, q) LTI system.

    The FMU contains modelDescription.xml, binaries/linux64/<name>.so and
    sources/linear.c.  Set the system with ``linear_start_values``.
    library: an already compiled linear.c (see ``compile_linear``) to package
    instead of compiling again; the binary is the same for every n, q, name.
    """
    return _build(out_dir, n, q, name, "ModelExchange", library)


def build_cosim_only_fmu(out_dir: Path, n: int = 2, q: int = 1, name: str = "LinearCS", *,
                         library: Path | None = None) -> Path:
    """Build <out_dir>/<name>.fmu: the same binary, described as Co-Simulation only.

    It has no <ModelExchange> element; the binary's fmi2DoStep integrates with
    fixed-step RK4 (sub-steps <= 1 ms), should anyone simulate it.
    """
    return _build(out_dir, n, q, name, "CoSimulation", library)


# ------------------------------------------------------------ start values


def _as_system(A, B, C, x0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = np.asarray(B, dtype=float).reshape(-1)
    if B.shape != (n,):
        raise ValueError(f"B must have {n} entries (single input), got shape {np.shape(B)}")
    C = np.atleast_2d(np.asarray(C, dtype=float))
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"C must be q x {n}, got shape {C.shape}")
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (n,):
        raise ValueError(f"x0 must have {n} entries, got shape {x0.shape}")
    _check_dims(n, C.shape[0])
    return A, B, C, x0


def linear_start_values(A, B, C, x0=None, nan_after: float | None = None) -> dict[str, float]:
    """Start-value dict (parameter name -> value) for fmpy.simulate_fmu(start_values=...).

    A: n x n, B: n (single input), C: q x n, x0: n (default zeros).
    n and q are not included: they are fixed by the FMU's model description.
    """
    A, B, C, x0 = _as_system(A, B, C, x0)
    n, q = A.shape[0], C.shape[0]
    sv: dict[str, float] = {}
    for i in range(n):
        for j in range(n):
            sv[f"a_{i + 1}{j + 1}"] = float(A[i, j])
    for i in range(n):
        sv[f"b_{i + 1}"] = float(B[i])
    for i in range(q):
        for j in range(n):
            sv[f"c_{i + 1}{j + 1}"] = float(C[i, j])
    for i in range(n):
        sv[f"x0_{i + 1}"] = float(x0[i])
    if nan_after is not None:
        sv["nan_after"] = float(nan_after)
    return sv


def linear_start_value_refs(start_values: Mapping[str, float]) -> tuple[list[int], list[float]]:
    """(value references, values) for the Real entries of a linear_start_values dict."""
    names = variable_names(NMAX, QMAX)
    vrs, vals = [], []
    for k, val in start_values.items():
        if k not in names or k in ("n", "q"):
            raise KeyError(f"{k!r} is not a Real parameter/input of the linear FMU")
        vrs.append(names[k])
        vals.append(float(val))
    return vrs, vals


def set_linear_system(fmu, A, B, C, x0=None, nan_after: float | None = None) -> None:
    """Set A, B, C, x0 (and nan_after) on an instantiated fmpy FMU2Model/FMU2Slave.

    Call in the instantiated state or in initialization mode.
    """
    vrs, vals = linear_start_value_refs(linear_start_values(A, B, C, x0, nan_after))
    fmu.setReal(vrs, vals)


__all__: Sequence[str] = [
    "build_linear_fmi2", "build_cosim_only_fmu", "linear_start_values", "set_linear_system",
    "model_description_xml", "variable_names", "default_start_values", "compile_linear", "guid",
    "vr_y", "vr_x", "vr_der", "vr_x0", "vr_b", "vr_a", "vr_c",
    "VR_U", "VR_NAN_AFTER", "VR_INT_N", "VR_INT_Q", "NMAX", "QMAX",
]


def linear_campaign_yaml(fmu, name: str, ilc: str = "{cycles: 3}", plant_extra: str = "", tail: str = "") -> str:
    """A campaign on the (n=2, q=2) linear FMU as a damped oscillator: 1 s of 10 ms samples, in SI.

    u -> y1 (role x, m) and y2 (role p, Pa); y2 never reaches sp, so position
    control runs throughout and the cost switches at 0.5 s.  ``plant_extra``
    is inserted into ``plant:`` (indented lines ending in a newline), ``tail``
    after the ``ilc`` line (e.g. ``disturbances:``).
    """
    system = linear_start_values([[0.0, 1.0], [-4.0, -1.0]], [0.0, 1.0], np.eye(2))
    params = "\n".join(f"    {k}: {v}" for k, v in system.items())
    return f"""
name: {name}
mould: {{name: none, parameters: {{}}}}
plant:
  fmu: {fmu}
  roles: {{u: {{name: u, unit: 1/s}}, x: {{name: y1, unit: m}}, p: {{name: y2, unit: Pa}}}}
  record: []
{plant_extra}  parameters:
{params}
trajectories:
  T_a: 10 ms
  duration: 1 s
  x: {{start: 0 mm, segments: [{{ramp: 20 mm/s, until: 1 s}}]}}
  p: {{start: 0 bar, steps: []}}
switch: {{sp: 77 bar, cost: 0.5 s}}
ilc: {ilc}
{tail}"""
