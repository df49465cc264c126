"""The Python API, for notebooks and scripts: the same runs as the ``ilc`` command.

.. code-block:: python

    import ilc

    result = ilc.run("campaigns/paper.yaml", cycles=10)       # in memory; out="runs/x" writes a run folder
    result.summary                    # one row per cycle: J_ex, J_ep, e_x_max, e_p_max, ...
    result.trajectories()             # long DataFrame with a cycle column (SI)
    result.feedforward                # the learned u_ff for the next cycle, 1/s
    ilc.figure_sse(result)            # figures accept results in memory
    result.check()                    # the campaign's expect: judged, one Outcome each

    problems = ilc.validate("campaigns/paper.yaml")           # [] when the campaign is good
    result = ilc.run(problems.campaign)                        # the campaign it resolved, not read again
    result.to_pandas(), result.plot()                          # the summary (units in .attrs), J per cycle
    result.outcome                                             # completed, diverged, trial_failed, ...
    old = ilc.open_run("runs/paper/20261215-101500")          # a run on disk, as a result
"""

from __future__ import annotations

import os
from pathlib import Path
import warnings
from typing import Callable

from ilc.campaign import Campaign, Validation, load_campaign, validate_campaign
from ilc.errors import LearningWarning, RunError
from ilc.runs import outcome as outcomes
from ilc.runs import runner
from ilc.runs.session import ensure_default_fmu, prepare, start
from ilc.runs.store import RunStore


class RunResult(runner.RunResult):
    """:class:`ilc.runs.runner.RunResult` as a notebook shows it: a summary table and the cost plot."""

    def _repr_html_(self) -> str:
        from ilc.report.notebook import run_html

        return run_html(self)


def _shown(result: runner.RunResult) -> RunResult:
    return RunResult(campaign=result.campaign, store=result.store, outcome=result.outcome,
                     planned_cycles=result.planned_cycles, model_fit=result.model_fit, notices=result.notices)


def _warn(result: runner.RunResult) -> None:
    """Each of the run's notices as a :class:`~ilc.errors.LearningWarning` (``RunResult.notices`` keeps them)."""
    for n in result.notices:
        warnings.warn(LearningWarning(n.message), stacklevel=3)


def run(campaign_or_path: Campaign | str | os.PathLike, overrides: dict | None = None,
        cycles: int | None = None, out: str | os.PathLike | None = None, report: bool = False,
        on_cycle: Callable[[dict], None] | None = None) -> RunResult:
    """Run a campaign and return its :class:`~ilc.runs.runner.RunResult`.

    Parameters
    ----------
    campaign_or_path
        A campaign file (checked as ``ilc validate`` checks it) or a resolved
        :class:`~ilc.campaign.Campaign`.
    overrides
        Deep-merged over the file, e.g. ``{"ilc": {"eta": 0.3}}`` (files only).
    cycles
        Override ``ilc.cycles``.
    out
        A run directory to write (new or empty); ``None`` runs in memory.
    report
        Also draw the figures and write ``report.html``/``report.md`` (needs ``out``).
    on_cycle
        Called with each cycle's summary row as it is stored, e.g.
        ``on_cycle=lambda row: print(row["cycle"], row["J_ex"], row["J_ep"])``
        (the columns of ``summary.csv``; see docs/python-api.md).
    """
    if report and out is None:
        raise RunError("report=True writes report.html into the run directory: give out=DIR as well")
    if isinstance(campaign_or_path, Campaign):
        if overrides:
            raise RunError("overrides apply to campaign files; pass the file's path, or change the "
                           "campaign with campaign.model_copy(update=...)")
        campaign = campaign_or_path
        ensure_default_fmu(campaign)
    else:
        campaign = prepare(campaign_or_path, overrides=overrides or None)
    result = start(campaign, cycles=cycles, out=Path(out) if out is not None else None, in_memory=out is None,
                   on_cycle=on_cycle)
    if report:
        from ilc.report.pages import write_report

        write_report(result.store)
    _warn(result)
    return _shown(result)


def validate(path: str | os.PathLike, check_fmu: bool = True, overrides: dict | None = None) -> Validation:
    """Every problem of a campaign file, as ``ilc validate`` lists them; ``[]`` when it is good.

    The list carries the campaign it resolved (``.campaign``; None if the file
    does not resolve): ``ilc.run(problems.campaign)`` runs it without reading
    the file again.
    """
    return validate_campaign(path, check_fmu=check_fmu, overrides=overrides)


def open_run(run_dir: str | os.PathLike, purpose: str = "opening the run") -> RunResult:
    """A run directory on disk as a :class:`~ilc.runs.runner.RunResult` (summary, trajectories, ...);
    every file is checked against its checksum and ``campaign.yaml`` against its digest
    (``purpose`` names the reader in the refusal)."""
    from ilc.runs.session import checked_campaign

    from ilc.learning.fit import stored_fit

    store = RunStore.open(Path(run_dir))
    return RunResult(campaign=checked_campaign(store, purpose), store=store,
                     outcome=outcomes.recorded(store.meta, store.summary()),
                     planned_cycles=store.meta.get("planned_cycles"),
                     model_fit=stored_fit(store), notices=tuple(runner._stored_notices(store)))


__all__ = ["run", "validate", "open_run", "load_campaign", "RunResult"]
