"""The raw campaign schema: what a campaign file may say.

Quantities stay strings with units (``77 bar``, ``55 mm/s``), checked for
dimension and sign; every mapping is strict (unknown keys are refused); every
key has a default except ``name`` and ``trajectories``.  Each field's
docstring is its description in the key table of docs/campaign-keys.md (:mod:`.docs`).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag, TypeAdapter

from .quantities import (CycleItem, Fraction, GainP, GainX, Length, Name, NonNegativeLength,
                         NonNegativePressure, NonNegativeTime, ParameterValue, PositivePressure, PositiveSpeedRate,
                         PositiveTime, Pressure, Speed, Time, Velocity, _check_cost, _custom, _shorthand, show_quantity)


class _Raw(BaseModel):
    # allow_inf_nan: a weight, step or bound of .inf or .nan would pass every >= check and fail inside the run
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True, allow_inf_nan=False)


class RawVariable(_Raw):
    """An FMU variable, and the unit the FMU uses for it."""

    name: str
    """Name of the variable in the FMU's modelDescription.xml."""
    unit: str | None = None
    """Unit of the FMU's value (e.g. ``1/min``, ``bar``); absent = the FMU's declared unit (an error if it declares none)."""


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

    kind: Literal["fmu"] = "fmu"
    """``fmu`` (the default): a simulated machine; ``opcua`` or ``folder``: a real one (see docs/machine.md)."""
    fmu: str = "default"
    """``default`` = the project's FMU (``fmus/InjectionUnit.fmu`` of a clone; in the user cache for an installed package), built on first use; else a path relative to the campaign file."""
    roles: RawRoles = RawRoles()
    """Role → FMU variable; ``x: x`` takes the FMU's declared unit, ``{name: nCmd, unit: 1/min}`` gives it (an element of an array: ``u[2]``)."""
    record: list[Variable] = Field(default_factory=lambda: [RawVariable(name=n) for n in _DEFAULT_RECORD])
    """Extra FMU variables recorded each sample (the FMU's declared unit unless ``{name, unit}``)."""
    parameters: dict[str, ParameterValue] = Field(default_factory=dict)
    """FMU parameter → quantity with unit (e.g. ``mould.K_melt: 1.8 GPa``); dimensionless may be bare. Overrides the mould's."""
    parameter_map: dict[str, Variable] = Field(default_factory=dict)
    """Parameter name as the campaign writes it (the mould's, ``parameters``', the disturbances') → this FMU's name, or ``{name, unit}`` where the FMU declares no unit: one mould for FMUs that name their parameters differently (e.g. ``mould.K_melt: Melt.BulkModulus``)."""
    integrator: RawIntegrator = RawIntegrator()
    """``{method: rk4, substeps: 4}`` or ``{method: cvode, rtol: 1e-6}``."""
    isolate: bool = False
    """Run the FMU in a worker process, so that a crashing or hanging (vendor) FMU ends the trial with a message instead of taking the campaign down (in-process, a hang inside the FMU's C code cannot be interrupted, not even by Ctrl-C)."""
    timeout: PositiveTime = "300 s"
    """With ``isolate: true``: the longest one call to the FMU's worker may take (a whole trial or a whole linearisation is one call) before the worker is killed and the trial fails."""


# -- a real machine in the loop (plant.kind: opcua | folder; docs/machine.md) ------------------------

class RawNode(_Raw):
    """One node of the controller: its OPC UA NodeId and the unit of its value."""

    node: str
    """NodeId, ``ns=2;s=Name`` or, portable across servers, ``nsu=URI;s=Name`` (the namespace by its URI)."""
    unit: str | None = None
    """Unit of the node's value (e.g. ``bar``, ``1/min``); required for signals, checked against the node's EngineeringUnits where the server declares them."""


def _node_shorthand(value: Any) -> Any:
    return {"node": value} if isinstance(value, str) else value


Node = Annotated[RawNode, BeforeValidator(_node_shorthand)]


class RawNodeMap(_Raw):
    """Which controller node holds what (paper, Figure 3: the feedforward table in, the recorded shot out)."""

    feedforward: Node
    """The feedforward table the controller adds to its feedback, N doubles (a rotational speed, e.g. ``1/min``); written before each shot."""
    ready: Node
    """The request: once the table is written, the workbench writes here the node's value plus one (an integer that rises with every request): the handshake that asks for a shot."""
    cycle: Node | None = None
    """The cycle number j, written with each request (a controller may ignore it; the virtual machine draws the cycle's disturbances by it)."""
    shot_counter: Node
    """The controller's shot counter (an integer that rises by one per shot): a new value = a new recorded shot."""
    x: Node
    """The recorded ram position, N+1 doubles at the sample time (a length, e.g. ``mm``)."""
    p: Node
    """The recorded hydraulic pressure, N+1 doubles (a pressure, e.g. ``bar``)."""
    u: Node | None = None
    """The recorded applied speed command, N doubles (after the limit); absent = the feedforward plus the feedback computed from x and p."""
    u_r: Node | None = None
    """The recorded feedback-controller output, N doubles; absent = computed from x, p and the campaign's controller."""
    time: Node | None = None
    """The recorder's time stamps, N+1 doubles (a time, e.g. ``s``); given, a jittering grid is resampled within checks.time_tolerance."""
    status: Node | None = None
    """The controller's status of the shot, an integer: 0 = a good shot; anything else rejects it."""
    shot_cycle: Node | None = None
    """The request (the ``ready`` value) the recorded shot answered; given, a shot that answered another is refused."""
    approved: Node | None = None
    """With ``approve: true``: a node an operator sets to the cycle number j to approve writing its feedforward (absent: a prompt in the terminal)."""
    record: dict[str, Node] = Field(default_factory=dict)
    """Extra recorded arrays (N+1 doubles each) kept with the cycle, name → node with unit (e.g. ``n: {node: ..., unit: 1/min}``)."""


def _nodes_tag(v: Any) -> str | None:
    if isinstance(v, str):
        return "<file>"
    return "<inline>" if isinstance(v, (dict, RawNodeMap)) else None


NodesField = Annotated[
    Union[Annotated[str, Tag("<file>")], Annotated[RawNodeMap, Tag("<inline>")]],
    Discriminator(_nodes_tag, custom_error_type="campaign",
                  custom_error_message="expected a node-map file (YAML) or a mapping {feedforward, ready, ...}"),
]


class RawCredentials(_Raw):
    """Where the user name and password come from: never the campaign itself."""

    env: str | None = None
    """A prefix: the user from ``<PREFIX>_USER``, the password from ``<PREFIX>_PASSWORD`` (e.g. ``ILC_MACHINE``)."""
    file: str | None = None
    """A YAML file with ``user:`` and ``password:`` (relative to the campaign file; keep it readable by you only)."""


class RawSecurity(_Raw):
    """How the connection is secured (OPC UA Part 2): signed and encrypted with certificates by default."""

    policy: Literal["Basic256Sha256", "Aes128_Sha256_RsaOaep", "Aes256_Sha256_RsaPss", "None"] = "Basic256Sha256"
    """Security policy; ``None`` only with ``allow_insecure: true``."""
    mode: Literal["SignAndEncrypt", "Sign", "None"] = "SignAndEncrypt"
    """Message security mode; ``Sign`` or ``None`` only with ``allow_insecure: true``."""
    certificate: str | None = None
    """The workbench's own application-instance certificate (DER or PEM), relative to the campaign file."""
    private_key: str | None = None
    """Its private key, a PEM file whose name ends in ``.pem``."""
    trust: list[str] = Field(default_factory=list)
    """The trust list: the server certificates (files, or folders of ``.der``/``.pem`` files) the workbench accepts; any other is refused."""
    credentials: RawCredentials | None = None
    """``{env: PREFIX}`` or ``{file: PATH}``: a user name and password for the session; absent = anonymous."""
    allow_insecure: bool = False
    """Allow ``policy: None`` / ``mode: Sign`` / ``mode: None`` (a test rig on a private network only)."""


class RawRange(_Raw):
    """A physical range a recorded signal must stay within."""

    min: str | float | None = None
    """Lowest value (with its unit); null = none."""
    max: str | float | None = None
    """Highest value (with its unit); null = none."""


class RawShotChecks(_Raw):
    """What a recorded shot must satisfy before anything learns from it."""

    time_tolerance: Fraction = "20 %"
    """With recorded time stamps: the largest deviation from the grid k T_a, as a fraction of T_a, that is resampled; beyond it the shot is refused."""
    x: RawRange = RawRange(min="-10 mm", max="1 m")
    """Range of the recorded ram position."""
    p: RawRange = RawRange(min="-10 bar", max="1000 bar")
    """Range of the recorded hydraulic pressure."""
    max_rejected: int = Field(3, ge=1)
    """Consecutive refused shots after which the run stops (each is kept in the run directory with its reason)."""


class RawSafety(_Raw):
    """What every feedforward is checked against before it is written to the machine."""

    p_max: PositivePressure | None = None
    """Highest hydraulic pressure the model may predict for the feedforward (e.g. ``120 bar``); null = ilc.constraints.p_max, or no check."""
    du_max: PositiveSpeedRate | None = None
    """Largest rate of change of the feedforward (e.g. ``50 1/min/ms``); null = ilc.constraints.du_max, or no check."""


class RawTimeouts(_Raw):
    """How long the workbench waits for the machine."""

    connect: PositiveTime = "10 s"
    """Connecting (and each request)."""
    shot: PositiveTime | None = None
    """From the request to the recorded shot; null = 2 × the cycle's duration + 10 s."""
    reconnect: PositiveTime = "30 s"
    """After a lost connection: how long to retry (with backoff) before the run stops."""


class _RawMachine(_Raw):
    dry_run: bool = False
    """Compute, check and store every feedforward but write none: the machine runs with the table it has (a shadow run)."""
    approve: bool = False
    """Ask before each feedforward is written: a prompt in the terminal, or nodes.approved."""
    on_stop: Literal["last", "zero"] = "last"
    """What the machine keeps when the run stops (Ctrl-C, a lost connection, a timeout): the last checked feedforward, or zero."""
    checks: RawShotChecks = RawShotChecks()
    """Checks of every recorded shot."""
    safety: RawSafety = RawSafety()
    """Checks of every feedforward before it is written."""
    timeouts: RawTimeouts = RawTimeouts()
    """How long to wait for the machine."""


class RawOpcuaPlant(_RawMachine):
    """A real machine's controller over OPC UA; the campaign's ``model:`` is what the learning linearises."""

    kind: Literal["opcua"]
    """``opcua``."""
    endpoint: str
    """``opc.tcp://HOST:PORT[/PATH]``."""
    nodes: NodesField
    """The node map: a YAML file (relative to the campaign file) or inline (see docs/machine.md)."""
    security: RawSecurity = RawSecurity()
    """Security policy, certificates, trust list and credentials."""


class RawFolderPlant(_RawMachine):
    """A rig that exchanges files: ``feedforward_<j>`` written, ``shot_<j>`` awaited, in one folder."""

    kind: Literal["folder"]
    """``folder``."""
    path: str
    """The exchange folder, relative to the campaign file."""
    format: Literal["csv", "parquet"] = "csv"
    """Format of the feedforward files written (shots are read as either, by suffix)."""


def _plant_tag(v: Any) -> str | None:
    if isinstance(v, BaseModel):
        v = {"kind": getattr(v, "kind", None)}
    if isinstance(v, dict):
        kind = v.get("kind", "fmu")
        return f"<{kind}>" if kind in ("fmu", "opcua", "folder") else None
    return None


PlantField = Annotated[
    Union[Annotated[RawPlant, Tag("<fmu>")], Annotated[RawOpcuaPlant, Tag("<opcua>")],
          Annotated[RawFolderPlant, Tag("<folder>")]],
    Discriminator(_plant_tag, custom_error_type="campaign",
                  custom_error_message="expected a mapping with kind: fmu (the default), opcua or folder"),
]


#: model.fit.range when not given (each fitted value within nominal / 4 .. nominal x 4)
DEFAULT_FIT_RANGE = 4.0


class RawFit(_Raw):
    """The learning model's parameters fitted to the machine's first cycle (docs/learning.md, "A model fitted to the machine")."""

    parameters: list[str] = Field(min_length=1)
    """FMU parameters (campaign names, as under ``parameters``) fitted, after cycle 1, so that the model's closed-loop trial with cycle 1's feedforward shows the machine's measured x and p; every step after that learns on the fitted model."""
    range: float = Field(DEFAULT_FIT_RANGE, gt=1.0)
    """Each fitted value stays within its nominal value (the model's, else the FMU's start) divided and multiplied by this factor."""


def _fit_tag(v: Any) -> str | None:
    if v is False:
        return "<off>"
    return "<fit>" if isinstance(v, (dict, BaseModel)) else None


FitField = Annotated[
    Union[Annotated[RawFit, Tag("<fit>")], Annotated[Literal[False], Tag("<off>")]],
    Discriminator(_fit_tag, custom_error_type="campaign",
                  custom_error_message="expected a mapping {parameters: [...], range: 4}, or false (never fitted)"),
]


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
    parameter_map: dict[str, Variable] | None = None
    """As plant.parameter_map; absent = the plant's when the model uses the plant's FMU, else none."""
    integrator: RawIntegrator | None = None
    """As plant.integrator; absent = the plant's."""
    isolate: bool | None = None
    """As plant.isolate; absent = the plant's."""
    timeout: PositiveTime | None = None
    """As plant.timeout; absent = the plant's."""
    fit: FitField | None = None
    """Parameters of the model fitted to the machine's first cycle (``{parameters: [...], range: 4}``); ``false`` = the model as given, always; absent = the model as given, except with ``eta: auto`` on a model that is not the machine's: it fits the default parameters, and where the model switches over apart from the machine on cycle 1 those and ``mould.V_cav`` (docs/learning.md, "A model fitted to the machine"; ``ilc validate`` says which)."""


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
    """``fast``, ``directional`` or ``reference`` (see :mod:`ilc.linear.lifted`)."""
    central: bool = False
    """Central instead of forward differences."""
    rel_step: float = Field(1e-6, gt=0, lt=1)
    """Relative finite-difference step."""
    switch: Literal["fixed", "aware"] = "fixed"
    """``fixed``: the trial's mode schedule (the paper); ``aware``: the model includes how the switching instant moves with the feedforward (a jump in the controller's output times the switch time's derivative)."""


class RawLineSearch(_Raw):
    """How ``eta: auto`` chooses the step on the model (:mod:`ilc.learning.stepcontrol`)."""

    candidates: list[Annotated[float, Field(gt=0, le=1)]] = Field(
        default_factory=lambda: [1.0, 0.5, 0.25, 0.15, 0.08], min_length=1)
    """Sizes η of the norm-optimal step tried on the model, each 0 < η <= 1 (a fraction of the step of eq. 13), at most the trust radius; the selector takes the one of the lowest predicted J (docs/learning.md)."""
    model_iterations: int = Field(3, ge=1, le=20)
    """Steps taken on the model per machine cycle while its prediction is far from the tolerance: after the first, the model is re-linearised along its own trial with the chosen feedforward and searched again."""
    noise: bool = True
    """Correct the predicted J for the measurement noise the step would learn (estimated from the errors' first differences); off = trust the measured errors."""
    min_decrease: float = Field(0.01, ge=0, lt=1)
    """Predicted J within this fraction of the base's J counts as equal (what the prediction cannot see: the switch moving by a sample, the model's error); among such candidates the one with the smaller error over the tolerance, then the smaller step, wins. Also the smallest rise of J that rejects a step."""
    fixed_eta: float = Field(0.15, gt=0, le=1)
    """The paper's fixed step η (section 5: 0.15), always a candidate: eta auto is never behind it."""
    change_ratio: float = Field(1.0, gt=0, le=100)
    """A measured trial that misses its prediction by more than this times the step's predicted change (weighted squares) says the machine changed: it becomes the base, the model is re-linearised and the radius kept."""


class RawConstraints(_Raw):
    """Limits the learning update is optimised within (a sparse QP, :mod:`ilc.update.constrained`)."""

    u_limits: bool = True
    """Keep the feedforward within controller.u_min .. u_max."""
    du_max: PositiveSpeedRate | None = None
    """Largest rate of change of the feedforward (e.g. ``50 1/min/ms``); null = none."""
    p_max: PositivePressure | None = None
    """Ceiling on the next cycle's hydraulic pressure, predicted as the measured pressure plus the model's predicted change (e.g. ``99 bar``); the run fails its check when the plant's measured peak exceeds it by more than 0.5 bar from cycle 2; null = none."""


def _eta(value: Any) -> Any:
    if value == "auto" or (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value <= 1):
        return value
    raise _custom(f"expected a learning gain 0 < eta <= 1 or 'auto', found {show_quantity(value)}")


class RawIlc(_Raw):
    """The norm-optimal ILC: cost weights (eq. 8), learning gain (eq. 10), schedule."""

    q_x: float = Field(1.0, ge=0)
    """Weight of the squared position error, for errors in mm (bare number, eq. 8)."""
    q_p: float = Field(0.1, ge=0)
    """Weight of the squared pressure error, for errors in bar (bare number, eq. 8)."""
    q_u: float = Field(1e-6, gt=0)
    """Weight of the squared change of the feedforward, in 1/min (bare number, eq. 8); > 0 keeps the minimisation well posed."""
    eta: Annotated[Union[float, Literal["auto"]], BeforeValidator(_eta)] = 0.15
    """Learning gain η of eq. (10), 0 < η <= 1, or ``auto``: chosen per cycle by trying candidate steps on the model FMU (``ilc.line_search``)."""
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
    divergence_cycles: int = Field(1, ge=1)
    """Stop only when the last this-many learned cycles all exceed divergence × the best J and J has not fallen over them (the last >= the first): 1 = the first such cycle (the paper's guard); 3 survives a faulty shot that learning recovers from, and still stops a run whose J keeps rising."""
    line_search: RawLineSearch = RawLineSearch()
    """Step-size control of ``eta: auto``."""
    constraints: RawConstraints | None = None
    """``{u_limits, du_max, p_max}``: optimise the update within these limits (a sparse QP); null = the paper's update, clipped to the input limits afterwards."""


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


TRAJECTORY_MODES = ("all", "first_last", "none")


def _check_trajectories(value: Any) -> Any:
    if isinstance(value, str) and value in TRAJECTORY_MODES:
        return value
    if isinstance(value, dict) and list(value) == ["every"]:
        k = value["every"]
        if isinstance(k, int) and not isinstance(k, bool) and k >= 1:
            return value
    raise _custom(f"expected all, first_last, none or {{every: k}} with an integer k >= 1, found {show_quantity(value)}")


class RawStore(_Raw):
    """What the run directory keeps (:mod:`ilc.runs.store`, "Lean runs"); the summary always has every cycle."""

    trajectories: Annotated[Union[str, dict], BeforeValidator(_check_trajectories)] = "all"
    """Cycle trajectories kept: ``all``, ``first_last``, ``{every: k}`` or ``none`` (besides, until the run ends, the trajectory last linearised along and the next feedforward: what a resume needs)."""
    figures: bool = True
    """Draw the PNG figures (and embed them in the report); the report's tables are written either way."""
    fsync: bool = True
    """fsync every file; false keeps the atomic renames (no half-written file is ever read) but a power cut may lose the last files."""


class RawWithin(_Raw):
    """Tracking within tolerances by a cycle (paper, section 5: 0.1 mm and 1 bar after the 45th cycle)."""

    x: NonNegativeLength
    """Largest position error allowed: e_x_max (before the switch) <= x (required: eta auto aims at it)."""
    p: NonNegativePressure
    """Largest pressure error allowed: e_p_max (after the switch) <= p (required: eta auto aims at it)."""
    by_cycle: int = Field(ge=1)
    """Some cycle up to this one must be within both (required)."""


class RawCostBound(_Raw):
    """Bounds on a sum of squared errors of eq. (19), in the paper's scaling (bare numbers, as in summary.csv)."""

    below: float | None = Field(None, ge=0)
    """Must be < this (J_ex in mm^2, J_ep in bar^2, weighted)."""
    above: float | None = Field(None, ge=0)
    """Must be > this."""


class RawLengthBound(_Raw):
    """Bounds on a position error."""

    below: NonNegativeLength | None = None
    """Must be < this (e.g. ``0.05 mm``)."""
    above: NonNegativeLength | None = None
    """Must be > this."""


class RawPressureBound(_Raw):
    """Bounds on a pressure error."""

    below: NonNegativePressure | None = None
    """Must be < this (e.g. ``0.5 bar``)."""
    above: NonNegativePressure | None = None
    """Must be > this."""


class RawFinal(_Raw):
    """Bounds on the last cycle's summary values; each ``{below, above}``."""

    J_ex: RawCostBound | None = None
    """J_ex of the last cycle (bare, mm^2 weighted by q_x)."""
    J_ep: RawCostBound | None = None
    """J_ep of the last cycle (bare, bar^2 weighted by q_p)."""
    e_x_max: RawLengthBound | None = None
    """Largest position error of the last cycle (a length)."""
    e_p_max: RawPressureBound | None = None
    """Largest pressure error of the last cycle (a pressure)."""


class RawExpect(_Raw):
    """What the run must show; `ilc run` exits 1 when an expectation fails (`--junit FILE`: one test case each)."""

    within: RawWithin | None = None
    """``{x, p, by_cycle}``: e_x_max <= x and e_p_max <= p at some cycle <= by_cycle."""
    final: RawFinal | None = None
    """``{J_ex: {below: 0.2}, e_p_max: {below: 0.5 bar}, ...}``: bounds on the last cycle."""
    monotone_from: int | None = Field(None, ge=1)
    """J = J_ex + J_ep does not rise from this cycle on (cycles not learned from are left out)."""
    monotone_slack: Fraction = 0.0
    """A rise of J by at most this fraction of the previous J is not a rise (e.g. ``0.1 %``, for a creep at the floor)."""
    no_failed_trial: bool = False
    """``true``: every trial must end with status ``ok``."""


class RawCampaign(_Raw):
    """A campaign file as written (after ``extends`` and overrides are merged)."""

    name: Name
    """Name of the campaign, ``[a-z0-9_-]+`` (required)."""
    description: str = ""
    """Free text."""
    extends: str | None = None
    """A campaign file this one is based on, relative to this file; deep-merged (mappings merge, lists and scalars replace; a reference that changes form to or from a CSV table replaces); chains allowed."""
    plant: PlantField = RawPlant()
    """The machine: an FMU (``kind: fmu``, the default), or a real one (``kind: opcua`` or ``folder``, docs/machine.md)."""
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
    store: RawStore = RawStore()
    """What the run keeps on disk: ``{trajectories, figures, fsync}`` (a sweep's variants default to ``{trajectories: none, figures: false, fsync: false}``)."""
    expect: RawExpect | None = None
    """What the run must show (checks for CI): ``{within, final, monotone_from, monotone_slack, no_failed_trial}``."""


#: each top-level section's type, to validate the sections one by one
_SECTION_TYPES = {
    "name": Name,
    "description": str,
    "extends": Union[str, None],
    "plant": PlantField,
    "model": Union[RawModel, None],
    "mould": MouldField,
    "trajectories": RawTrajectories,
    "switch": RawSwitch,
    "controller": RawController,
    "ilc": RawIlc,
    "disturbances": list[Disturbance],
    "store": RawStore,
    "expect": Union[RawExpect, None],
}
_SECTION_ADAPTERS = {k: TypeAdapter(t) for k, t in _SECTION_TYPES.items()}
_MOULD_ADAPTER = TypeAdapter(RawMould)
