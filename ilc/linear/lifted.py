"""The time-varying linear model of one trial and its lifted matrices (paper, eqs. 2, 9).

Conventions (see :mod:`ilc`): sample index ``k``, trial index ``j``.  A trial
of ``N`` samples applies ``u(0..N-1)``, each held over one sample, and has
outputs ``y(0..N)``.  The linearisation of the closed loop ``G_w`` along a
trajectory is the strictly proper time-varying system

.. math::

    z(k+1) = A_k z(k) + B_k u(k), \\quad k = 0..N-1, \\qquad
    y(k) = C_k z(k), \\quad k = 0..N,

so ``u(k)`` first acts on ``y(k+1)``.  The lifted matrix ``M`` maps
``u(0..N-1)`` to the *shifted* outputs ``y(1..N)``; this is the paper's
eq. (2) with the zero first row (``y(0)`` does not depend on ``u``) and the
last column (``u(N)`` acts on nothing inside the trial) removed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

__all__ = ["TimeVaryingModel", "lifted_matrices", "markov_lifted"]


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class TimeVaryingModel:
    """A strictly proper, single-input, time-varying discrete linear model of one trial.

    The arrays are copied and made read-only on construction; their first
    axis is time.

    Parameters
    ----------
    A : (N, n, n) array
        State matrices ``A[k]``, ``k = 0..N-1``.
    B : (N, n) array
        Input vectors ``B[k]`` (one input: the feedforward ``u``).
    C : (N+1, q, n) array
        Output matrices ``C[k]``, ``k = 0..N``; row ``i`` belongs to
        ``outputs[i]``.
    outputs : tuple of str
        Names of the ``q`` outputs, e.g. ``("x", "p")`` (paper symbols).
    T_a : float
        Sample time in s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    outputs: tuple[str, ...]
    T_a: float

    def __post_init__(self) -> None:
        A, B, C = (np.asarray(m, dtype=float) for m in (self.A, self.B, self.C))
        outputs = tuple(self.outputs)
        problems = []
        if A.ndim != 3 or A.shape[1] != A.shape[2] or A.shape[0] < 1:
            problems.append(f"A: expected shape (N, n, n) with N >= 1, got {A.shape}")
        else:
            N, n = A.shape[0], A.shape[1]
            if B.shape != (N, n):
                problems.append(f"B: expected shape (N, n) = {(N, n)} to match A, got {B.shape}")
            if C.ndim != 3 or C.shape[0] != N + 1 or C.shape[2] != n:
                problems.append(
                    f"C: expected shape (N+1, q, n) = ({N + 1}, q, {n}) to match A, got {C.shape}"
                )
            elif len(outputs) != C.shape[1]:
                problems.append(
                    f"outputs: C has q = {C.shape[1]} output rows but {len(outputs)} names "
                    f"were given ({outputs!r})"
                )
        if len(set(outputs)) != len(outputs):
            problems.append(f"outputs: names must be unique, got {outputs!r}")
        if not all(isinstance(o, str) and o for o in outputs):
            problems.append(f"outputs: names must be non-empty strings, got {outputs!r}")
        if not (np.isfinite(self.T_a) and self.T_a > 0):
            problems.append(f"T_a: must be a finite sample time > 0 s, got {self.T_a!r}")
        for name, m in (("A", A), ("B", B), ("C", C)):
            if not np.all(np.isfinite(m)):
                problems.append(f"{name}: contains NaN or inf")
        if problems:
            raise ValueError(
                "TimeVaryingModel: " + "; ".join(problems)
            )
        object.__setattr__(self, "A", _frozen(A))
        object.__setattr__(self, "B", _frozen(B))
        object.__setattr__(self, "C", _frozen(C))
        object.__setattr__(self, "outputs", outputs)
        object.__setattr__(self, "T_a", float(self.T_a))

    @property
    def N(self) -> int:
        """Number of samples (inputs) in the trial."""
        return self.A.shape[0]

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[1]

    @property
    def q(self) -> int:
        """Number of outputs."""
        return self.C.shape[1]

    def output(self, name: str) -> int:
        """Row index of output ``name`` in ``C``."""
        try:
            return self.outputs.index(name)
        except ValueError:
            raise ValueError(
                f"TimeVaryingModel: no output named {name!r}; the model has {self.outputs!r}"
            ) from None

    def scaled(self, input_scale: float, output_scales: Mapping[str, float]) -> TimeVaryingModel:
        """The same system for scaled signals ``u' = u*input_scale``, ``y_i' = y_i*output_scales[i]``.

        Used to evaluate the ILC cost in engineering units: e.g. with SI
        inside, ``input_scale = 60`` (rev/s to 1/min) and
        ``output_scales = {"x": 1e3, "p": 1e-5}`` (m to mm, Pa to bar).
        ``B`` is divided by ``input_scale`` and each row of ``C`` multiplied
        by its output's scale; outputs not named keep scale 1.
        """
        unknown = sorted(set(output_scales) - set(self.outputs))
        if unknown:
            raise ValueError(
                f"TimeVaryingModel.scaled: unknown outputs {unknown}; the model has {self.outputs!r}"
            )
        scales = np.array([float(output_scales.get(o, 1.0)) for o in self.outputs])
        bad = [f"{o}={s!r}" for o, s in zip(self.outputs, scales) if not (np.isfinite(s) and s != 0)]
        if not (np.isfinite(input_scale) and input_scale != 0):
            bad.insert(0, f"input_scale={input_scale!r}")
        if bad:
            raise ValueError(
                f"TimeVaryingModel.scaled: scales must be finite and non-zero, got {', '.join(bad)}"
            )
        return TimeVaryingModel(
            A=self.A,
            B=self.B / float(input_scale),
            C=self.C * scales[None, :, None],
            outputs=self.outputs,
            T_a=self.T_a,
        )


def lifted_matrices(model: TimeVaryingModel) -> dict[str, np.ndarray]:
    r"""The lifted matrix of each output: ``y(1..N) = M u(0..N-1)`` (paper, eqs. 2, 9).

    With :math:`\Phi(k, l) = A_{k-1} \cdots A_l` (:math:`\Phi(l, l) = I`) the
    entries are :math:`M[k, l] = \partial y(k+1) / \partial u(l) =
    C_{k+1} \Phi(k+1, l+1) B_l` for :math:`l \le k`, and 0 above the diagonal:

    .. code-block:: text

        [ y(1) ]   [ C1 B0           0              0        ...  0         ] [ u(0)   ]
        [ y(2) ]   [ C2 A1 B0        C2 B1          0        ...  0         ] [ u(1)   ]
        [ y(3) ] = [ C3 A2 A1 B0     C3 A2 B1       C3 B2    ...  0         ] [ u(2)   ]
        [  :   ]   [   :               :              :      ...  :         ] [  :     ]
        [ y(N) ]   [ CN A(N-1)..A1 B0  ...                   ...  CN B(N-1) ] [ u(N-1) ]

    i.e. the paper's :math:`f_s(k+1, l)` in row ``k``, column ``l``: lower
    triangular, ``N x N`` per output, diagonal ``C[k+1] B[k]`` (non-zero for
    a strictly proper plant with relative degree one).

    Work is :math:`O(N^2 n^2)` (one ``n x n`` by ``n x k`` product per
    sample); the loop runs over ``k`` only, all impulse responses started
    so far are propagated together.

    Returns
    -------
    dict
        ``{name: (N, N) array}`` for every name in ``model.outputs``.
    """
    N, n, q = model.N, model.n, model.q
    M = np.zeros((q, N, N))
    # Z[:, l] = dz(k+1)/du(l) for l <= k: the impulse responses started so far.
    Z = np.zeros((n, N))
    for k in range(N):
        Z[:, :k] = model.A[k] @ Z[:, :k]
        Z[:, k] = model.B[k]
        M[:, k, : k + 1] = model.C[k + 1] @ Z[:, : k + 1]
    return {name: M[i] for i, name in enumerate(model.outputs)}


def markov_lifted(A: np.ndarray, B: np.ndarray, C: np.ndarray, N: int) -> np.ndarray:
    r"""Lifted matrices of a time-INVARIANT system from its Markov parameters.

    For constant :math:`(A, B, C)` the lifted matrix is lower-triangular
    Toeplitz with :math:`M[k, l] = h_{k-l}`, :math:`h_i = C A^i B`.  An
    implementation independent of :func:`lifted_matrices` (it builds the
    Markov parameters and places them, instead of propagating impulse
    responses), used to test it.

    Parameters
    ----------
    A : (n, n) array
    B : (n,) array
    C : (q, n) array
    N : int
        Number of samples.

    Returns
    -------
    (q, N, N) array
        ``M[i]`` is the lifted matrix of output row ``i``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.shape != (A.shape[0],) or C.ndim != 2 \
            or C.shape[1] != A.shape[0]:
        raise ValueError(
            f"markov_lifted: expected A (n, n), B (n,), C (q, n); got {A.shape}, {B.shape}, {C.shape}"
        )
    if int(N) != N or N < 1:
        raise ValueError(f"markov_lifted: N must be an integer >= 1, got {N!r}")
    N = int(N)
    h = np.empty((C.shape[0], N))
    AiB = B.copy()
    for i in range(N):
        h[:, i] = C @ AiB
        AiB = A @ AiB
    # M[k, l] = h[k - l] for k >= l, placed by index arithmetic.
    k, l = np.tril_indices(N)
    M = np.zeros((C.shape[0], N, N))
    M[:, k, l] = h[:, k - l]
    return M
