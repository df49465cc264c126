r"""The norm-optimal ILC update (paper, eqs. 3-14).

After trial ``j`` the errors of the shifted outputs (see :mod:`ilc.linear.lifted`)

.. math::

    e_x = w_x(1..N) - x_j(1..N), \qquad e_p = w_p(1..N) - p_j(1..N)

and the applied feedforward :math:`u = u_j(0..N-1)` are known.  With the
lifted matrices :math:`M_x, M_p` of the linearised closed loop the next
trial's errors are predicted as :math:`e_x - M_x g` and :math:`e_p - M_p g`
(eqs. 9, 10 with :math:`\eta = 1`), and the learning step :math:`g`
minimises the next-iteration cost (eq. 11)

.. math::

    J(g) = (e_x - M_x g)^T Q_x (e_x - M_x g)
         + (e_p - M_p g)^T Q_p (e_p - M_p g)
         + (M_\Delta (u + g))^T Q_u (M_\Delta (u + g)),

    Q_x = q_x \operatorname{diag}(r), \quad
    Q_p = q_p \operatorname{diag}(s), \quad
    Q_u = q_u I,

where :math:`M_\Delta` is eq. (5): ones on the diagonal, -1 on the
sub-diagonal, so :math:`(M_\Delta u)(0) = u(0)` and
:math:`(M_\Delta u)(k) = u(k) - u(k-1)`.  Entry ``i`` of ``r`` and ``s``
weights sample ``i+1`` (:func:`phase_weights`).  Setting the gradient to
zero (eq. 12) gives

.. math::

    H g = M_x^T Q_x e_x + M_p^T Q_p e_p - q_u M_\Delta^T M_\Delta u, \qquad
    H = M_x^T Q_x M_x + M_p^T Q_p M_p + q_u M_\Delta^T M_\Delta,

i.e. :math:`g = M_1 e_x + M_2 e_p - M_3 M_\Delta u` with :math:`M_1, M_2,
M_3` of eq. (14), and the new feedforward :math:`u_{j+1} = u_j + \eta g`
(eq. 10).

Two solvers compute the same :math:`g`:

* :class:`LiftedSolver` forms :math:`H` (``N x N``) once and factorises it
  once (Cholesky); each step is then :math:`O(N^2)`.  Memory :math:`O(N^2)`:
  :func:`lifted_memory_problem` refuses, up front, an ``N`` whose matrices
  would not fit in the memory available.
* :class:`RiccatiSolver` never forms an ``N x N`` matrix: it solves the same
  problem as a time-varying LQ tracking problem (backward Riccati recursion
  plus forward pass, Amann, Owens & Rogers 1996), :math:`O(N n^3)` time and
  :math:`O(N n^2)` memory.

Both take all signals in one consistent set of units; to evaluate the cost
in the paper's engineering units (mm, bar, 1/min) build them from
:meth:`ilc.linear.lifted.TimeVaryingModel.scaled` and pass scaled errors and inputs.

References
----------
N. Amann, D. H. Owens, E. Rogers, "Iterative learning control for discrete-time
systems with exponential rate of convergence", IEE Proc. Control Theory
Appl. 143(2), 1996.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ilc.linear.lifted import TimeVaryingModel, lifted_matrices
from ilc.memory import TILE, available_memory, lifted_bytes, lifted_memory_problem  # noqa: F401 (re-exported)

__all__ = [
    "phase_weights",
    "Weights",
    "PredictedErrors",
    "LiftedSolver",
    "RiccatiSolver",
    "delta_matrix",
    "lifted_bytes",
    "available_memory",
    "lifted_memory_problem",
]

#: the side of the square tiles in which H is formed and factorised (see :func:`_gram_upper`)
_TILE = TILE


# --------------------------------------------------------------------------- weights


def phase_weights(N: int, k_switch: int, width: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    r"""Phase weights ``r`` (position) and ``s`` (pressure) of eq. (8), optionally smoothed.

    Entry ``i`` belongs to output sample ``i+1`` (the shifted outputs).  With
    ``width == 0`` this is eq. (8): ``r = 1`` for samples ``< k_switch``,
    ``0`` from ``k_switch`` on.  With ``width > 0`` the step is replaced by a
    raised cosine of ``width`` samples centred on the step (between samples
    ``k_switch - 1`` and ``k_switch``), the "filtering of the weighting
    matrices" the paper asks for:

    .. math::

        r(k) = \tfrac12 \bigl(1 + \cos(\pi\,\mathrm{clip}(\tfrac{k - (k_{sw} - 1/2)}{width} + \tfrac12, 0, 1))\bigr).

    ``r`` is non-increasing, ``s = 1 - r`` and ``r + s == 1`` holds exactly
    in floating point.

    Parameters
    ----------
    N : int
        Number of samples (length of ``r`` and ``s``).
    k_switch : int
        Sample of the switch to pressure control, ``0 <= k_switch <= N+1``
        (``<= 1``: pressure weighted throughout; ``N+1``: position throughout).
    width : float
        Transition length in samples, ``>= 0``.
    """
    problems = []
    N_ok = isinstance(N, (int, np.integer)) and N >= 1
    if not N_ok:
        problems.append(f"N must be an integer >= 1, got {N!r}")
    if not (isinstance(k_switch, (int, np.integer)) and 0 <= k_switch <= (N + 1 if N_ok else k_switch)):
        upper = f" = 0..{N + 1}" if N_ok else ""
        problems.append(f"k_switch must be an integer sample in 0..N+1{upper}, got {k_switch!r}")
    if not (isinstance(width, (int, float, np.integer, np.floating)) and np.isfinite(width) and width >= 0):
        problems.append(f"width must be a finite number of samples >= 0, got {width!r}")
    if problems:
        raise ValueError("phase_weights: " + "; ".join(problems))

    k = np.arange(1, N + 1, dtype=float)        # output samples 1..N
    centre = k_switch - 0.5
    if width == 0:
        r = (k < centre).astype(float)
    else:
        t = np.clip((k - centre) / width + 0.5, 0.0, 1.0)
        r = 0.5 * (1.0 + np.cos(np.pi * t))
    # r + s == 1 exactly: take the larger of the two as computed and the other as
    # 1 - larger, which is exact (Sterbenz) because larger is in [0.5, 1].
    s = 1.0 - r
    small_r = r < 0.5
    r[small_r] = 1.0 - s[small_r]
    return r, s


@dataclass(frozen=True, eq=False)
class Weights:
    r"""Weights of the cost (eqs. 7, 8); the learning gain of eq. 10 is the caller's (``update(..., eta)``).

    Attributes
    ----------
    q_x : float
        Weight of the position error, ``>= 0`` (per (unit of x)^2).
    q_p : float
        Weight of the pressure error, ``>= 0``.
    q_u : float
        Weight of the input change :math:`\Delta u`, ``> 0`` (makes the
        minimisation well posed).
    r, s : (N,) arrays
        Phase weights over the shifted outputs (entry ``i`` is sample
        ``i+1``), each in ``[0, 1]``; see :func:`phase_weights` and
        :meth:`phased`.
    """

    q_x: float
    q_p: float
    q_u: float
    r: np.ndarray
    s: np.ndarray

    def __post_init__(self) -> None:
        problems = []
        for name in ("q_x", "q_p"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                problems.append(f"{name}: must be >= 0, got {v!r}")
        if not (np.isfinite(self.q_u) and self.q_u > 0):
            problems.append(f"q_u: must be > 0 (it keeps the minimisation well posed), got {self.q_u!r}")
        r = np.asarray(self.r, dtype=float)
        s = np.asarray(self.s, dtype=float)
        for name, a in (("r", r), ("s", s)):
            if a.ndim != 1 or a.size == 0:
                problems.append(f"{name}: expected a non-empty 1-D array over samples 1..N, got shape {a.shape}")
            elif not np.all((a >= 0) & (a <= 1)):
                problems.append(f"{name}: entries must lie in [0, 1] (NaN not allowed)")
        if r.ndim == 1 and s.ndim == 1 and r.shape != s.shape:
            problems.append(f"r, s: must have the same length, got {r.size} and {s.size}")
        if problems:
            raise ValueError(f"Weights: {len(problems)} problem{'s' if len(problems) != 1 else ''}: "
                             + "; ".join(problems))
        for name, a in (("r", r), ("s", s)):
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        for name in ("q_x", "q_p", "q_u"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @classmethod
    def phased(cls, q_x: float, q_p: float, q_u: float,
               N: int, k_switch: int, width: float = 0.0) -> Weights:
        """Weights with ``r, s = phase_weights(N, k_switch, width)``."""
        r, s = phase_weights(N, k_switch, width)
        return cls(q_x=q_x, q_p=q_p, q_u=q_u, r=r, s=s)

    @property
    def N(self) -> int:
        return self.r.size

    @property
    def w_x(self) -> np.ndarray:
        """Diagonal of :math:`Q_x = q_x \\operatorname{diag}(r)`."""
        return self.q_x * self.r

    @property
    def w_p(self) -> np.ndarray:
        """Diagonal of :math:`Q_p = q_p \\operatorname{diag}(s)`."""
        return self.q_p * self.s


def _eta(eta: float) -> float:
    if not (np.isfinite(eta) and 0 < eta <= 1):
        raise ValueError(f"update: eta must satisfy 0 < eta <= 1 (eq. 10), got {eta!r}")
    return float(eta)


def delta_matrix(N: int) -> np.ndarray:
    """:math:`M_\\Delta` of eq. (5): 1 on the diagonal, -1 on the sub-diagonal (``N x N``)."""
    return np.eye(N) - np.eye(N, k=-1)


def _delta(u: np.ndarray) -> np.ndarray:
    """:math:`M_\\Delta u` without the matrix: ``[u(0), u(1)-u(0), ...]``."""
    return np.diff(u, prepend=0.0)


def _delta_T_delta(v: np.ndarray) -> np.ndarray:
    """:math:`M_\\Delta^T M_\\Delta v` (tridiagonal: 2, ..., 2, 1 on the diagonal, -1 off it)."""
    d = _delta(v)
    out = d.copy()
    out[:-1] -= d[1:]
    return out


def _sym_norm1_from_upper(H: np.ndarray, block: int = 512) -> float:
    """1-norm of the symmetric matrix whose upper triangle is that of ``H``.

    Column ``j`` of the full matrix is column ``j`` of the upper triangle
    plus row ``j`` of its strict part; summed in row blocks so that no
    ``N x N`` temporary is made (at N = 16000 that is 2 GB).
    """
    N = H.shape[0]
    col = np.zeros(N)
    for i in range(0, N, block):
        U = np.abs(np.triu(H[i:i + block], k=i))     # rows i.., columns >= row
        col += U.sum(axis=0)
        col[i:i + block] += U.sum(axis=1) - np.diagonal(U, offset=i)
    return float(col.max())


def _gram_upper(terms, N: int, tile: int = _TILE) -> np.ndarray:
    r"""The upper triangle of :math:`\sum_i M_i^T \operatorname{diag}(w_i) M_i`, formed in tiles.

    ``terms`` is a sequence of ``(M, w)`` with ``M`` ``(N, N)`` and ``w``
    ``(N,)``.  Tile ``(I, J)``, ``I <= J``, is :math:`M_I^T (w \circ M_J)`
    over the rows where both column blocks have a non-zero weighted entry:
    for the lower-triangular lifted matrices that skips the zero rows above
    the block (about a third of the flops of a full product), and the zero
    phase weights after (``r``) or before (``s``) the switch.

    Why tiles and not one ``dsyrk`` (half the flops): scipy 1.17.1's bundled
    OpenBLAS 0.3.31 segfaults in ``dsyrk`` for an ``N = 16000`` output with
    an inner dimension of 1024 or more, and kills the process without a
    word.  The tiles are ``tile x tile`` products of numpy's ``matmul``,
    the size of call that was verified not to crash.
    """
    H = np.zeros((N, N), order="F")
    blocks = [slice(c, min(c + tile, N)) for c in range(0, N, tile)]
    for M, w in terms:
        if not np.any(w):
            continue
        rows = []          # per column block: the row range [lo, hi) of its non-zero weighted entries
        for b in blocks:
            live = np.flatnonzero((w != 0) & np.any(M[:, b] != 0, axis=1))
            rows.append((int(live[0]), int(live[-1]) + 1) if live.size else (0, 0))
        for jb, J in enumerate(blocks):
            lo_j, hi_j = rows[jb]
            if lo_j >= hi_j:
                continue
            WJ = w[lo_j:hi_j, None] * M[lo_j:hi_j, J]
            for ib, I in enumerate(blocks[: jb + 1]):
                lo, hi = max(lo_j, rows[ib][0]), min(hi_j, rows[ib][1])
                if lo < hi:
                    H[I, J] += M[lo:hi, I].T @ WJ[lo - lo_j:hi - lo_j]
    return H


def _cho_factor_upper(H: np.ndarray, tile: int = _TILE) -> np.ndarray:
    r"""Cholesky factor :math:`H = U^T U` in place, in tiles: ``H``'s upper triangle becomes ``U``.

    Reads only the upper triangle.  Right-looking, tile by tile: factorise
    the diagonal tile (LAPACK ``dpotrf`` on ``tile x tile``), solve the
    tiles right of it (:math:`U_{kj} = U_{kk}^{-T} H_{kj}`), update the
    trailing tiles (:math:`H_{ij} \mathrel{-}= U_{ki}^T U_{kj}`).  One
    ``dpotrf`` on the whole ``H`` would do the same, but for ``N = 16000``
    both OpenBLAS copies here (scipy's and numpy's, 0.3.31) segfault in it
    (its ``dsyrk``); tiles keep every BLAS call at a size that does not.
    Returns ``H`` (F-ordered), the upper factor as ``scipy.linalg.cho_solve``
    takes it with ``lower=False``.
    """
    import scipy.linalg          # the lifted solver's; a Riccati run does not import it

    N = H.shape[0]
    blocks = [slice(c, min(c + tile, N)) for c in range(0, N, tile)]
    for kb, K in enumerate(blocks):
        U = scipy.linalg.cholesky(H[K, K], lower=False, check_finite=False)
        H[K, K] = U
        rest = blocks[kb + 1:]
        for J in rest:
            H[K, J] = scipy.linalg.solve_triangular(U, H[K, J], trans="T", lower=False,
                                                    check_finite=False)
        for ib, I in enumerate(rest):
            UI_T = H[K, I].T
            for J in rest[ib:]:
                H[I, J] -= UI_T @ H[K, J]
    return H


class PredictedErrors(NamedTuple):
    """The model's prediction of the next trial's shifted-output errors."""

    e_x: np.ndarray  #: (N,) w_x(1..N) - x_{j+1}(1..N)
    e_p: np.ndarray  #: (N,) w_p(1..N) - p_{j+1}(1..N)


def _check_signals(N: int, who: str, **signals: np.ndarray) -> list[np.ndarray]:
    out = []
    for name, a in signals.items():
        a = np.asarray(a, dtype=float)
        if a.shape != (N,):
            raise ValueError(f"{who}: {name} must have shape (N,) = ({N},) (samples 1..N for errors, "
                             f"0..N-1 for inputs), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{who}: {name} contains NaN or inf")
        out.append(a)
    return out


def _cost(w: Weights, u: np.ndarray, g: np.ndarray, eps_x: np.ndarray, eps_p: np.ndarray) -> float:
    """J of the module docstring, given the predicted errors ``eps = e - M g``."""
    d = _delta(u + g)
    return float(w.w_x @ eps_x**2 + w.w_p @ eps_p**2 + w.q_u * (d @ d))


# --------------------------------------------------------------------------- lifted


class LiftedSolver:
    r"""The update of eqs. (13), (14) with the lifted matrices: one Cholesky factorisation, no inverse.

    Builds :math:`H = M_x^T Q_x M_x + M_p^T Q_p M_p + q_u M_\Delta^T M_\Delta`
    once (:math:`O(N^3)`) and factorises it once; :meth:`step` then solves
    :math:`H g = M_x^T Q_x e_x + M_p^T Q_p e_p - q_u M_\Delta^T M_\Delta u`
    in :math:`O(N^2)`.  See the module docstring for the cost.

    Parameters
    ----------
    Mx, Mp : (N, N) arrays
        Lifted matrices ``u(0..N-1) -> x(1..N)``, ``-> p(1..N)``
        (:func:`ilc.linear.lifted.lifted_matrices`).
    weights : Weights
        With ``weights.N == N``.
    """

    def __init__(self, Mx: np.ndarray, Mp: np.ndarray, weights: Weights):
        Mx = np.asarray(Mx, dtype=float)
        Mp = np.asarray(Mp, dtype=float)
        N = weights.N
        for name, M in (("Mx", Mx), ("Mp", Mp)):
            if M.shape != (N, N):
                raise ValueError(f"LiftedSolver: {name} must be (N, N) = ({N}, {N}) to match the "
                                 f"weights, got {M.shape}")
        self.Mx, self.Mp, self.weights = Mx, Mp, weights
        # H = Mx^T Qx Mx + Mp^T Qp Mp + q_u MD^T MD; only its upper triangle is formed and read
        H = _gram_upper(((Mx, weights.w_x), (Mp, weights.w_p)), N, tile=_TILE)
        i = np.arange(N)
        H[i, i] += weights.q_u * np.r_[np.full(N - 1, 2.0), 1.0]
        H[i[:-1], i[1:]] -= weights.q_u
        self._anorm = _sym_norm1_from_upper(H)
        self._chol = (_cho_factor_upper(H, tile=_TILE), False)
        self._cond: float | None = None

    @classmethod
    def from_model(cls, model: TimeVaryingModel, weights: Weights,
                   outputs: tuple[str, str] = ("x", "p")) -> LiftedSolver:
        """Build from a time-varying model via :func:`ilc.linear.lifted.lifted_matrices`.

        Raises :class:`~ilc.errors.LearningError` before any ``N x N``
        allocation if the matrices would not fit (:func:`lifted_memory_problem`).
        """
        from ilc.errors import LearningError

        ix, ip = model.output(outputs[0]), model.output(outputs[1])   # fail before the O(N^2) work
        problem = lifted_memory_problem(model.N, matrices=len(model.outputs) + 1)
        if problem:
            raise LearningError(f"the lifted solver: {problem}")
        M = lifted_matrices(model)
        return cls(M[model.outputs[ix]], M[model.outputs[ip]], weights)

    @property
    def N(self) -> int:
        return self.weights.N

    @property
    def condition_number(self) -> float:
        """1-norm condition number estimate of :math:`H` (LAPACK ``dpocon``, :math:`O(N^2)`).

        Expect the lifted ``g`` to carry a relative error of about
        ``condition_number * 1e-16``.
        """
        if self._cond is None:
            from scipy.linalg.lapack import dpocon

            rcond, info = dpocon(self._chol[0], self._anorm, uplo="L" if self._chol[1] else "U")
            if info != 0:
                raise RuntimeError(f"LiftedSolver: LAPACK dpocon failed with info = {info}")
            self._cond = np.inf if rcond == 0 else 1.0 / rcond
        return self._cond

    def rhs(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Right-hand side of the normal equations, :math:`M_x^T Q_x e_x + M_p^T Q_p e_p - q_u M_\\Delta^T M_\\Delta u`."""
        w = self.weights
        return self.Mx.T @ (w.w_x * e_x) + self.Mp.T @ (w.w_p * e_p) - w.q_u * _delta_T_delta(u)

    def step(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The minimiser ``g`` of ``J`` (eq. 13) for the last trial's errors and input."""
        import scipy.linalg

        e_x, e_p, u = _check_signals(self.N, "LiftedSolver.step", e_x=e_x, e_p=e_p, u=u)
        return scipy.linalg.cho_solve(self._chol, self.rhs(e_x, e_p, u), check_finite=False)

    def update(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, eta: float = 1.0) -> np.ndarray:
        """The next trial's feedforward ``u + eta g`` (eq. 10), ``0 < eta <= 1``."""
        return np.asarray(u, dtype=float) + _eta(eta) * self.step(e_x, e_p, u)

    def predicted_errors(self, e_x: np.ndarray, e_p: np.ndarray, g: np.ndarray) -> PredictedErrors:
        """``e - M g``: the errors the model predicts after adding ``g`` to the input."""
        e_x, e_p, g = _check_signals(self.N, "LiftedSolver.predicted_errors", e_x=e_x, e_p=e_p, g=g)
        return PredictedErrors(e_x - self.Mx @ g, e_p - self.Mp @ g)

    def cost(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, g: np.ndarray) -> float:
        """``J(g)`` of the module docstring (``g = 0``: the cost of the last trial itself)."""
        e_x, e_p, u, g = _check_signals(self.N, "LiftedSolver.cost", e_x=e_x, e_p=e_p, u=u, g=g)
        eps = self.predicted_errors(e_x, e_p, g)
        return _cost(self.weights, u, g, eps.e_x, eps.e_p)


# --------------------------------------------------------------------------- Riccati


class RiccatiSolver:
    r"""The same minimiser as :class:`LiftedSolver`, in :math:`O(N)` time and memory.

    No ``N x N`` matrix is formed.  The cost ``J(g)`` of the module docstring
    is a linear-quadratic tracking problem on the time-varying state space
    (Amann, Owens & Rogers 1996).  The state is augmented with the previous
    total input, so that the :math:`\Delta u` penalty is a stage cost:

    .. math::

        \xi(k) = \begin{bmatrix} \delta z(k) \\ v(k) \end{bmatrix}, \quad
        \xi(k+1) = \underbrace{\begin{bmatrix} A_k & 0 \\ 0 & 0 \end{bmatrix}}_{\bar A_k} \xi(k)
                 + \underbrace{\begin{bmatrix} B_k \\ 1 \end{bmatrix}}_{\bar B_k} g(k)
                 + \underbrace{\begin{bmatrix} 0 \\ u(k) \end{bmatrix}}_{c_k},
        \quad \xi(0) = 0,

    where :math:`\delta z` is the state change caused by ``g`` (so
    :math:`x_{j+1}(k) = x_j(k) + C_{x,k} \delta z(k)`) and
    :math:`v(k) = u(k-1) + g(k-1)`, :math:`v(0) = 0`, which makes the first
    difference :math:`u(0) + g(0)` as in eqs. (4), (5).  With
    :math:`\bar C_m = [C_{x,m}\ 0;\ C_{p,m}\ 0]`, :math:`W_m =
    \operatorname{diag}(q_x r_{m-1}, q_p s_{m-1})` and :math:`\bar e_m =
    (e_x[m-1], e_p[m-1])`:

    .. math::

        J = \sum_{m=1}^{N} (\bar e_m - \bar C_m \xi(m))^T W_m (\bar e_m - \bar C_m \xi(m))
          + \sum_{k=0}^{N-1} q_u \bigl(u(k) + g(k) - v(k)\bigr)^2 .

    The cost-to-go is :math:`V_k(\xi) = \xi^T P_k \xi - 2 p_k^T \xi +
    \text{const}`.  The Riccati part (:math:`P_k`, the feedback gain
    :math:`K_k`) does not depend on the data and is computed once, in the
    constructor; :meth:`step` runs the backward recursion of the affine
    (tracking) term :math:`p_k` and the forward pass
    :math:`g(k) = \kappa_k - K_k \xi(k)`.

    Agreement with :class:`LiftedSolver`: the two differ only by rounding.
    The lifted solution's forward error is bounded by about
    ``LiftedSolver.condition_number * eps`` (eps = 2.2e-16), which exceeds
    1e-8 once the condition number passes about 4.5e7 (small ``q_u``, long
    ``N``, slow poles).  Observed differences are 1e-3 to 1e-2 of that
    bound: 1e-8 held in every test case (condition numbers up to 8e10) but
    not in a random sweep at 2e11 (3e-8).  Against a long-double reference
    the error is the lifted solver's (it rounds :math:`H`, squaring the
    condition of the weighted least-squares problem); this solver stayed
    about 7 times closer.  The tests use ``max(1e-8, cond * eps)`` and
    report the condition number.

    Parameters
    ----------
    model : TimeVaryingModel
        The linearised closed loop, in the units of the errors and inputs.
    weights : Weights
        With ``weights.N == model.N``.
    outputs : (str, str)
        Names of the position and pressure outputs in ``model``.
    compiled : bool or None
        Run the recursions in the compiled kernel (``ilc/plant/kernel/riccati.c``):
        ``None`` (default) when it can be built, ``False`` for these Python
        loops, which are the reference the tests compare it with.
    """

    def __init__(self, model: TimeVaryingModel, weights: Weights,
                 outputs: tuple[str, str] = ("x", "p"), compiled: bool | None = None):
        if weights.N != model.N:
            raise ValueError(f"RiccatiSolver: weights are for N = {weights.N} samples, the model "
                             f"has N = {model.N}")
        N, n = model.N, model.n
        ix, ip = model.output(outputs[0]), model.output(outputs[1])
        self.model, self.weights, self.outputs = model, weights, tuple(outputs)
        q_u = weights.q_u
        m = n + 1

        Abar = np.zeros((N, m, m))
        Abar[:, :n, :n] = model.A
        Bbar = np.empty((N, m))
        Bbar[:, :n] = model.B
        Bbar[:, n] = 1.0
        # Cbar[m] for output samples m = 0..N (row 0 unused: y(0) is not in the cost)
        Cbar = np.zeros((N + 1, 2, m))
        Cbar[:, 0, :n] = model.C[:, ix]
        Cbar[:, 1, :n] = model.C[:, ip]
        W = np.zeros((N + 1, 2))
        W[1:, 0] = weights.w_x
        W[1:, 1] = weights.w_p
        e_v = np.zeros(m)
        e_v[n] = 1.0

        K = np.empty((N, m))          # g(k) = kappa(k) - K[k] @ xi(k)
        Qgg = np.empty(N)             # q_u + Bbar^T P_{k+1} Bbar
        Pc = np.empty((N, m))         # last column of P_{k+1}: carries c_k = u(k) e_v
        Phi = np.empty((N, m, m))     # (Abar - Bbar K)^T: propagates p backwards

        from ilc.plant import kernel

        self._lib = kernel.load() if compiled is not False else None
        if compiled and self._lib is None:
            raise ValueError("RiccatiSolver: the compiled kernel is not available (no C compiler?)")
        if self._lib is not None:
            ptr = kernel.ptr
            self._lib.ilc_riccati_gains(N, m, ptr(Abar), ptr(Bbar), ptr(Cbar), ptr(W), q_u,
                                        ptr(K), ptr(Qgg), ptr(Pc), ptr(Phi), ptr(np.empty(3 * m * m + 2 * m)))
        P = Cbar[N].T @ (W[N][:, None] * Cbar[N])
        for k in (range(N - 1, -1, -1) if self._lib is None else ()):
            A_k, B_k = Abar[k], Bbar[k]
            PB = P @ B_k
            Qgg[k] = q_u + B_k @ PB
            Qxg = A_k.T @ PB - q_u * e_v
            K[k] = Qxg / Qgg[k]
            Pc[k] = P[:, n]
            Phi[k] = A_k.T - np.outer(K[k], B_k)
            P = A_k.T @ P @ A_k - np.outer(Qxg, K[k])
            P[n, n] += q_u
            if k >= 1:
                P += Cbar[k].T @ (W[k][:, None] * Cbar[k])
            P = 0.5 * (P + P.T)       # keep symmetric against rounding drift

        self._Abar, self._Bbar, self._Cbar, self._W = Abar, Bbar, Cbar, W
        self._K, self._Qgg, self._Pc, self._Phi, self._e_v = K, Qgg, Pc, Phi, e_v

    @property
    def N(self) -> int:
        return self.model.N

    def step(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The minimiser ``g`` of ``J`` (eq. 13), by the affine backward and the forward pass."""
        e_x, e_p, u = _check_signals(self.N, "RiccatiSolver.step", e_x=e_x, e_p=e_p, u=u)
        N, q_u = self.N, self.weights.q_u
        Abar, Bbar, K, Qgg, Pc, Phi, e_v = (self._Abar, self._Bbar, self._K, self._Qgg,
                                            self._Pc, self._Phi, self._e_v)
        # Cbar_m^T W_m ebar_m for m = 1..N, all at once
        ebar = np.zeros((N + 1, 2))
        ebar[1:, 0], ebar[1:, 1] = e_x, e_p
        CtWe = np.einsum("mij,mi->mj", self._Cbar, self._W * ebar)

        kappa = np.empty(N)
        if self._lib is not None:
            from ilc.plant.kernel import ptr

            g = np.empty(N)
            uu = np.ascontiguousarray(u, dtype=float)
            self._lib.ilc_riccati_step(N, e_v.size, ptr(Abar), ptr(Bbar), ptr(K), ptr(Qgg), ptr(Pc), ptr(Phi),
                                       ptr(np.ascontiguousarray(CtWe)), ptr(uu), q_u, ptr(kappa), ptr(g),
                                       ptr(np.empty(3 * e_v.size)))
            return g
        p = CtWe[N]
        for k in range(N - 1, -1, -1):
            w = p - u[k] * Pc[k]
            kappa[k] = (Bbar[k] @ w - q_u * u[k]) / Qgg[k]
            p = Phi[k] @ w + (q_u * u[k]) * (e_v + K[k]) + CtWe[k]   # CtWe[0] = 0

        g = np.empty(N)
        xi = np.zeros(e_v.size)
        for k in range(N):
            g[k] = kappa[k] - K[k] @ xi
            xi = Abar[k] @ xi + Bbar[k] * g[k]
            xi[-1] += u[k]
        return g

    def update(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, eta: float = 1.0) -> np.ndarray:
        """The next trial's feedforward ``u + eta g`` (eq. 10), ``0 < eta <= 1``."""
        return np.asarray(u, dtype=float) + _eta(eta) * self.step(e_x, e_p, u)

    def predicted_errors(self, e_x: np.ndarray, e_p: np.ndarray, g: np.ndarray) -> PredictedErrors:
        """``e - M g`` by simulating the model with input ``g`` (no lifted matrix)."""
        e_x, e_p, g = _check_signals(self.N, "RiccatiSolver.predicted_errors", e_x=e_x, e_p=e_p, g=g)
        A, B, C = self.model.A, self.model.B, self.model.C
        ix, ip = (self.model.output(o) for o in self.outputs)
        dy = np.empty((self.N, 2))
        if self._lib is not None:
            from ilc.plant.kernel import ptr

            C2 = getattr(self, "_C2", None)
            if C2 is None:
                C2 = self._C2 = np.ascontiguousarray(C[:, [ix, ip], :], dtype=float)
            A_, B_, g_ = (np.ascontiguousarray(a, dtype=float) for a in (A, B, g))
            work = np.empty(2 * self.model.n)
            self._lib.ilc_ltv_outputs(self.N, self.model.n, ptr(A_), ptr(B_), ptr(C2), ptr(g_), ptr(dy), ptr(work))
            return PredictedErrors(e_x - dy[:, 0], e_p - dy[:, 1])
        z = np.zeros(self.model.n)
        for k in range(self.N):
            z = A[k] @ z + B[k] * g[k]
            dy[k] = C[k + 1][[ix, ip]] @ z
        return PredictedErrors(e_x - dy[:, 0], e_p - dy[:, 1])

    def cost(self, e_x: np.ndarray, e_p: np.ndarray, u: np.ndarray, g: np.ndarray) -> float:
        """``J(g)`` of the module docstring (``g = 0``: the cost of the last trial itself)."""
        e_x, e_p, u, g = _check_signals(self.N, "RiccatiSolver.cost", e_x=e_x, e_p=e_p, u=u, g=g)
        eps = self.predicted_errors(e_x, e_p, g)
        return _cost(self.weights, u, g, eps.e_x, eps.e_p)
