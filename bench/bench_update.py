"""Time the two norm-optimal ILC solvers: lifted (Cholesky of the N x N H) and Riccati (O(N)).

For N = 1000, 4000, 16000 both solvers are timed on the same random stable
time-varying model with n = 7 states (the size of the injection unit's
closed loop), and the Riccati solver alone at N = 100 000.  "build" is
everything that depends only on the model and weights (for the lifted
solver: the lifted matrices, H and its Cholesky factor; for Riccati: the
backward Riccati recursion); "step" is one learning step g for new errors.

The lifted solver is skipped where its memory would not fit
(:func:`ilc.memory.lifted_memory_problem`): it holds the two lifted
matrices and H, 3 * N^2 * 8 B (6 GB at N = 16000).  At N = 16000 it used to
die in OpenBLAS's dsyrk (a segfault); H is now formed and factorised in
tiles (:mod:`ilc.update.norm_optimal`).

Usage::

    .venv/bin/python bench/bench_update.py [--max-lifted N] [--seed S]

Writes bench/results/update.json.  Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ilc.linear.lifted import TimeVaryingModel, lifted_matrices  # noqa: E402
from ilc.memory import lifted_memory_problem  # noqa: E402
from ilc.update.norm_optimal import LiftedSolver, RiccatiSolver, Weights  # noqa: E402

SIZES = (1000, 4000, 16000)
RICCATI_ONLY = (100_000,)
N_STATES = 7


def random_model(rng: np.random.Generator, N: int, n: int) -> TimeVaryingModel:
    """A stable A0 (spectral radius 0.99, slow like a position loop) plus small per-sample variation."""
    A0 = rng.standard_normal((n, n))
    A0 *= 0.99 / max(abs(np.linalg.eigvals(A0)))
    return TimeVaryingModel(
        A=A0 + 0.01 * rng.standard_normal((N, n, n)),
        B=rng.standard_normal((N, n)),
        C=rng.standard_normal((N + 1, 2, n)),
        outputs=("x", "p"),
        T_a=1e-3,
    )


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-lifted", type=int, default=max(SIZES),
                    help="largest N at which the lifted solver is run (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    rows = []
    for N in SIZES + RICCATI_ONLY:
        rng = np.random.default_rng(args.seed)
        model = random_model(rng, N, N_STATES)
        w = Weights.phased(1.0, 1.0, 1e-3, N, k_switch=N // 2, width=N // 50)
        e_x, e_p, u = rng.standard_normal((3, N))
        row: dict = {"N": N, "n": N_STATES}

        riccati, row["riccati_build_s"] = timed(lambda: RiccatiSolver(model, w))
        g_r, row["riccati_step_s"] = timed(lambda: riccati.step(e_x, e_p, u))
        del riccati

        skip = None
        if N in RICCATI_ONLY:
            skip = "Riccati only at this N"
        elif N > args.max_lifted:
            skip = f"N > --max-lifted {args.max_lifted}"
        elif lifted_memory_problem(N):    # the same refusal as ilc validate's
            skip = lifted_memory_problem(N)
        if skip is None:
            M, t_m = timed(lambda: lifted_matrices(model))
            lifted, t_h = timed(lambda: LiftedSolver(M["x"], M["p"], w))
            g_l, row["lifted_step_s"] = timed(lambda: lifted.step(e_x, e_p, u))
            row["lifted_matrices_s"] = t_m
            row["lifted_factor_s"] = t_h
            row["lifted_build_s"] = t_m + t_h
            row["cond_H"] = lifted.condition_number
            row["rel_diff"] = float(np.linalg.norm(g_l - g_r) / np.linalg.norm(g_l))
            row["ratio_lifted_over_riccati"] = (
                (row["lifted_build_s"] + row["lifted_step_s"])
                / (row["riccati_build_s"] + row["riccati_step_s"]))
            del M, lifted
        else:
            row["lifted_skipped"] = skip
        rows.append(row)
        print_row(row, header=len(rows) == 1)

    out = ROOT / "bench" / "results" / "update.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "what": "ILC update: lifted (build + one step) vs Riccati (build + one step), seconds",
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "cpus": os.cpu_count(), "platform": platform.platform()},
        "rows": rows,
    }, indent=2) + "\n")
    print(f"\nwrote {out.relative_to(ROOT)}")
    return 0


def print_row(r: dict, header: bool) -> None:
    if header:
        print(f"{'N':>7} {'lifted build':>13} {'lifted step':>12} {'riccati build':>14} "
              f"{'riccati step':>13} {'lifted/riccati':>15} {'cond(H)':>9} {'rel diff':>9}")
    if "lifted_skipped" in r:
        lifted = f"{'skipped':>13} {'':>12}"
        tail = f"{'':>15} {'':>9} {'':>9}  ({r['lifted_skipped']})"
    else:
        lifted = f"{r['lifted_build_s']:13.3f} {r['lifted_step_s']:12.4f}"
        tail = (f"{r['ratio_lifted_over_riccati']:15.2f} {r['cond_H']:9.2e} {r['rel_diff']:9.1e}")
    print(f"{r['N']:>7} {lifted} {r['riccati_build_s']:14.3f} {r['riccati_step_s']:13.3f} {tail}",
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
