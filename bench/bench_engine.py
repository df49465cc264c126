"""Speed of the ILC engine on the injection-unit FMU, as ratios against baselines run here.

Machines here are shared and noisy, so every figure is a ratio against a
baseline measured in the same process, best of ``--repeat`` runs:

* one trial (N = 4000 samples, 4 s of cycle): wall time / cycle duration,
  for the compiled kernel and the Python reference path, and their ratio;
* linearisation (fast method) as a multiple of one trial (aim: at most the
  number of states + 2), compiled and Python;
* the fast method against the reference method (one whole trial per column)
  at N = 500, and that speed-up extrapolated to N = 4000 (the reference costs
  N^2/2 samples, the fast one about (n + 1) N).

Writes bench/results/engine.json.  Run: ``.venv/bin/python bench/bench_engine.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ilc.campaign import load_campaign
from ilc.loop.controller import SwitchedController
from ilc.linear.linearise import lifted_reference, linearise
from ilc.loop.reference import references
from ilc.plant.factory import open_plant
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.protocol import Integrator
from ilc.plant.description import VarSpec
from ilc.loop.trial import run_trial

ROOT = Path(__file__).resolve().parents[1]


def best(f, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def plant_for(c, T_a, compiled):
    s = c.plant
    roles = {r: VarSpec(getattr(s.roles, r).name, getattr(s.roles, r).scale) for r in ("u", "x", "p")}
    record = {v.name: VarSpec(v.name, v.scale) for v in s.record}
    return ModelExchangePlant(s.fmu, roles, T_a, record=record,
                 integrator=Integrator(s.integrator.method, s.integrator.substeps), compiled=compiled)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    c = load_campaign(ROOT / "campaigns" / "paper.yaml")
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                             c.controller.u_min, c.controller.u_max)
    out: dict = {"N": ref.N, "cycle_s": ref.N * ref.T_a}
    params = c.plant.parameters
    for label, compiled in (("compiled", None), ("python", False)):
        with plant_for(c, ref.T_a, compiled) as plant:
            rep = args.repeat if compiled is None else 1
            t_trial, trial = best(lambda: run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p,
                                                    np.zeros(ref.N), params), rep)
            t_lin, _ = best(lambda: linearise(plant, ctl, trial, parameters=params), rep)
            out[label] = {"trial_s": t_trial, "trial_over_cycle": t_trial / out["cycle_s"],
                          "linearise_s": t_lin, "linearise_over_trial": t_lin / t_trial,
                          "states": plant.n_states}
    # isolation: the same trial and linearisation through the worker process (plant.isolate: true)
    from ilc.plant.isolated import IsolatedPlant

    s = c.plant
    roles = {r: VarSpec(getattr(s.roles, r).name, getattr(s.roles, r).scale) for r in ("u", "x", "p")}
    record = {v.name: VarSpec(v.name, v.scale) for v in s.record}
    with IsolatedPlant(s.fmu, roles, ref.T_a, record=record,
                       integrator=Integrator(s.integrator.method, s.integrator.substeps)) as iso:
        t_iso, trial_iso = best(lambda: run_trial(iso, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), params),
                                args.repeat)
        t_iso_lin, _ = best(lambda: linearise(iso, ctl, trial_iso, parameters=params), args.repeat)
    out["isolated"] = {"trial_s": t_iso, "linearise_s": t_iso_lin,
                       "trial_over_in_process": t_iso / out["compiled"]["trial_s"],
                       "linearise_over_in_process": t_iso_lin / out["compiled"]["linearise_s"]}
    out["python_over_compiled_trial"] = out["python"]["trial_s"] / out["compiled"]["trial_s"]
    out["python_over_compiled_linearise"] = out["python"]["linearise_s"] / out["compiled"]["linearise_s"]

    # fast vs reference at N = 500 (the start of the injection phase)
    short = load_campaign(ROOT / "campaigns" / "paper.yaml", overrides={
        "trajectories": {"duration": "0.5 s", "p": {"start": "77 bar", "steps": []}}})
    sref = references(short)
    with open_plant(short.plant, sref.T_a) as plant:
        trial = run_trial(plant, ctl, sref.t, sref.w_x, sref.w_p, np.zeros(sref.N), params)
        t_fast, _ = best(lambda: linearise(plant, ctl, trial, parameters=params), args.repeat)
        t_ref, _ = best(lambda: lifted_reference(plant, ctl, trial, parameters=params), 1)
    speedup = t_ref / t_fast
    out["reference_N500"] = {"fast_s": t_fast, "reference_s": t_ref, "speedup": speedup,
                             "speedup_extrapolated_N4000": speedup * ref.N / sref.N}

    n = out["compiled"]["states"]
    print(f"injection unit, N = {ref.N} samples ({out['cycle_s']:.0f} s cycle), {n} states\n")
    print(f"{'':24s}{'compiled':>12s}{'python':>12s}")
    for key, fmt in (("trial_s", "{:12.4f}"), ("trial_over_cycle", "{:12.4f}"),
                     ("linearise_s", "{:12.3f}"), ("linearise_over_trial", "{:12.1f}")):
        print(f"{key:24s}" + fmt.format(out["compiled"][key]) + fmt.format(out["python"][key]))
    print(f"\ncompiled kernel speed-up: trial x{out['python_over_compiled_trial']:.0f}, "
          f"linearisation x{out['python_over_compiled_linearise']:.1f}")
    print(f"linearisation / trial (compiled): {out['compiled']['linearise_over_trial']:.1f} "
          f"(aim <= states + 2 = {n + 2}; the Python path {out['python']['linearise_over_trial']:.1f})")
    iso = out["isolated"]
    print(f"isolated (worker process): trial x{iso['trial_over_in_process']:.2f}, "
          f"linearisation x{iso['linearise_over_in_process']:.2f} of in-process")
    r = out["reference_N500"]
    print(f"fast vs reference at N = 500: {r['fast_s']:.3f} s vs {r['reference_s']:.2f} s, x{r['speedup']:.0f}; "
          f"extrapolated to N = 4000: x{r['speedup_extrapolated_N4000']:.0f}")
    res = ROOT / "bench" / "results"
    res.mkdir(parents=True, exist_ok=True)
    (res / "engine.json").write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
