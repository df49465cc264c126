"""Events of a model-exchange FMU inside the plant's samples (FMI 2.0 and 3.0).

This is the Python reference implementation; ``ilc/plant/kernel/kernel.c``
(``event_sample``) does the same arithmetic in the same order.  fmpy's own
``simulateME`` loop is the model for the calling sequence.

One sample ``[t_k, t_k + T_a)`` with the input ``u(k)`` held, RK4 with
``substeps`` steps of ``h = T_a / substeps``:

1. *Input event*: the event indicators are evaluated with the previous input
   and with ``u(k)`` at ``t_k``; a change of domain is an event at ``t_k``.
2. Each substep ``[t_s, t_s + h]`` is first shortened to a pending *time
   event* (``nextEventTime``; within ``EVENT_TOL`` of the substep's end it is
   taken at the end).
3. *State events*: after the RK4 step, a change of an indicator's domain
   (fmpy's test: ``z_a < 0 <= z_b`` or ``z_a > 0 >= z_b``; an indicator that
   starts at 0 has not crossed) is located by bisection on the dense state
   ``z(tau) = RK4 step of length tau - t_s from (t_s, z_s)`` to a bracket of
   ``EVENT_TOL * h`` (or until the midpoint is no longer representable); the event is handled at the bracket's right end (past
   the root, where the FMU sees the new domain) and the rest of the substep
   is one RK4 step from there.  RK4 is exact on the polynomial trajectories
   of the test fixtures, so their events are located to that tolerance.
4. *Step events*: where the FMU needs it, ``completedIntegratorStep`` after
   every accepted step; ``enterEventMode`` there is an event at that time.
5. An event: ``enterEventMode``, the event iteration (``newDiscreteStates`` /
   ``updateDiscreteStates`` until no pass asks for another, at most
   ``MAX_ITERATIONS``), ``enterContinuousTimeMode``; the continuous states are
   re-read when any pass set ``valuesOfContinuousStatesChanged`` (the flags
   are OR-ed over the passes), ``nominalsOfContinuousStatesChanged`` is
   recorded (CVODE re-reads the nominals at its restart), and the next time
   event is taken from the last pass.  ``terminateSimulation`` and an
   iteration that does not converge are refused with :class:`FmuError`.

The bookkeeping that is not inside the FMU (the next time event) lives in
:class:`EventState`, a ctypes struct shared with the kernel, and is saved
with the FMU's own state (:class:`Snapshot`).
"""

from __future__ import annotations

import ctypes

import numpy as np

from ilc.errors import FmuError

#: state events are located to a bracket of EVENT_TOL times the substep (or to the
#: resolution of the time, whichever is reached first): tight, so that the located
#: event time is smooth in the initial state to ~1e-8 relative at the linearisation's
#: perturbations of 1e-6 (bisection moves the event in steps of the bracket)
EVENT_TOL = 1e-12
#: passes of the event iteration before it is refused as not converging
MAX_ITERATIONS = 100
#: events in one sample before the sample is refused as chattering
MAX_EVENTS_PER_SAMPLE = 1000


class EventState(ctypes.Structure):
    """Mirror of ``ilc_event_state`` in kernel.c: what the importer must remember between events."""

    _fields_ = [("next_defined", ctypes.c_int), ("next_time", ctypes.c_double),
                ("n_events", ctypes.c_long), ("nominals_changed", ctypes.c_int)]


def crossed(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether any indicator changed its domain from ``a`` to ``b`` (fmpy's zero-crossing test)."""
    return bool(np.any(((a < 0) & (b >= 0)) | ((a > 0) & (b <= 0))))


class Snapshot:
    """An FMU state (``fmi2GetFMUstate`` / ``fmi3GetFMUState``) and our event bookkeeping.

    Freed with the FMU's own free function when dropped, unless the instance
    is gone already (then the FMU freed it with the instance).
    """

    __slots__ = ("ptr", "ev", "_calls")

    def __init__(self, calls: "EventCalls", ptr: ctypes.c_void_p, ev: EventState):
        self._calls, self.ptr, self.ev = calls, ptr, ev

    def __del__(self):
        calls = self._calls
        if calls.alive and self.ptr.value:
            calls.free_state(self.ptr)


class EventCalls:
    """The FMI event functions, bound once from fmpy's loaded prototypes and called raw."""

    def __init__(self, fmi, nz: int, needs_completed_step: bool, name: str):
        self.fmi, self.nz, self.name = fmi, nz, name
        self.needs_cis = needs_completed_step
        f, v3 = fmi.fmu._functions, fmi.version == 3
        p = "fmi3" if v3 else "fmi2"
        self._get_z = f[p + "GetEventIndicators"]
        self._enter_event = f[p + "EnterEventMode"]
        self._enter_cont = f[p + "EnterContinuousTimeMode"]
        self._completed = f[p + "CompletedIntegratorStep"]
        self._update = f["fmi3UpdateDiscreteStates" if v3 else "fmi2NewDiscreteStates"]
        self._get_state = f[p + ("GetFMUState" if v3 else "GetFMUstate")]
        self._set_state = f[p + ("SetFMUState" if v3 else "SetFMUstate")]
        self._free_state = f[p + ("FreeFMUState" if v3 else "FreeFMUstate")]
        self.zbuf = (ctypes.c_double * max(nz, 1))()
        self.zview = np.ctypeslib.as_array(self.zbuf)[:nz]
        b = ctypes.c_bool if v3 else ctypes.c_int
        self._enter, self._term = b(), b()
        if v3:
            self._flags = [ctypes.c_bool() for _ in range(5)]
            self._next = ctypes.c_double()
        else:
            from fmpy.fmi2 import fmi2EventInfo

            self._info = fmi2EventInfo()
        self.state = EventState()
        self.alive = True
        # the limits, as the kernel reads them from here
        self.event_tol, self.max_iterations, self.max_events = EVENT_TOL, MAX_ITERATIONS, MAX_EVENTS_PER_SAMPLE

    def c_functions(self) -> dict[str, int]:
        """The addresses of the event functions, for the compiled kernel's struct."""
        addr = lambda fn: ctypes.cast(fn, ctypes.c_void_p).value  # noqa: E731
        return {"get_z": addr(self._get_z), "enter_event": addr(self._enter_event), "update": addr(self._update),
                "enter_cont": addr(self._enter_cont), "completed": addr(self._completed),
                "set_state": addr(self._set_state), "get_state": addr(self._get_state)}

    def _check(self, status: int, what: str, t: float):
        if status > 1:
            where = f" at t = {t:.9g} s" if t == t else ""  # NaN: not at a time (FMU state calls)
            raise FmuError(f"{self.name}: {what} failed with FMI status {status}{where}")

    def indicators(self, t: float, z: np.ndarray) -> np.ndarray:
        """The event indicators at ``(t, z)`` (sets the FMU's time and states)."""
        f = self.fmi
        f.set_time(t)
        f.set_states(z)
        self._check(self._get_z(f.inst, self.zbuf, self.nz), "GetEventIndicators", t)
        return self.zview.copy()

    def completed_step(self, t: float, z: np.ndarray) -> bool:
        """``completedIntegratorStep`` at ``(t, z)``: whether the FMU asks for event mode."""
        f = self.fmi
        f.set_time(t)
        f.set_states(z)
        self._check(self._completed(f.inst, True, ctypes.byref(self._enter), ctypes.byref(self._term)),
                    "CompletedIntegratorStep", t)
        if self._term.value:
            raise FmuError(f"{self.name}: the FMU asked to terminate the simulation at t = {t:.9g} s "
                           "(completedIntegratorStep); the workbench cannot end a trial early on request")
        return bool(self._enter.value)

    def iterate(self, t: float) -> bool:
        """The event iteration (the FMU in event mode); returns whether the states' values changed."""
        ev, inst = self.state, self.fmi.inst
        values = nominals = False
        for _ in range(MAX_ITERATIONS):
            if self.fmi.version == 3:
                fl = self._flags
                self._check(self._update(inst, *[ctypes.byref(x) for x in fl], ctypes.byref(self._next)),
                            "UpdateDiscreteStates", t)
                need, term, nom, val, ndef = (x.value for x in fl)
                ntime = self._next.value
            else:
                i = self._info
                self._check(self._update(inst, ctypes.byref(i)), "NewDiscreteStates", t)
                need, term, nom, val = (i.newDiscreteStatesNeeded, i.terminateSimulation,
                                        i.nominalsOfContinuousStatesChanged, i.valuesOfContinuousStatesChanged)
                ndef, ntime = i.nextEventTimeDefined, i.nextEventTime
            values |= bool(val)
            nominals |= bool(nom)
            if term:
                raise FmuError(f"{self.name}: the FMU asked to terminate the simulation at t = {t:.9g} s "
                               "(event iteration); the workbench cannot end a trial early on request")
            if not need:
                break
        else:
            raise FmuError(f"{self.name}: the event iteration at t = {t:.9g} s did not converge in "
                           f"{MAX_ITERATIONS} passes (newDiscreteStatesNeeded stayed true)")
        if ndef and ntime <= t:
            raise FmuError(f"{self.name}: the next time event ({ntime:.9g} s) is not after the event "
                           f"at t = {t:.9g} s")
        ev.next_defined, ev.next_time = int(bool(ndef)), float(ntime) if ndef else 0.0
        ev.nominals_changed |= int(nominals)
        return values

    def handle(self, t: float, z: np.ndarray) -> np.ndarray:
        """One event at ``(t, z)``: event mode, iteration, back to continuous time; the new states."""
        f = self.fmi
        f.set_time(t)
        f.set_states(z)
        self._check(self._enter_event(f.inst), "EnterEventMode", t)
        values = self.iterate(t)
        self._check(self._enter_cont(f.inst), "EnterContinuousTimeMode", t)
        self.state.n_events += 1
        return f.get_states() if values else z

    # -- FMU state ----------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        ptr = ctypes.c_void_p()
        self._check(self._get_state(self.fmi.inst, ctypes.byref(ptr)), "GetFMUState", float("nan"))
        ev = EventState()
        ctypes.memmove(ctypes.byref(ev), ctypes.byref(self.state), ctypes.sizeof(EventState))
        return Snapshot(self, ptr, ev)

    def restore(self, snap: Snapshot) -> None:
        self._check(self._set_state(self.fmi.inst, snap.ptr), "SetFMUState", float("nan"))
        ctypes.memmove(ctypes.byref(self.state), ctypes.byref(snap.ev), ctypes.sizeof(EventState))

    def free_state(self, ptr: ctypes.c_void_p) -> None:
        self._free_state(self.fmi.inst, ctypes.byref(ptr))


def rk4_step(fmi, t: float, z: np.ndarray, dt: float) -> np.ndarray:
    """One classical RK4 step of length ``dt`` from ``(t, z)`` (the input already set)."""
    fmi.set_time(t); fmi.set_states(z); k1 = fmi.derivatives()
    fmi.set_time(t + dt / 2); fmi.set_states(z + dt / 2 * k1); k2 = fmi.derivatives()
    fmi.set_states(z + dt / 2 * k2); k3 = fmi.derivatives()
    fmi.set_time(t + dt); fmi.set_states(z + dt * k3); k4 = fmi.derivatives()
    return z + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _locate(fmi, calls: EventCalls, ts: float, z: np.ndarray, za: np.ndarray, tb: float, tol: float):
    """Bisection for the first domain change of an indicator on ``(ts, tb]``: ``(t_event, z_event)``."""
    lo, hi = ts, tb
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:  # the bracket is at the resolution of the time
            break
        zm = rk4_step(fmi, ts, z, mid - ts)
        if crossed(za, calls.indicators(mid, zm)):
            hi = mid
        else:
            lo = mid
    return hi, rk4_step(fmi, ts, z, hi - ts)


def rk4_sample(fmi, calls: EventCalls, t0: float, z: np.ndarray, set_input, substeps: int,
               T_a: float) -> np.ndarray:
    """One sample with events, as the module docstring says; ``set_input()`` sets the held input."""
    ev, nz = calls.state, calls.nz
    h = T_a / substeps
    tol = EVENT_TOL * h
    t_end = t0 + T_a
    z = np.array(z, dtype=float)
    if nz:
        zi_old = calls.indicators(t0, z)
    set_input()
    events = 0
    if nz:
        zi = calls.indicators(t0, z)
        if crossed(zi_old, zi):  # the input moved an indicator across zero: an input event
            z = calls.handle(t0, z)
            zi = calls.indicators(t0, z)
            events += 1
    for s in range(substeps):
        ts = t0 + s * h
        te = t_end if s == substeps - 1 else t0 + (s + 1) * h
        while True:
            time_event = bool(ev.next_defined) and ev.next_time <= te + tol
            tt = te if not time_event or ev.next_time >= te - tol else max(ev.next_time, ts)
            # a whole substep takes exactly h, as the event-free path does (bit for bit)
            dt = h if (tt == te and ts == t0 + s * h) else tt - ts
            z1 = rk4_step(fmi, ts, z, dt) if tt > ts else z
            if nz:
                zi1 = calls.indicators(tt, z1)
                if crossed(zi, zi1):
                    t_ev, z_ev = _locate(fmi, calls, ts, z, zi, tt, tol)
                    z = calls.handle(t_ev, z_ev)
                    zi = calls.indicators(t_ev, z)
                    ts = t_ev
                    events += 1
                    if events > MAX_EVENTS_PER_SAMPLE:
                        raise FmuError(f"{calls.name}: more than {MAX_EVENTS_PER_SAMPLE} events in the "
                                       f"sample starting at t = {t0:.9g} s (chattering)")
                    continue
                zi = zi1
            z, ts = z1, tt
            step_event = calls.needs_cis and calls.completed_step(ts, z)
            if time_event or step_event:
                z = calls.handle(ts, z)
                if nz:
                    zi = calls.indicators(ts, z)
                events += 1
                if events > MAX_EVENTS_PER_SAMPLE:
                    raise FmuError(f"{calls.name}: more than {MAX_EVENTS_PER_SAMPLE} events in the "
                                   f"sample starting at t = {t0:.9g} s (chattering)")
            if tt >= te:
                break
    return z
