"""How the benchmarks measure: medians of repeats, and the machine they ran on.

Machines here are shared and noisy: every figure is the median of
``repeat`` runs, and where it is compared with something (a trial against
the cycle's duration, a sweep against the same variants run serially) the
baseline is measured in the same process, in the same minute.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"

#: the libraries results.md lists
LIBRARIES = ("numpy", "scipy", "pandas", "pyarrow", "fmpy", "matplotlib", "dask", "distributed", "casadi",
             "pymoca", "pydantic")


def median_time(f, repeat: int = 3):
    """``(median seconds, all seconds, last result)`` of ``repeat`` calls of ``f()``."""
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def memory_bytes() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def machine() -> dict:
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "memory_bytes": memory_bytes(),
            "python": platform.python_version(), "platform": platform.platform(),
            "load_average_at_start": load, "libraries": versions}
