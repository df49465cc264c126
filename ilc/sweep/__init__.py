"""Sweeps: many variants of a campaign, run on Dask, summarised in one table and one report.

* :mod:`ilc.sweep.spec` -- the sweep file: base campaign, grids, distributions, seeds;
  expanded into resolved variants (every problem at once, ``file:line``);
* :mod:`ilc.sweep.execute` -- running the variants (a ``dask.distributed`` cluster, or serially),
  each result written atomically as it completes, a restart skipping what is done;
* :mod:`ilc.sweep.results` -- one row per variant: the results table (Parquet and CSV);
* :mod:`ilc.sweep.report` -- figures (spread of J, final error against each key,
  heat map) and ``report.html``; comparing sweeps.
"""

from ilc.sweep.spec import Sweep, Variant, load_sweep, validate_sweep

__all__ = ["Sweep", "Variant", "load_sweep", "validate_sweep"]
