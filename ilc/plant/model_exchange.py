"""A model-exchange FMU driven sample by sample: the plant of a trial.

:class:`ModelExchangePlant` implements the stepping interface everything else uses
(:class:`ilc.plant.protocol.Plant`), on top of :mod:`ilc.plant.description` (what the FMU declares: variables, units,
capabilities) and :mod:`ilc.plant.instance` (the raw FMI calls):

* ``reset(parameters)``: re-initialise at ``t = 0`` with the given parameters;
* ``save()`` / ``restore(state)``: the exact plant state;
* ``step(u)``: hold the input ``u`` over one sample ``T_a`` and integrate;
* ``measure()``: the mapped outputs ``[x, p]`` now; ``record()``: the extras;
* ``sample(t, z, u)``: the one-sample map from any state, without moving the plant;
* ``states_along(t, z0, u)``, ``sample_jacobians(...)``: the states of a
  trial and the per-sample Jacobians the linearisation needs;
* ``derivatives(z, u)``, ``directional_jacobian(z, u)``: the model's
  right-hand side and its Jacobian from the FMU's directional derivatives.

A worker-process proxy (:mod:`ilc.plant.isolated`) implements the same methods, and
the compiled kernel (:mod:`ilc.plant.kernel`) runs the sample loops in C.

Everything crossing this interface is SI: each mapped variable has a
``scale`` and an ``offset`` with ``SI = FMU * scale + offset``
(:class:`ilc.plant.description.BoundVariable`; where units come from: :mod:`ilc.plant.description`).
Elements of FMI 3.0 arrays (``u[2]``) are set and read through whole-array
calls, on the Python path; the compiled kernel takes scalar roles without
offsets (recorded variables may have offsets).

Integration: ``rk4`` holds the input and takes ``substeps`` classical
Runge-Kutta steps per sample (deterministic, cheap, and smooth in the initial
state, which the finite-perturbation linearisation needs); ``cvode`` uses
fmpy's CVode (BDF), re-initialised at every sample because the input jumps
there.  The fixed step is checked against the model's stiffness by
:meth:`ModelExchangePlant.check_stiffness`: RK4 past its stability limit can settle on a
spurious fixed point while the outputs still look plausible.

Events (state, time and step events, FMI 2.0 and 3.0) are handled inside
the samples by :mod:`ilc.plant.events` (Python) and the kernel (C), for RK4 and
CVODE.  An FMU without event indicators, without time events after its
initialisation and without the need for ``completedIntegratorStep`` takes the
event-free fast path, as before.  With events, the plant state includes the
FMU's own state (``getFMUState``), and the linearisation's perturbed samples
start from the nominal trajectory's full state at each sample: its Jacobian
is that of the event-aware sample map (see :meth:`ModelExchangePlant.sample_jacobians`).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ilc.errors import FmuError, NonFiniteError
from ilc.plant.description import BoundVariable, FmuDescription, VarSpec, require_model_exchange_in
from ilc.plant.instance import FmuInstance, instantiate_fmu
from ilc.plant.prerequisites import Capabilities, events_without_state
from ilc.plant.protocol import Integrator, PlantState

#: real stability interval of classical RK4 on the negative real axis
RK4_STABILITY = 2.785


@dataclass(frozen=True)
class KernelView:
    """What the compiled kernel (:mod:`ilc.plant.kernel`) binds to, read from a plant without its privates.

    The FMI instance whose C functions it calls, the bindings of the roles and
    the recorded variables, the event calls with their tolerances, and how a
    sample is integrated.
    """

    instance: FmuInstance
    roles: Mapping[str, BoundVariable]
    record: tuple[BoundVariable, ...]
    events: object  # ilc.plant.events.EventCalls
    n_states: int
    has_events: bool
    substeps: int
    T_a: float


@dataclass
class _Along:
    """The last nominal trajectory of an FMU with events: its times, inputs, states and kept full states."""

    t: np.ndarray
    u: np.ndarray
    Z: np.ndarray
    kept: dict  # sample -> PlantState with the FMU state: the start and the latest re-made




class FmuPlant:
    """What every plant shares, model exchange (:class:`ModelExchangePlant`) or co-simulation (:class:`ilc.plant.co_simulation.CoSimPlant`).

    The FMU's description, the role and record bindings (one rule set,
    :class:`ilc.plant.description.FmuDescription`), the parameter lookup with its map,
    setting parameters before initialisation, and the instance's life.
    """

    @staticmethod
    def _description(fmu_path: Path, description: FmuDescription | None) -> FmuDescription:
        """``description`` if given (read once by :func:`ilc.plant.factory.open_fmu`), else read now."""
        if description is None:
            return FmuDescription(fmu_path, require_model_exchange=False)
        if Path(description.path).resolve() != fmu_path.resolve():
            raise FmuError(f"{fmu_path}: the description given is that of {description.path}")
        return description

    def _describe(self, desc: FmuDescription, roles: Mapping[str, VarSpec],
                  record: Mapping[str, VarSpec] | None, parameter_map: Mapping[str, VarSpec] | None) -> None:
        self.description = desc
        self.model_description = desc.md
        self.fmi_version = desc.fmi_version
        missing = [r for r in ("u", "x", "p") if r not in roles]
        if missing:
            raise FmuError(f"role mapping for {self.fmu_path.name} lacks {', '.join(missing)}")
        self.roles: dict[str, BoundVariable] = {
            r: desc.bind(f"role {r}", s, "input" if r == "u" else "output", role=r) for r, s in roles.items()}
        self.record_names = tuple((record or {}).keys())
        self._record = [desc.bind(f"recorded variable {k}", s, "record") for k, s in (record or {}).items()]
        self.parameter_map = dict(parameter_map or {})
        self.can_save_fmu_state = desc.can_save_state
        #: what the linearisation methods need of it (:mod:`ilc.plant.prerequisites`)
        self.capabilities = Capabilities.of(desc)
        self._param_vrs: dict[str, tuple] = {}  # name -> (vr, Conversion, FMI type)

    def parameter_names(self) -> list[str]:
        return self.description.parameter_names

    def _parameter(self, name: str):
        """``(vr, Conversion, type)`` of the FMU parameter that campaign name ``name`` maps to (cached)."""
        hit = self._param_vrs.get(name)
        if hit is None:
            hit = self._param_vrs[name] = self.description.parameter(name, self.parameter_map)
        return hit

    def _parameter_setter(self, parameters: Mapping[str, float] | None):
        """A function that sets ``parameters`` (SI, by campaign name) in the FMU, for :meth:`FmuInstance.initialise`."""
        params = dict(parameters or {})

        def set_parameters():
            for name, value in params.items():
                vr, conv, type_ = self._parameter(name)
                self._fmi.set_parameter(vr, type_, conv.from_si(float(value)), name)

        return set_parameters

    def close(self):
        if getattr(self, "_fmi", None) is not None:
            self._fmi.close()
            self._fmi = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()


class ModelExchangePlant(FmuPlant):
    """A model-exchange FMU stepped at the controller's sample time (a :class:`ilc.plant.protocol.Plant`).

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
        Use the compiled kernel (:mod:`ilc.plant.kernel`) for RK4: ``None`` (default)
        when it can be built, ``False`` for the Python reference path.

    description
        The FMU's :class:`~ilc.plant.description.FmuDescription` if already read
        (:func:`ilc.plant.factory.open_fmu` reads it once); else it is read here.

    The FMU is extracted and instantiated once; :meth:`reset` re-initialises
    it for each trial.  Use as a context manager, or call :meth:`close`.
    A co-simulation-only FMU is stepped by :class:`ilc.plant.co_simulation.CoSimPlant`
    instead (:func:`ilc.plant.factory.open_fmu` picks).
    """

    cosimulation = False

    def __init__(self, fmu_path: Path | str, roles: Mapping[str, VarSpec], T_a: float,
                 record: Mapping[str, VarSpec] | None = None,
                 integrator: Integrator = Integrator(), compiled: bool | None = None,
                 parameter_map: Mapping[str, VarSpec] | None = None, description: FmuDescription | None = None):
        self.fmu_path = Path(fmu_path)
        self.T_a = float(T_a)
        self._integrator = integrator
        self._fmi = None
        desc = self._description(self.fmu_path, description)
        require_model_exchange_in(desc.md, self.fmu_path)
        self._describe(desc, roles, record, parameter_map)
        self.n_states = desc.n_states
        self.state_names = desc.state_names
        self.provides_directional = desc.provides_directional
        clocks = [v.name for v in desc.md.modelVariables if v.type == "Clock"]
        if clocks:  # clocked partitions need an importer that activates them; we do not
            raise FmuError(f"{self.fmu_path.name} declares FMI 3.0 clocks ({', '.join(clocks[:3])}), which the "
                           "workbench does not activate: clocked (synchronous) FMUs are not supported; "
                           "export the model without clocks")
        self._fmi = instantiate_fmu(desc)
        from ilc.plant.events import EventCalls

        self.n_event_indicators = int(desc.md.numberOfEventIndicators or 0)
        self.needs_completed_step = bool(desc.md.modelExchange.needsCompletedIntegratorStep)
        self._calls = EventCalls(self._fmi, self.n_event_indicators, self.needs_completed_step,
                                 self.fmu_path.name)
        #: whether the event machinery runs (decided again at every reset, see :meth:`reset`)
        self.has_events = self.n_event_indicators > 0 or self.needs_completed_step
        self._time_events = False
        self._along: _Along | None = None
        #: (t, u, Z) of the kernel's last nominal states (states_along, no events), until the next reset
        self._nominal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        #: the parameters of the last reset, and (parameters, t, u, Z) of the last whole compiled trial
        #: (closed_loop, no events): the states states_along gives again without integrating them
        self._parameters: dict = {}
        self._trial_states: tuple[dict, np.ndarray, np.ndarray, np.ndarray] | None = None
        vrt = self._fmi.vr_t
        self._meas_vrs = (vrt * 2)(self.roles["x"].vr, self.roles["p"].vr)
        self._meas_buf = (ctypes.c_double * 2)()
        self._meas_scale = np.array([self.roles["x"].scale, self.roles["p"].scale])
        self._meas_offset = np.array([self.roles["x"].offset, self.roles["p"].offset])
        nrec = max(len(self._record), 1)
        self._rec_vrs = (vrt * nrec)(*[r.vr for r in self._record])
        self._rec_buf = (ctypes.c_double * nrec)()
        self._rec_scale = np.array([r.scale for r in self._record]) if self._record else np.zeros(0)
        self._rec_offset = np.array([r.offset for r in self._record]) if self._record else np.zeros(0)
        # FMI 3.0 array elements go through whole-array Get/Set, which the kernel does not do
        self._elements = any(b.index is not None for b in [*self.roles.values(), *self._record])
        kernel_ok = not self._elements and not any(b.offset for b in self.roles.values())
        if compiled and not kernel_ok:
            raise FmuError(f"{self.fmu_path.name}: the compiled kernel takes scalar roles without unit offsets; "
                           "this mapping needs compiled=None or False")
        # _map_kernel: the RK4 sample map in C; _kernel: also the trials (rk4 plants only)
        self._map_kernel = None
        if compiled is not False and kernel_ok:
            from ilc.plant import kernel

            self._map_kernel = kernel.bind(self.kernel_view())
            if compiled and self._map_kernel is None:
                raise FmuError("the compiled kernel is not available (no C compiler?); use compiled=None")
        self._kernel = self._map_kernel if integrator.method == "rk4" else None
        self._cvode = None
        # before the first reset: t = 0 and the start values' state (reset() reads them again)
        self._t, self._k, self._u_last = 0.0, 0, 0.0
        self._z = np.zeros(self.n_states)

    # -- construction -------------------------------------------------------

    def kernel_view(self) -> KernelView:
        """The public view the compiled kernel binds to (:class:`KernelView`)."""
        return KernelView(self._fmi, dict(self.roles), tuple(self._record), self._calls, self.n_states,
                          self.has_events, self.integrator.substeps, self.T_a)

    @property
    def integrator(self) -> Integrator:
        """How a sample is integrated; fixed for the plant's life (the kernel holds a copy)."""
        return self._integrator

    @property
    def compiled(self) -> bool:
        """Whether RK4 samples and trials run in the compiled kernel."""
        return self._kernel is not None

    def close(self):
        self._along = None
        if getattr(self, "_calls", None) is not None:
            self._calls.alive = False  # snapshots still held elsewhere are freed with the instance
        super().close()

    # -- lifecycle ----------------------------------------------------------

    def reset(self, parameters: Mapping[str, float] | None = None) -> PlantState:
        """Re-initialise at ``t = 0`` with ``parameters`` (SI, by campaign name) set first."""
        self._fmi.initialise(self._parameter_setter(parameters), self._initial_event_iteration)
        self._parameters = dict(parameters or {})
        # events at all?  State and step events are declared; time events show at initialisation
        self._time_events = bool(self._calls.state.next_defined)
        self.has_events = self.n_event_indicators > 0 or self.needs_completed_step or self._time_events
        self._along = None
        self._nominal = None
        if self._map_kernel is not None:
            self._map_kernel.struct.events = int(self.has_events)
        self._t, self._k = 0.0, 0
        self._u_last = 0.0
        self._z = self._fmi.get_states()
        self._cvode = None
        if not np.all(np.isfinite(self._z)):
            raise NonFiniteError(f"{self.fmu_path.name}: the initial state is not finite: {self._z}")
        return self.save()

    def _initial_event_iteration(self):
        """The event iteration after initialisation, keeping the first time event."""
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
        return PlantState(self._t, self._z.copy(), snap,
                          complete=snap is not None or not self.has_events or self._watch_step_events)

    @property
    def _watch_step_events(self) -> bool:
        """Only step events are possible and the FMU cannot save its state.

        An FMI 2.0 FMU that does not declare ``completedIntegratorStepNotNeeded``
        must be asked after every step, which makes it an FMU with (step) events;
        many are smooth.  Such an FMU is linearised without FMU snapshots as long
        as no step event fires: the event counter is checked after every
        re-simulation and every batch of perturbed samples.
        """
        return (not self.can_save_fmu_state and self.n_event_indicators == 0 and self.needs_completed_step
                and not self._time_events)

    def _check_no_step_event(self, n_before: int, what: str) -> None:
        if self._watch_step_events and self._calls.state.n_events > n_before:
            raise FmuError(f"{self.fmu_path.name}: a step event (completedIntegratorStep asked for event "
                           f"mode) fired while {what}, and the FMU cannot get and set its state "
                           "(canGetAndSetFMUState is not true), so the perturbed samples cannot restore its "
                           "discrete state; re-export the FMU with FMU-state support, or give a smooth FMU "
                           "for linearisation under `model:` in the campaign")

    def _no_fmu_state(self, what: str) -> str:
        return (f"{self.fmu_path.name} has events ({self.n_event_indicators} event indicators"
                f"{', time events' if self._calls.state.next_defined else ''}"
                f"{', step events' if self.needs_completed_step else ''}) but cannot get and set its "
                f"state (canGetAndSetFMUState is not true), so {what} cannot restore its discrete "
                "state; re-export the FMU with FMU-state support, or give a smooth FMU for "
                "linearisation under `model:` in the campaign")

    def restore(self, state: PlantState) -> None:
        if not state.complete:
            if self.can_save_fmu_state:  # e.g. a state that came through the worker's pipe without its FMU state
                raise FmuError(f"{self.fmu_path.name} has events and this saved state carries no FMU state "
                               "(FMU states cannot cross process boundaries), so its discrete state cannot "
                               "be restored; save and restore within one process (an isolated plant "
                               "linearises inside its worker)")
            raise FmuError(self._no_fmu_state("restoring a saved plant state"))
        if state.fmu_state is not None:
            self._calls.restore(state.fmu_state)
        elif self.has_events and not self._watch_step_events:
            raise FmuError(f"{self.fmu_path.name} has events: restoring a state needs its FMU state; "
                           "use a state from save(), not one built from (t, z) alone")
        self._t = float(state.t)
        self._k = int(round(self._t / self.T_a))
        self._z = np.array(state.z, dtype=float)
        self._cvode = None

    # -- model functions ------------------------------------------------------

    def _set_input(self, u: float):
        b = self.roles["u"]
        if b.index is None:
            self._fmi.set_real(b.vr, b.from_si(u))
        else:
            self._fmi.set_element(b.vr, b.index, b.size, b.from_si(u))

    def _get(self, bound: list[BoundVariable], vrs, buf) -> np.ndarray:
        """The values of ``bound`` (FMU units), one Get call unless some are array elements."""
        if not self._elements:
            self._fmi.get_reals(vrs, buf)
            return np.array(buf[: len(bound)])
        return np.array([self._fmi.get_element(b.vr, b.index, b.size) if b.index is not None
                         else self._fmi.get_element(b.vr, 0, 1) for b in bound])

    def _set(self, t: float, z: np.ndarray, u: float):
        f = self._fmi
        f.set_time(t)
        f.set_states(z)
        self._set_input(u)

    def derivatives(self, z: np.ndarray, u: float, t: float | None = None) -> np.ndarray:
        """dz/dt of the model at state ``z`` and input ``u`` (SI)."""
        self._set(self._t if t is None else t, z, u)
        return self._fmi.derivatives()

    def outputs_at(self, z: np.ndarray, u: float = 0.0, t: float | None = None) -> np.ndarray:
        """``[x, p]`` (SI) at state ``z``."""
        self._set(self._t if t is None else t, z, u)
        y = self._get([self.roles["x"], self.roles["p"]], self._meas_vrs, self._meas_buf)
        return y * self._meas_scale + self._meas_offset

    def measure(self) -> np.ndarray:
        """``[x, p]`` (SI) at the current state."""
        return self.outputs_at(self._z, self._u_last)

    def state_nominals(self) -> np.ndarray:
        """The FMU's nominal magnitudes of the continuous states (1 where it gives none)."""
        try:
            return np.abs(self._fmi.nominals())
        except FmuError:  # not all FMUs implement it; 1 is FMI's default
            return np.ones(self.n_states)

    def record(self) -> np.ndarray:
        """The recorded extras (SI) at the current state, after :meth:`measure`."""
        if not self._record:
            return np.zeros(0)
        return self._get(self._record, self._rec_vrs, self._rec_buf) * self._rec_scale + self._rec_offset

    def directional_jacobian(self, z: np.ndarray, u: float, t: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(df/dz, df/du, dy/dz)`` from the FMU's directional derivatives (SI)."""
        if not self.provides_directional:
            raise FmuError(f"{self.fmu_path.name} does not provide directional derivatives")
        n = self.n_states
        self._set(self._t if t is None else t, z, u)
        md = self.model_description
        vrt = self._fmi.vr_t
        state_vrs = [d.variable.derivative.valueReference for d in md.derivatives]
        der_vrs = [d.variable.valueReference for d in md.derivatives]
        knowns = (vrt * (n + 1))(*state_vrs, self.roles["u"].vr)
        unknowns = (vrt * (n + 2))(*der_vrs, self.roles["x"].vr, self.roles["p"].vr)
        out = (ctypes.c_double * (n + 2))()
        J = np.empty((n + 2, n + 1))
        for i in range(n + 1):
            seed = (ctypes.c_double * (n + 1))()
            seed[i] = 1.0
            self._fmi.directional(unknowns, knowns, seed, out)
            J[:, i] = out[:]
        u_scale = self.roles["u"].scale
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
            raise NonFiniteError(f"state not finite after the sample ending at t = {self._t:.6g} s")

    def rk4_sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """One sample of ``substeps`` RK4 steps from ``(t, z)`` with ``u`` held.

        The trial's map for ``rk4`` plants, and the map the linearisation
        differentiates for every plant (:meth:`sample_jacobians`).
        """
        if self._map_kernel is not None:
            from ilc.plant.kernel import ptr

            z0 = np.ascontiguousarray(z, dtype=float)
            out = np.empty(self.n_states)
            status = self._map_kernel.lib.ilc_rk4_sample(self._map_kernel.ref, t, ptr(z0), u, ptr(out))
            if status == 1:
                raise self.failure_detail(t, z0, u)
            if status > 2:  # the event handling refused (2, non-finite, is reported by the caller)
                from ilc.plant.kernel import kernel_message

                raise FmuError(f"{self.fmu_path.name}: {kernel_message(status)} in the sample starting "
                               f"at t = {t:.6g} s{self._fmi.log.said()}")
            return out
        return self._rk4_python(t, z, u)

    def failure_detail(self, t: float, z: np.ndarray, u: float) -> FmuError:
        """Why the sample from ``(t, z)`` failed in the kernel: replayed in Python, which names the call.

        The kernel only returns a status; the sample is deterministic, so the
        Python path fails at the same FMI call and says which, with the
        variable, the time and the FMU's own log messages.
        """
        where = f" (in the sample starting at t = {t:.6g} s)"
        logged = list(self._fmi.log.messages)
        self._fmi.log.clear()  # the replay says it again
        try:
            self._rk4_python(t, np.array(z, dtype=float), u)
        except FmuError as exc:
            return type(exc)(f"{exc}{where}")
        self._fmi.log.messages.extend(logged)
        return FmuError(f"{self.fmu_path.name}: an FMI call failed in the compiled kernel{where}, "
                        f"but not when replayed{self._fmi.log.said()}")

    def _rk4_python(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        m = self.integrator.substeps
        h = self.T_a / m
        f = self._fmi
        if self.has_events:
            from ilc.plant import events

            return events.rk4_sample(f, self._calls, t, z, lambda: self._set_input(u), m, self.T_a)
        self._set_input(u)
        z = np.array(z, dtype=float)
        for i in range(m):
            ti = t + i * h
            f.set_time(ti); f.set_states(z); k1 = f.derivatives()
            f.set_time(ti + h / 2); f.set_states(z + h / 2 * k1); k2 = f.derivatives()
            f.set_states(z + h / 2 * k2); k3 = f.derivatives()
            f.set_time(ti + h); f.set_states(z + h * k3); k4 = f.derivatives()
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return z

    def _cvode_sample(self, u: float) -> np.ndarray:
        """One sample with CVODE; with events, CVODE's root finding on the event indicators.

        The same calling sequence as :func:`ilc.plant.events.rk4_sample` (input event at
        the sample's start, time events as stop times, step events after each
        return of CVODE), as in fmpy's ``simulateME``; CVODE restarts after
        every event, re-reading the states and their nominals.
        """
        from fmpy.sundials import CVodeSolver

        from ilc.plant.events import EVENT_TOL, MAX_EVENTS_PER_SAMPLE, crossed

        f, calls = self._fmi, self._calls
        ev, nz = calls.state, (calls.nz if self.has_events else 0)
        t0, t_end = self._t, self._t + self.T_a
        z = self._z
        if nz:
            zi_old = calls.indicators(t0, z)
        self._set_input(u)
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
                get_z=lambda zz, k: calls._check(calls._get_z(f.inst, zz, k), "GetEventIndicators", self._t),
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
            for _ in range(MAX_EVENTS_PER_SAMPLE + 1):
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
                raise FmuError(f"{self.fmu_path.name}: more than {MAX_EVENTS_PER_SAMPLE} events in the sample "
                               f"starting at t = {t0:.6g} s (chattering)")
        except RuntimeError as exc:
            if isinstance(exc, FmuError):
                raise
            # CVODE gives up on NaN derivatives as on any other failure: say which it was
            if not np.all(np.isfinite(f.derivatives())):
                raise NonFiniteError(f"state not finite (NaN derivatives) in the sample starting at "
                                     f"t = {self._t:.6g} s, where CVode failed: {exc}") from exc
            raise FmuError(f"CVode failed in the sample starting at t = {self._t:.6g} s: {exc}") from exc
        return f.get_states()

    def sample_jacobian(self, t: float, z: np.ndarray, u: float, dz: np.ndarray, du: float,
                        central: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(dF/dz, dF/du)`` of the one-sample map by finite perturbation of sizes ``dz``, ``du``."""
        n = self.n_states
        if self._map_kernel is not None:
            from ilc.plant.kernel import kernel_message, ptr

            Fz, Fu, scratch = np.empty((n, n)), np.empty(n), np.empty(2 * n)
            z0, d = np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(dz, dtype=float)
            snap = self._along_at(t).fmu_state if self.has_events else None
            status = self._map_kernel.lib.ilc_sample_jacobian(
                self._map_kernel.ref, t, ptr(z0), u, ptr(d), du, int(central), ptr(Fz), ptr(Fu), ptr(scratch),
                snap.ptr if snap is not None else None, ctypes.byref(snap.ev) if snap is not None else None, None)
            if status:
                raise FmuError(f"{self.fmu_path.name}: a perturbed sample at t = {t:.6g} s failed: "
                               f"{kernel_message(status)}{self._fmi.log.said()}")
            return Fz, Fu
        # the fixed-step map, whatever the trial's integrator (see sample_jacobians); with events
        # from the nominal's full state at t
        F = self._rk4_from_along if self.has_events else self.rk4_sample
        Fz = np.empty((n, n))
        if central:
            for i in range(n):
                e = np.zeros(n); e[i] = dz[i]
                Fz[:, i] = (F(t, z + e, u) - F(t, z - e, u)) / (2 * dz[i])
            Fu = (F(t, z, u + du) - F(t, z, u - du)) / (2 * du)
        else:
            f0 = F(t, z, u)
            for i in range(n):
                e = np.zeros(n); e[i] = dz[i]
                Fz[:, i] = (F(t, z + e, u) - f0) / dz[i]
            Fu = (F(t, z, u + du) - f0) / du
        return Fz, Fu

    def states_along(self, t: np.ndarray, z0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States ``z_0..z_N`` (N+1, n) of the sample map driven by ``u`` from ``z0``.

        Leaves the plant at the last of them, with either implementation.
        """
        N, n = len(u), self.n_states
        Z = np.empty((N + 1, n))
        if self.has_events:
            return self._states_along_with_events(t, z0, u)
        if self._kernel is not None:
            from ilc.plant.kernel import ptr

            tt, z, uu = (np.ascontiguousarray(a, dtype=float) for a in (t, z0, u))
            known = self._trial_states
            if known is not None and known[0] == self._parameters and np.array_equal(known[1], tt) \
                    and np.array_equal(known[2], uu) and np.array_equal(known[3][0], z):
                # the last compiled trial's own states: ilc_trial integrated them from this z0 with these
                # inputs and parameters by the same samples as ilc_nominal would (the same bits)
                Z[:] = known[3]
            else:
                status = self._kernel.lib.ilc_nominal(self._kernel.ref, N, ptr(tt), ptr(z), ptr(uu), ptr(Z))
                if status:
                    raise FmuError(f"re-simulating the nominal trajectory failed (status {status})")
            self.restore(PlantState(float(t[N]), Z[N]))
            self._nominal = (tt.copy(), uu.copy(), Z.copy())
            return Z
        self.restore(PlantState(float(t[0]), np.asarray(z0, dtype=float)))
        Z[0] = self._z
        for k in range(N):
            self.step(u[k])
            Z[k + 1] = self._z
        return Z

    def _is_nominal(self, t, Z, u) -> bool:
        """Whether ``Z`` is the kernel's nominal states of inputs ``u`` at times ``t`` from :meth:`states_along`,
        with the parameters set since (each ``Z[k+1]`` is then the sample map of ``Z[k]``, ``u[k]``, bit for bit)."""
        known = self._nominal
        return known is not None and all(np.array_equal(a, b) for a, b in zip(known, (t, u, Z)))

    def _states_along_with_events(self, t, z0, u) -> np.ndarray:
        """:meth:`states_along` of an FMU with events: stepped from the plant's current full state.

        Keeps that full state and the inputs (:class:`_Along`), so that the full
        state at any sample can be re-made by stepping on (:meth:`_along_at`):
        memory for two FMU states, not one per sample (a vendor FMU's state may
        be large), at the cost of one nominal sample per sample in
        :meth:`sample_jacobians`.
        """
        if events_without_state(self.capabilities, self._time_events):
            raise FmuError(self._no_fmu_state("linearisation by finite perturbation"))
        if abs(self._t - float(t[0])) > 1e-9 * self.T_a or not np.array_equal(self._z, np.asarray(z0, float)):
            raise FmuError(f"{self.fmu_path.name} has events: its nominal trajectory starts from the "
                           f"plant's current state (t = {self._t:.6g} s), not from t = {float(t[0]):.6g} s "
                           "and a given z0; reset() the plant first")
        N = len(u)
        Z = np.empty((N + 1, self.n_states))
        n_before = self._calls.state.n_events
        start = self.save()
        if self._kernel is not None:
            from ilc.plant.kernel import NOT_FINITE, kernel_message, ptr

            tt, uu, z = (np.ascontiguousarray(a, dtype=float) for a in (t, u, self._z))
            status = self._kernel.lib.ilc_nominal(self._kernel.ref, N, ptr(tt), ptr(z), ptr(uu), ptr(Z))
            if status:
                error = NonFiniteError if status == NOT_FINITE else FmuError
                raise error(f"{self.fmu_path.name}: re-simulating the nominal trajectory failed: "
                            f"{kernel_message(status)}")
            self._at_sample(N, Z[N], u)
        else:
            Z[0] = self._z
            for k in range(N):
                self.step(u[k])
                Z[k + 1] = self._z
        self._check_no_step_event(n_before, "re-simulating the nominal trajectory")
        self._along = _Along(np.array(t, dtype=float), np.array(u, dtype=float), Z.copy(), {0: start})
        return Z

    def _at_sample(self, k: int, z: np.ndarray, u) -> None:
        """The plant's bookkeeping after the kernel stepped the FMU to sample ``k`` of inputs ``u``."""
        self._k, self._t = k, k * self.T_a
        self._z = np.array(z, dtype=float)
        if k:
            self._u_last = float(u[k - 1])

    def _along_at(self, t: float) -> PlantState:
        """The nominal's full state at sample time ``t`` (FMUs with events), re-made by stepping on.

        From the latest kept state at or before ``t``; the re-made states must
        equal the nominal bit for bit (the plant is deterministic), else the FMU's
        state save/restore is broken and that is said.
        """
        along = self._along
        k = int(round((t - along.t[0]) / self.T_a)) if along is not None else -1
        if along is None or not (0 <= k < len(along.t)) or abs(along.t[k] - t) > 1e-9 * self.T_a:
            raise FmuError(f"{self.fmu_path.name} has events: a sample from an arbitrary state at "
                           f"t = {t:.6g} s needs the discrete state there; compute the nominal "
                           "trajectory (states_along()) through that time first")
        if k in along.kept:
            return along.kept[k]
        k0 = max(j for j in along.kept if j <= k)
        self.restore(along.kept[k0])
        for j in range(k0, k):
            self.step(along.u[j])
        if not np.array_equal(self._z, along.Z[k]):
            from ilc.plant.kernel import kernel_message, NOT_REPRODUCED

            raise FmuError(f"{self.fmu_path.name}: at sample {k}: {kernel_message(NOT_REPRODUCED)}")
        state = self.save()
        along.kept = {0: along.kept[0], k: state}  # the start and the latest: two FMU states at most
        return state

    def restore_along(self, k: int) -> None:
        """Restore the full state of sample ``k`` of the last :meth:`states_along` (FMUs with events)."""
        if self._along is None or not (0 <= k < len(self._along.t)):
            raise FmuError(f"{self.fmu_path.name}: no nominal state at sample {k} "
                           f"(the last nominal has {0 if self._along is None else len(self._along.t)})")
        self.restore(self._along_at(float(self._along.t[k])))

    def _rk4_from_along(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """The RK4 sample map from ``(t, z)`` with the nominal's discrete state at ``t``, not moving the plant."""
        saved = self.save()
        self.restore(PlantState(t, np.array(z, dtype=float), self._along_at(t).fmu_state))
        try:
            return self.rk4_sample(t, self._z, u)
        finally:
            self.restore(saved)

    def sample_jacobians(self, t, Z, u, dz, du: float, central: bool = False):
        """Per-sample ``(A, B, C)``: sample-map and output Jacobians along ``Z``.

        Finite differences of sizes ``dz``, ``du`` (forward or central) of the
        sample map (:meth:`sample_jacobian`) and of the outputs
        (:meth:`outputs_at`), for every sample: one kernel call when compiled.

        The map differentiated is always the fixed-step RK4 map
        (:meth:`rk4_sample`, ``substeps`` per sample), also when the trials
        run on CVODE.  Finite differences through a variable-step integrator
        measure its error control, not the model: perturbations of 1e-6 of
        a state lie below CVODE's tolerance (rtol times the FMU's nominal),
        where its Newton iteration stops before it has corrected them, and
        the quotient is off by O(1) (measured on our FMU: B 16x too large in
        the ram position), and it depends on the FMU's state nominals.  The
        RK4 map's Jacobian is smooth and agrees with the flow's to O(h^4).

        With events, every perturbed sample starts from the nominal's full
        state at its sample (the FMU's discrete state and pending time event,
        from :meth:`states_along`) and goes through the same event handling as the
        trial: the Jacobian is that of the event-aware sample map, in which an
        event inside the sample moves with the perturbation (the saltation
        of the state jump included).  It is exact as long as no perturbation
        moves an event across a sample boundary.
        """
        N, n = len(u), self.n_states
        A, B, C = np.empty((N, n, n)), np.empty((N, n)), np.empty((N + 1, 2, n))
        if self.has_events and self._kernel is not None:
            from ilc.plant.kernel import kernel_message, ptr

            n_before = self._calls.state.n_events
            self.restore(self._along_at(float(t[0])))  # the rolling pass starts from the nominal's start
            slot = ctypes.c_void_p() if self.can_save_fmu_state else None  # None: watched step events
            args = [np.ascontiguousarray(a, dtype=float) for a in (t, Z, u, dz)]
            scratch = np.empty(3 * n + 4)
            try:
                status = self._kernel.lib.ilc_jacobians(
                    self._kernel.ref, N, *[ptr(a) for a in args], du, int(central), ptr(A), ptr(B), ptr(C),
                    ptr(scratch), 1, ctypes.byref(slot) if slot is not None else None, 0)
            finally:
                if slot is not None and slot.value:
                    self._calls.free_state(slot)
            if status:
                raise FmuError(f"{self.fmu_path.name}: a perturbed sample failed during linearisation: "
                               f"{kernel_message(status)}")
            self._at_sample(N, Z[N], u)  # the FMU is at the nominal's last sample now
            self._check_no_step_event(n_before, "computing the perturbed samples")
            return A, B, C
        if self.has_events:
            n_before = self._calls.state.n_events
            for k in range(N + 1):
                self.restore(self._along_at(float(t[k])))
                C[k] = self._output_jacobian(Z[k], t[k], dz, central)
                if k < N:
                    A[k], B[k] = self.sample_jacobian(t[k], Z[k], u[k], dz, du, central)
            self._check_no_step_event(n_before, "computing the perturbed samples")
            return A, B, C
        if self._map_kernel is not None:
            from ilc.plant.kernel import ptr

            args = [np.ascontiguousarray(a, dtype=float) for a in (t, Z, u, dz)]
            scratch = np.empty(2 * n + 4)
            status = self._map_kernel.lib.ilc_jacobians(self._map_kernel.ref, N, *[ptr(a) for a in args], du,
                                                        int(central), ptr(A), ptr(B), ptr(C), ptr(scratch), 0, None,
                                                        int(self._is_nominal(t, Z, u)))
            if status:
                raise FmuError(f"a perturbed sample failed during linearisation (status {status})"
                               f"{self._fmi.log.said()}")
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

        The same loop as :func:`ilc.loop.trial.run_trial` (which calls this when
        :attr:`compiled`); ``noise`` is an (N+1, 2) array added to the
        measured ``x, p``.  Returns the arrays and how the trial ended.
        """
        from ilc.plant import kernel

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
        Z = np.empty((N + 1, self.n_states))
        self._trial_states = None
        status = self._kernel.lib.ilc_trial(
            self._kernel.ref, ctypes.byref(c), N, *[kernel.ptr(a) for a in args],
            kernel.ptr(nz) if nz is not None else None,
            -1 if force_switch is None else int(force_switch), kernel.ptr(z),
            kernel.ptr(out["x"]), kernel.ptr(out["p"]), kernel.ptr(out["x_true"]), kernel.ptr(out["p_true"]),
            kernel.ptr(out["rec"]), kernel.ptr(out["u_r"]), kernel.ptr(out["u"]),
            ctypes.byref(ks), ctypes.byref(ke), kernel.ptr(Z))
        k_end = int(ke.value)
        if status == kernel.OK and k_end == N and not self.has_events:
            self._trial_states = (dict(self._parameters), args[0].copy(), out["u"].copy(), Z)
        if self._record:
            out["rec"][:, : len(self._record)] += self._rec_offset  # the kernel applies scales only
        if status == kernel.FMI_ERROR:  # name the failing call, the variable and what the FMU said
            u_k = out["u"][k_end] if k_end < N else 0.0
            out["detail"] = str(self.failure_detail(float(t[k_end]), z, u_k))
        self._k += min(k_end, N)
        self._t = self._k * self.T_a
        self._z = z
        out.update(status=status, k_switch=None if ks.value < 0 else int(ks.value), k_end=k_end)
        return out

    def sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """The one-sample map ``z(k+1) = F(z(k), u(k))`` from an arbitrary state, without moving the plant.

        With events, the FMU's discrete state is that of the nominal trajectory
        at ``t`` (see :meth:`sample_jacobians`).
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
        of substeps needed when it exceeds RK4's stability interval.  Also for
        ``cvode`` plants: their linearisation differentiates the RK4 map
        (:meth:`sample_jacobians`), which must be stable too.
        """
        if self.n_states == 0:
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
                f"(limit {RK4_STABILITY}); use substeps >= {need}"
                + (" (the linearisation of a cvode plant differentiates the RK4 map)"
                   if self.integrator.method == "cvode" else " or integrator method cvode"))
        return worst
