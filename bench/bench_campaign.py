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
* where the full run's time goes: its cycles, the store, figures and report,
  and ``imports_s``: the imports ``ilc run`` does before its first trial (the
  modules it has loaded when it calls it, imported again in a fresh
  interpreter; ``imports_modules`` counts them).

Every figure is the median of ``--repeat`` runs.  Writes bench/results/campaign.json.
Run: ``.venv/bin/python bench/bench_campaign.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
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
    from ilc.linear.linearise import linearise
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
    t_import, n_modules = first_cycle_imports(repeat, tmp)
    ratios = [w / k for w, k in zip(walls, work)]
    return {"campaign_paper_s": float(np.median(walls)), "campaign_paper_s_all": walls,
            "campaign_paper_over_work": float(np.median(ratios)), "campaign_paper_over_work_all": ratios,
            "cycles_work_s": float(np.median(work)), "report_and_figures_s": t_report,
            "imports_s": t_import, "imports_modules": n_modules, "run_dir_bytes": int(np.median(stores))}


# ``ilc run`` up to the call of its first trial, in this interpreter: the modules loaded by then are written to
# the file $ILC_BENCH_MODULES, and the process ends there (a profile hook on calls, in the main thread only)
_UNTIL_FIRST_TRIAL = r"""
import json, os, runpy, sys
def hook(frame, event, arg):
    if event == "call" and frame.f_code.co_name == "run_trial" \
            and frame.f_code.co_filename.endswith(os.path.join("ilc", "loop", "trial.py")):
        sys.setprofile(None)
        with open(os.environ["ILC_BENCH_MODULES"], "w") as f:
            json.dump(list(sys.modules), f)
        os._exit(0)
sys.setprofile(hook)
sys.argv = ["ilc", *sys.argv[1:]]
runpy.run_module("ilc.cli", run_name="__main__")
"""

# the same modules imported, in the order they were, in a fresh interpreter: the seconds it takes
_IMPORT_THEM = r"""
import importlib, json, sys, time
names = json.load(open(sys.argv[1]))
t0 = time.perf_counter()
for name in names:
    if name not in sys.modules and name not in ("__main__", "__mp_main__"):
        try:
            importlib.import_module(name)
        except Exception:
            pass
print(time.perf_counter() - t0)
"""


def first_cycle_imports(repeat: int, tmp: Path) -> tuple[float, int]:
    """``imports_s``: the imports ``ilc run campaigns/paper.yaml`` does before its first trial, timed in
    a fresh interpreter (median of ``repeat``), and how many modules they are."""
    listing = tmp / "first_cycle_modules.json"
    subprocess.run([sys.executable, "-c", _UNTIL_FIRST_TRIAL, "run", str(PAPER), "--out", str(tmp / "imports"),
                    "--quiet"], cwd=ROOT, check=True, capture_output=True,
                   env={**os.environ, "ILC_BENCH_MODULES": str(listing)})
    times = [float(subprocess.run([sys.executable, "-c", _IMPORT_THEM, str(listing)], cwd=ROOT, check=True,
                                  capture_output=True, text=True).stdout) for _ in range(repeat)]
    return float(np.median(times)), len(json.loads(listing.read_text()))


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
          f"{out['imports_s']:.2f} s before the first cycle ({out['imports_modules']} modules); "
          f"{out['run_dir_bytes'] / 1e6:.1f} MB on disk")
    print(f"lean: {out['campaign_paper_lean_s']:.2f} s = {out['campaign_paper_lean_over_work']:.3f} x its "
          f"trials + linearisations + updates (target <= 1.2); {out['lean_run_dir_bytes'] / 1e3:.0f} kB on disk")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "campaign.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
