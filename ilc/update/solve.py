"""The learning step along one linearisation: errors and feedforward in, step out (paper, eq. 13).

:class:`LearningSolver` is the one interface the learning policy
(:class:`ilc.learning.policy.Learner`) asks for a step.  It is built from a
linearisation in SI (a :class:`~ilc.linear.lifted.TimeVaryingModel`, or the
column reference's lifted matrices) and the cost's weights, and

* :meth:`LearningSolver.step` takes the errors, the feedforward ``u`` (1/s)
  and the last trial's pressure ``p`` (Pa) and returns the step ``g`` (1/s):
  unconstrained (``ilc.solver``: Riccati or lifted), or, given
  :class:`~ilc.update.constrained.Limits` in SI, the constrained QP
  (:mod:`ilc.update.constrained`, built on first use and kept);
* the errors are in the cost's units (mm, bar), as :mod:`ilc.learning.metrics`
  measures them and the step control (:mod:`ilc.learning.correction`) predicts
  them: the weights ``q_x, q_p, q_u`` are defined there.

The cost is evaluated in the paper's engineering scaling (errors in mm and
bar, feedforward in 1/min).  :class:`CostUnits` is the one adapter between
SI and that scaling: the model, the lifted matrices, ``u``, ``p``, the
limits and ``g`` cross it there and nowhere else.  The solvers themselves
(:class:`~ilc.update.norm_optimal.RiccatiSolver`, :class:`~ilc.update.norm_optimal.LiftedSolver`,
:class:`~ilc.update.constrained.ConstrainedSolver`) take one consistent set
of units; :attr:`LearningSolver.cost` is the unconstrained one in the cost's
units, for the computations that stay in them end to end (the step
control's linear gain and noise bias: errors, steps and predictions all in
mm, bar, 1/min).
"""

from __future__ import annotations

import numpy as np

from ilc.update.constrained import ConstrainedSolver, Limits
from ilc.linear.lifted import TimeVaryingModel
from ilc.update.norm_optimal import LiftedSolver, PredictedErrors, RiccatiSolver, Weights
from ilc.units import TO_ENG

#: the unconstrained solvers ``ilc.solver`` names
SOLVERS = ("riccati", "lifted")


class CostUnits:
    """SI <-> the cost's units (feedforward 1/min, position mm, pressure bar): the one scaling of the update."""

    u = TO_ENG["u"]     #: 1/min per 1/s
    x = TO_ENG["x"]     #: mm per m
    p = TO_ENG["p"]     #: bar per Pa

    @classmethod
    def model(cls, lin: TimeVaryingModel) -> TimeVaryingModel:
        """The linearisation (SI) for signals in the cost's units."""
        return lin.scaled(cls.u, {"x": cls.x, "p": cls.p})

    @classmethod
    def lifted(cls, M_x: np.ndarray, M_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lifted matrices ``u -> x``, ``u -> p`` (SI) in the cost's units."""
        return M_x * cls.x / cls.u, M_p * cls.p / cls.u

    @classmethod
    def limits(cls, lim: Limits | None) -> Limits | None:
        """:class:`Limits` in SI (1/s, 1/s per sample, Pa) in the cost's units (1/min, 1/min per sample, bar)."""
        if lim is None:
            return None
        scale = lambda v, s: v * s if v is not None else None   # noqa: E731
        return Limits(u_min=scale(lim.u_min, cls.u), u_max=scale(lim.u_max, cls.u),
                      du_max=scale(lim.du_max, cls.u), p_max=scale(lim.p_max, cls.p))


class LearningSolver:
    """The learning step along one linearisation (module docstring).

    ``model``: the linearised closed loop in SI, outputs ``("x", "p")``;
    ``solver``: ``ilc.solver`` (``"riccati"`` or ``"lifted"``).  For the
    column reference's lifted matrices use :meth:`from_lifted`.
    """

    def __init__(self, model: TimeVaryingModel | None, weights: Weights, solver: str = "riccati", *,
                 _cost_model: TimeVaryingModel | None = None, _cost=None):
        if solver not in SOLVERS:
            raise ValueError(f"LearningSolver: solver must be one of {', '.join(SOLVERS)}, found {solver!r}")
        self.weights, self.solver_name = weights, solver
        #: the linearisation in the cost's units (None: built from lifted matrices, no state-space model)
        self.cost_model = _cost_model if _cost_model is not None or model is None else CostUnits.model(model)
        #: the unconstrained solver in the cost's units
        self.cost = _cost if _cost is not None else self._unconstrained(self.cost_model, weights)
        self._qp: ConstrainedSolver | None = None

    @classmethod
    def from_lifted(cls, M_x: np.ndarray, M_p: np.ndarray, weights: Weights) -> LearningSolver:
        """From lifted matrices ``u -> x(1..N)``, ``u -> p(1..N)`` in SI (the column reference): unconstrained only."""
        return cls(None, weights, "lifted", _cost=LiftedSolver(*CostUnits.lifted(M_x, M_p), weights))

    def weighted(self, weights: Weights) -> LearningSolver:
        """The same linearisation with other ``weights`` (e.g. the tolerance-weighted step), unconstrained solver anew."""
        if self.cost_model is None:
            raise ValueError("LearningSolver.weighted: built from lifted matrices, no model to re-weight")
        return LearningSolver(None, weights, self.solver_name, _cost_model=self.cost_model)

    def _unconstrained(self, model: TimeVaryingModel, weights: Weights):
        return RiccatiSolver(model, weights) if self.solver_name == "riccati" else LiftedSolver.from_model(model, weights)

    # -- the step ----------------------------------------------------------

    def step(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, p: np.ndarray | None = None,
             limits: Limits | None = None) -> np.ndarray:
        """The learning step ``g`` (1/s) after a trial with errors ``e_x`` (mm), ``e_p`` (bar) over samples
        1..N and feedforward ``u`` (1/s): unconstrained, or within ``limits`` (SI, :class:`Limits`; then
        ``p``, the trial's pressure over samples 1..N in Pa, is needed for a ceiling)."""
        su = CostUnits.u
        if limits is None:
            return self.cost.step(e_x, e_p, u * su) / su
        if self.cost_model is None:
            raise ValueError("LearningSolver.step: constraints need a state-space model, not lifted matrices")
        self._qp = self._qp or ConstrainedSolver(self.cost_model, self.weights)
        return self._qp.step(e_x, e_p, u * su, CostUnits.limits(limits),
                             p=p * CostUnits.p if p is not None else None).g / su

    def cost_step(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The unconstrained step in the cost's units (1/min), from ``u`` in 1/s (for :meth:`predicted_errors`)."""
        return self.cost.step(e_x, e_p, u * CostUnits.u)

    def predicted_errors(self, e_x: np.ndarray, e_p: np.ndarray, g_cost: np.ndarray) -> PredictedErrors:
        """The errors (mm, bar) predicted after a step ``g_cost`` in the cost's units (1/min)."""
        return self.cost.predicted_errors(e_x, e_p, g_cost)
