"""All benchmarks (``make bench``), then one file: bench/results.json and bench/results.md.

Each benchmark runs in its own process (a crash in one, e.g. a segfault in a
solver, loses that section only) and writes ``bench/results/<name>.json``;
so do other tools (events.json, learning.json, ...).  This script merges
every ``bench/results/*.json`` into ``bench/results.json`` under its own key
(the file's stem), with the issue's headline figures at the top level, the
machine (CPU, cores, library versions), and each target with its verdict,
and writes the same as readable Markdown in ``bench/results.md``.

Usage::

    .venv/bin/python bench/run.py [--max-lifted 4000] [--repeat 3] [--only campaign,sweep] [--merge-only]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import RESULTS, ROOT, machine  # noqa: E402

BENCH = ROOT / "bench"
#: name -> (script, extra arguments given the command line's)
SUITES = {
    "engine": ("bench_engine.py", lambda a: ["--repeat", str(a.repeat)]),
    "update": ("bench_update.py", lambda a: ["--max-lifted", str(a.max_lifted)]),
    "campaign": ("bench_campaign.py", lambda a: ["--repeat", str(a.repeat)]),
    "sweep": ("bench_sweep.py", lambda a: ["--repeat", str(a.repeat)]),
    "scaling": ("bench_scaling.py", lambda a: ["--repeat", str(a.repeat)]),
    "events": ("bench_events.py", lambda a: ["--repeat", str(a.repeat)]),
    "report": ("bench_report.py", lambda a: ["--repeat", str(a.repeat)]),
    # the constrained QP only; its campaigns part takes minutes: bench_learning.py campaigns
    "learning": ("bench_learning.py", lambda a: ["qp"]),
    "hardening": ("bench_hardening.py", lambda a: ["--repeat", str(a.repeat)]),
    # eta auto against the paper's 0.15 over >= 20 operating points, 2 worker processes (a few minutes)
    "learning_robust": ("bench_learning.py", lambda a: ["robustness"]),
    # the same points with model.fit (the drive, melt, oil and pump fitted to cycle 1): the learning_fit_* keys
    "learning_fit": ("bench_learning.py", lambda a: ["robustness", "--fit"]),
    # a machine that changes: drifts and new lots, eta auto against 0.15 (a few minutes)
    "learning_changing": ("bench_learning.py", lambda a: ["changing"]),
    # the machine in the loop: OPC UA exchange (SignAndEncrypt) and the learner between shots;
    # it writes results/machine_loop.json ("machine" in results.json is the host)
    "machine": ("bench_machine.py", lambda a: ["--repeat", str(max(10 * a.repeat, 30))]),
}

#: the headline keys: (key, source file stem, key there, unit, what it is)
HEADLINE = (
    ("trial_realtime_ratio", "campaign", "trial_realtime_ratio", "", "one paper trial (N = 4000) / the 4 s cycle"),
    ("linearise_per_trial", "campaign", "linearise_per_trial", "trials", "one fast linearisation / one trial"),
    ("update_riccati_s_N100000", "scaling", "update_riccati_s_N100000", "s",
     "Riccati update (build + one step) at N = 100 000 on the injection unit's linearisation"),
    ("campaign_paper_s", "campaign", "campaign_paper_s", "s", "`ilc run campaigns/paper.yaml`, 100 cycles, report included"),
    ("campaign_paper_over_work", "campaign", "campaign_paper_over_work", "",
     "that run / the sum of its trials, linearisations and updates (the cycles' wall times)"),
    ("campaign_paper_lean_s", "campaign", "campaign_paper_lean_s", "s",
     "the same, lean store (trajectories none, no figures, no fsync), in process"),
    ("campaign_paper_lean_over_work", "campaign", "campaign_paper_lean_over_work", "",
     "lean run / the sum of its trials, linearisations and updates"),
    ("sweep_variants_per_min_1worker", "sweep", "sweep_variants_per_min_1worker", "1/min",
     "variants (24 of 10 cycles, N = 4000) per minute, LocalCluster of 1 worker"),
    ("sweep_variants_per_min_2workers", "sweep", "sweep_variants_per_min_2workers", "1/min", "the same with 2 workers"),
    ("sweep_overhead_per_variant_s", "sweep", "sweep_overhead_per_variant_s", "s",
     "1 worker: elapsed - the variants' own wall time, per variant"),
    ("sweep_1000_lean_30_cycle_variants_bytes", "sweep", "sweep_1000_lean_30_cycle_variants_bytes", "B",
     "disk of 1000 lean 30-cycle variants (extrapolated from the measured per-variant size)"),
    ("event_free_trial_realtime_ratio", "events", "event_free_trial_realtime_ratio", "",
     "compiled trial of the event-free injection unit (N = 4000, 1 ms) / real time"),
    ("event_fmu_trial_realtime_ratio", "events", "event_fmu_trial_realtime_ratio", "",
     "compiled trial of the end-stop fixture (state events) / real time"),
    ("event_machinery_on_smooth_over_fast_path", "events", "event_machinery_on_smooth_over_fast_path", "",
     "the injection unit forced through the event path / its fast path, compiled"),
    ("qp_constrained_update_s_N4000", "learning", "qp_constrained_update_s_N4000", "s",
     "constrained update (sparse QP: input and rate limits, 99 bar ceiling), build + solve, N = 4000"),
    ("qp_constrained_update_s_N16000", "learning", "qp_constrained_update_s_N16000", "s", "the same at N = 16 000"),
    ("paper_eta_auto_cycles_to_tolerance", "learning", "paper_eta_auto_cycles_to_tolerance", "cycles",
     "paper.yaml with eta: auto: first cycle within 0.1 mm and 1 bar (bench_learning.py campaigns, else its robustness suite's paper point)"),
    ("learning_robust_points", "learning", "learning_robust_points", "",
     "operating points of bench_learning.py robustness (eta auto against 0.15)"),
    ("learning_robust_within8", "learning", "learning_robust_within8", "",
     "of the points where 0.15 reaches 0.1 mm / 1 bar in 60 cycles, the fraction eta auto reaches in <= 8"),
    ("learning_robust_within8_noise_free", "learning", "learning_robust_within8_noise_free", "",
     "the same with the tolerance judged on the noise-free outputs (a variant: the key above stays the measure)"),
    ("learning_stalls", "learning", "learning_stalls", "cycles",
     "eta auto cycles that kept the feedforward with the errors above the tolerance, all points"),
    ("learning_rises_noise_free", "learning", "learning_rises_noise_free", "cycles",
     "eta auto cycles whose J rose by more than 1 % over the cycle before, the benchmark's points without "
     "sensor noise (a blocked shot and the cycle after it excluded)"),
    ("learning_behind_fixed", "learning", "learning_behind_fixed", "points",
     "the benchmark's points where eta auto's J is above 1.01 x the fixed step's (0.15) at some cycle >= 3"),
    ("learning_ceiling_excess_bar", "learning", "learning_ceiling_excess_bar", "bar",
     "largest plant peak above p_max from cycle 2, eta auto, over every point with a ceiling: the benchmark's "
     "and the seven held-out sets (bench_learning.py HOLDOUT_POINTS; CEILING_HOLDOUT: ceilings 1-3 bar above "
     "the reference on mismatched plants; CEILING_HOLDOUT_2: the same on ramps, a higher switch-over, pump, "
     "leakage, drive and melt, noise; CEILING_HOLDOUT_3: plants that differ where the fit of learning_fit does "
     "not look: friction, nozzle, motor gain, cavity, flow index, mass; CAVITY_HOLDOUT: cavities 5-15 % off the "
     "model's, with other mismatch, a slower ramp and noise; CEILING_HOLDOUT_4: ceilings on drives x0.6-x2.5, "
     "melts -25 % to +25 %, pump and leakage, a 60 mm/s ramp, combined; HOLDOUT_7: smaller cavities, stiffer "
     "melts on slower drives, defined after the switch-over rules; a run refused after cycle 1 has no peak to "
     "judge)"),
    ("learning_refused_points", "learning", "learning_refused_points", "points",
     "eta auto runs stopped after cycle 1 with an error, every set: the model switches over further from the "
     "machine than its pressure overshoot lasts (ilc.learning.policy.switch_apart), even after the fit with the "
     "cavity (ilc.learning.fit.apart_fit; names in learning_refused)"),
    ("learning_flat_everywhere_points", "learning", "learning_flat_everywhere_points", "points",
     "points of every set where eta auto sent a step every cycle and yet, outside the tolerance and without noise, "
     "J fell by less than 1 % over 5 cycles, where 0.15 gets within in 60 (bench_learning.flat_cycles: a stall "
     "learning_stalls cannot see, as no feedforward is kept; names in learning_flat_everywhere_at)"),
    ("learning_unwarned_points", "learning", "learning_unwarned_points", "points",
     "noise-free points of every set where eta auto ended outside the tolerance, raised J by more than 1 % or was "
     "flat, and its run gave no warning (bench_learning.unwarned; names in learning_unwarned_at)"),
    ("learning_left_tolerance_points", "learning", "learning_left_tolerance_points", "points",
     "noise-free points of every set where eta auto was within the tolerance and its last cycle is outside it: a "
     "first cycle within that was a pass-through (bench_learning.left_tolerance; in learning_left_tolerance_at)"),
    ("learning_within8_everywhere", "learning", "learning_within8_everywhere", "",
     "learning_robust_within8 over every set: the fraction of the points where 0.15 gets within in 60 "
     "(learning_within8_everywhere_of of them) on which eta auto does in <= 8 (the others in "
     "learning_within8_everywhere_misses)"),
    ("learning_fit_flat_everywhere_points", "learning", "learning_fit_flat_everywhere_points", "points",
     "learning_flat_everywhere_points with model.fit"),
    ("learning_fit_unwarned_points", "learning", "learning_fit_unwarned_points", "points",
     "learning_unwarned_points with model.fit"),
    ("learning_fit_robust_within8", "learning", "learning_fit_robust_within8", "",
     "learning_robust_within8 with model.fit (bench_learning.py FIT_PARAMETERS: the drive's time constants, the "
     "melt's and the oil's stiffness, the pump's displacement and leakage, fitted to cycle 1) on every point"),
    ("learning_fit_stalls", "learning", "learning_fit_stalls", "cycles", "learning_stalls with model.fit"),
    ("learning_fit_rises_noise_free", "learning", "learning_fit_rises_noise_free", "cycles",
     "learning_rises_noise_free with model.fit"),
    ("learning_fit_behind_fixed", "learning", "learning_fit_behind_fixed", "points",
     "learning_behind_fixed with model.fit (the fixed step fitted too)"),
    ("learning_fit_ceiling_excess_bar", "learning", "learning_fit_ceiling_excess_bar", "bar",
     "learning_ceiling_excess_bar with model.fit, every point with a ceiling (the seven held-out sets included)"),
    ("eta_auto_cost_ratio", "learning", "eta_auto_cost_ratio", "",
     "eta auto's wall time per cycle / 0.15's, points without a ceiling"),
    ("eta_auto_cost_ratio_ceiling", "learning", "eta_auto_cost_ratio_ceiling", "",
     "the same on the points with a ceiling (0.15 solves the QP every cycle there too)"),
    ("learning_changing_points", "learning", "learning_changing_points", "",
     "points of bench_learning.py changing: drifts of the melt, the nozzle, the oil, the pump and the drive at "
     "0.2-2 % a cycle from cycles 2-20, and new lots of 2-3 mould parameters at once by 10-30 %"),
    ("learning_changing_stops", "learning", "learning_changing_stops", "runs",
     "eta auto runs stopped while the machine only changed (learning_changing_stops_fixed: the fixed step's)"),
    ("learning_changing_inside_frac", "learning", "learning_changing_inside_frac", "",
     "the smallest share of cycles inside the tolerance after first reaching it while the machine drifts, over "
     "the drifts whose end point can be learned within it (learning_changing_unreachable: those that cannot)"),
    ("learning_step_change_recovery_cycles", "learning", "learning_step_change_recovery_cycles", "cycles",
     "the most cycles from a new lot back inside the tolerance, over the lots whose machine can be learned within it"),
    ("learning_cost_ratio_max", "learning", "learning_cost_ratio_max", "",
     "eta auto's wall time per cycle over the fixed step's, the largest over the changing family and the "
     "robustness campaigns (eta_auto_cost_ratio, _ceiling)"),
    ("machine_exchange_s_N4000", "machine_loop", "machine_exchange_s_N4000", "s",
     "one shot's OPC UA exchange with the virtual machine: 4000-sample feedforward written, handshake, "
     "recorded arrays read; SignAndEncrypt Basic256Sha256, localhost"),
    ("machine_learning_between_shots_s", "machine_loop", "machine_learning_between_shots_s", "s",
     "paper_auto.yaml (eta auto) on the virtual machine: a received shot to the next feedforward written"),
)

#: (what, value key, test, target text)
TARGETS = (
    ("campaign_paper_s <= 6 s", "campaign_paper_s", lambda v, r: v <= 6.0),
    ("campaign_paper_s <= 1.5 x its trials + linearisations + updates", "campaign_paper_over_work",
     lambda v, r: v <= 1.5),
    ("campaign_paper_lean_s <= 1.2 x its trials + linearisations + updates", "campaign_paper_lean_over_work",
     lambda v, r: v <= 1.2),
    ("2 workers >= 1.8 x the variants/min of 1", "sweep_two_over_one", lambda v, r: v >= 1.8),
    ("scheduling overhead < 5 % of a variant", "sweep_overhead_fraction", lambda v, r: v < 0.05),
    ("1000 lean 30-cycle variants <= 1 GB", "sweep_1000_lean_30_cycle_variants_bytes", lambda v, r: v <= 1e9),
    (">= 20 robustness points", "learning_robust_points", lambda v, r: v >= 20),
    ("eta auto within tolerance in <= 8 cycles wherever 0.15 is in 60", "learning_robust_within8",
     lambda v, r: v >= 1.0),
    ("no stall of eta auto", "learning_stalls", lambda v, r: v == 0),
    ("J never up by more than 1 % without noise", "learning_rises_noise_free", lambda v, r: v == 0),
    ("no flat learning outside the tolerance where 0.15 gets there, every set", "learning_flat_everywhere_points",
     lambda v, r: v == 0),
    ("with model.fit: no flat learning outside the tolerance, every set", "learning_fit_flat_everywhere_points",
     lambda v, r: v == 0),
    ("no miss the run says nothing of (noise-free, every set)", "learning_unwarned_points", lambda v, r: v == 0),
    ("with model.fit: no miss the run says nothing of", "learning_fit_unwarned_points", lambda v, r: v == 0),
    ("within the tolerance, eta auto stays there (noise-free, every set)", "learning_left_tolerance_points",
     lambda v, r: v == 0),
    ("never behind the fixed step from cycle 3 (1 %)", "learning_behind_fixed", lambda v, r: v == 0),
    ("plant peak <= p_max + 0.5 bar from cycle 2", "learning_ceiling_excess_bar", lambda v, r: v <= 0.5),
    ("with model.fit: within tolerance in <= 8 cycles wherever 0.15 is in 60", "learning_fit_robust_within8",
     lambda v, r: v >= 1.0),
    ("with model.fit: no stall, no rise without noise, never behind", "learning_fit_stalls",
     lambda v, r: v == 0 and r.get("learning_fit_rises_noise_free") == 0 and r.get("learning_fit_behind_fixed") == 0),
    ("with model.fit: plant peak <= p_max + 0.5 bar from cycle 2", "learning_fit_ceiling_excess_bar",
     lambda v, r: v <= 0.5),
    ("eta auto <= 3 x a fixed-step cycle", "eta_auto_cost_ratio", lambda v, r: v <= 3.0),
    ("eta auto <= 5 x a fixed-step cycle with a ceiling", "eta_auto_cost_ratio_ceiling", lambda v, r: v <= 5.0),
    ("no run stopped while the machine only changed", "learning_changing_stops", lambda v, r: v == 0),
    ("inside the tolerance >= 90 % of the cycles while the machine drifts", "learning_changing_inside_frac",
     lambda v, r: v >= 0.9),
    ("back inside <= 6 cycles after a new lot", "learning_step_change_recovery_cycles",
     lambda v, r: v is not None and v <= 6),
    ("eta auto <= 3 x a fixed-step cycle on every point", "learning_cost_ratio_max", lambda v, r: v <= 3.0),
    ("machine_exchange_s_N4000 <= 0.01 s", "machine_exchange_s_N4000", lambda v, r: v <= 0.01),
)


def run_suites(names: list[str], args) -> dict[str, int]:
    codes = {}
    for name in names:
        script, extra = SUITES[name]
        print(f"\n== {name} ({script}) ==", flush=True)
        codes[name] = subprocess.run([sys.executable, str(BENCH / script), *extra(args)], cwd=ROOT).returncode
        if codes[name]:
            print(f"!! {name} exited with {codes[name]}; its section keeps the previous result, if any", flush=True)
    return codes


def merge(codes: dict[str, int]) -> dict:
    sections = {}
    for f in sorted(RESULTS.glob("*.json")):
        try:
            sections[f.stem] = json.loads(f.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            sections[f.stem] = {"error": f"{f.name}: not JSON ({exc})"}
    out: dict = {}
    for key, src, inner, _, _ in HEADLINE:
        out[key] = sections.get(src, {}).get(inner)
    sw = sections.get("sweep", {})
    out["sweep_two_over_one"] = sw.get("two_over_one")
    out["sweep_overhead_fraction"] = sw.get("sweep_overhead_fraction")
    out["targets"] = []
    for what, key, test in TARGETS:
        v = out.get(key)
        out["targets"].append({"target": what, "value": v, "met": None if v is None else bool(test(v, out))})
    out["machine"] = machine()
    out["written"] = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    out["exit_codes"] = codes
    out.update({k: v for k, v in sections.items() if k not in out})
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def markdown(r: dict) -> str:
    m = r["machine"]
    lines = ["# Benchmarks", "", f"Written {r['written']} by `make bench` (bench/run.py); every figure is the "
             "median of several repeats, ratios against baselines measured in the same run.", "",
             f"- CPU: {m['cpu']}, {m['cores']} cores, {(m['memory_bytes'] or 0) / 1e9:.1f} GB; load average "
             f"(1, 5, 15 min) when merged: {', '.join(f'{x:.1f}' for x in m['load_average_at_start'] or ())} "
             "(the machine is shared: wall times carry that load)",
             f"- Python {m['python']} on {m['platform']}",
             "- " + ", ".join(f"{k} {v}" for k, v in m["libraries"].items() if v), "",
             "## Headline", "", "| key | value | unit | what |", "|---|---:|---|---|"]
    for key, _, _, unit, what in HEADLINE:
        lines.append(f"| `{key}` | {_fmt(r.get(key))} | {unit} | {what} |")
    lines += ["", "## Targets", "", "| target | value | met |", "|---|---:|---|"]
    for t in r["targets"]:
        lines.append(f"| {t['target']} | {_fmt(t['value'])} | {_fmt(t['met'])} |")
    sc = r.get("scaling")
    if sc:
        lines += ["", f"## Growth with N (injection unit, {sc['with_N'][0]['states']} states)", "",
                  "| N | substeps | trial [s] | linearise [s] | linearise / trial | Riccati update [s] | model [MB] |",
                  "|---:|---:|---:|---:|---:|---:|---:|"]
        for row in sc["with_N"]:
            lines.append(f"| {row['N']} | {row['substeps']} | {_fmt(row['trial_s'])} | {_fmt(row['linearise_s'])} | "
                         f"{_fmt(row['linearise_per_trial'])} | {_fmt(row['riccati_update_s'])} | "
                         f"{_fmt(row['model_bytes'] / 1e6)} |")
        c, s7 = sc["states_50"], sc["states_7_N4000"]
        lines += ["", "## Growth with the states (N = 4000)", "",
                  "| model | states | trial [s] | linearise [s] | linearise / trial | Riccati update [s] |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name, row in (("injection unit", s7), ("Chain50 (bench/models)", c)):
            lines.append(f"| {name} | {row['states']} | {_fmt(row['trial_s'])} | {_fmt(row['linearise_s'])} | "
                         f"{_fmt(row['linearise_per_trial'])} | {_fmt(row['riccati_update_s'])} |")
        lines += ["", "## Where each method stops on 24 GB (and 60 s per learning step)", "",
                  "| method | largest N (memory) | largest N (time) | why |", "|---|---:|---:|---|"]
        for k, v in sc["limits_24GB"].items():
            lines.append(f"| {k} | {_fmt(v.get('max_N_memory'))} | {_fmt(v.get('max_N_time'))} | {v['why']} |")
    others = [k for k in r if isinstance(r[k], dict) and k not in ("machine", "exit_codes", "scaling")]
    if others:
        lines += ["", "## Sections", "", "Every `bench/results/<name>.json` is kept whole in results.json under "
                  "its name: " + ", ".join(f"`{k}`" for k in others) + "."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--max-lifted", type=int, default=4000,
                    help="largest N for the lifted solver in bench_update (default %(default)s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", default=",".join(SUITES), help="comma-separated suites (default: all)")
    ap.add_argument("--merge-only", action="store_true", help="merge bench/results/*.json only")
    args = ap.parse_args(argv)
    names = [n for n in args.only.split(",") if n]
    bad = [n for n in names if n not in SUITES]
    if bad:
        ap.error(f"unknown suite(s) {bad}; choose from {', '.join(SUITES)}")
    codes = {} if args.merge_only else run_suites(names, args)
    r = merge(codes)
    (BENCH / "results.json").write_text(json.dumps(r, indent=2, default=str) + "\n")
    (BENCH / "results.md").write_text(markdown(r))
    print(f"\nwrote {BENCH / 'results.json'} and {BENCH / 'results.md'}")
    return 1 if any(codes.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
