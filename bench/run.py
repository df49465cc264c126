"""All benchmarks (``make bench``): the engine on the injection unit, the update solvers, the constrained QP.

The learning campaigns (J per cycle for the paper's eta, eta auto and eta
auto with a pressure ceiling) take several minutes: ``bench/bench_learning.py
campaigns --figure docs/learning_J.png``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_engine  # noqa: E402
import bench_learning  # noqa: E402
import bench_update  # noqa: E402

if __name__ == "__main__":
    print("== engine ==")
    bench_engine.main([])
    print("\n== update (lifted vs Riccati) ==")
    rc = bench_update.main(sys.argv[1:])
    print("\n== constrained update (sparse QP vs Riccati) ==")
    raise SystemExit(rc or bench_learning.main(["qp"]))
