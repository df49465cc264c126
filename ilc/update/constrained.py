r"""The norm-optimal update with constraints, as a sparse quadratic programme (paper, eq. 11).

The unconstrained minimiser of the next-iteration cost (eq. 11, see
:mod:`ilc.update.norm_optimal`) clipped to the input limits afterwards is no longer the
minimiser, and it knows nothing of the pressure the next trial will reach.
Here the same cost is minimised *subject to* the limits, in the sparse
time-varying state-space form of the linearised closed loop
(:class:`ilc.linear.lifted.TimeVaryingModel`): the decision variables are the
learning step :math:`g(0..N-1)` and the state change
:math:`\delta z(1..N)` it causes, tied by the model's equations as equality
constraints.  No ``N x N`` matrix is formed: the KKT system is banded, with
about ``N (n + 1)`` unknowns (32 000 at N = 4000, n = 7).

.. math::

    \min_{g, \delta z}\ & \sum_{m=1}^{N} q_x r_m (e_x(m) - C_{x,m} \delta z(m))^2
        + q_p s_m (e_p(m) - C_{p,m} \delta z(m))^2
        + q_u \lVert M_\Delta (u + g) \rVert^2 \\
    \text{s.t.}\ & \delta z(k+1) = A_k \delta z(k) + B_k g(k), \quad \delta z(0) = 0, \\
    & u_{\min} \le u(k) + g(k) \le u_{\max}
        \quad \text{(feedforward limits)}, \\
    & |(u + g)(k) - (u + g)(k-1)| \le \Delta u_{\max}, \quad k = 1..N-1
        \quad \text{(rate of change)}, \\
    & p_j(m) + C_{p,m} \delta z(m) \le p_{\max}, \quad m = 1..N
        \quad \text{(pressure ceiling)}.

The pressure ceiling predicts the next trial's pressure as the *measured*
pressure of the last trial plus the model's predicted change, so a model
that is wrong in its absolute output is still right to first order in the
change (eq. 2's :math:`y_r` cancels).  It is an exact penalty rather than a
hard constraint: one slack :math:`\sigma \ge 0` relaxes every sample,
:math:`p_j(m) + C_{p,m} \delta z(m) \le p_{\max} + \sigma`, at a cost
:math:`
ho\,\sigma` with :math:`
ho` = 100 times the last trial's cost per
unit of pressure; so the step is the hard-constrained one whenever one
exists, and the least violating one (``QPResult.p_excess``) when the last
trial was so far above the ceiling that no step reaches it.

Without constraints the minimiser is the one of eq. (13), which
:class:`ilc.update.norm_optimal.RiccatiSolver` computes by a Riccati recursion; the tests
check the two agree to 1e-6.  The QP is solved by Clarabel (an interior-point
solver for sparse conic programmes, Goulart & Chen 2024), with its sparse
LDL^T factorisation of the banded KKT matrix.

The states of the linearised injection unit differ in scale by ten orders
of magnitude (Pa and m in SI), so the solver sees scaled states
:math:`\delta z = S \zeta` with :math:`S` the magnitude of each state's
response to a unit step of ``g``; this changes nothing but the rounding.

References
----------
P. J. Goulart, Y. Chen, "Clarabel: An interior-point solver for conic
programs with quadratic objectives", arXiv:2405.12762, 2024.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:      # scipy.sparse is imported by the solver that uses it: a run without limits does not
    import scipy.sparse as sp

from ilc.linear.lifted import TimeVaryingModel
from ilc.update.norm_optimal import Weights, _check_signals, _cost

__all__ = ["Limits", "QPResult", "ConstrainedSolver"]


@dataclass(frozen=True)
class Limits:
    """The constraints on the next trial, in the units of the model's input and outputs.

    Every field is optional (``None`` = no such constraint).

    Attributes
    ----------
    u_min, u_max : float or None
        Limits of the feedforward ``u + g`` (e.g. the inverter's command range).
    du_max : float or None
        Largest change of the feedforward from one sample to the next, ``> 0``.
    p_max : float or None
        Ceiling on the predicted pressure ``p_j + C_p dz`` over samples 1..N.
    """

    u_min: float | None = None
    u_max: float | None = None
    du_max: float | None = None
    p_max: float | None = None

    def __post_init__(self):
        problems = []
        for name in ("u_min", "u_max", "du_max", "p_max"):
            v = getattr(self, name)
            if v is not None and not np.isfinite(v):
                problems.append(f"{name}: must be finite or None, got {v!r}")
        if self.du_max is not None and not self.du_max > 0:
            problems.append(f"du_max: must be > 0, got {self.du_max!r}")
        if self.u_min is not None and self.u_max is not None and not self.u_min < self.u_max:
            problems.append(f"u_min ({self.u_min!r}) must be below u_max ({self.u_max!r})")
        if problems:
            raise ValueError("Limits: " + "; ".join(problems))

    @property
    def empty(self) -> bool:
        return all(getattr(self, f) is None for f in ("u_min", "u_max", "du_max", "p_max"))


@dataclass(frozen=True)
class QPResult:
    """What one constrained update found."""

    g: np.ndarray          #: (N,) the learning step (eq. 10's g, for eta = 1)
    dz_p: np.ndarray       #: (N,) predicted change of the pressure output over samples 1..N
    cost: float            #: J(g) of eq. (11) on the linear model
    status: str            #: the solver's status ("Solved", ...)
    iterations: int        #: interior-point iterations
    active: dict           #: constraint -> number of samples where it is active (within 1e-6 relative)
    p_excess: float = 0.0  #: predicted excess over p_max that no step could avoid (the slack), 0 if none


class ConstrainedSolver:
    r"""Minimise eq. (11) within :class:`Limits`, sparse, on a :class:`TimeVaryingModel`.

    Parameters
    ----------
    model : TimeVaryingModel
        The linearised closed loop, in the units of the errors and inputs
        (e.g. :meth:`TimeVaryingModel.scaled` to mm, bar, 1/min).
    weights : Weights
        With ``weights.N == model.N`` (``weights.eta`` is not used here: the
        step along ``g`` is the caller's).
    outputs : (str, str)
        Names of the position and pressure outputs in ``model``.
    tol : float
        Clarabel's gap and feasibility tolerances (absolute and relative).
    """

    def __init__(self, model: TimeVaryingModel, weights: Weights,
                 outputs: tuple[str, str] = ("x", "p"), tol: float = 1e-10):
        if weights.N != model.N:
            raise ValueError(f"ConstrainedSolver: weights are for N = {weights.N} samples, the model "
                             f"has N = {model.N}")
        self.model, self.weights, self.outputs, self.tol = model, weights, tuple(outputs), float(tol)
        N, n = model.N, model.n
        ix, ip = model.output(outputs[0]), model.output(outputs[1])
        S = self._state_scale(model)
        # scaled model: zeta = dz / S
        self._A = model.A * (S[None, None, :] / S[None, :, None])   # S^-1 A S
        self._B = model.B / S[None, :]
        self._Cx = model.C[1:, ix] * S[None, :]                       # rows for m = 1..N
        self._Cp = model.C[1:, ip] * S[None, :]
        self._S = S
        self._N, self._n = N, n
        self._Aeq = self._dynamics()
        self._P = self._hessian()

    # ----------------------------------------------------------------- assembly

    @staticmethod
    def _state_scale(model: TimeVaryingModel) -> np.ndarray:
        """Each state's largest magnitude in the response to a unit step of ``g`` (1 if never excited)."""
        z = np.zeros(model.n)
        peak = np.zeros(model.n)
        for k in range(model.N):
            z = model.A[k] @ z + model.B[k]
            np.maximum(peak, np.abs(z), out=peak)
        ok = np.isfinite(peak) & (peak > 0)
        return np.where(ok, peak, 1.0)

    def _zeta(self, k: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Column of zeta_k[i] (k = 1..N) in the variable vector [g(0..N-1), zeta(1..N)]."""
        return self._N + (k - 1) * self._n + i

    def _dynamics(self) -> sp.csc_matrix:
        """Rows k*n + i: zeta_{k+1}[i] - sum_j A'_k[i, j] zeta_k[j] - B'_k[i] g_k = 0, k = 0..N-1."""
        import scipy.sparse as sp

        N, n = self._N, self._n
        k, i = np.meshgrid(np.arange(N), np.arange(n), indexing="ij")
        rows = [(k * n + i).ravel()]
        cols = [self._zeta(k + 1, i).ravel()]
        vals = [np.ones(N * n)]
        rows.append((k * n + i).ravel())
        cols.append(np.repeat(np.arange(N), n))
        vals.append(-self._B.ravel())
        if N > 1:
            kk, ii, jj = np.meshgrid(np.arange(1, N), np.arange(n), np.arange(n), indexing="ij")
            rows.append((kk * n + ii).ravel())
            cols.append(self._zeta(kk, jj).ravel())
            vals.append(-self._A[1:].ravel())
        nv = N * (n + 1)
        return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(N * n, nv))

    def _hessian(self) -> sp.csc_matrix:
        """Upper triangle of P = 2 H, the Hessian of J in [g, zeta] (block-diagonal in zeta, tridiagonal in g)."""
        import scipy.sparse as sp

        N, n = self._N, self._n
        w_x, w_p, q_u = self.weights.w_x, self.weights.w_p, self.weights.q_u
        # g: q_u M_Delta^T M_Delta (eq. 5): 2 on the diagonal but 1 at the last sample, -1 off it
        diag = q_u * np.r_[np.full(N - 1, 2.0), 1.0]
        Hg = sp.diags([diag, np.full(N - 1, -q_u)], [0, 1], shape=(N, N))
        # zeta_m: C_x^T w_x C_x + C_p^T w_p C_p
        blocks = (np.einsum("m,mi,mj->mij", w_x, self._Cx, self._Cx)
                  + np.einsum("m,mi,mj->mij", w_p, self._Cp, self._Cp))
        m, i, j = np.meshgrid(np.arange(1, N + 1), np.arange(n), np.arange(n), indexing="ij")
        up = (i <= j).ravel()
        r, c = self._zeta(m, i).ravel()[up] - N, self._zeta(m, j).ravel()[up] - N
        Hz = sp.csc_matrix((blocks.ravel()[up], (r, c)), shape=(N * n, N * n))
        return (2.0 * sp.block_diag([Hg, Hz], format="csc")).tocsc()

    # ----------------------------------------------------------------- solve

    def step(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, limits: Limits | None = None,
             p: np.ndarray | None = None) -> QPResult:
        """The constrained minimiser ``g`` of eq. (11) after a trial with errors ``e_x, e_p`` and input ``u``.

        ``p`` is the last trial's (measured) pressure over samples 1..N, needed
        only for ``limits.p_max``.  Raises ``ValueError`` naming the solver's
        status if the QP is not solved (box and rate limits are always
        feasible, and the ceiling is relaxed when no step meets it).
        """
        limits = limits or Limits()
        N, n = self._N, self._n
        e_x, e_p, u = _check_signals(N, "ConstrainedSolver.step", e_x=e_x, e_p=e_p, u=u)
        if limits.p_max is not None:
            if p is None:
                raise ValueError("ConstrainedSolver.step: limits.p_max needs the last trial's pressure p "
                                 "over samples 1..N")
            (p,) = _check_signals(N, "ConstrainedSolver.step", p=p)
        w_x, w_p, q_u = self.weights.w_x, self.weights.w_p, self.weights.q_u
        # linear term q = 2 f with J = x^T H x + 2 f^T x + const
        d = np.diff(np.r_[0.0, u])                        # M_Delta u (eq. 5)
        DtDu = d - np.r_[d[1:], 0.0]                      # M_Delta^T M_Delta u
        fz = -(w_x[:, None] * e_x[:, None] * self._Cx + w_p[:, None] * e_p[:, None] * self._Cp)
        q = 2.0 * np.concatenate([q_u * DtDu, fz.ravel()])
        J0 = float(w_x @ e_x ** 2 + w_p @ e_p ** 2) + q_u * float(d @ d)
        # the ceiling as a hard constraint first; relaxed only when no step meets it
        sol, P, q_s, A, b, names, soft = self._solve(q, limits, u, d, p, J0, soft=False)
        if str(sol.status).split(".")[-1] == "PrimalInfeasible" and limits.p_max is not None:
            sol, P, q_s, A, b, names, soft = self._solve(q, limits, u, d, p, J0, soft=True)
        status = str(sol.status).split(".")[-1]
        n_ineq = sum(c for _, c in names)
        x = np.asarray(sol.x)
        polished = False
        if n_ineq and status in ("Solved", "AlmostSolved", "MaxIterations", "InsufficientProgress"):
            xp = self._polish(x, np.asarray(sol.z)[N * n:], P, q_s, A, b, N * n)
            polished, x = xp is not x, xp
        if not (status in ("Solved", "AlmostSolved") or polished):
            # an unfinished interior point whose active set still gives the KKT point is kept (polished)
            which = ", ".join(sorted({nm for nm, _ in names})) or "none"
            raise ValueError(f"ConstrainedSolver: the QP was not solved (Clarabel status {status}, "
                             f"{sol.iterations} iterations; constraints: {which}); loosen ilc.constraints "
                             "or check that the last feedforward satisfies them")
        g = x[:N]
        zeta = x[N:N + N * n].reshape(N, n)
        dz_p = np.einsum("mi,mi->m", self._Cp, zeta)
        slack = b[N * n:] - A[N * n:] @ x
        active, start = {}, 0
        for nm, cnt in names:
            scale = max(1.0, float(np.abs(b[N * n + start:N * n + start + cnt]).max(initial=0.0)))
            if nm != "slack":
                active[nm] = active.get(nm, 0) + int(np.sum(slack[start:start + cnt] <= 1e-6 * scale))
            start += cnt
        dz_x = np.einsum("mi,mi->m", self._Cx, zeta)
        J = _cost(self.weights, u, g, e_x - dz_x, e_p - dz_p)
        return QPResult(g=g, dz_p=dz_p, cost=J, status=status, iterations=int(sol.iterations), active=active,
                        p_excess=max(float(x[-1]), 0.0) if soft else 0.0)

    def _solve(self, q, limits: Limits, u, d, p, J0: float, soft: bool):
        """One Clarabel solve; ``soft`` relaxes the ceiling by one penalised slack (module docstring)."""
        import clarabel
        import scipy.sparse as sp

        N, n = self._N, self._n
        nv = N * (n + 1) + soft                           # the ceiling's slack, last
        rows, rhs, names = [], [], []
        eye_g = sp.eye(N, nv, format="csc")
        if limits.u_max is not None:
            rows.append(eye_g); rhs.append(limits.u_max - u); names.append(("u_max", N))
        if limits.u_min is not None:
            rows.append(-eye_g); rhs.append(u - limits.u_min); names.append(("u_min", N))
        if limits.du_max is not None and N > 1:
            D = sp.diags([-np.ones(N - 1), np.ones(N - 1)], [0, 1], shape=(N - 1, nv), format="csc")
            rows += [D, -D]
            rhs += [limits.du_max - d[1:], limits.du_max + d[1:]]
            names += [("du_max", N - 1), ("du_max", N - 1)]
        if limits.p_max is not None:
            m, i = np.meshgrid(np.arange(1, N + 1), np.arange(n), indexing="ij")
            Cp = sp.csc_matrix((self._Cp.ravel(), ((m - 1).ravel(), self._zeta(m, i).ravel())), shape=(N, nv))
            if soft:
                Cp = Cp - sp.csc_matrix((np.ones(N), (np.arange(N), np.full(N, nv - 1))), shape=(N, nv))
            rows.append(Cp); rhs.append(limits.p_max - p); names.append(("p_max", N))
            if soft:
                rows.append(sp.csc_matrix(([-1.0], ([0], [nv - 1])), shape=(1, nv))); rhs.append(np.zeros(1))
                names.append(("slack", 1))
                # rho: a unit of excess costs 100x what the whole last trial cost: the penalty is exact
                q = np.r_[q, 100.0 * max(J0, 1.0)]
        Aeq, P = self._Aeq, self._P
        if soft:
            Aeq = sp.hstack([Aeq, sp.csc_matrix((Aeq.shape[0], 1))], format="csc")
            P = sp.block_diag([P, sp.csc_matrix((1, 1))], format="csc")
        A = sp.vstack([Aeq] + rows, format="csc")
        b = np.concatenate([np.zeros(N * n)] + rhs)
        cones = [clarabel.ZeroConeT(N * n)]
        n_ineq = sum(c for _, c in names)
        if n_ineq:
            cones.append(clarabel.NonnegativeConeT(n_ineq))

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
            setattr(settings, key, self.tol)
        settings.max_iter = 100
        return clarabel.DefaultSolver(P, q, A, b, cones, settings).solve(), P, q, A, b, names, soft

    def _polish(self, x, z, P, q, A, b, n_eq):
        """Re-solve with the active inequalities as equalities, so the answer is exact, not to the IPM's gap.

        An interior-point method stops at a duality gap, which leaves the
        directions the cost hardly sees (the last samples of ``g``) at about
        1e-5 relative.  Classified by complementarity (active where the dual
        exceeds the slack), the active set turns the QP into one sparse KKT
        solve (SuperLU, no regularisation: Clarabel's regularisation times a
        large multiplier, the ceiling's penalty, would bias the answer); the
        polished point is kept only if it satisfies every inequality and does
        not raise the cost.
        """
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        slack = b[n_eq:] - A[n_eq:] @ x
        act = np.flatnonzero(z > slack)
        rows = sp.vstack([A[:n_eq], A[n_eq:][act]], format="csc")
        rhs = np.concatenate([b[:n_eq], b[n_eq:][act]])
        Pf = (P + P.T - sp.diags(P.diagonal())).tocsc()
        nv = Pf.shape[0]
        K = sp.bmat([[Pf, rows.T], [rows, None]], format="csc")
        try:
            sol = spla.spsolve(K, np.concatenate([-q, rhs]))
        except RuntimeError:          # singular: degenerate active set; keep the IPM's point
            return x
        xp = sol[:nv]
        if not np.all(np.isfinite(xp)):
            return x
        scale = np.maximum(1.0, np.abs(b[n_eq:]))
        feasible = np.all(b[n_eq:] - A[n_eq:] @ xp >= -1e-9 * scale)
        f = lambda v: 0.5 * v @ (Pf @ v) + q @ v
        return xp if feasible and f(xp) <= f(x) + 1e-9 * abs(f(x)) else x

    def predicted_change(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(dx, dp)`` over samples 1..N for a step ``g``, by simulating the model (no lifted matrix)."""
        (g,) = _check_signals(self._N, "ConstrainedSolver.predicted_change", g=g)
        z = np.zeros(self._n)
        dy = np.empty((self._N, 2))
        for k in range(self._N):
            z = self._A[k] @ z + self._B[k] * g[k]
            dy[k] = self._Cx[k] @ z, self._Cp[k] @ z
        return dy[:, 0], dy[:, 1]
