"""The learning policy between cycles: what the ILC does with a finished trial (paper, eq. 10).

:class:`Learner` holds everything the norm-optimal update needs besides the
trial: the learning model (an FMU), its linearisation along a trial, the cost
weights, and the history that outlier rejection and the divergence guard
judge by.  For each finished cycle ``j``, :meth:`Learner.observe`

1. measures the cycle in the paper's units (:mod:`ilc.metrics`), with the
   weights of the current cost switch;
2. decides whether to learn from it: a cycle whose ``J`` exceeds
   ``ilc.reject`` × the median ``J`` of the last learned cycles is an
   outlier (a faulty shot), recorded but not learned from;
3. re-linearises the closed loop along it when due (after the first
   learned cycle, then every ``ilc.relinearise`` cycles); the cost's phase
   switch (eq. 8) follows that trial (:func:`cost_switch`);
4. computes ``u_{j+1} = u_j + eta g_j`` (eqs. 10, 13) in the paper's
   engineering scaling (errors in mm and bar, feedforward in 1/min: that is
   where ``q_x``, ``q_p``, ``q_u`` are defined), projected onto the input
   limits so that learning does not wind up where the inverter saturates;
5. says whether learning diverged: ``J > ilc.divergence`` × the best
   learned ``J`` so far.

Every number it produces is checked before the runner stores or applies
it: a linearisation that is not finite or has no effect on the outputs
(a zero or singular model, e.g. ``ilc.linearisation.rel_step: 1e-300``) and
a feedforward with NaN or inf (e.g. ``q_x: 1e308`` overflows the cost) are
a :class:`~ilc.errors.LearningError` naming the learning step as the cause.

It returns a :class:`LearningStep`; the runner stores it.  The state is a
function of what a run directory holds (:meth:`Learner.resume`), so a
resumed run continues exactly as the uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ilc.campaign import Campaign
from ilc.errors import CampaignError, LearningError
from ilc.lifted import TimeVaryingModel
from ilc.linearise import lifted_reference, linearise
from ilc.metrics import CycleMetrics, cycle_metrics, errors_eng
from ilc.reference import Reference
from ilc.trial import TrialResult
from ilc.units import TO_ENG
from ilc.memory import lifted_memory_problem
from ilc.update import LiftedSolver, RiccatiSolver, Weights

#: outlier rejection compares with the median of this many recent learned cycles
REJECT_WINDOW = 5


def cost_switch(campaign: Campaign, ref: Reference, trial: TrialResult) -> int:
    """The sample at which the cost's weights switch phase (eq. 8), from the linearised ``trial``.

    ``switch.cost: auto``: where the reference ``w_x`` reaches the ram position
    at which ``trial`` switched to pressure control (the switch-over
    position).  The trial's own switch *time* would be wrong while the ram
    still lags the ramp: it would ask the ram to follow the ramp into a full
    cavity.  A time: ``round(t / T_a)``.
    """
    cost = campaign.switch.cost
    if cost != "auto":
        return int(round(cost / campaign.trajectories.T_a))
    if trial.k_switch is None:
        raise CampaignError(campaign.source, [
            f"switch.cost: expected the linearised trial to reach sp = {campaign.switch.sp / 1e5:g} bar "
            "(switch.cost is 'auto'), found that it never did; give switch.cost as a time, "
            "e.g. '1.45 s', or lower switch.sp"])
    x_sw = trial.x[trial.k_switch]
    k = int(np.searchsorted(ref.w_x, x_sw))
    return min(max(k, 1), ref.N - 1)


@dataclass(frozen=True)
class LearningStep:
    """What the learner did with one cycle."""

    metrics: CycleMetrics   #: the cycle's errors and costs (paper's units)
    learned: bool           #: False: an outlier, not learned from
    linearised: bool        #: the model was re-linearised along this cycle
    k_cost: int | None      #: the cost's phase-switch sample in force
    u_next: np.ndarray      #: (N,) 1/s, the feedforward of the next cycle
    diverged: str = ""      #: why learning diverged, "" if it did not


class Learner:
    """The learning state between cycles (see the module docstring).

    ``model`` is the learning model's plant (the machine's own plant when the
    campaign gives no ``model:``), ``controller`` the switched feedback
    controller G_r that the linearisation closes the loop with.
    """

    def __init__(self, campaign: Campaign, ref: Reference, model, controller):
        self.c, self.ref, self.model, self.controller = campaign, ref, model, controller
        self.solver: LiftedSolver | RiccatiSolver | None = None
        self.weights: Weights | None = None
        self.k_cost: int | None = None
        self.last_linearised: int | None = None
        self._J: list[float] = []
        self._learned: list[bool] = []

    # -- state ---------------------------------------------------------------

    def resume(self, history, load_cycle) -> None:
        """Rebuild the state from a run's summary and its stored trials (``load_cycle(j)``)."""
        self._J = [float(a + b) for a, b in zip(history["J_ex"], history["J_ep"])]
        self._learned = [bool(v) for v in history["learned"]]
        lin = [int(c) for c, v in zip(history["cycle"], history["linearised"]) if v]
        if lin:
            self._linearise(load_cycle(lin[-1]), lin[-1])

    def weights_for(self, k_cost: int) -> Weights:
        il = self.c.ilc
        return Weights.phased(il.q_x, il.q_p, il.q_u, il.eta, self.ref.N, k_cost,
                              il.transition / self.ref.T_a)

    # -- one cycle -----------------------------------------------------------

    def observe(self, j: int, trial: TrialResult) -> LearningStep:
        """Measure cycle ``j``, learn from it (or not) and return the next feedforward."""
        il = self.c.ilc
        # outlier rejection judges the cycle before it may be linearised along
        weights = self.weights or self.weights_for(cost_switch(self.c, self.ref, trial))
        m = cycle_metrics(trial, weights)
        recent = [J for J, ok in zip(self._J, self._learned) if ok][-REJECT_WINDOW:]
        learned = not (il.reject is not None and recent and m.J > il.reject * float(np.median(recent)))
        due = self.solver is None or (il.relinearise > 0 and self.last_linearised is not None
                                      and j - self.last_linearised >= il.relinearise)
        relin = learned and due
        if relin:
            self._linearise(trial, j, check_stiffness=self.solver is None)
            m = cycle_metrics(trial, self.weights)
        u_next = self._update(trial) if learned else trial.u_ff.copy()
        self._J.append(m.J)
        self._learned.append(learned)
        return LearningStep(metrics=m, learned=learned, linearised=relin, k_cost=self.k_cost,
                            u_next=u_next, diverged=self._divergence(j, m.J, learned))

    def _divergence(self, j: int, J: float, learned: bool) -> str:
        il = self.c.ilc
        best = min((J for J, ok in zip(self._J, self._learned) if ok), default=J)
        if learned and j > 1 and J > il.divergence * best:
            return (f"learning diverged at cycle {j}: J = {J:.4g} is more than ilc.divergence = "
                    f"{il.divergence:g} times the best J = {best:.4g} (lower ilc.eta, raise ilc.q_u, "
                    "or re-linearise more often)")
        return ""

    def _linearise(self, trial: TrialResult, j: int, check_stiffness: bool = False) -> None:
        il = self.c.ilc
        self.k_cost = cost_switch(self.c, self.ref, trial)
        self.weights = self.weights_for(self.k_cost)
        su, sx, sp = TO_ENG["u"], TO_ENG["x"], TO_ENG["p"]
        how = dict(rel_step=il.linearisation.rel_step, parameters=self.c.model.parameters,
                   check_stiffness=check_stiffness)
        if il.linearisation.method == "reference":  # the column reference gives lifted matrices directly
            # M_x, M_p, their scaled copies and H (see ilc.update.lifted_bytes)
            problem = lifted_memory_problem(self.ref.N, matrices=5)
            if problem:
                raise LearningError(f"ilc.linearisation.method: reference: {problem}")
            M = lifted_reference(self.model, self.controller, trial, **how)
            self._check_model(j, (("M_x", M.M_x[np.diag_indices(self.ref.N)]),
                                  ("M_p", M.M_p[np.diag_indices(self.ref.N)])), (M.M_x, M.M_p))
            self.solver = LiftedSolver(M.M_x * sx / su, M.M_p * sp / su, self.weights)
        else:
            try:
                lin: TimeVaryingModel = linearise(self.model, self.controller, trial, method=il.linearisation.method,
                                                  central=il.linearisation.central, **how)
            except ValueError as exc:   # TimeVaryingModel refuses NaN/inf matrices
                raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} holds "
                                    f"NaN or inf ({exc}), expected a finite model; ilc.linearisation.rel_step "
                                    f"= {il.linearisation.rel_step:g} is outside what the FMU's differences "
                                    "resolve; use the default 1e-6") from exc
            # the diagonal of each lifted matrix: C(k+1) B(k), the direct effect of u(k)
            first = np.einsum("kqn,kn->kq", lin.C[1:], lin.B)
            self._check_model(j, tuple((f"M_{o}", first[:, lin.output(o)]) for o in ("x", "p")),
                              (lin.A, lin.B, lin.C))
            eng = lin.scaled(su, {"x": sx, "p": sp})
            self.solver = (RiccatiSolver(eng, self.weights) if il.solver == "riccati"
                           else LiftedSolver.from_model(eng, self.weights))
        self.last_linearised = j

    def _check_model(self, j: int, diagonals, arrays) -> None:
        """A linearisation must be finite and move the outputs, or learning silently does nothing."""
        step = self.c.ilc.linearisation.rel_step
        fix = (f"ilc.linearisation.rel_step = {step:g} is outside what the FMU's differences resolve; "
               "use the default 1e-6")
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} holds NaN or "
                                f"inf, expected a finite model; {fix}")
        if not any(np.any(d != 0) for _, d in diagonals):
            raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} is zero "
                                f"(u has no effect on x or p: {', '.join(n for n, _ in diagonals)} vanish), "
                                f"expected a model the update can invert; {fix}")

    def _update(self, trial: TrialResult) -> np.ndarray:
        """``u_{j+1}`` (SI) from the errors of ``trial`` (eqs. 10, 13), within the input limits."""
        e_x, e_p = errors_eng(trial)
        su = TO_ENG["u"]
        u_next = self.solver.update(e_x, e_p, trial.u_ff * su) / su
        bad = ~np.isfinite(u_next)
        if bad.any():
            il = self.c.ilc
            k = int(np.argmax(bad))
            raise LearningError(
                f"learning step: the feedforward computed for the next cycle has {int(bad.sum())} of "
                f"{bad.size} values NaN or inf (first at sample {k}, t = {k * self.ref.T_a:g} s), expected "
                f"finite values; the update overflowed (q_x = {il.q_x:g}, q_p = {il.q_p:g}, q_u = {il.q_u:g}): "
                "use weights of moderate size (the errors are in mm and bar, the feedforward in 1/min)")
        return np.clip(u_next, self.c.controller.u_min, self.c.controller.u_max)
