"""Time the figures of a report: as ilc.report.figures draws them now, against the way they were drawn.

A synthetic run of the paper's size (N = 4000 samples, 100 cycles, the
recorded extras) is written once.  Both ways draw the same four figures of
the same cycles and encode them as PNG, in this process, alternately:

* **before**: each figure read the run directory itself (the summary and
  its cycles: 12 parquet reads for the four figures) and was laid out by
  matplotlib's constrained layout;
* **now**: :func:`ilc.report.figures.run_data` reads the summary and each drawn cycle
  once (4 reads), and the figures have fixed margins.

CPU time (``time.process_time``), best of ``--repeat``; the ratio is what
counts on a shared machine.  Usage::

    .venv/bin/python bench/bench_report.py [--repeat 3]

Writes bench/results/report.json.  Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ilc.report import figures as plots  # noqa: E402
from ilc.runs.store import RunStore  # noqa: E402
from ilc.loop.trial import OK, TrialResult  # noqa: E402
from ilc.units import BAR, MM, RPM  # noqa: E402

N, CYCLES, T_A = 4000, 100, 1e-3


def synthetic_trial(j: int) -> TrialResult:
    """A ramp and a staircase tracked with errors shrinking by 0.8 per cycle."""
    t = np.arange(N + 1) * T_A
    a = 0.8 ** (j - 1)
    w_x = 55 * MM * t
    w_p = np.where(t < 1.5, 77 * BAR, np.where(t < 2.4, 96 * BAR, 80 * BAR))
    x = w_x - a * 2 * MM * np.sin(2 * np.pi * t / 0.5)
    p = w_p - a * 5 * BAR * np.cos(3 * t)
    u = np.full(N, 900 * RPM) * (1 - a)
    extras = {name: p * k for name, k in (("n", 1e-4), ("p_melt", 2.0), ("p_cav", 0.5), ("V_fill", 1e-9))}
    return TrialResult(t=t, w_x=w_x, w_p=w_p, x=x, p=p, u_ff=u, u_r=0.1 * u, u=1.1 * u,
                       k_switch=1450, extras=extras, status=OK, message="", k_end=N)


def write_run(root: Path) -> RunStore:
    store = RunStore.create(root, "bench", {"name": "bench", "switch": {"sp": 77 * BAR}}, {"fmu_sha256": {}})
    for j in range(1, CYCLES + 1):
        trial = synthetic_trial(j)
        row = {"cycle": j, "J_ex": 100 * 0.64 ** j, "J_ep": 10 * 0.64 ** j, "e_x_max": 2 * 0.8 ** j,
               "e_p_max": 5 * 0.8 ** j, "k_switch": 1450, "t_switch": 1.45, "k_cost": 1440,
               "learned": True, "linearised": j == 1, "wall_s": 0.05, "status": "ok"}
        store.write_cycle(j, trial, row, trial.u_ff if j < CYCLES else None)
    return store


def png(fig) -> int:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plots.DPI)
    return len(buf.getvalue())


def before(store: RunStore) -> int:
    """Each figure from the run directory (each reads the summary and its own cycles), as they were drawn.

    The constrained layout they once had is not forced any more: the figures' colour bars sit in a
    grid row of zero height, which constrained layout cannot lay out (a ZeroDivisionError)."""
    return sum(png(draw(store)) for draw in plots.FIGURES.values())


def now(store: RunStore) -> int:
    data = plots.run_data(store)             # the summary and each drawn cycle, once
    return sum(png(draw(data)) for draw in plots.FIGURES.values())


def cpu(f, *args) -> float:
    t0 = time.process_time()
    f(*args)
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        store = write_run(Path(tmp))
        now(store)                           # fonts and caches warm for both
        t = {"before": [], "now": []}
        for _ in range(args.repeat):
            t["before"].append(cpu(before, store))
            t["now"].append(cpu(now, store))
    best = {k: min(v) for k, v in t.items()}
    ratio = best["before"] / best["now"]
    print(f"four figures of a {CYCLES}-cycle run, N = {N}: before {best['before']:.3f} s CPU, "
          f"now {best['now']:.3f} s CPU: {ratio:.2f}x")
    out = ROOT / "bench" / "results" / "report.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"N": N, "cycles": CYCLES, "cpu_s": t, "ratio": ratio,
                               "machine": platform.platform()}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
