"""A model-exchange FMU driven sample by sample: the plant of a trial.

Two layers, as in FMPy: :class:`_Fmi` binds the handful of FMI C functions we
need (for FMI 2.0 and 3.0) and calls them directly through ctypes with
preallocated buffers (fmpy's Python wrappers allocate on every call, which
dominates a 1 ms-sample loop); :class:`Plant` is the narrow stepping interface
everything else uses:

* ``reset(parameters)``: re-initialise at ``t = 0`` with the given parameters;
* ``save()`` / ``restore(state)``: the exact plant state;
* ``step(u)``: hold the input ``u`` over one sample ``T_a`` and integrate;
* ``measure()``: the mapped outputs ``[x, p]`` now; ``record()``: the extras;
* ``derivatives(z, u)``, ``jacobian(z, u)``: the model's right-hand side and
  its Jacobian, used by the linearisation.

Keep it that narrow: a compiled stepping kernel and a worker-process proxy
will implement the same methods.

Everything crossing this interface is SI.  The FMU's own units are handled
here: each mapped variable has a ``scale`` with ``SI = FMU * scale``, taken
from the role mapping, or else from the unit definitions the FMU declares.

Integration: ``rk4`` holds the input and takes ``substeps`` classical
Runge-Kutta steps per sample (deterministic, cheap, and smooth in the initial
state, which the finite-perturbation linearisation needs); ``cvode`` uses
fmpy's CVode (BDF), re-initialised at every sample because the input jumps
there.  The fixed step is checked against the model's stiffness by
:meth:`Plant.check_stiffness` (see the RK4 trap in the export design note).

Events (state, time and step events, FMI 2.0 and 3.0) are handled inside
the samples by :mod:`ilc.events` (Python) and the kernel (C), for RK4 and
CVODE.  An FMU without event indicators, without time events after its
initialisation and without the need for ``completedIntegratorStep`` takes the
event-free fast path, as before.  With events, the plant state includes the
FMU's own state (``getFMUState``), and the linearisation's perturbed samples
start from the nominal trajectory's full state at each sample: its Jacobian
is that of the event-aware sample map (see :meth:`Plant.jacobians`).
"""

from __future__ import annotations

import ctypes
import difflib
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ilc.errors import FmuError

#: real stability interval of classical RK4 on the negative real axis
RK4_STABILITY = 2.785


@dataclass(frozen=True)
class VarSpec:
    """An FMU variable bound to a role: ``SI value = FMU value * scale``."""

    name: str
    scale: float | None = None  # None: from the FMU's unit definition, else 1


@dataclass(frozen=True)
class Integrator:
    """How one sample is integrated."""

    method: str = "rk4"      # "rk4" | "cvode"
    substeps: int = 4        # rk4: steps per sample
    rtol: float = 1e-6       # cvode: relative tolerance

    def __post_init__(self):
        if self.method not in ("rk4", "cvode"):
            raise ValueError(f"integrator.method: expected 'rk4' or 'cvode', found {self.method!r}")
        if self.substeps < 1:
            raise ValueError(f"integrator.substeps: expected >= 1, found {self.substeps}")


@dataclass(frozen=True)
class PlantState:
    """The complete state of the plant at one instant.

    ``(t, z)`` is complete for an FMU without events, which is what the
    linearisation saves thousands of times; ``fmu_state`` is an opaque FMU
    snapshot (:class:`ilc.events.Snapshot`), taken when asked for, and always
    for an FMU with events, if the FMU offers it.  ``complete`` is False for
    the state of an FMU with events that cannot save its state: it cannot
    be restored.
    """

    t: float
    z: np.ndarray
    fmu_state: object | None = field(default=None, compare=False)
    complete: bool = field(default=True, compare=False)


def closest_names(name: str, candidates: Sequence[str], n: int = 3) -> list[str]:
    """The ``n`` names in ``candidates`` closest to ``name`` (for error messages)."""
    return difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.3)


def unknown_variable_message(what: str, name: str, fmu: str, candidates: Sequence[str]) -> str:
    near = closest_names(name, candidates)
    hint = f"; closest: {', '.join(near)}" if near else ""
    return f"{what} {name!r} is not a variable of {fmu}{hint}"


def read_model_description(fmu_path: Path):
    """fmpy's model description, with our errors for missing or non-ME FMUs."""
    from fmpy import read_model_description as _read

    fmu_path = Path(fmu_path)
    if not fmu_path.exists():
        raise FmuError(f"{fmu_path}: no such FMU file")
    try:
        md = _read(str(fmu_path), validate=False)
    except Exception as exc:  # fmpy raises plain exceptions for broken zips/XML
        raise FmuError(f"{fmu_path}: cannot read modelDescription.xml: {exc}") from exc
    if md.modelExchange is None:
        kinds = [k for k in ("coSimulation", "scheduledExecution") if getattr(md, k, None)]
        raise FmuError(
            f"{fmu_path}: the FMU offers no model exchange (only {', '.join(kinds) or 'nothing'}); "
            "the workbench integrates the model itself at the controller's sample time, "
            "so it needs a model-exchange FMU: re-export it with model exchange enabled"
        )
    return md


def _unit_scale(md, variable) -> float:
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


def _model_exchange_flags(fmu_path: Path) -> dict[str, bool]:
    """The boolean capability flags of <ModelExchange>, read from the XML.

    fmpy 0.3.32 does not keep FMI 3.0's ``providesDirectionalDerivatives``
    (plural), so read the attributes ourselves, for both versions.
    """
    import zipfile
    import xml.etree.ElementTree as ET

    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    me = root.find("ModelExchange")
    if me is None:
        return {}
    return {k: v in ("true", "1") for k, v in me.attrib.items() if v in ("true", "false", "1", "0")}


class _Fmi:
    """The FMI functions the plant needs, bound once, called with raw ctypes.

    ``fmu`` is fmpy's FMU2Model/FMU3Model (it loads the library and keeps the
    ctypes prototypes); we call ``fmu._functions[...]`` directly and check the
    status ourselves, so the hot loop allocates nothing.
    """

    def __init__(self, fmu, version: str, n: int):
        self.fmu = fmu
        self.v3 = version.startswith("3")
        f = fmu._functions
        p = "fmi3" if self.v3 else "fmi2"
        self._set_time = f[p + "SetTime"]
        self._set_x = f[p + "SetContinuousStates"]
        self._get_x = f[p + "GetContinuousStates"]
        self._get_dx = f[p + ("GetContinuousStateDerivatives" if self.v3 else "GetDerivatives")]
        self._get_nom = f[p + "GetNominalsOfContinuousStates"]
        self._set_real = f[p + ("SetFloat64" if self.v3 else "SetReal")]
        self._get_real = f[p + ("GetFloat64" if self.v3 else "GetReal")]
        self._dirder = f.get(p + "GetDirectionalDerivative")
        self.inst = fmu.component
        self.n = n
        self.xbuf = (ctypes.c_double * max(n, 1))()
        self.dxbuf = (ctypes.c_double * max(n, 1))()
        self.xview = np.ctypeslib.as_array(self.xbuf)[:n]
        self.dxview = np.ctypeslib.as_array(self.dxbuf)[:n]
        self.vr_t = ctypes.c_uint32 if self.v3 else ctypes.c_uint
        self.one = ctypes.c_double()
        self.onevr = self.vr_t()

    def _check(self, status: int, what: str):
        if status > 1:  # 0 OK, 1 warning; discard/error/fatal are failures
            raise FmuError(f"{what} failed with FMI status {status}")

    def set_time(self, t: float):
        self._check(self._set_time(self.inst, ctypes.c_double(t)), "SetTime")

    def set_states(self, z: np.ndarray):
        self.xview[:] = z
        self._check(self._set_x(self.inst, self.xbuf, self.n), "SetContinuousStates")

    def get_states(self) -> np.ndarray:
        self._check(self._get_x(self.inst, self.xbuf, self.n), "GetContinuousStates")
        return self.xview.copy()

    def derivatives(self) -> np.ndarray:
        self._check(self._get_dx(self.inst, self.dxbuf, self.n), "GetDerivatives")
        return self.dxview.copy()

    def nominals(self) -> np.ndarray:
        self._check(self._get_nom(self.inst, self.xbuf, self.n), "GetNominalsOfContinuousStates")
        return self.xview.copy()

    def set_real(self, vr: int, value: float):
        self.onevr.value = vr
        self.one.value = value
        self._check(self._set_real(self.inst, ctypes.byref(self.onevr), 1, ctypes.byref(self.one), 1)
                    if self.v3 else
                    self._set_real(self.inst, ctypes.byref(self.onevr), 1, ctypes.byref(self.one)),
                    f"Set real (vr {vr})")

    def get_reals(self, vrs, out) -> None:
        """Fill the ctypes double array ``out`` with the values of ``vrs`` (a ctypes uint array)."""
        n = len(vrs)
        status = (self._get_real(self.inst, vrs, n, out, n) if self.v3
                  else self._get_real(self.inst, vrs, n, out))
        self._check(status, "Get real")

    def directional(self, unknowns, knowns, seed, out) -> None:
        if self._dirder is None:
            raise FmuError("the FMU does not provide directional derivatives")
        nu, nk = len(unknowns), len(knowns)
        if self.v3:
            status = self._dirder(self.inst, unknowns, nu, knowns, nk, seed, nk, out, nu)
        else:
            status = self._dirder(self.inst, unknowns, nu, knowns, nk, seed, out)
        self._check(status, "GetDirectionalDerivative")


class Plant:
    """A model-exchange FMU stepped at the controller's sample time.

    Parameters
    ----------
    fmu_path
        An FMI 2.0 or 3.0 FMU with model exchange.
    roles
        ``{"u": VarSpec, "x": VarSpec, "p": VarSpec}``: the input and the two
        controlled outputs.
    T_a
        Sample time in s; the input is held over each sample.
    record
        Further variables to read at each sample (name -> VarSpec).
    integrator
        :class:`Integrator`.
    compiled
        Use the compiled kernel (:mod:`ilc.kernel`) for RK4: ``None`` (default)
        when it can be built, ``False`` for the Python reference path.

    The FMU is extracted and instantiated once; :meth:`reset` re-initialises
    it for each trial.  Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, fmu_path: Path | str, roles: Mapping[str, VarSpec], T_a: float,
                 record: Mapping[str, VarSpec] | None = None,
                 integrator: Integrator = Integrator(), compiled: bool | None = None):
        self.fmu_path = Path(fmu_path)
        self.T_a = float(T_a)
        self._integrator = integrator
        md = read_model_description(self.fmu_path)
        self.model_description = md
        self.fmi_version = md.fmiVersion
        self._vars = {v.name: v for v in md.modelVariables}
        missing = [r for r in ("u", "x", "p") if r not in roles]
        if missing:
            raise FmuError(f"role mapping for {self.fmu_path.name} lacks {', '.join(missing)}")
        self.roles = {r: self._bind(f"role {r}", s) for r, s in roles.items()}
        self.record_names = tuple((record or {}).keys())
        self._record = [self._bind(f"recorded variable {k}", s) for k, s in (record or {}).items()]
        self.n_states = md.numberOfContinuousStates
        self.state_names = self._state_names(md)
        flags = _model_exchange_flags(self.fmu_path)
        self.provides_directional = flags.get("providesDirectionalDerivatives",
                                              flags.get("providesDirectionalDerivative", False))
        self.can_save_fmu_state = flags.get("canGetAndSetFMUState", flags.get("canGetAndSetFMUstate", False))
        self.n_event_indicators = int(md.numberOfEventIndicators or 0)
        self.needs_completed_step = bool(md.modelExchange.needsCompletedIntegratorStep)
        #: whether the event machinery runs (decided again at every reset, see :meth:`reset`)
        self.has_events = self.n_event_indicators > 0 or self.needs_completed_step
        self._along: list[PlantState] = []
        self._unzipdir = tempfile.mkdtemp(prefix="ilc-fmu-")
        self._fmu = None
        self._open()
        self._kernel = None
        if integrator.method == "rk4" and compiled is not False:
            self._kernel = self._bind_kernel()
            if compiled and self._kernel is None:
                raise FmuError("the compiled kernel is not available (no C compiler?); use compiled=None")
        self._param_vrs: dict[str, tuple[int, float]] = {}
        self._initialised = False
        self._cvode = None

    # -- construction -------------------------------------------------------

    def _bind(self, what: str, spec: VarSpec) -> tuple[int, float, str]:
        v = self._vars.get(spec.name)
        if v is None:
            raise FmuError(unknown_variable_message(what, spec.name, self.fmu_path.name, self._vars))
        if v.type not in ("Real", "Float64", "Float32"):
            raise FmuError(f"{what} {spec.name!r} of {self.fmu_path.name} is {v.type}, expected a real")
        scale = spec.scale if spec.scale is not None else _unit_scale(self.model_description, v)
        return (v.valueReference, float(scale), spec.name)

    @staticmethod
    def _state_names(md) -> tuple[str, ...]:
        names = []
        for d in md.derivatives:
            state = d.variable.derivative
            names.append(state.name if state is not None else d.variable.name)
        return tuple(names)

    def _open(self):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Model
        from fmpy.fmi3 import FMU3Model

        md = self.model_description
        extract(str(self.fmu_path), self._unzipdir)
        common = dict(guid=md.guid, unzipDirectory=self._unzipdir,
                      modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
        if md.fmiVersion.startswith("3"):
            self._fmu = FMU3Model(**common)
            self._fmu.instantiate()
        elif md.fmiVersion.startswith("2"):
            self._fmu = FMU2Model(**common)
            self._fmu.instantiate()
        else:
            raise FmuError(f"{self.fmu_path}: FMI {md.fmiVersion} is not supported (2.0 or 3.0)")
        self._fmi = _Fmi(self._fmu, md.fmiVersion, self.n_states)
        from ilc.events import EventCalls

        self._calls = EventCalls(self._fmi, self.n_event_indicators, self.needs_completed_step,
                                 self.fmu_path.name)
        vrt = self._fmi.vr_t
        self._meas_vrs = (vrt * 2)(self.roles["x"][0], self.roles["p"][0])
        self._meas_buf = (ctypes.c_double * 2)()
        self._meas_scale = np.array([self.roles["x"][1], self.roles["p"][1]])
        nrec = max(len(self._record), 1)
        self._rec_vrs = (vrt * nrec)(*[r[0] for r in self._record])
        self._rec_buf = (ctypes.c_double * nrec)()
        self._rec_scale = np.array([r[1] for r in self._record]) if self._record else np.zeros(0)

    def _bind_kernel(self):
        """Fill kernel.c's plant struct with this FMU's C functions and our buffers."""
        from ilc import kernel

        lib = kernel.load()
        if lib is None:
            return None
        f, p = self._fmi, kernel.PlantStruct()
        addr = lambda fn: ctypes.cast(fn, ctypes.c_void_p).value  # noqa: E731
        p.v3, p.inst = int(f.v3), f.inst
        p.set_time, p.set_x, p.get_dx = addr(f._set_time), addr(f._set_x), addr(f._get_dx)
        p.set_real, p.get_real = addr(f._set_real), addr(f._get_real)
        p.n = self.n_states
        p.u_vr, p.u_scale = self.roles["u"][0], self.roles["u"][1]
        p.y_vr[0], p.y_vr[1] = self.roles["x"][0], self.roles["p"][0]
        p.y_scale[0], p.y_scale[1] = self.roles["x"][1], self.roles["p"][1]
        self._k_rec_vr = np.array([r[0] for r in self._record] or [0], dtype=np.uintc)
        self._k_rec_scale = np.array([r[1] for r in self._record] or [1.0])
        p.nrec = len(self._record)
        p.rec_vr = self._k_rec_vr.ctypes.data_as(kernel.c_uint_p)
        p.rec_scale = kernel.ptr(self._k_rec_scale)
        p.substeps, p.T_a = self.integrator.substeps, self.T_a
        self._k_work = np.zeros(8 * max(self.n_states, 1))
        p.work = kernel.ptr(self._k_work)
        from ilc import events

        c = self._calls
        p.events, p.nz, p.needs_cis = int(self.has_events), c.nz, int(c.needs_cis)
        p.get_z, p.enter_event, p.update = addr(c._get_z), addr(c._enter_event), addr(c._update)
        p.enter_cont, p.completed, p.get_x = addr(c._enter_cont), addr(c._completed), addr(f._get_x)
        p.set_state = addr(c._set_state)
        p.ev = ctypes.addressof(c.state)
        self._k_zwork = np.zeros(3 * max(c.nz, 1))
        p.zwork = kernel.ptr(self._k_zwork)
        p.event_tol, p.max_iterations = events.EVENT_TOL, events.MAX_ITERATIONS
        p.max_events = events.MAX_EVENTS_PER_SAMPLE
        self._k_struct = p
        self._k_ref = ctypes.byref(p)
        return lib

    @property
    def integrator(self) -> Integrator:
        """How a sample is integrated; fixed for the plant's life (the kernel holds a copy)."""
        return self._integrator

    @property
    def compiled(self) -> bool:
        """Whether RK4 samples and trials run in the compiled kernel."""
        return self._kernel is not None

    def close(self):
        self._along = []
        if getattr(self, "_calls", None) is not None:
            self._calls.alive = False  # snapshots still held elsewhere are freed with the instance
        if getattr(self, "_fmu", None) is not None:
            try:
                if self._initialised:
                    self._fmu.terminate()
                self._fmu.freeInstance()
            except Exception:  # already broken: freeing is best effort
                pass
            self._fmu = None
        if getattr(self, "_unzipdir", None):
            shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()

    # -- lifecycle ----------------------------------------------------------

    def parameter_names(self) -> list[str]:
        return [v.name for v in self.model_description.modelVariables if v.causality == "parameter"]

    def reset(self, parameters: Mapping[str, float] | None = None) -> PlantState:
        """Re-initialise at ``t = 0`` with ``parameters`` (SI, by FMU name) set first."""
        fmu = self._fmu
        if self._initialised:
            fmu.reset()
        self._initialised = False
        params = dict(parameters or {})
        for name, value in params.items():
            vr, scale = self._parameter(name)
            self._fmi.set_real(vr, float(value) / scale)
        if self._fmi.v3:
            fmu.enterInitializationMode(startTime=0.0)
            fmu.exitInitializationMode()
            self._event_iteration()
            fmu.enterContinuousTimeMode()
        else:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
            self._event_iteration()
            fmu.enterContinuousTimeMode()
        self._initialised = True
        # events at all?  State and step events are declared; time events show at initialisation
        self.has_events = (self.n_event_indicators > 0 or self.needs_completed_step
                           or bool(self._calls.state.next_defined))
        self._along = []
        if self._kernel is not None:
            self._k_struct.events = int(self.has_events)
        self._t, self._k = 0.0, 0
        self._u_last = 0.0
        self._z = self._fmi.get_states()
        self._cvode = None
        if not np.all(np.isfinite(self._z)):
            raise FmuError(f"{self.fmu_path.name}: the initial state is not finite: {self._z}")
        return self.save()

    def _parameter(self, name: str) -> tuple[int, float]:
        hit = self._param_vrs.get(name)
        if hit is None:
            v = self._vars.get(name)
            if v is None:
                raise FmuError(unknown_variable_message("parameter", name, self.fmu_path.name,
                                                        self.parameter_names()))
            if v.causality not in ("parameter", "input") and v.variability not in ("tunable", "fixed"):
                raise FmuError(f"{name!r} of {self.fmu_path.name} is a {v.causality} "
                               f"{v.variability} variable, not a parameter")
            hit = (v.valueReference, _unit_scale(self.model_description, v))
            self._param_vrs[name] = hit
        return hit

    def _event_iteration(self):
        """The initial event iteration (the FMU in event mode after initialisation)."""
        ev = self._calls.state
        ev.next_defined, ev.next_time, ev.n_events, ev.nominals_changed = 0, 0.0, 0, 0
        self._calls.iterate(0.0)

    # -- state ----------------------------------------------------------------

    @property
    def t(self) -> float:
        return self._t

    @property
    def z(self) -> np.ndarray:
        return self._z.copy()

    def save(self, full: bool = False) -> PlantState:
        """The current state; with events (or ``full``) it includes the FMU's own state if it can."""
        snap = None
        if (full or self.has_events) and self.can_save_fmu_state:
            snap = self._calls.snapshot()
        return PlantState(self._t, self._z.copy(), snap, complete=snap is not None or not self.has_events)

    def _no_fmu_state(self, what: str) -> str:
        return (f"{self.fmu_path.name} has events ({self.n_event_indicators} event indicators"
                f"{', time events' if self._calls.state.next_defined else ''}"
                f"{', step events' if self.needs_completed_step else ''}) but cannot get and set its "
                f"state (canGetAndSetFMUState is not true), so {what} cannot restore its discrete "
                "state; re-export the FMU with FMU-state support, or give a smooth FMU for "
                "linearisation under `model:` in the campaign")

    def restore(self, state: PlantState) -> None:
        if not state.complete:
            raise FmuError(self._no_fmu_state("restoring a saved plant state"))
        if state.fmu_state is not None:
            self._calls.restore(state.fmu_state)
        elif self.has_events:
            raise FmuError(f"{self.fmu_path.name} has events: restoring a state needs its FMU state; "
                           "use a state from save(), not one built from (t, z) alone")
        self._t = float(state.t)
        self._k = int(round(self._t / self.T_a))
        self._z = np.array(state.z, dtype=float)
        self._cvode = None

    # -- model functions ------------------------------------------------------

    def _set(self, t: float, z: np.ndarray, u: float):
        f = self._fmi
        f.set_time(t)
        f.set_states(z)
        f.set_real(self.roles["u"][0], u / self.roles["u"][1])

    def derivatives(self, z: np.ndarray, u: float, t: float | None = None) -> np.ndarray:
        """dz/dt of the model at state ``z`` and input ``u`` (SI)."""
        self._set(self._t if t is None else t, z, u)
        return self._fmi.derivatives()

    def outputs_at(self, z: np.ndarray, u: float = 0.0, t: float | None = None) -> np.ndarray:
        """``[x, p]`` (SI) at state ``z``."""
        self._set(self._t if t is None else t, z, u)
        self._fmi.get_reals(self._meas_vrs, self._meas_buf)
        return np.array(self._meas_buf[:]) * self._meas_scale

    def measure(self) -> np.ndarray:
        """``[x, p]`` (SI) at the current state."""
        return self.outputs_at(self._z, self._u_last)

    def nominals(self) -> np.ndarray:
        """The FMU's nominal magnitudes of the continuous states (1 where it gives none)."""
        try:
            return np.abs(self._fmi.nominals())
        except FmuError:  # not all FMUs implement it; 1 is FMI's default
            return np.ones(self.n_states)

    def record(self) -> np.ndarray:
        """The recorded extras (SI) at the current state, after :meth:`measure`."""
        if not self._record:
            return np.zeros(0)
        self._fmi.get_reals(self._rec_vrs, self._rec_buf)
        return np.array(self._rec_buf[: len(self._record)]) * self._rec_scale

    def jacobian(self, z: np.ndarray, u: float, t: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(df/dz, df/du, dy/dz)`` from the FMU's directional derivatives (SI)."""
        if not self.provides_directional:
            raise FmuError(f"{self.fmu_path.name} does not provide directional derivatives")
        n = self.n_states
        self._set(self._t if t is None else t, z, u)
        md = self.model_description
        vrt = self._fmi.vr_t
        state_vrs = [d.variable.derivative.valueReference for d in md.derivatives]
        der_vrs = [d.variable.valueReference for d in md.derivatives]
        knowns = (vrt * (n + 1))(*state_vrs, self.roles["u"][0])
        unknowns = (vrt * (n + 2))(*der_vrs, self.roles["x"][0], self.roles["p"][0])
        out = (ctypes.c_double * (n + 2))()
        J = np.empty((n + 2, n + 1))
        for i in range(n + 1):
            seed = (ctypes.c_double * (n + 1))()
            seed[i] = 1.0
            self._fmi.directional(unknowns, knowns, seed, out)
            J[:, i] = out[:]
        u_scale = self.roles["u"][1]
        J[:, n] /= u_scale
        J[n:, :] *= self._meas_scale[:, None]
        return J[:n, :n], J[:n, n], J[n:, :n]

    # -- stepping -------------------------------------------------------------

    def step(self, u: float) -> None:
        """Hold ``u`` (SI) over one sample and integrate; raises FmuError on failure."""
        self._u_last = u
        if self.integrator.method == "rk4":
            self._z = self.rk4_sample(self._t, self._z, u)
        else:
            self._z = self._cvode_sample(u)
        # time on the sample grid t_k = k T_a (accumulating T_a would drift off it)
        self._k += 1
        self._t = self._k * self.T_a
        if not np.all(np.isfinite(self._z)):
            raise FmuError(f"state not finite after the sample ending at t = {self._t:.6g} s")

    def rk4_sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """One sample of ``substeps`` RK4 steps from ``(t, z)`` with ``u`` held."""
        if self._kernel is not None:
            from ilc.kernel import kernel_message, ptr

            z0 = np.ascontiguousarray(z, dtype=float)
            out = np.empty(self.n_states)
            status = self._kernel.ilc_rk4_sample(self._k_ref, t, ptr(z0), u, ptr(out))
            if status not in (0, 2):  # 2: non-finite, reported by the caller
                raise FmuError(f"{self.fmu_path.name}: {kernel_message(status)} in the sample starting "
                               f"at t = {t:.6g} s")
            return out  # a non-finite state is reported by the caller
        m = self.integrator.substeps
        h = self.T_a / m
        f = self._fmi
        uvr, us = self.roles["u"][0], self.roles["u"][1]
        if self.has_events:
            from ilc import events

            return events.rk4_sample(f, self._calls, t, z, u / us, uvr, m, self.T_a)
        f.set_real(uvr, u / us)
        z = np.array(z, dtype=float)
        for i in range(m):
            ti = t + i * h
            f.set_time(ti); f.set_states(z); k1 = f.derivatives()
            f.set_time(ti + h / 2); f.set_states(z + h / 2 * k1); k2 = f.derivatives()
            f.set_states(z + h / 2 * k2); k3 = f.derivatives()
            f.set_time(ti + h); f.set_states(z + h * k3); k4 = f.derivatives()
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z

    def rk4_sample_sensitivity(self, t: float, z: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One RK4 sample and its exact Jacobian w.r.t. ``(z, u)`` from directional derivatives.

        RK4 applied to the variational equation gives the derivative of the
        RK4 map itself, so this agrees with finite perturbation of
        :meth:`rk4_sample` up to the perturbation error.
        """
        n = self.n_states
        m = self.integrator.substeps
        h = self.T_a / m
        z = np.array(z, dtype=float)
        S = np.hstack([np.eye(n), np.zeros((n, 1))])  # dz/d(z0, u)
        E = np.zeros((1, n + 1)); E[0, n] = 1.0        # du/d(z0, u)

        def stage(ts, zs, Ss):
            A, B, _ = self.jacobian(zs, u, ts)
            return self.derivatives(zs, u, ts), A @ Ss + np.outer(B, E)

        for i in range(m):
            ti = t + i * h
            k1, K1 = stage(ti, z, S)
            k2, K2 = stage(ti + h / 2, z + h / 2 * k1, S + h / 2 * K1)
            k3, K3 = stage(ti + h / 2, z + h / 2 * k2, S + h / 2 * K2)
            k4, K4 = stage(ti + h, z + h * k3, S + h * K3)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            S = S + h / 6 * (K1 + 2 * K2 + 2 * K3 + K4)
        return z, S[:, :n], S[:, n]

    def _cvode_sample(self, u: float) -> np.ndarray:
        """One sample with CVODE; with events, CVODE's root finding on the event indicators.

        The same calling sequence as :func:`ilc.events.rk4_sample` (input event at
        the sample's start, time events as stop times, step events after each
        return of CVODE), as in fmpy's ``simulateME``; CVODE restarts after
        every event, re-reading the states and their nominals.
        """
        from fmpy.sundials import CVodeSolver

        from ilc.events import EVENT_TOL, crossed

        f, calls = self._fmi, self._calls
        ev, nz = calls.state, (calls.nz if self.has_events else 0)
        t0, t_end = self._t, self._t + self.T_a
        z = self._z
        if nz:
            zi_old = calls.indicators(t0, z)
        f.set_real(self.roles["u"][0], u / self.roles["u"][1])
        if nz and crossed(zi_old, calls.indicators(t0, z)):  # an input event
            z = calls.handle(t0, z)
        f.set_time(t0)
        f.set_states(z)
        n = self.n_states
        if self._cvode is None:
            class _NoInput:  # fmpy's root function applies inputs; ours are held by the plant
                @staticmethod
                def apply(*args, **kwargs):
                    return None

            self._cvode = CVodeSolver(
                nx=n, nz=calls.nz,
                get_x=lambda x, nx: f._check(f._get_x(f.inst, x, nx), "GetContinuousStates"),
                set_x=lambda x, nx: f._check(f._set_x(f.inst, x, nx), "SetContinuousStates"),
                get_dx=lambda dx, nx: f._check(f._get_dx(f.inst, dx, nx), "GetDerivatives"),
                get_z=lambda zz, k: calls._check(calls._get_z(f.inst, zz, k), "GetEventIndicators", t0),
                get_nominals=lambda x, nx: f._check(f._get_nom(f.inst, x, nx), "GetNominals"),
                set_time=lambda t: f.set_time(t),
                input=_NoInput(), startTime=t0, maxStep=self.T_a,
                relativeTolerance=self.integrator.rtol, maxNumSteps=5000)
        else:
            # the input jumps at the sample: restart the multistep method here
            self._cvode.reset(t0)
        tol = EVENT_TOL * self.T_a
        t = t0
        try:
            for _ in range(1000):
                time_event = self.has_events and bool(ev.next_defined) and ev.next_time <= t_end + tol
                t_stop = t_end if not time_event or ev.next_time >= t_end - tol else max(ev.next_time, t)
                state_event, t_ret = False, t
                if t_stop > t:
                    state_event, _, t_ret = self._cvode.step(t, t_stop)
                z = f.get_states()
                f.set_time(t_ret)
                time_event = time_event and not state_event
                step_event = self.has_events and calls.needs_cis and calls.completed_step(t_ret, z)
                t = t_end if t_ret >= t_end - tol else t_ret
                if state_event or time_event or step_event:
                    calls.handle(t, z)
                    self._cvode.reset(t)
                if t >= t_end:
                    break
            else:
                raise FmuError(f"{self.fmu_path.name}: more than 1000 events in the sample starting at "
                               f"t = {t0:.6g} s (chattering)")
        except RuntimeError as exc:
            if isinstance(exc, FmuError):
                raise
            raise FmuError(f"CVode failed in the sample starting at t = {self._t:.6g} s: {exc}") from exc
        return f.get_states()

    def sample_jacobian(self, t: float, z: np.ndarray, u: float, dz: np.ndarray, du: float,
                        central: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(dF/dz, dF/du)`` of the one-sample map by finite perturbation of sizes ``dz``, ``du``."""
        n = self.n_states
        if self._kernel is not None:
            from ilc.kernel import kernel_message, ptr

            Fz, Fu, scratch = np.empty((n, n)), np.empty(n), np.empty(2 * n)
            z0, d = np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(dz, dtype=float)
            snap = self._along_at(t).fmu_state if self.has_events else None
            status = self._kernel.ilc_sample_jacobian(
                self._k_ref, t, ptr(z0), u, ptr(d), du, int(central), ptr(Fz), ptr(Fu), ptr(scratch),
                snap.ptr if snap is not None else None, ctypes.byref(snap.ev) if snap is not None else None)
            if status:
                raise FmuError(f"{self.fmu_path.name}: a perturbed sample at t = {t:.6g} s failed: "
                               f"{kernel_message(status)}")
            return Fz, Fu
        Fz = np.empty((n, n))
        if central:
            for i in range(n):
                e = np.zeros(n); e[i] = dz[i]
                Fz[:, i] = (self.sample(t, z + e, u) - self.sample(t, z - e, u)) / (2 * dz[i])
            Fu = (self.sample(t, z, u + du) - self.sample(t, z, u - du)) / (2 * du)
        else:
            f0 = self.sample(t, z, u)
            for i in range(n):
                e = np.zeros(n); e[i] = dz[i]
                Fz[:, i] = (self.sample(t, z + e, u) - f0) / dz[i]
            Fu = (self.sample(t, z, u + du) - f0) / du
        return Fz, Fu

    def nominal(self, t: np.ndarray, z0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States ``z_0..z_N`` (N+1, n) of the sample map driven by ``u`` from ``z0``.

        Leaves the plant at the last of them, with either implementation.
        """
        N, n = len(u), self.n_states
        Z = np.empty((N + 1, n))
        if self.has_events:
            return self._nominal_with_events(t, z0, u)
        if self._kernel is not None:
            from ilc.kernel import ptr

            tt, z, uu = (np.ascontiguousarray(a, dtype=float) for a in (t, z0, u))
            status = self._kernel.ilc_nominal(self._k_ref, N, ptr(tt), ptr(z), ptr(uu), ptr(Z))
            if status:
                raise FmuError(f"re-simulating the nominal trajectory failed (status {status})")
            self.restore(PlantState(float(t[N]), Z[N]))
            return Z
        self.restore(PlantState(float(t[0]), np.asarray(z0, dtype=float)))
        Z[0] = self._z
        for k in range(N):
            self.step(u[k])
            Z[k + 1] = self._z
        return Z

    def _nominal_with_events(self, t, z0, u) -> np.ndarray:
        """:meth:`nominal` of an FMU with events: stepped from the plant's current full state.

        The full state (FMU state and event bookkeeping) at every sample is kept
        (:meth:`restore_along`), for the perturbed samples of :meth:`jacobians`.
        """
        if not self.can_save_fmu_state:
            raise FmuError(self._no_fmu_state("linearisation by finite perturbation"))
        if abs(self._t - float(t[0])) > 1e-9 * self.T_a or not np.array_equal(self._z, np.asarray(z0, float)):
            raise FmuError(f"{self.fmu_path.name} has events: its nominal trajectory starts from the "
                           f"plant's current state (t = {self._t:.6g} s), not from t = {float(t[0]):.6g} s "
                           "and a given z0; reset() the plant first")
        N = len(u)
        Z = np.empty((N + 1, self.n_states))
        along = []
        Z[0] = self._z
        for k in range(N):
            along.append(self.save())
            self.step(u[k])
            Z[k + 1] = self._z
        along.append(self.save())
        self._along = along
        return Z

    def _along_at(self, t: float) -> PlantState:
        """The nominal's full state at sample time ``t`` (FMUs with events)."""
        k = int(round((t - self._along[0].t) / self.T_a)) if self._along else -1
        if not (0 <= k < len(self._along)) or abs(self._along[k].t - t) > 1e-9 * self.T_a:
            raise FmuError(f"{self.fmu_path.name} has events: a sample from an arbitrary state at "
                           f"t = {t:.6g} s needs the discrete state there; compute the nominal "
                           "trajectory (nominal()) through that time first")
        return self._along[k]

    def restore_along(self, k: int) -> None:
        """Restore the full state of sample ``k`` of the last :meth:`nominal` (FMUs with events)."""
        if not (0 <= k < len(self._along)):
            raise FmuError(f"{self.fmu_path.name}: no nominal state at sample {k} "
                           f"(the last nominal has {len(self._along)})")
        self.restore(self._along[k])

    def jacobians(self, t, Z, u, dz, du: float, central: bool = False):
        """Per-sample ``(A, B, C)``: sample-map and output Jacobians along ``Z``.

        Finite differences of sizes ``dz``, ``du`` (forward or central) of the
        sample map (:meth:`sample_jacobian`) and of the outputs
        (:meth:`outputs_at`), for every sample: one kernel call when compiled.

        With events, every perturbed sample starts from the nominal's full
        state at its sample (the FMU's discrete state and pending time event,
        from :meth:`nominal`) and goes through the same event handling as the
        trial: the Jacobian is that of the event-aware sample map, in which an
        event inside the sample moves with the perturbation (the saltation
        of the state jump included).  It is exact as long as no perturbation
        moves an event across a sample boundary.
        """
        N, n = len(u), self.n_states
        A, B, C = np.empty((N, n, n)), np.empty((N, n)), np.empty((N + 1, 2, n))
        if self.has_events:
            self._along_at(float(t[0])), self._along_at(float(t[N]))  # raise early if missing
            for k in range(N + 1):
                self.restore(self._along_at(float(t[k])))
                C[k] = self._output_jacobian(Z[k], t[k], dz, central)
                if k < N:
                    A[k], B[k] = self.sample_jacobian(t[k], Z[k], u[k], dz, du, central)
            self.restore(self._along_at(float(t[N])))
            return A, B, C
        if self._kernel is not None:
            from ilc.kernel import ptr

            args = [np.ascontiguousarray(a, dtype=float) for a in (t, Z, u, dz)]
            scratch = np.empty(2 * n + 4)
            status = self._kernel.ilc_jacobians(self._k_ref, N, *[ptr(a) for a in args], du, int(central),
                                                ptr(A), ptr(B), ptr(C), ptr(scratch))
            if status:
                raise FmuError(f"a perturbed sample failed during linearisation (status {status})")
            return A, B, C
        for k in range(N + 1):
            C[k] = self._output_jacobian(Z[k], t[k], dz, central)
            if k < N:
                A[k], B[k] = self.sample_jacobian(t[k], Z[k], u[k], dz, du, central)
        return A, B, C

    def _output_jacobian(self, z, t, dz, central):
        n = len(z)
        Cz = np.empty((2, n))
        y0 = None if central else self.outputs_at(z, 0.0, t)
        for i in range(n):
            e = np.zeros(n); e[i] = dz[i]
            if central:
                Cz[:, i] = (self.outputs_at(z + e, 0.0, t) - self.outputs_at(z - e, 0.0, t)) / (2 * dz[i])
            else:
                Cz[:, i] = (self.outputs_at(z + e, 0.0, t) - y0) / dz[i]
        return Cz

    def closed_loop(self, controller, t, w_x, w_p, u_ff, noise=None, force_switch=None) -> dict:
        """A whole closed-loop trial in the compiled kernel, from the current state.

        The same loop as :func:`ilc.trial.run_trial` (which calls this when
        :attr:`compiled`); ``noise`` is an (N+1, 2) array added to the
        measured ``x, p``.  Returns the arrays and how the trial ended.
        """
        from ilc import kernel

        if self._kernel is None:
            raise FmuError("closed_loop needs the compiled kernel")
        N = len(u_ff)
        nan = lambda *shape: np.full(shape, np.nan)  # noqa: E731
        out = dict(x=nan(N + 1), p=nan(N + 1), x_true=nan(N + 1), p_true=nan(N + 1),
                   rec=nan(N + 1, max(len(self._record), 1)), u_r=nan(N), u=nan(N))
        c = kernel.ControllerStruct(controller.K_px, controller.K_pp, controller.sp,
                                    controller.u_min, controller.u_max)
        args = [np.ascontiguousarray(a, dtype=float) for a in (t, w_x, w_p, u_ff)]
        nz = None if noise is None else np.ascontiguousarray(noise, dtype=float)
        z = np.ascontiguousarray(self._z, dtype=float).copy()
        ks, ke = ctypes.c_long(), ctypes.c_long()
        status = self._kernel.ilc_trial(
            self._k_ref, ctypes.byref(c), N, *[kernel.ptr(a) for a in args],
            kernel.ptr(nz) if nz is not None else None,
            -1 if force_switch is None else int(force_switch), kernel.ptr(z),
            kernel.ptr(out["x"]), kernel.ptr(out["p"]), kernel.ptr(out["x_true"]), kernel.ptr(out["p_true"]),
            kernel.ptr(out["rec"]), kernel.ptr(out["u_r"]), kernel.ptr(out["u"]),
            ctypes.byref(ks), ctypes.byref(ke))
        k_end = int(ke.value)
        self._k += min(k_end, N)
        self._t = self._k * self.T_a
        self._z = z
        out.update(status=status, k_switch=None if ks.value < 0 else int(ks.value), k_end=k_end)
        return out

    def sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """The one-sample map ``z(k+1) = F(z(k), u(k))`` from an arbitrary state, without moving the plant.

        With events, the FMU's discrete state is that of the nominal trajectory
        at ``t`` (see :meth:`jacobians`).
        """
        if self.has_events:
            saved = self.save()
            start = self._along_at(t)
            self.restore(PlantState(t, np.array(z, dtype=float), start.fmu_state))
            try:
                if self.integrator.method == "rk4":
                    return self.rk4_sample(t, self._z, u)
                return self._cvode_sample(u)
            finally:
                self.restore(saved)
        if self.integrator.method == "rk4":
            return self.rk4_sample(t, z, u)
        saved = self.save()
        self.restore(PlantState(t, np.array(z, dtype=float)))
        self._z = self._cvode_sample(u)
        out = self._z.copy()
        self.restore(saved)
        return out

    # -- checks -----------------------------------------------------------------

    def spectral_radius(self, z: np.ndarray, u: float, t: float, dz: np.ndarray) -> float:
        """Largest |eigenvalue| of df/dz at ``(z, u)``, by forward differences of size ``dz``."""
        n = self.n_states
        f0 = self.derivatives(z, u, t)
        A = np.empty((n, n))
        for i in range(n):
            e = np.zeros(n); e[i] = dz[i]
            A[:, i] = (self.derivatives(z + e, u, t) - f0) / dz[i]
        return float(np.max(np.abs(np.linalg.eigvals(A)))) if n else 0.0

    def check_stiffness(self, states: np.ndarray, inputs: np.ndarray, times: np.ndarray) -> float:
        """Check the RK4 step against the stiffest eigenvalue along a trajectory.

        Returns ``max |lambda| * h``; raises :class:`FmuError` with the number
        of substeps needed when it exceeds RK4's stability interval.
        """
        if self.integrator.method != "rk4" or self.n_states == 0:
            return 0.0
        h = self.T_a / self.integrator.substeps
        states = np.asarray(states, dtype=float)
        # per-state perturbation: each state's own magnitude along the trajectory
        scale = np.abs(states).max(axis=0)
        dz = 1e-6 * np.where(scale > 0, scale, 1.0)
        worst, t_worst = 0.0, 0.0
        for z, u, t in zip(states, inputs, times):
            r = self.spectral_radius(z, u, t, dz) * h
            if r > worst:
                worst, t_worst = r, t
        if worst > 0.9 * RK4_STABILITY:
            need = int(np.ceil(worst / (0.5 * RK4_STABILITY) * self.integrator.substeps))
            raise FmuError(
                f"{self.fmu_path.name}: RK4 with {self.integrator.substeps} substeps per sample is "
                f"near or past its stability limit: |lambda|*h = {worst:.2f} at t = {t_worst:.3f} s "
                f"(limit {RK4_STABILITY}); use substeps >= {need} or integrator method cvode")
        return worst
