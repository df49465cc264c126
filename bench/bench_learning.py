"""Learning in a handful of cycles (issue 10): the constrained QP's speed, and J per cycle.

Two parts, each writing its half of ``bench/results/learning.json``:

``qp``
    One update on the injection unit's real linearisation (paper campaign,
    along its first cycle) at N = 4000 (T_a = 1 ms) and N = 16 000 (T_a =
    0.25 ms): the Riccati solver (baseline, build + step), the sparse QP
    without constraints (its answer against Riccati's), and the QP with
    the input limits, a rate limit of 50 1/min/ms and a 99 bar ceiling.

``campaigns``
    J = J_ex + J_ep (J_ep carries q_p, eq. 19) per cycle for the paper's
    eta = 0.15, ``eta: auto`` and ``eta: auto`` with ``p_max`` 3 bar above
    the packing level (99 bar), on ``paper.yaml`` and ``machine.yaml``:
    the first cycle within 0.1 mm and 1 bar, whether J never rose by more
    than 1 % before reaching its floor, the floor (median of the last
    cycles), and the largest true pressure after the first learned update.

Usage::

    .venv/bin/python bench/bench_learning.py [qp] [campaigns] [--figure docs/learning_J.png]

Several minutes on the 2-core machine for ``campaigns`` (the constrained
runs solve three QPs per cycle); ``qp`` about half a minute.  Timings live
here, never in tests.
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

from ilc.api import run  # noqa: E402
from ilc.campaign import load_campaign  # noqa: E402
from ilc.learning.constrained import ConstrainedSolver, Limits  # noqa: E402
from ilc.loop.controller import SwitchedController  # noqa: E402
from ilc.learning.linearise import linearise  # noqa: E402
from ilc.learning.metrics import errors_eng, first_within_tolerance  # noqa: E402
from ilc.loop.reference import references  # noqa: E402
from ilc.plant.factory import open_plant  # noqa: E402
from ilc.loop.trial import run_trial  # noqa: E402
from ilc.learning.update import RiccatiSolver, Weights  # noqa: E402

OUT = ROOT / "bench" / "results" / "learning.json"
CAMPAIGNS = ROOT / "campaigns"
P_MAX = "99 bar"          # 3 bar above the packing level of 96 bar
RUNS = {   # name: (campaign, overrides, cycles)
    "paper, eta 0.15": ("paper.yaml", {}, 50),
    "paper, eta auto": ("paper.yaml", {"ilc": {"eta": "auto", "relinearise": 1}}, 8),
    "paper, eta auto, p_max 99 bar": ("paper.yaml", {"ilc": {"eta": "auto", "relinearise": 1,
                                                             "constraints": {"p_max": P_MAX}}}, 8),
    "machine, eta 0.15": ("machine.yaml", {}, 80),
    "machine, eta auto": ("machine.yaml", {"ilc": {"eta": "auto", "relinearise": 1}}, 25),
    "machine, eta auto, p_max 99 bar": ("machine.yaml", {"ilc": {"eta": "auto", "relinearise": 1,
                                                                 "constraints": {"p_max": P_MAX}}}, 25),
}


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def bench_qp() -> list[dict]:
    rows = []
    for N, T_a in ((4000, "1 ms"), (16000, "0.25 ms")):
        c = load_campaign(CAMPAIGNS / "paper.yaml", overrides={"trajectories": {"T_a": T_a}})
        ref = references(c)
        ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                                 c.controller.u_max)
        with open_plant(c.plant, ref.T_a) as plant:
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), c.plant.parameters)
            lin, t_lin = timed(lambda: linearise(plant, ctl, trial, parameters=c.plant.parameters))
        eng = lin.scaled(60.0, {"x": 1e3, "p": 1e-5})
        w = Weights.phased(1.0, 0.1, 1e-6, 1.0, ref.N, trial.k_switch, 0.02 / ref.T_a)
        e_x, e_p = errors_eng(trial)
        u, p = trial.u_ff * 60, trial.p[1:] * 1e-5
        ric, t_rb = timed(lambda: RiccatiSolver(eng, w))
        g_r, t_rs = timed(lambda: ric.step(e_x, e_p, u))
        qp, t_qb = timed(lambda: ConstrainedSolver(eng, w))
        free, t_qf = timed(lambda: qp.step(e_x, e_p, u))
        lim = Limits(u_min=-2496.0, u_max=2496.0, du_max=50.0 * ref.T_a * 1e3, p_max=99.0)
        cons, t_qc = timed(lambda: qp.step(e_x, e_p, u, lim, p=p))
        row = {"N": ref.N, "n": eng.n, "linearise_s": t_lin, "riccati_build_s": t_rb, "riccati_step_s": t_rs,
               "qp_build_s": t_qb, "qp_unconstrained_step_s": t_qf,
               "qp_unconstrained_rel_diff": float(np.abs(free.g - g_r).max() / np.abs(g_r).max()),
               "qp_constrained_step_s": t_qc, "qp_constrained_iterations": cons.iterations,
               "qp_constrained_active": cons.active,
               "qp_constrained_peak_bar": float((p + cons.dz_p).max()),
               "unconstrained_peak_bar": float((p + free.dz_p).max()),
               "ratio_qp_constrained_over_riccati": (t_qb + t_qc) / (t_rb + t_rs)}
        rows.append(row)
        print(f"N = {row['N']:6d}: Riccati {t_rb + t_rs:.3f} s; QP unconstrained {t_qb + t_qf:.3f} s "
              f"(vs Riccati {row['qp_unconstrained_rel_diff']:.1e}); QP with limits {t_qb + t_qc:.3f} s "
              f"({cons.iterations} iterations, active {cons.active}, predicted peak "
              f"{row['qp_constrained_peak_bar']:.2f} bar, unconstrained {row['unconstrained_peak_bar']:.1f})",
              flush=True)
    return rows


def _monotone_until_floor(J: np.ndarray, floor: float) -> tuple[bool, int]:
    """J never rose by more than 1 % before first reaching 1.2 x its floor; and that cycle (1-based)."""
    reach = int(np.argmax(J <= 1.2 * floor)) if np.any(J <= 1.2 * floor) else len(J) - 1
    ok = all(b <= a * 1.01 for a, b in zip(J[:reach], J[1:reach + 1]))
    return ok, reach + 1


def bench_campaigns() -> dict:
    out = {}
    for name, (file, ov, cycles) in RUNS.items():
        res, t = timed(lambda: run(CAMPAIGNS / file, overrides=ov, cycles=cycles))
        df = res.summary
        J = (df.J_ex + df.J_ep).to_numpy(dtype=float)
        tail = 20 if cycles >= 50 else min(10, len(J) // 2)
        floor = float(np.median(J[-tail:]))
        mono, reach = _monotone_until_floor(J, floor)
        peaks = []
        for j in range(1, len(df) + 1):
            tr = res.trial(j)
            peaks.append(float(np.max(tr.extras.get("p_true", tr.p))) / 1e5)
        row = {"campaign": file, "overrides": ov, "cycles": len(df), "stopped": res.stopped,
               "J": J.tolist(), "eta": df["eta"].tolist(), "e_x_max": df.e_x_max.tolist(),
               "e_p_max": df.e_p_max.tolist(), "peak_p_bar": peaks,
               "first_within_tolerance": first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0),
               "floor": floor, "floor_over_cycles": f"last {tail}",
               "monotone_until_floor": mono, "floor_reached_cycle": reach,
               "max_peak_after_first_update_bar": max(peaks[1:]), "wall_s": t}
        out[name] = row
        print(f"{name:34s} first within 0.1 mm / 1 bar: {row['first_within_tolerance']}; floor {floor:.4g} "
              f"({row['floor_over_cycles']}) reached at cycle {reach}, monotone before: {mono}; "
              f"largest p after cycle 1: {row['max_peak_after_first_update_bar']:.2f} bar; {t:.0f} s", flush=True)
    return out


def figure(data: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, which in zip(axes, ("paper", "machine")):
        for name, row in data.items():
            if not name.startswith(which):
                continue
            J = np.asarray(row["J"])
            ax.semilogy(np.arange(1, len(J) + 1), J, marker="o" if len(J) < 30 else None, ms=3,
                        label=name.split(", ", 1)[1])
        ax.set_title(f"{which}.yaml")
        ax.set_xlabel("cycle j")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("J = J_ex + J_ep (eq. 19, q_p in J_ep)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path.relative_to(ROOT)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("parts", nargs="*", default=["qp"], choices=["qp", "campaigns"])
    ap.add_argument("--figure", type=Path, help="draw J per cycle from the stored campaign results")
    args = ap.parse_args(argv)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data["machine"] = {"python": platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
                       "platform": platform.platform()}
    if "qp" in args.parts:
        data["qp"] = bench_qp()
    if "campaigns" in args.parts:
        data["campaigns"] = bench_campaigns()
    for row in data.get("qp", []):   # the headline figures bench/run.py merges
        data[f"qp_constrained_update_s_N{row['N']}"] = row["qp_build_s"] + row["qp_constrained_step_s"]
    if "campaigns" in data:
        data["paper_eta_auto_cycles_to_tolerance"] = data["campaigns"]["paper, eta auto"]["first_within_tolerance"]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")
    if args.figure:
        figure(data["campaigns"], args.figure if args.figure.is_absolute() else ROOT / args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
