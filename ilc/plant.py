"""A model-exchange FMU driven sample by sample: the plant of a trial.

:class:`Plant` is the narrow stepping interface everything else uses, on
top of :mod:`ilc.fmi` (what the FMU declares: variables, units,
capabilities) and :mod:`ilc.instance` (the raw FMI calls):

* ``reset(parameters)``: re-initialise at ``t = 0`` with the given parameters;
* ``save()`` / ``restore(state)``: the exact plant state;
* ``step(u)``: hold the input ``u`` over one sample ``T_a`` and integrate;
* ``measure()``: the mapped outputs ``[x, p]`` now; ``record()``: the extras;
* ``sample(t, z, u)``: the one-sample map from any state, without moving the plant;
* ``states_along(t, z0, u)``, ``sample_jacobians(...)``: the states of a
  trial and the per-sample Jacobians the linearisation needs;
* ``derivatives(z, u)``, ``directional_jacobian(z, u)``: the model's
  right-hand side and its Jacobian from the FMU's directional derivatives.

A worker-process proxy (:mod:`ilc.worker`) implements the same methods, and
the compiled kernel (:mod:`ilc.kernel`) runs the sample loops in C.

Everything crossing this interface is SI: each mapped variable has a
``scale`` with ``SI = FMU * scale`` (:class:`ilc.fmi.BoundVariable`).

Integration: ``rk4`` holds the input and takes ``substeps`` classical
Runge-Kutta steps per sample (deterministic, cheap, and smooth in the initial
state, which the finite-perturbation linearisation needs); ``cvode`` uses
fmpy's CVode (BDF), re-initialised at every sample because the input jumps
there.  The fixed step is checked against the model's stiffness by
:meth:`Plant.check_stiffness`: RK4 past its stability limit can settle on a
spurious fixed point while the outputs still look plausible.

Limitations, by design: state events (event indicators) are not located;
models are expected to be smooth, as ours is.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from ilc.errors import FmuError, NonFiniteError
from ilc.fmi import BoundVariable, FmuDescription, VarSpec, closest_names  # noqa: F401 (re-exported)
from ilc.instance import FmuInstance

#: real stability interval of classical RK4 on the negative real axis
RK4_STABILITY = 2.785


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

    ``(t, z)`` is complete for an FMU without discrete states, which is what
    the linearisation saves thousands of times; ``fmu_state`` is an opaque
    FMU snapshot, taken only when asked for and offered by the FMU.
    """

    t: float
    z: np.ndarray
    fmu_state: object | None = field(default=None, compare=False)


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
        self._fmi = None
        desc = FmuDescription(self.fmu_path)
        self.description = desc
        self.model_description = desc.md
        self.fmi_version = desc.fmi_version
        missing = [r for r in ("u", "x", "p") if r not in roles]
        if missing:
            raise FmuError(f"role mapping for {self.fmu_path.name} lacks {', '.join(missing)}")
        self.roles: dict[str, BoundVariable] = {
            r: desc.bind(f"role {r}", s, "input" if r == "u" else "output") for r, s in roles.items()}
        self.record_names = tuple((record or {}).keys())
        self._record = [desc.bind(f"recorded variable {k}", s, "record") for k, s in (record or {}).items()]
        self.n_states = desc.n_states
        self.state_names = desc.state_names
        self.provides_directional = desc.provides_directional
        self.can_save_fmu_state = desc.can_save_state
        self._fmi = FmuInstance(desc)
        vrt = self._fmi.vr_t
        self._meas_vrs = (vrt * 2)(self.roles["x"].vr, self.roles["p"].vr)
        self._meas_buf = (ctypes.c_double * 2)()
        self._meas_scale = np.array([self.roles["x"].scale, self.roles["p"].scale])
        nrec = max(len(self._record), 1)
        self._rec_vrs = (vrt * nrec)(*[r.vr for r in self._record])
        self._rec_buf = (ctypes.c_double * nrec)()
        self._rec_scale = np.array([r.scale for r in self._record]) if self._record else np.zeros(0)
        self._kernel = None
        if integrator.method == "rk4" and compiled is not False:
            from ilc import kernel

            self._kernel = kernel.bind(self)
            if compiled and self._kernel is None:
                raise FmuError("the compiled kernel is not available (no C compiler?); use compiled=None")
        self._param_vrs: dict[str, tuple[int, float]] = {}
        self._cvode = None

    # -- construction -------------------------------------------------------

    @property
    def integrator(self) -> Integrator:
        """How a sample is integrated; fixed for the plant's life (the kernel holds a copy)."""
        return self._integrator

    @property
    def compiled(self) -> bool:
        """Whether RK4 samples and trials run in the compiled kernel."""
        return self._kernel is not None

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

    # -- lifecycle ----------------------------------------------------------

    def parameter_names(self) -> list[str]:
        return self.description.parameter_names

    def reset(self, parameters: Mapping[str, float] | None = None) -> PlantState:
        """Re-initialise at ``t = 0`` with ``parameters`` (SI, by FMU name) set first."""
        params = dict(parameters or {})

        def set_parameters():
            for name, value in params.items():
                vr, scale = self._parameter(name)
                self._fmi.set_real(vr, float(value) / scale)

        self._fmi.initialise(set_parameters)
        self._t, self._k = 0.0, 0
        self._u_last = 0.0
        self._z = self._fmi.get_states()
        self._cvode = None
        if not np.all(np.isfinite(self._z)):
            raise NonFiniteError(f"{self.fmu_path.name}: the initial state is not finite: {self._z}")
        return self.save()

    def _parameter(self, name: str) -> tuple[int, float]:
        hit = self._param_vrs.get(name)
        if hit is None:
            b = self.description.bind("parameter", VarSpec(name), "parameter")
            hit = self._param_vrs[name] = (b.vr, b.scale)
        return hit

    # -- state ----------------------------------------------------------------

    @property
    def t(self) -> float:
        return self._t

    @property
    def z(self) -> np.ndarray:
        return self._z.copy()

    def save(self, full: bool = False) -> PlantState:
        """The current state; ``full`` also snapshots the FMU if it can."""
        snap = self._fmi.get_fmu_state() if full and self.can_save_fmu_state else None
        return PlantState(self._t, self._z.copy(), snap)

    def restore(self, state: PlantState) -> None:
        if state.fmu_state is not None:
            self._fmi.set_fmu_state(state.fmu_state)
        self._t = float(state.t)
        self._k = int(round(self._t / self.T_a))
        self._z = np.array(state.z, dtype=float)
        self._cvode = None

    # -- model functions ------------------------------------------------------

    def _set(self, t: float, z: np.ndarray, u: float):
        f = self._fmi
        f.set_time(t)
        f.set_states(z)
        f.set_real(self.roles["u"].vr, u / self.roles["u"].scale)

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
        self._fmi.get_reals(self._rec_vrs, self._rec_buf)
        return np.array(self._rec_buf[: len(self._record)]) * self._rec_scale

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
        """One sample of ``substeps`` RK4 steps from ``(t, z)`` with ``u`` held."""
        if self._kernel is not None:
            from ilc.kernel import ptr

            z0 = np.ascontiguousarray(z, dtype=float)
            out = np.empty(self.n_states)
            status = self._kernel.lib.ilc_rk4_sample(self._kernel.ref, t, ptr(z0), u, ptr(out))
            if status == 1:
                raise FmuError(f"an FMI call failed in the sample starting at t = {t:.6g} s")
            return out  # a non-finite state is reported by the caller
        m = self.integrator.substeps
        h = self.T_a / m
        f = self._fmi
        uvr, us = self.roles["u"].vr, self.roles["u"].scale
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

    def _cvode_sample(self, u: float) -> np.ndarray:
        from fmpy.sundials import CVodeSolver

        f = self._fmi
        f.set_real(self.roles["u"].vr, u / self.roles["u"].scale)
        f.set_time(self._t)
        f.set_states(self._z)
        n = self.n_states
        if self._cvode is None:
            self._cvode = CVodeSolver(
                nx=n, nz=0,
                get_x=lambda x, nx: f._check(f._get_x(f.inst, x, nx), "GetContinuousStates"),
                set_x=lambda x, nx: f._check(f._set_x(f.inst, x, nx), "SetContinuousStates"),
                get_dx=lambda dx, nx: f._check(f._get_dx(f.inst, dx, nx), "GetDerivatives"),
                get_z=lambda z, nz: None,
                get_nominals=lambda x, nx: f._check(f._get_nom(f.inst, x, nx), "GetNominals"),
                set_time=lambda t: f.set_time(t),
                input=None, startTime=self._t, maxStep=self.T_a,
                relativeTolerance=self.integrator.rtol, maxNumSteps=5000)
        else:
            # the input jumps at the sample: restart the multistep method here
            self._cvode.reset(self._t)
        try:
            self._cvode.step(self._t, self._t + self.T_a)
        except RuntimeError as exc:
            raise FmuError(f"CVode failed in the sample starting at t = {self._t:.6g} s: {exc}") from exc
        return f.get_states()

    def sample_jacobian(self, t: float, z: np.ndarray, u: float, dz: np.ndarray, du: float,
                        central: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(dF/dz, dF/du)`` of the one-sample map by finite perturbation of sizes ``dz``, ``du``."""
        n = self.n_states
        if self._kernel is not None:
            from ilc.kernel import ptr

            Fz, Fu, scratch = np.empty((n, n)), np.empty(n), np.empty(2 * n)
            z0, d = np.ascontiguousarray(z, dtype=float), np.ascontiguousarray(dz, dtype=float)
            status = self._kernel.lib.ilc_sample_jacobian(self._kernel.ref, t, ptr(z0), u, ptr(d), du,
                                                       int(central), ptr(Fz), ptr(Fu), ptr(scratch))
            if status:
                raise FmuError(f"perturbed sample at t = {t:.6g} s failed (status {status})")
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

    def states_along(self, t: np.ndarray, z0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States ``z_0..z_N`` (N+1, n) of the sample map driven by ``u`` from ``z0``.

        Leaves the plant at the last of them, with either implementation.
        """
        N, n = len(u), self.n_states
        Z = np.empty((N + 1, n))
        if self._kernel is not None:
            from ilc.kernel import ptr

            tt, z, uu = (np.ascontiguousarray(a, dtype=float) for a in (t, z0, u))
            status = self._kernel.lib.ilc_nominal(self._kernel.ref, N, ptr(tt), ptr(z), ptr(uu), ptr(Z))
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

    def sample_jacobians(self, t, Z, u, dz, du: float, central: bool = False):
        """Per-sample ``(A, B, C)``: sample-map and output Jacobians along ``Z``.

        Finite differences of sizes ``dz``, ``du`` (forward or central) of the
        sample map (:meth:`sample_jacobian`) and of the outputs
        (:meth:`outputs_at`), for every sample: one kernel call when compiled.
        """
        N, n = len(u), self.n_states
        A, B, C = np.empty((N, n, n)), np.empty((N, n)), np.empty((N + 1, 2, n))
        if self._kernel is not None:
            from ilc.kernel import ptr

            args = [np.ascontiguousarray(a, dtype=float) for a in (t, Z, u, dz)]
            scratch = np.empty(2 * n + 4)
            status = self._kernel.lib.ilc_jacobians(self._kernel.ref, N, *[ptr(a) for a in args], du, int(central),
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
        status = self._kernel.lib.ilc_trial(
            self._kernel.ref, ctypes.byref(c), N, *[kernel.ptr(a) for a in args],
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
        """The one-sample map ``z(k+1) = F(z(k), u(k))`` from an arbitrary state, without moving the plant."""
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
