"""All benchmarks (``make bench``): the engine on the injection unit, the update solvers, then events."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_engine  # noqa: E402
import bench_events  # noqa: E402
import bench_update  # noqa: E402

if __name__ == "__main__":
    print("== engine ==")
    bench_engine.main([])
    print("\n== update (lifted vs Riccati) ==")
    status = bench_update.main(sys.argv[1:])
    print("\n== events (trial time / real time, event machinery overhead) ==")
    raise SystemExit(status or bench_events.main([]))
