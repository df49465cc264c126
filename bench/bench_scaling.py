"""How trial, linearisation and update grow with N and with the number of states; where each stops on 24 GB.

With N (the injection unit, 6 states): the paper's 4 s cycle sampled at
``T_a = 4 s / N`` for N = 1000 ... 100 000, the RK4 step kept at most
0.25 ms (the paper's 1 ms / 4 substeps); for each N the median of
``--repeat`` runs of one trial, one fast linearisation, and the Riccati
update (build + one step) on that linearisation, with the peak memory each
allocates (tracemalloc: numpy's arrays are traced).

With the states: ``bench/models/Chain50.mo`` (50 first-order lags in
series, exported by :mod:`ilc.export`) against the injection unit, both at
N = 4000.

Where each method stops being usable (memory <= 24 GB, and a linearisation +
update <= 60 s, one learning step between cycles of a real machine):

* the lifted update (eqs. 13-14) holds 3 N^2 doubles (two lifted matrices and H);
* the reference linearisation runs N trials of N/2 samples on average;
* the fast linearisation and the Riccati update are O(N n^2) in memory and
  time: their limit is extrapolated linearly from the largest measured N.

Writes bench/results/scaling.json.  Run: ``.venv/bin/python bench/bench_scaling.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import RESULTS, ROOT, median_time  # noqa: E402

PAPER = ROOT / "campaigns" / "paper.yaml"
CHAIN_MO = ROOT / "bench" / "models" / "Chain50.mo"
CHAIN_FMU = ROOT / "fmus" / "Chain50.fmu"
SIZES = (1000, 4000, 16000, 100_000)
MEMORY = 24e9
STEP_LIMIT_S = 60.0


def peak(f):
    """``(result, peak bytes allocated while f runs)``."""
    tracemalloc.start()
    try:
        out = f()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def measure(plant, ctl, t, w_x, w_p, params, k_cost: int, repeat: int) -> dict:
    from ilc.linear.linearise import linearise
    from ilc.units import TO_ENG
    from ilc.update.norm_optimal import RiccatiSolver, Weights

    N = len(t) - 1
    run = lambda: run_trial_(plant, ctl, t, w_x, w_p, params)  # noqa: E731
    run()
    t_trial, _, trial = median_time(run, repeat)
    lin_rep = repeat if N <= 16000 else 1
    t_lin, _, lin = median_time(lambda: linearise(plant, ctl, trial, parameters=params), lin_rep)
    _, lin_bytes = peak(lambda: linearise(plant, ctl, trial, parameters=params)) if N <= 16000 else (None, None)
    eng = lin.scaled(TO_ENG["u"], {"x": TO_ENG["x"], "p": TO_ENG["p"]})
    w = Weights.phased(1.0, 0.1, 1e-6, N, k_cost, 20)
    e = np.zeros(N)

    def update():
        s = RiccatiSolver(eng, w)
        return s.update(e, e, e)
    t_upd, _, _ = median_time(update, repeat)
    _, upd_bytes = peak(update)
    return {"N": N, "states": int(lin.A.shape[1]), "trial_s": t_trial, "linearise_s": t_lin,
            "linearise_per_trial": t_lin / t_trial, "riccati_update_s": t_upd,
            "linearise_peak_bytes": lin_bytes, "riccati_peak_bytes": upd_bytes,
            "model_bytes": int(lin.A.nbytes + lin.B.nbytes + lin.C.nbytes)}


def run_trial_(plant, ctl, t, w_x, w_p, params):
    from ilc.loop.trial import run_trial
    return run_trial(plant, ctl, t, w_x, w_p, np.zeros(len(t) - 1), params)


def with_n(repeat: int) -> list[dict]:
    from ilc.campaign import load_campaign
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references
    from ilc.plant.factory import open_plant

    rows = []
    for N in SIZES:
        T_a = 4.0 / N
        substeps = max(1, math.ceil(T_a / 0.25e-3 - 1e-9))
        c = load_campaign(PAPER, overrides={"trajectories": {"T_a": f"{T_a!r} s"},
                                            "plant": {"integrator": {"substeps": substeps}}})
        ref = references(c)
        ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                                 c.controller.u_min, c.controller.u_max)
        with open_plant(c.plant, ref.T_a) as plant:
            row = measure(plant, ctl, ref.t, ref.w_x, ref.w_p, c.plant.parameters, int(0.345 * N), repeat)
        row["substeps"] = substeps
        rows.append(row)
        print(f"N = {N:6d}: trial {row['trial_s']:.3f} s, linearise {row['linearise_s']:.3f} s "
              f"({row['linearise_per_trial']:.1f} trials), Riccati {row['riccati_update_s']:.3f} s, "
              f"model {row['model_bytes'] / 1e6:.1f} MB", flush=True)
    return rows


def with_states(repeat: int) -> dict:
    from ilc.loop.controller import SwitchedController
    from ilc.export import build_fmu
    from ilc.plant.model_exchange import ModelExchangePlant
    from ilc.plant.protocol import Integrator
    from ilc.plant.description import VarSpec
    from ilc.units import BAR, MM, RPM

    fmu = build_fmu(CHAIN_MO, "Chain50", CHAIN_FMU)
    N, T_a = 4000, 1e-3
    t = np.arange(N + 1) * T_a
    w_x = 1e-3 * np.minimum(t, 1.0)           # a 1 mm step, smoothed over 1 s
    w_p = np.zeros(N + 1)
    # the switching point is never reached: position control throughout (the timing does not care)
    ctl = SwitchedController(90 * RPM / MM, 10 * RPM / BAR, 1e12, -2496 * RPM, 2496 * RPM)
    roles = {r: VarSpec(r, 1.0) for r in ("u", "x", "p")}
    with ModelExchangePlant(fmu, roles, T_a, integrator=Integrator("rk4", 4)) as plant:
        row = measure(plant, ctl, t, w_x, w_p, {}, N // 2, repeat)
    print(f"50 states, N = {N}: trial {row['trial_s']:.3f} s, linearise {row['linearise_s']:.3f} s "
          f"({row['linearise_per_trial']:.1f} trials), Riccati {row['riccati_update_s']:.3f} s", flush=True)
    return row


def limits(rows: list[dict], chain: dict) -> dict:
    """The largest N each method handles within 24 GB and 60 s per learning step."""
    big = rows[-1]
    out = {}
    n_lifted_mem = int(math.sqrt(0.8 * MEMORY / (3 * 8)))
    out["lifted"] = {"max_N_memory": n_lifted_mem,
                     "why": "3 N^2 doubles (two lifted matrices and H) in 80 % of 24 GB"}
    upd = RESULTS / "update.json"   # bench_update.py: the lifted build, O(N^3)
    if upd.is_file():
        timed = [r for r in json.loads(upd.read_text())["rows"] if "lifted_build_s" in r]
        if timed:
            r = max(timed, key=lambda r: r["N"])
            t = r["lifted_build_s"] + r["lifted_step_s"]
            out["lifted"]["max_N_time"] = int(r["N"] * (STEP_LIMIT_S / t) ** (1 / 3))
            out["lifted"]["why"] += f"; build + step O(N^3), {t:.2f} s at N = {r['N']} (bench_update.py)"
    # reference linearisation: N trials of N/2 samples: N/2 * t_trial(N), t_trial ~ N
    per_sample = big["trial_s"] / big["N"]
    n_ref = int(math.sqrt(2 * STEP_LIMIT_S / per_sample))
    out["reference_linearisation"] = {"max_N_time": n_ref,
                                      "why": f"N^2/2 samples at {per_sample * 1e6:.2f} us per sample "
                                             f"<= {STEP_LIMIT_S:g} s"}
    for name, rowset in ((f"injection_unit_{rows[-1]['states']}_states", rows), ("chain_50_states", [chain])):
        r = rowset[-1]
        per_n_time = (r["linearise_s"] + r["riccati_update_s"]) / r["N"]
        mem = max(v for v in (r["linearise_peak_bytes"], r["riccati_peak_bytes"], r["model_bytes"]) if v)
        per_n_mem = mem / r["N"]
        out[f"fast_linearisation_and_riccati_{name}"] = {
            "max_N_time": int(STEP_LIMIT_S / per_n_time), "max_N_memory": int(0.8 * MEMORY / per_n_mem),
            "why": f"O(N n^2), extrapolated from N = {r['N']}: {per_n_time * 1e6:.1f} us and "
                   f"{per_n_mem / 1e3:.1f} kB per sample"}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rows = with_n(args.repeat)
    chain = with_states(args.repeat)
    seven = next(r for r in rows if r["N"] == 4000)
    out = {"with_N": rows, "states_50": chain, "states_7_N4000": seven,
           "states_50_over_7": {k: chain[k] / seven[k] for k in ("trial_s", "linearise_s", "riccati_update_s")},
           "limits_24GB": limits(rows, chain),
           "update_riccati_s_N100000": next(r["riccati_update_s"] for r in rows if r["N"] == 100_000)}
    for k, v in out["limits_24GB"].items():
        print(f"{k}: " + ", ".join(f"{a} {b}" for a, b in v.items() if a != "why") + f"  ({v['why']})")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "scaling.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
