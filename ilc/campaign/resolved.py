"""The resolved campaign: frozen, every quantity an SI float, everything a run needs.

``Campaign.model_dump(mode="json")`` round-trips through
``Campaign.model_validate``: a run directory stores it to resume, a Dask
worker receives it.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag

from ilc.plant.description import VarSpec


class _Resolved(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class Roles(_Resolved):
    """Role → FMU variable."""

    u: VarSpec
    """Input, speed command; SI 1/s."""
    x: VarSpec
    """Ram position; SI m."""
    p: VarSpec
    """Hydraulic pressure; SI Pa."""


class IntegratorSpec(_Resolved):
    """How the FMU is integrated over one sample."""

    method: Literal["rk4", "cvode"]
    """``rk4`` (fixed step) or ``cvode``."""
    substeps: int
    """rk4 steps per sample."""
    rtol: float
    """cvode relative tolerance."""


class FitSpec(_Resolved):
    """``model.fit``: which of the model's parameters are fitted to the machine's first cycle (ilc.learning.fit)."""

    parameters: tuple[str, ...]
    """Campaign names of the fitted parameters; empty for ``model.fit: false`` (never fitted)."""
    range: float
    """Each stays within nominal / range .. nominal x range."""
    default: str = ""
    """Why the learner made it without ``model.fit`` (:func:`ilc.learning.fit.default_fit`, ``apart_fit``), or ""."""


class PlantSpec(_Resolved):
    """An FMU with everything needed to simulate it (used for the plant and the model)."""

    kind: Literal["fmu"] = "fmu"
    """``fmu``: a simulated machine (the other kinds: :class:`OpcuaPlantSpec`, :class:`FolderPlantSpec`)."""
    fmu: str
    """Absolute path of the FMU."""
    roles: Roles
    """Signal roles."""
    record: tuple[VarSpec, ...]
    """Extra variables recorded each sample."""
    parameters: dict[str, float]
    """FMU parameter → SI value, the mould's merged under this section's own."""
    integrator: IntegratorSpec
    """Integrator settings."""
    isolate: bool = False
    """Whether the FMU runs in a worker process."""
    timeout: float = 300.0
    """Seconds one call to an isolated FMU's worker may take (SI)."""
    parameter_map: dict[str, VarSpec] = {}
    """Campaign parameter name → this FMU's parameter (and its unit scale, None = the FMU's)."""


# -- a real machine in the loop (docs/machine.md) ---------------------------------------------------

class NodeSpec(_Resolved):
    """A controller node and the scale of its value."""

    node: str
    """NodeId as written (``ns=2;s=...`` or ``nsu=URI;s=...``)."""
    unit: str | None = None
    """The unit as written in the node map (checked against the node's EngineeringUnits)."""
    scale: float = 1.0
    """Node value × scale = SI value."""


class NodeMap(_Resolved):
    """Which controller node holds what (see :class:`~ilc.campaign.schema.RawNodeMap`)."""

    source: str | None
    """The node-map file, None if inline."""
    feedforward: NodeSpec
    ready: NodeSpec
    cycle: NodeSpec | None = None
    shot_counter: NodeSpec
    x: NodeSpec
    p: NodeSpec
    u: NodeSpec | None = None
    u_r: NodeSpec | None = None
    time: NodeSpec | None = None
    status: NodeSpec | None = None
    shot_cycle: NodeSpec | None = None
    approved: NodeSpec | None = None
    record: dict[str, NodeSpec] = {}


class Credentials(_Resolved):
    """Where the session's user name and password are read from (never the values themselves)."""

    env: str | None
    """Prefix of the environment variables ``<PREFIX>_USER``, ``<PREFIX>_PASSWORD``."""
    file: str | None
    """Absolute path of a YAML file with ``user`` and ``password``."""


class SecuritySpec(_Resolved):
    """The connection's security."""

    policy: str
    """Security policy (``Basic256Sha256``, ...)."""
    mode: str
    """``SignAndEncrypt``, ``Sign`` or ``None``."""
    certificate: str | None
    """Absolute path of the workbench's certificate."""
    private_key: str | None
    """Absolute path of its private key."""
    trust: tuple[str, ...]
    """Absolute paths of the trusted server certificates (files or folders)."""
    credentials: Credentials | None
    """Where user name and password come from, or None (anonymous)."""
    allow_insecure: bool
    """Insecure modes allowed."""


class ShotChecks(_Resolved):
    """Checks of a recorded shot (SI)."""

    time_tolerance: float
    """Largest time-stamp deviation resampled, as a fraction of T_a."""
    x: tuple[float | None, float | None]
    """Range of x, m."""
    p: tuple[float | None, float | None]
    """Range of p, Pa."""
    max_rejected: int
    """Consecutive refused shots that stop the run."""


class SafetySpec(_Resolved):
    """Checks of a feedforward before it is written (SI)."""

    p_max: float | None
    """Highest predicted pressure, Pa."""
    du_max: float | None
    """Largest rate of change, 1/s^2."""


class Timeouts(_Resolved):
    """Waiting times, s."""

    connect: float
    shot: float
    reconnect: float


class OpcuaPlantSpec(_Resolved):
    """A real machine's controller over OPC UA."""

    kind: Literal["opcua"] = "opcua"
    endpoint: str
    nodes: NodeMap
    security: SecuritySpec
    dry_run: bool
    approve: bool
    on_stop: Literal["last", "zero"]
    checks: ShotChecks
    safety: SafetySpec
    timeouts: Timeouts


class FolderPlantSpec(_Resolved):
    """A rig that exchanges files in a folder."""

    kind: Literal["folder"] = "folder"
    path: str
    """Absolute path of the exchange folder."""
    format: Literal["csv", "parquet"]
    dry_run: bool
    approve: bool
    on_stop: Literal["last", "zero"]
    checks: ShotChecks
    safety: SafetySpec
    timeouts: Timeouts


MachineSpec = Union[OpcuaPlantSpec, FolderPlantSpec]


def _plant_kind(v) -> str:
    """A plant's kind; run directories written before machines existed say none: an FMU."""
    return (v.get("kind") if isinstance(v, dict) else getattr(v, "kind", None)) or "fmu"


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
    switch: Literal["fixed", "aware"]
    """Switching instant fixed at the trial's, or moving with the feedforward."""


class LineSearch(_Resolved):
    """Step-size control of ``eta: auto``."""

    candidates: tuple[float, ...]
    """Steps tried on the model."""
    model_iterations: int
    """Steps on the model per machine cycle."""
    noise: bool
    """Correct the prediction for learned measurement noise."""
    min_decrease: float
    """Predicted J within this fraction of the base's counts as equal."""
    fixed_eta: float
    """The paper's fixed step, always a candidate."""
    change_ratio: float
    """A miss larger than this times the step's predicted change: the machine changed."""


class Constraints(_Resolved):
    """Limits the update is optimised within."""

    u_limits: bool
    """Feedforward within controller.u_min .. u_max."""
    du_max: float | None
    """Largest rate of change of the feedforward, 1/s^2."""
    p_max: float | None
    """Pressure ceiling, Pa."""


class IlcSettings(_Resolved):
    """Learning settings.  The weights stay in the paper's engineering scaling."""

    q_x: float
    """Position-error weight, for errors in mm."""
    q_p: float
    """Pressure-error weight, for errors in bar."""
    q_u: float
    """Feedforward-change weight, for u in 1/min."""
    eta: float | Literal["auto"]
    """Learning gain of eq. (10), or ``auto`` (chosen per cycle on the model)."""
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
    divergence_cycles: int
    """Consecutive non-falling cycles above the factor that stop the run."""
    line_search: LineSearch
    """Step-size control of ``eta: auto``."""
    constraints: Constraints | None
    """Limits of the constrained update, or None."""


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


class StoreSpec(_Resolved):
    """What the run directory keeps (see :class:`ilc.runs.store.StoreOptions`)."""

    trajectories: Literal["all", "first_last", "none"] | int = "all"
    """``all``, ``first_last``, ``none``, or k: every k-th cycle (and the first and the last)."""
    figures: bool = True
    """Draw the PNG figures."""
    fsync: bool = True
    """fsync every file."""


class Within(_Resolved):
    """Tracking within tolerances by a cycle."""

    x: float
    """Largest e_x_max allowed, m."""
    p: float
    """Largest e_p_max allowed, Pa."""
    by_cycle: int
    """Cycle by which both must hold."""


class Bound(_Resolved):
    """An open interval; None = unbounded on that side (SI, or bare for the costs)."""

    below: float | None
    """Upper bound (exclusive)."""
    above: float | None
    """Lower bound (exclusive)."""


class Final(_Resolved):
    """Bounds on the last cycle's summary values."""

    J_ex: Bound | None
    """J_ex, bare (mm^2, weighted)."""
    J_ep: Bound | None
    """J_ep, bare (bar^2, weighted)."""
    e_x_max: Bound | None
    """Largest position error, m."""
    e_p_max: Bound | None
    """Largest pressure error, Pa."""


class Expectations(_Resolved):
    """What the run must show, judged by :func:`ilc.runs.expect.evaluate`."""

    within: Within | None
    """Within tolerances by a cycle, or None."""
    final: Final | None
    """Bounds on the last cycle, or None."""
    monotone_from: int | None
    """J does not rise from this cycle on, or None."""
    monotone_slack: float
    """Relative rise of J that does not count (0.001 = 0.1 %)."""
    no_failed_trial: bool
    """Every trial must end ok."""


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
    plant: Annotated[Union[Annotated[PlantSpec, Tag("fmu")], Annotated[OpcuaPlantSpec, Tag("opcua")],
                           Annotated[FolderPlantSpec, Tag("folder")]], Discriminator(_plant_kind)]
    """The machine: an FMU, or a real one over OPC UA or a folder (then ``model`` is what learns)."""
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
    model_fit: FitSpec | None = None
    """The model's parameters fitted to the machine's first cycle (``model.fit``), or None (absent: the learner may
    fit its default ones, :func:`ilc.learning.fit.default_fit`)."""
    store: StoreSpec = StoreSpec()
    """What the run keeps on disk (absent in run directories written before the key existed: all)."""
    expect: Expectations | None = None
    """What the run must show (``expect:``), or None."""
