"""What fits in this machine's memory: the ``N x N`` matrices of the lifted path.

The lifted solver (:class:`ilc.update.norm_optimal.LiftedSolver`) and the reference
linearisation (:func:`ilc.linear.linearise.lifted_reference`) hold ``N x N``
float64 matrices: 2 GB each at ``N = 16000``, 27 GiB at ``N = 60000``.
:func:`lifted_memory_problem` says, before anything is allocated, when they
cannot fit; ``ilc validate`` (and so ``ilc run``) and the solver ask it.
"""

from __future__ import annotations

import os

#: the side of the square tiles in which :mod:`ilc.update.norm_optimal` forms and factorises H
TILE = 1024


def lifted_bytes(N: int, matrices: int = 3) -> int:
    """The memory the lifted path holds at its peak, in bytes: ``matrices``
    ``N x N`` arrays (the lifted matrices of x and p and ``H``, factorised in
    place: 3) and a weighted column tile per output while ``H`` is formed."""
    return matrices * N * N * 8 + 2 * N * TILE * 8


def available_memory() -> int | None:
    """Memory available to a new allocation without swapping, in bytes (None if unknown).

    Linux's ``MemAvailable`` (free memory plus what the page cache can give
    back); elsewhere the free physical pages from ``os.sysconf``.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def lifted_memory_problem(N: int, matrices: int = 3, available: int | None = None,
                          fraction: float = 0.8) -> str | None:
    """Why the ``N x N`` lifted matrices cannot be built here, or None if they fit.

    They fit if :func:`lifted_bytes` is at most ``fraction`` of the available
    memory (:func:`available_memory` unless given): the rest is left to the
    plant, the trial and the other processes.  The text names the sizes and
    the way out (the O(N) Riccati solver, or a longer sample time).
    """
    need = lifted_bytes(N, matrices)
    have = available_memory() if available is None else available
    if have is None or need <= fraction * have:
        return None
    gib = 1024 ** 3
    return (f"the lifted matrices at N = {N} samples need about {need / gib:.1f} GiB "
            f"({matrices} matrices of N x N x 8 B = {N * N * 8 / gib:.1f} GiB each), "
            f"but {have / gib:.1f} GiB of memory is available; use solver: riccati "
            "(O(N) memory, the same update), or fewer samples (a longer T_a or a shorter duration)")


#: float64 values per sample besides the state-space matrices: the trial's trajectories and
#: extras, the references, weights, errors and the update's vectors (measured order, generous)
PER_SAMPLE_VALUES = 40


def riccati_bytes(N: int, n_states: int) -> int:
    """The memory the O(N) path holds at its peak, in bytes: the linearisation's ``A_k, B_k,
    C_k`` (``n x n``, ``n``, ``2 x n`` per sample), the Riccati recursion's augmented
    ``Abar_k`` and ``Phi_k`` (``m x m``, ``m = n + 1``) with ``Bbar_k, K_k, Pc_k`` and ``Cbar_k``,
    and :data:`PER_SAMPLE_VALUES` trajectory values per sample."""
    n = max(int(n_states), 1)
    m = n + 1
    per_sample = n * n + 3 * n + 2 * m * m + 5 * m + PER_SAMPLE_VALUES
    return int(N) * per_sample * 8


def riccati_memory_problem(N: int, n_states: int, available: int | None = None,
                           fraction: float = 0.8) -> str | None:
    """Why the O(N) path (the Riccati solver, fast or directional linearisation) cannot hold
    ``N`` samples of an ``n_states``-state model here, or None if it fits (as
    :func:`lifted_memory_problem`)."""
    need = riccati_bytes(N, n_states)
    have = available_memory() if available is None else available
    if have is None or need <= fraction * have:
        return None
    gib = 1024 ** 3
    return (f"the trajectories and the Riccati recursion at N = {N} samples of a {n_states}-state model "
            f"need about {need / gib:.1f} GiB ({need / max(N, 1):.0f} B per sample), but {have / gib:.1f} GiB "
            "of memory is available; use fewer samples (a longer T_a or a shorter duration)")
