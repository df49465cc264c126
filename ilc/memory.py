"""What fits in this machine's memory: the ``N x N`` matrices of the lifted path.

The lifted solver (:class:`ilc.learning.update.LiftedSolver`) and the reference
linearisation (:func:`ilc.learning.linearise.lifted_reference`) hold ``N x N``
float64 matrices: 2 GB each at ``N = 16000``, 27 GiB at ``N = 60000``.
:func:`lifted_memory_problem` says, before anything is allocated, when they
cannot fit; ``ilc validate`` (and so ``ilc run``) and the solver ask it.
"""

from __future__ import annotations

import os

#: the side of the square tiles in which :mod:`ilc.learning.update` forms and factorises H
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
