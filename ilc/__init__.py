"""ilc: norm-optimal iterative learning control of injection-moulding machines.

The Python API (see :mod:`ilc.api`): ``ilc.run``, ``ilc.validate``,
``ilc.load_campaign``, ``ilc.open_run``; the result types ``RunResult`` and
``TrialResult``; the figures ``figure_tracking``, ``figure_sse``, ...

Conventions used throughout:

* Sample index ``k``, trial (cycle) index ``j``; sample time ``T_a``.
* Signals have time on axis 0.
* The input ``u(k)`` is held over ``[t_k, t_{k+1})``; the sampled plant is
  strictly proper, so ``u(k)`` first acts on ``y(k+1)``.  A trial of ``N``
  samples has inputs ``u(0..N-1)`` and outputs ``y(0..N)``.  The lifted
  matrix maps ``u(0..N-1)`` to the shifted outputs ``y(1..N)`` and is lower
  triangular with a non-zero diagonal.
* SI units inside (m, Pa, 1/s for speeds as revolutions per second, s).
  Engineering units (mm, bar, 1/min) only at the edges: campaign files,
  the ILC cost (the paper's weights are in mm, bar and 1/min), plots and
  reports.  Conversion factors live in :mod:`ilc.units`.
"""

__version__ = "0.1.0"

#: public name -> the module that defines it (imported on first use, so that
#: ``import ilc`` stays cheap and the exporter can import ``ilc.errors`` alone)
_PUBLIC = {
    "run": "ilc.api", "validate": "ilc.api", "open_run": "ilc.api", "load_campaign": "ilc.api",
    "RunResult": "ilc.api", "TrialResult": "ilc.loop.trial", "Campaign": "ilc.campaign",
    "figure_tracking": "ilc.report.figures", "figure_transition": "ilc.report.figures", "figure_sse": "ilc.report.figures",
    "figure_feedforward": "ilc.report.figures", "figures": "ilc.report.figures", "RunData": "ilc.report.figures",
}

__all__ = ["__version__", *_PUBLIC]


def __dir__() -> list[str]:
    """The public API (imported on first use, so not yet in the module's namespace) and the module's own names."""
    return sorted(set(globals()) | set(__all__))


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'ilc' has no attribute {name!r}")
