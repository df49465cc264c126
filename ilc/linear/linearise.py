"""Linearisation of the closed loop G_w along a trajectory (paper, section 3.1, eq. 2 and 9).

The ILC needs how the outputs ``x`` and ``p`` of the *closed* loop (plant
with the feedback controller inside, its mode fixed as it was along the
nominal trajectory) respond to the feedforward ``u_ff``.  Along a nominal
trial with states ``z_k`` and applied inputs ``u_k`` the sampled plant is
``z_{k+1} = F(z_k, u_k)``, ``y_k = g(z_k)``, and the controller adds
``u_k = limit(u_ff,k + K_k (w_k - y_k))``.  Perturbing,

    δz_{k+1} = (F_z + F_u σ_k G_k C_k) δz_k + F_u σ_k δu_ff,k,   δy_k = C_k δz_k

with ``F_z, F_u`` the one-sample Jacobians, ``C_k = dg/dz``, ``G_k`` the
controller's ``du_r/dy`` in its mode at ``k`` (``(-K_px, 0)`` or
``(0, -K_pp)``) and ``σ_k`` 1 where the limit was inactive, 0 where it
clipped.  That is a :class:`ilc.linear.lifted.TimeVaryingModel`; its lifted
matrices are ``M_s,x`` and ``M_s,p``.

The switching instant.  The mode schedule above is the trial's: a change of
``u_ff`` that makes ``p`` reach ``sp`` earlier or later moves the switch,
which the fixed schedule does not see.  With ``switch="aware"`` the model
adds that sensitivity.  The switch is the first sample with ``p >= sp``;
linearised, it moves by ``δk_s = -δp(k_s) / ṗ`` samples (``ṗ`` the
pressure's rise per sample there), and every sample it moves over gets the
other controller's output, so the applied input changes by

    δu(k_s) = -Δu δk_s = (Δu / ṗ) C_p,k_s δz(k_s),   Δu = u(k_s) - limit(u_ff(k_s) + K_px (w_x - x)(k_s)),

the jump of the (limited) controller output at the switch times the switch
sample's derivative: a rank-one term ``F_u (Δu / ṗ) C_p`` in ``A`` at
``k_s``.  ``switch="fixed"`` (the paper's linearisation) leaves it out.  It
is a first-order model: right while the switch moves by less than the
pressure loop's time constant, an over-estimate beyond (the other
controller acts over those samples, not a pulse at ``k_s``).

Three sources of the same Jacobians, which must agree (tests check):

* ``fast``: per sample, perturb each state and the input and integrate one
  sample with the plant's own integrator: ``(n + 1)`` one-sample
  integrations per sample (``2n + 2`` central), i.e. a few trials in all.
  Perturbation sizes are ``rel_step`` times each state's magnitude along the
  trajectory (the FMU's nominal where that is zero).
* ``directional``: the exact derivative of the RK4 sample map from the FMU's
  directional derivatives (RK4 applied to the variational equation).
* ``reference`` (:func:`lifted_reference`): perturb ``u_ff`` at each sample
  ``l`` and simulate the rest of the trial with the mode schedule fixed: one
  column of the lifted matrix per simulation, ``N^2/2`` samples in all.
  Slow; for tests on small ``N``.  It gives the lifted matrices directly
  (:class:`LiftedMatrices`), not a state-space model.

With events (state, time or step events of the FMU), ``fast`` perturbs the
event-aware sample map: every perturbed one-sample integration starts from the
nominal trajectory's full state at its sample (the FMU's discrete state,
restored with setFMUState) and goes through the same event location and event
iteration as the trial, so an event inside a sample moves with the
perturbation and its state jump enters the Jacobian (see
:meth:`ilc.plant.model_exchange.Plant.sample_jacobians`).  The column reference then
re-simulates each column from the nominal's full state at sample ``l``,
carrying its discrete state along.  ``directional`` differentiates the smooth
RK4 map and is refused for FMUs with events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilc.errors import FmuError, LinearisationError
from ilc.loop.controller import POSITION, PRESSURE
from ilc.linear.lifted import TimeVaryingModel
from ilc.plant.prerequisites import unmet
from ilc.plant.protocol import Plant
from ilc.loop.trial import TrialResult

#: how the switching instant enters the model: fixed at the trial's, or moving with p (module docstring)
SWITCH_MODES = ("fixed", "aware")


@dataclass(frozen=True, eq=False)
class LiftedMatrices:
    """The lifted matrices of the closed loop, SI: ``x(1..N) = M_x u_ff(0..N-1)``, same for ``p`` (eq. 9)."""

    M_x: np.ndarray  #: (N, N) m per (1/s)
    M_p: np.ndarray  #: (N, N) Pa per (1/s)


def nominal_states(plant: Plant, trial: TrialResult, parameters=None) -> np.ndarray:
    """Re-simulate the trial's applied inputs to recover its states ``z_0..z_N`` (N+1, n).

    The plant is deterministic, so this reproduces the trial exactly; it keeps
    the linearisation a function of a stored trial, not of a live simulation.
    """
    if not trial.ok:
        raise LinearisationError(f"cannot linearise along a trial that ended early ({trial.message})")
    plant.reset(parameters)
    return plant.states_along(trial.t, plant.z, trial.u)


def _modes(trial: TrialResult) -> np.ndarray:
    modes = np.full(trial.N + 1, POSITION)
    if trial.k_switch is not None:
        modes[trial.k_switch:] = PRESSURE
    return modes


def _unsaturated(trial: TrialResult) -> np.ndarray:
    """σ_k: 1 where the applied input equals u_ff + u_r (the limit was not active)."""
    raw = trial.u_ff + trial.u_r
    return (np.abs(trial.u - raw) <= 1e-12 * np.maximum(1.0, np.abs(raw))).astype(float)


def _steps(Z: np.ndarray, plant: Plant, rel_step: float) -> np.ndarray:
    """Perturbation of each state: ``rel_step`` times its magnitude along ``Z`` (else its nominal)."""
    scale = np.abs(Z).max(axis=0)
    scale = np.where(scale > 0, scale, plant.state_nominals())
    return rel_step * scale


def _input_step(trial: TrialResult, rel_step: float) -> float:
    """Perturbation of the input: ``rel_step`` times its largest magnitude along the trial."""
    return rel_step * max(np.abs(trial.u).max(), 1e-3)


def _along(plant: Plant, trial: TrialResult, parameters, check_stiffness: bool) -> np.ndarray:
    Z = nominal_states(plant, trial, parameters)
    if check_stiffness:  # the fixed step must be stable along this trajectory (raises if not)
        every = max(1, trial.N // 80)
        plant.check_stiffness(Z[:-1:every], trial.u[::every], trial.t[:-1:every])
    return Z


def linearise(plant: Plant, controller, trial: TrialResult, method: str = "fast",
              central: bool = False, rel_step: float = 1e-6, parameters=None,
              check_stiffness: bool = False, switch: str = "fixed") -> TimeVaryingModel:
    """The closed loop's time-varying linear model along ``trial``, outputs ``("x", "p")`` (SI).

    ``method`` is ``fast`` or ``directional`` (see the module docstring; the
    column reference is :func:`lifted_reference`).  ``check_stiffness`` first
    checks the plant's fixed step against the stiffest eigenvalue along the
    trajectory (:meth:`Plant.check_stiffness`).  ``switch``: ``"fixed"``
    keeps the trial's mode schedule (the paper); ``"aware"`` adds the
    sensitivity of the switching instant (module docstring).
    """
    if method not in ("fast", "directional"):
        hint = "; use lifted_reference() for the column reference" if method == "reference" else ""
        raise LinearisationError(f"linearisation method: expected fast or directional, found {method!r}{hint}")
    _check_switch(switch)
    check_prerequisites(plant, method)
    Z = _along(plant, trial, parameters, check_stiffness)   # the stiffness check's FmuError says what to change
    check_prerequisites(plant, method)    # again: the reset showed whether the FMU has time events
    try:
        return _linearise(plant, controller, trial, Z, method, rel_step, central, switch)
    except LinearisationError:
        raise
    except FmuError as exc:     # CVODE, events, a missing derivative: the FMU's own words, typed
        raise LinearisationError(f"{plant.fmu_path.name}: linearisation ({method}) along the trial failed: "
                                 f"{exc}") from exc


def _linearise(plant, controller, trial, Z, method, rel_step, central, switch):
    N, n = trial.N, plant.n_states
    T_a = plant.T_a
    t = trial.t
    modes, sigma = _modes(trial), _unsaturated(trial)
    if method == "fast":
        A, B, C = plant.sample_jacobians(t, Z, trial.u, _steps(Z, plant, rel_step), _input_step(trial, rel_step),
                                  central)
    else:
        A, B, C = np.empty((N, n, n)), np.empty((N, n)), np.empty((N + 1, 2, n))
        for k in range(N + 1):
            _, _, C[k] = plant.directional_jacobian(Z[k], trial.u[k] if k < N else trial.u[-1], t[k])
            if k == N:
                break
            _, A[k], B[k] = rk4_sample_sensitivity(plant, t[k], Z[k], trial.u[k])
    # close the loop: δu = σ (δu_ff + G_k C_k δz)
    G = np.array([controller.gain_row(POSITION), controller.gain_row(PRESSURE)])[modes[:N]]  # (N, 2)
    GC = np.einsum("kj,kjn->kn", G, C[:N])
    A = A + sigma[:, None, None] * B[:, :, None] * GC[:, None, :]
    if switch == "aware" and trial.k_switch is not None and 1 <= trial.k_switch < N:
        k_s, row = switch_sensitivity(plant, controller, trial, Z, C)
        A[k_s] = A[k_s] + np.outer(B[k_s], row)   # F_u, not σ F_u: Δu is of the limited output
    B = sigma[:, None] * B
    return TimeVaryingModel(A=A, B=B, C=C, outputs=("x", "p"), T_a=T_a)


def check_prerequisites(plant: Plant, method: str, switch: str = "fixed") -> None:
    """Refuse ``method`` on ``plant`` with the first unmet prerequisite (:mod:`ilc.plant.prerequisites`,
    which ``ilc validate`` checks too), as a :class:`LinearisationError`."""
    caps = plant.capabilities
    events = None if caps.cosimulation else bool(plant.has_events)
    problems = unmet(method, caps, plant.integrator.method, integrator_key="model.integrator.method",
                     what="model", events=events, time_events=bool(events) and not caps.events, switch=switch)
    if problems:
        raise LinearisationError(problems[0].message())


def _check_switch(switch: str) -> None:
    if switch not in SWITCH_MODES:
        raise LinearisationError(f"linearisation switch: expected one of {', '.join(SWITCH_MODES)}, found {switch!r}")


def switch_sensitivity(plant: Plant, controller, trial: TrialResult, Z: np.ndarray,
                       C: np.ndarray) -> tuple[int, np.ndarray]:
    """The switch's effect on the applied input: ``δu(k_s) = row @ δz(k_s)`` (module docstring).

    ``row = (Δu / ṗ) C_p,k_s``: ``Δu`` is the jump of the limited controller
    output at the trial's switch sample ``k_s`` (pressure controller minus the
    position controller it replaced, each with the trial's ``u_ff``); ``ṗ``
    the model's pressure rise over the sample before ``k_s`` (noise-free,
    along ``Z``), or the measured one where the model's does not rise.
    """
    k_s = trial.k_switch
    u_x = controller.limit(trial.u_ff[k_s] + controller.feedback(POSITION, trial.w_x[k_s], trial.w_p[k_s],
                                                                  trial.x[k_s], trial.p[k_s]))
    du = trial.u[k_s] - u_x
    p_now, p_before = (plant.outputs_at(Z[k], 0.0, trial.t[k])[1] for k in (k_s, k_s - 1))
    rise = p_now - p_before
    if not rise > 0:   # the measured p rose through sp here by definition of k_s
        rise = trial.p[k_s] - trial.p[k_s - 1]
    return k_s, (du / rise) * C[k_s, 1]


def lifted_reference(plant: Plant, controller, trial: TrialResult, rel_step: float = 1e-6,
                     parameters=None, check_stiffness: bool = False, switch: str = "fixed",
                     du: float | None = None) -> LiftedMatrices:
    """Lifted matrices column by column: perturb u_ff(l), simulate on from sample l.

    ``switch="fixed"`` forces the trial's mode schedule; ``"aware"`` lets the
    switch move: the controller switches at the first sample whose
    (perturbed) pressure reaches ``sp``.  ``du`` is the pulse (default
    ``rel_step`` times the largest input); a switch moves only under a pulse
    large enough, so the free columns are secants, meant for noise-free trials.
    A co-simulation plant does it from its saved FMU states (:meth:`ilc.plant.co_simulation.CoSimPlant.column_responses`),
    with the schedule fixed: ``"aware"`` on one is refused (:func:`ilc.plant.prerequisites.cosimulation_switch_aware`).
    """
    _check_switch(switch)
    check_prerequisites(plant, "reference", switch)
    free_switch = switch == "aware"
    if getattr(plant, "cosimulation", False):  # no state vector: from its saved FMU states
        if not trial.ok:
            raise LinearisationError(f"cannot linearise along a trial that ended early ({trial.message})")
        M = plant.column_responses(controller, trial, _modes(trial), _input_step(trial, rel_step), parameters)
        return LiftedMatrices(M_x=M["x"], M_p=M["p"])
    Z = _along(plant, trial, parameters, check_stiffness)
    N = trial.N
    modes = _modes(trial)
    # with events: each sample's outputs in its own discrete state, the FMU holding the input
    # applied before it, as in the trial (input events); the columns carry the discrete state
    # along from the nominal's full state at l (Plant.restore_along)
    events = getattr(plant, "has_events", False)
    Y = np.empty((N + 1, 2))  # true nominal outputs
    for k in range(N + 1):
        if events:
            plant.restore_along(k)
        Y[k] = plant.outputs_at(Z[k], trial.u[k - 1] if events and k else 0.0, trial.t[k])
    du = _input_step(trial, rel_step) if du is None else float(du)
    # the RK4 map, as for fast (Plant.sample_jacobians); a CVODE plant's nominal column is
    # re-propagated with it too, so that the difference holds the perturbation only
    rk4 = plant.integrator.method == "rk4"
    M = {"x": np.zeros((N, N)), "p": np.zeros((N, N))}
    for l in range(N):
        if events and not rk4:  # the nominal column first, carrying its own discrete state
            plant.restore_along(l)
            z0, Y0 = Z[l].copy(), [Y[l]]
            for k in range(l, N):
                z0 = plant.rk4_sample(trial.t[k], z0, trial.u[k])
                Y0.append(plant.outputs_at(z0, trial.u[k], trial.t[k + 1]))
        if events:
            plant.restore_along(l)
        z, z0 = Z[l].copy(), Z[l].copy()
        y = y0 = Y[l]
        mode = modes[l]
        for k in range(l, N):
            if free_switch:
                mode = PRESSURE if (mode == PRESSURE or y[1] >= controller.sp) else POSITION
            if free_switch and mode != modes[k]:   # the other controller, on the perturbed outputs
                u = controller.limit(trial.u_ff[k] + (du if k == l else 0.0)
                                     + controller.feedback(mode, trial.w_x[k], trial.w_p[k], y[0], y[1]))
            else:
                G = np.array(controller.gain_row(modes[k]))
                # the P controller is linear: its output moves by G (y - y_nom)
                u = controller.limit(trial.u_ff[k] + (du if k == l else 0.0) + trial.u_r[k] + G @ (y - y0))
            z = plant.rk4_sample(trial.t[k], z, u)  # with events: from the FMU's discrete state, carried
            y = plant.outputs_at(z, u if events else 0.0, trial.t[k + 1])
            if rk4:
                y0 = Y[k + 1]
            elif events:
                y0 = Y0[k - l + 1]
            else:
                z0 = plant.rk4_sample(trial.t[k], z0, trial.u[k])
                y0 = plant.outputs_at(z0, 0.0, trial.t[k + 1])
            M["x"][k, l], M["p"][k, l] = (y - y0) / du
    return LiftedMatrices(M_x=M["x"], M_p=M["p"])


def rk4_sample_sensitivity(plant: Plant, t: float, z: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One RK4 sample and its exact Jacobian w.r.t. ``(z, u)`` from directional derivatives.

    RK4 applied to the variational equation gives the derivative of the
    RK4 map itself, so this agrees with finite perturbation of
    :meth:`Plant.rk4_sample` up to the perturbation error.
    """
    n = plant.n_states
    m = plant.integrator.substeps
    h = plant.T_a / m
    z = np.array(z, dtype=float)
    S = np.hstack([np.eye(n), np.zeros((n, 1))])  # dz/d(z0, u)
    E = np.zeros((1, n + 1)); E[0, n] = 1.0        # du/d(z0, u)

    def stage(ts, zs, Ss):
        A, B, _ = plant.directional_jacobian(zs, u, ts)
        return plant.derivatives(zs, u, ts), A @ Ss + np.outer(B, E)

    for i in range(m):
        ti = t + i * h
        k1, K1 = stage(ti, z, S)
        k2, K2 = stage(ti + h / 2, z + h / 2 * k1, S + h / 2 * K1)
        k3, K3 = stage(ti + h / 2, z + h / 2 * k2, S + h / 2 * K2)
        k4, K4 = stage(ti + h, z + h * k3, S + h * K3)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        S = S + h / 6 * (K1 + 2 * K2 + 2 * K3 + K4)
    return z, S[:, :n], S[:, n]
