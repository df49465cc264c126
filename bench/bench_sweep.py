"""Sweep throughput on dask.distributed, its overhead per variant, and the disk a lean variant takes.

The variants: ``campaigns/machine.yaml`` (the paper's campaign on a
perturbed plant, N = 4000) cut to ``--cycles`` cycles, one per noise seed.
The same variants run

* serially (``workers=0``: one child process running ``ilc.sweep.execute.run_variant`` in a loop);
* on a ``LocalCluster`` of 1 worker process and of 2 (one thread each), the
  cluster started and its workers warmed (``ilc`` imported) before the clock
  starts, so the figures are the steady state of a long sweep.

``sweep_variants_per_min_<k>worker(s)`` = variants / elapsed minutes;
``sweep_overhead_per_variant_s`` = (elapsed x workers - the variants' own
wall times) / variants on 1 worker: scheduling, transfer and the driver's
record writing; ``sweep_overhead_fraction`` divides it by the median
variant's wall time (target < 5 %).  ``two_over_one`` is the speed-up of the
second worker (target >= 1.8 on 2 otherwise idle cores), over at least 24
variants so that it is not the tail of the last round (one worker idle while
the other finishes); each variant's CPU
time (``cpu_s`` in its record) against its wall time shows how much of the
machine the workers actually had.  The disk: one lean
30-cycle variant (its run directory and its record), times 1000.

Every figure is the median of ``--repeat`` runs.  Writes bench/results/sweep.json.
Run: ``.venv/bin/python bench/bench_sweep.py [--repeat 3] [--variants 24] [--cycles 10]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import RESULTS, ROOT  # noqa: E402

MACHINE = ROOT / "campaigns" / "machine.yaml"


def sweep_file(tmp: Path, name: str, variants: int, cycles: int) -> Path:
    p = tmp / f"{name}.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: {name}
        base: {MACHINE}
        overrides: {{ilc: {{cycles: {cycles}}}}}
        seeds: {list(range(1, variants + 1))}
        """), encoding="utf-8")
    return p


def _dir_bytes(d: Path) -> int:
    return sum(f.stat().st_size for f in Path(d).rglob("*") if f.is_file())


def timed_sweep(sweep, out: Path, **kw) -> dict:
    from ilc.sweep.execute import run_sweep

    t0 = time.perf_counter()
    res = run_sweep(sweep, out=out, progress=False, report=False, **kw)
    elapsed = time.perf_counter() - t0
    walls = [float(w) for w in res.table["wall_s"]]
    from ilc.sweep.results import read_records
    cpu = [r.get("cpu_s") for r in read_records(out).values()]
    if (res.table["status"] != "ok").any():
        raise RuntimeError(f"bench sweep: a variant did not complete: {res.table[['status', 'reason']]}")
    return {"elapsed_s": elapsed, "variant_wall_s": walls, "variant_cpu_s": cpu, "n": len(walls)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--variants", type=int, default=24)
    ap.add_argument("--cycles", type=int, default=10)
    args = ap.parse_args(argv)
    if args.variants < 24:
        ap.error("--variants: at least 24, so that two workers' ratio is not the tail of the last round")

    import dask
    from distributed import Client, LocalCluster

    from ilc.sweep.execute import DASK_CONFIG

    from ilc.sweep import load_sweep

    tmp = Path(tempfile.mkdtemp(prefix="ilc-bench-sweep-"))
    import os
    out: dict = {"variants": args.variants, "cycles": args.cycles, "repeat": args.repeat,
                 "load_average_at_start": list(os.getloadavg())}
    try:
        sweep = load_sweep(sweep_file(tmp, "bench", args.variants, args.cycles))
        runs: dict[str, list[dict]] = {"serial": [], "1": [], "2": []}
        for i in range(args.repeat):
            runs["serial"].append(timed_sweep(sweep, tmp / f"serial{i}", workers=0))
        startup = {}
        for k in (1, 2):
            t0 = time.perf_counter()
            # the cluster `ilc sweep --workers k` starts (127.0.0.1, no dashboard, its scheduler settings)
            with dask.config.set(DASK_CONFIG), LocalCluster(
                    n_workers=k, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    silence_logs=50) as cluster, Client(cluster, set_as_default=False) as client:
                client.run(lambda: __import__("ilc.runs.runner") and None)   # warm: import ilc in every worker
                startup[k] = time.perf_counter() - t0
                for i in range(args.repeat):
                    runs[str(k)].append(timed_sweep(sweep, tmp / f"w{k}_{i}", client=client))

        def per_min(r):
            return r["n"] / (r["elapsed_s"] / 60)

        med = {k: statistics.median(per_min(r) for r in v) for k, v in runs.items()}
        overhead = statistics.median((r["elapsed_s"] - sum(r["variant_wall_s"])) / r["n"] for r in runs["1"])
        variant_s = statistics.median(w for r in runs["1"] for w in r["variant_wall_s"])
        out.update({
            "sweep_variants_per_min_serial": med["serial"],
            "sweep_variants_per_min_1worker": med["1"],
            "sweep_variants_per_min_2workers": med["2"],
            "two_over_one": med["2"] / med["1"],
            "sweep_overhead_per_variant_s": overhead,
            "variant_wall_s_1worker": variant_s,
            "sweep_overhead_fraction": overhead / variant_s,
            "variant_wall_s_serial": statistics.median(w for r in runs["serial"] for w in r["variant_wall_s"]),
            "variant_wall_s_2workers": statistics.median(w for r in runs["2"] for w in r["variant_wall_s"]),
            "variant_cpu_s_1worker": statistics.median(c for r in runs["1"] for c in r["variant_cpu_s"]),
            "variant_cpu_s_2workers": statistics.median(c for r in runs["2"] for c in r["variant_cpu_s"]),
            "cluster_startup_s": startup, "runs": runs,
        })

        # the disk: lean 30-cycle variants
        lean = load_sweep(sweep_file(tmp, "lean30", 2, 30))
        from ilc.sweep.execute import run_sweep
        res = run_sweep(lean, out=tmp / "lean30", workers=0, progress=False)
        per = [_dir_bytes(tmp / "lean30" / "variants" / k) + (tmp / "lean30" / "results" / f"{k}.json").stat().st_size
               for k in res.table["key"]]
        shared = _dir_bytes(tmp / "lean30") - sum(per)   # table, figures, report: once per sweep
        out.update({"lean_variant_30_cycles_bytes": int(statistics.median(per)),
                    "sweep_shared_bytes": int(shared),
                    "sweep_1000_lean_30_cycle_variants_bytes": int(1000 * statistics.median(per) + shared)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"{args.variants} variants of {args.cycles} cycles (N = 4000), median of {args.repeat}:")
    print(f"  serial {out['sweep_variants_per_min_serial']:.1f}/min, 1 worker "
          f"{out['sweep_variants_per_min_1worker']:.1f}/min, 2 workers {out['sweep_variants_per_min_2workers']:.1f}/min "
          f"(x{out['two_over_one']:.2f}; target >= 1.8 on an idle machine; load average at start "
          f"{', '.join(f'{x:.1f}' for x in out['load_average_at_start'])})")
    print(f"  a variant's wall / CPU time: 1 worker {out['variant_wall_s_1worker']:.2f} / "
          f"{out['variant_cpu_s_1worker']:.2f} s, 2 workers {out['variant_wall_s_2workers']:.2f} / "
          f"{out['variant_cpu_s_2workers']:.2f} s (wall > CPU: the cores are shared with other processes)")
    print(f"  overhead {out['sweep_overhead_per_variant_s']:.3f} s per variant = "
          f"{100 * out['sweep_overhead_fraction']:.1f} % of a variant ({out['variant_wall_s_1worker']:.2f} s; target < 5 %)")
    print(f"  a lean 30-cycle variant: {out['lean_variant_30_cycles_bytes'] / 1e3:.1f} kB; 1000 of them: "
          f"{out['sweep_1000_lean_30_cycle_variants_bytes'] / 1e9:.3f} GB (target <= 1 GB)")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "sweep.json").write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
