"""The paper's campaign as a user runs it, full and lean, against its own trials and updates.

* ``trial_realtime_ratio``: one paper trial (N = 4000, compiled kernel) / the 4 s cycle;
* ``linearise_per_trial``: one fast linearisation / one trial;
* ``campaign_paper_s``: ``ilc run campaigns/paper.yaml`` (100 cycles) in a fresh
  process, from the command to the report written: imports, FMU check,
  validation, the cycles, the store, figures and report (target <= 6 s);
  ``campaign_paper_over_work`` divides it by the sum of that run's cycles' wall
  times (``wall_s``: trial + linearisation + update; each cycle is stored while
  the next one runs, outside it; target <= 1.5);
* ``campaign_paper_lean_s``: the same campaign in this process with the lean
  store (``trajectories: none, figures: false, fsync: false``), from loading
  the campaign to the result; ``campaign_paper_lean_over_work`` divides it by
  the sum of its cycles' wall times (each is trial + linearisation + update:
  the work that cannot be left out; target <= 1.2);
* where the full run's time goes: its cycles, the store, figures and report.

Every figure is the median of ``--repeat`` runs.  Writes bench/results/campaign.json.
Run: ``.venv/bin/python bench/bench_campaign.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import RESULTS, ROOT, median_time  # noqa: E402

PAPER = ROOT / "campaigns" / "paper.yaml"


def _dir_bytes(d: Path) -> int:
    return sum(f.stat().st_size for f in Path(d).rglob("*") if f.is_file())


def engine(repeat: int) -> dict:
    from ilc.campaign import load_campaign
    from ilc.loop.controller import SwitchedController
    from ilc.learning.linearise import linearise
    from ilc.loop.reference import references
    from ilc.plant.factory import open_plant
    from ilc.loop.trial import run_trial

    c = load_campaign(PAPER)
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                             c.controller.u_min, c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        params = c.plant.parameters
        run = lambda: run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), params)  # noqa: E731
        run()  # warm: first-call costs are not the steady state
        t_trial, trials, trial = median_time(run, max(repeat, 5))
        t_lin, lins, _ = median_time(lambda: linearise(plant, ctl, trial, parameters=params), repeat)
    cycle = ref.N * ref.T_a
    return {"trial_s": t_trial, "trial_s_all": trials, "linearise_s": t_lin, "linearise_s_all": lins,
            "trial_realtime_ratio": t_trial / cycle, "linearise_per_trial": t_lin / t_trial,
            "N": ref.N, "cycle_s": cycle}


def full_run(repeat: int, tmp: Path) -> dict:
    """``ilc run campaigns/paper.yaml`` in a fresh interpreter, as a user types it."""
    env_py = sys.executable
    walls, work, stores = [], [], []
    for i in range(repeat):
        out = tmp / f"full{i}"
        t0 = time.perf_counter()
        subprocess.run([env_py, "-m", "ilc.cli", "run", str(PAPER), "--out", str(out), "--quiet"],
                       cwd=ROOT, check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
        import pandas as pd
        work.append(float(pd.read_csv(out / "summary.csv")["wall_s"].sum()))
        stores.append(_dir_bytes(out))
    # where the rest goes: figures and report of the last run, redrawn in this process
    from ilc.report.pages import write_report
    from ilc.runs.store import RunStore

    store = RunStore.open(tmp / f"full{repeat - 1}")
    write_report(store)  # warm the imports
    t_report, reports, _ = median_time(lambda: write_report(store), repeat)
    t_import = median_time(lambda: subprocess.run([env_py, "-c", "import ilc.runs.runner, ilc.report.pages, ilc.report.figures"],
                                                  cwd=ROOT, check=True), repeat)[0]
    ratios = [w / k for w, k in zip(walls, work)]
    return {"campaign_paper_s": float(np.median(walls)), "campaign_paper_s_all": walls,
            "campaign_paper_over_work": float(np.median(ratios)), "campaign_paper_over_work_all": ratios,
            "cycles_work_s": float(np.median(work)), "report_and_figures_s": t_report,
            "imports_s": t_import, "run_dir_bytes": int(np.median(stores))}


def lean_run(repeat: int, tmp: Path) -> dict:
    from ilc.campaign import load_campaign
    from ilc.runs.runner import run_campaign
    from ilc.runs.store import RunStore, StoreOptions

    walls, work, sizes = [], [], []
    for i in range(repeat):
        out = tmp / f"lean{i}"
        t0 = time.perf_counter()
        c = load_campaign(PAPER)
        store = RunStore.create(tmp, c.name, c.model_dump(mode="json"), {}, run_dir=out,
                                options=StoreOptions(trajectories="none", figures=False, fsync=False))
        res = run_campaign(c, store)
        walls.append(time.perf_counter() - t0)
        work.append(float(res.summary["wall_s"].sum()))
        sizes.append(_dir_bytes(out))
    ratios = [w / k for w, k in zip(walls, work)]
    return {"campaign_paper_lean_s": float(np.median(walls)), "campaign_paper_lean_s_all": walls,
            "lean_cycles_work_s": float(np.median(work)),
            "campaign_paper_lean_over_work": float(np.median(ratios)), "lean_run_dir_bytes": int(np.median(sizes))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="ilc-bench-campaign-"))
    try:
        out = {**engine(args.repeat), **full_run(args.repeat, tmp), **lean_run(args.repeat, tmp)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"trial {out['trial_s']:.4f} s = {out['trial_realtime_ratio']:.4f} x real time; "
          f"linearisation = {out['linearise_per_trial']:.1f} trials")
    print(f"paper.yaml as a user runs it: {out['campaign_paper_s']:.2f} s (target <= 6 s) = "
          f"{out['campaign_paper_over_work']:.3f} x its cycles (target <= 1.5): cycles "
          f"{out['cycles_work_s']:.2f} s, figures + report {out['report_and_figures_s']:.2f} s, imports "
          f"{out['imports_s']:.2f} s; {out['run_dir_bytes'] / 1e6:.1f} MB on disk")
    print(f"lean: {out['campaign_paper_lean_s']:.2f} s = {out['campaign_paper_lean_over_work']:.3f} x its "
          f"trials + linearisations + updates (target <= 1.2); {out['lean_run_dir_bytes'] / 1e3:.0f} kB on disk")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "campaign.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
