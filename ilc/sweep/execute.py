"""Running a sweep: every variant on a ``dask.distributed`` cluster (or serially), failures as data.

The sweep directory::

    runs/sweeps/<name>/           (or --out DIR; the same command again continues it)
      sweep.yaml                  the sweep file as given
      sweep.json                  the sweep's settings and its variants (label, key, values)
      results/<key>.json          one record per finished variant (ilc.sweep.results): its commit marker
      variants/<key>/             the variant's run directory, lean (its store options)
      results.parquet, results.csv, figures/*.png, report.html, report.md

A variant runs in a worker (:func:`run_variant`, a pure function of its
resolved campaign); the driver writes its record, atomically and fsynced, as
it completes.  A variant that diverges, whose trial fails, whose FMU raises,
or whose worker process dies (an FMU crash) is recorded with its status and
reason, and the others go on.  Restarted, a sweep skips every variant with a
record (keyed by the hash of its resolved campaign, so a changed variant is a
new one) and gives the same table.

Where the work runs: a ``LocalCluster`` of worker processes with one thread
each, one per core by default (``workers``), or an existing scheduler
(``scheduler``, e.g. ``tcp://10.0.0.5:8786``) whose workers see the same
file system and the same ``ilc`` (they write the variants' directories); or,
with ``workers=0``, serially in this process.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ilc.campaign import Campaign
from ilc.errors import IlcError
from ilc.runs import outcome as outcomes
from ilc.runs.store import StoreOptions, atomic_write_text
from ilc.sweep.results import (read_records, results_table, variant_record, write_record, write_table)
from ilc.sweep.spec import Sweep, Variant

VARIANTS_DIR = "variants"
SWEEP_JSON = "sweep.json"


@dataclass(frozen=True)
class SweepResult:
    """What a sweep run left: the table (every variant with a record) and what this call ran."""

    path: Path
    table: pd.DataFrame
    ran: tuple[str, ...]         #: keys of the variants run by this call
    skipped: tuple[str, ...]     #: keys already done before it
    report_html: Path | None = None
    timings: dict = field(default_factory=dict)


def default_out(sweep: Sweep) -> Path:
    from ilc.paths import runs_dir
    return runs_dir() / "sweeps" / sweep.name


def _payload(v: Variant, out: Path) -> dict:
    # plain data only: what a worker on another host unpickles without the sweep file
    return {"campaign": v.campaign.model_dump(mode="json"), "key": v.key, "label": v.label,
            "index": v.index, "shown": v.shown, "run_dir": str(out / VARIANTS_DIR / v.key)}


@dataclass(frozen=True)
class _V:
    """A variant as a worker sees it (enough for :func:`variant_record`)."""
    label: str
    index: int
    key: str
    shown: dict


#: a variant's status in the sweep's results for each run outcome
VARIANT_STATUS = {outcomes.COMPLETED: "ok", outcomes.DIVERGED: "diverged", outcomes.TRIAL_FAILED: "failed",
                  outcomes.LEARNING_FAILED: "failed", outcomes.INTERRUPTED: "failed"}


def run_variant(payload: dict) -> dict:
    """Run one variant into its run directory; its record, whatever happens in the run.

    The run's outcome (:mod:`ilc.runs.outcome`) decides (:data:`VARIANT_STATUS`):
    ``diverged``: the divergence guard stopped learning; ``failed``: a trial
    or a learning step failed, or the run raised (the exception's type and message).  An unexpected exception is recorded too:
    one variant's bug must not cost the sweep the others.
    """
    from ilc.runs.runner import run_campaign
    from ilc.runs.session import create_store

    t0, c0 = time.perf_counter(), time.process_time()
    v = _V(payload["label"], payload["index"], payload["key"], payload["shown"])
    run_dir = Path(payload["run_dir"])
    summary, status, reason = None, "ok", ""
    try:
        campaign = Campaign.model_validate(payload["campaign"])
        options = StoreOptions.of(campaign)   # the sweep's store: (lean by default)
        if run_dir.exists():  # an unfinished attempt (no record): start it again
            shutil.rmtree(run_dir)
        # as every run's store: the FMUs' and the campaign's sha256 in meta.json
        store = create_store(campaign, run_dir, meta={"sweep_variant": v.label, "sweep_key": v.key},
                             options=options)
        result = run_campaign(campaign, store)
        summary = result.summary
        status, reason = VARIANT_STATUS[result.outcome.status], result.stopped
        if options.lean:   # a finished variant is never resumed: a restart runs it again
            store.discard_resume_state()
    except IlcError as exc:
        status, reason = "failed", f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - recorded, not hidden: see the docstring
        status, reason = "failed", f"unexpected {type(exc).__name__}: {exc}"
    # the reason names the variant's directory relative to the sweep's: the same wherever it ran
    reason = reason.replace(str(run_dir), f"{VARIANTS_DIR}/{v.key}")
    rec = variant_record(v, status, reason, summary, time.perf_counter() - t0)
    rec["cpu_s"] = time.process_time() - c0   # this process's CPU time: what the variant cost, load aside
    return rec


def _killed_record(p: dict, exc: BaseException) -> dict:
    v = _V(p["label"], p["index"], p["key"], p["shown"])
    return variant_record(v, "failed", f"worker process died while running this variant "
                                       f"({type(exc).__name__}); a crashing FMU? set plant.isolate: true "
                                       "to contain it in a process of its own", None, float("nan"))


def _prepare(sweep: Sweep, out: Path, sweep_file: Path | None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    import json
    doc = {**sweep.to_dict(), "variants": [{"variant": v.label, "key": v.key, "values": v.values}
                                           for v in sweep.variants]}
    atomic_write_text(out / SWEEP_JSON, json.dumps(doc, indent=2, default=str) + "\n")
    if sweep_file is not None:
        atomic_write_text(out / "sweep.yaml", Path(sweep_file).read_text(encoding="utf-8"))


def run_sweep(sweep: Sweep, out: Path | None = None, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True, report: bool = True,
              client=None) -> SweepResult:
    """Run every variant of ``sweep`` without a record in ``out``; write the table (and report).

    ``workers``: worker processes of a ``LocalCluster`` (default: one per core),
    0 = serially in this process; ``scheduler``: the address of an existing
    cluster instead; ``client``: an existing ``distributed.Client`` (tests, notebooks).
    """
    out = Path(out) if out is not None else default_out(sweep)
    _prepare(sweep, out, Path(sweep.source))
    done = read_records(out, [v.key for v in sweep.variants])
    todo = [v for v in sweep.variants if v.key not in done]
    ran: list[str] = []
    t0 = time.perf_counter()
    payloads = [_payload(v, out) for v in todo]
    with _Progress(len(sweep.variants), len(done), progress) as bar:
        def finished(rec: dict) -> None:
            write_record(out, rec)
            done[rec["key"]] = rec
            ran.append(rec["key"])
            bar.advance(rec["status"] != "ok")

        if not payloads:
            pass
        elif workers == 0 and scheduler is None and client is None:
            for p in payloads:
                bar.running(1)
                finished(run_variant(p))
        else:
            _run_dask(payloads, finished, bar, workers, scheduler, client)
    elapsed = time.perf_counter() - t0
    cols = [a.column for a in sweep.axes]
    table = results_table([done[v.key] for v in sweep.variants if v.key in done], cols)
    write_table(out, table)
    html = None
    if report:
        from ilc.sweep.report import write_sweep_report
        html = write_sweep_report(out)[1]
    return SweepResult(out, table, tuple(ran), tuple(k for k in done if k not in ran), html,
                       {"elapsed_s": elapsed, "variants_run": len(ran)})


def _run_dask(payloads: list[dict], finished, bar, workers, scheduler, client) -> None:
    import dask
    from distributed import Client, LocalCluster, as_completed

    own_cluster = own_client = None
    # a worker that dies (an FMU crash) fails its task at once instead of killing three more workers
    with dask.config.set({"distributed.scheduler.allowed-failures": 0,
                          "distributed.worker.daemon": False}):
        if client is None:
            if scheduler:
                client = own_client = Client(scheduler)
            else:
                n = workers or os.cpu_count() or 1
                own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=40)
                client = own_client = Client(own_cluster)
        try:
            futures = {}
            for p in payloads:
                f = client.submit(run_variant, p, key=f"variant-{p['key']}", pure=False)
                futures[f] = p
            for f in as_completed(list(futures)):
                bar.running(_running(client, len(futures)))
                p = futures.pop(f)
                try:
                    rec = f.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker and friends: the variant failed
                    rec = _killed_record(p, exc)
                finished(rec)
        finally:
            if own_client is not None:
                own_client.close()
            if own_cluster is not None:
                own_cluster.close()


def _running(client, left: int) -> int:
    try:
        return min(left, sum(len(v) for v in client.processing().values()))
    except Exception:  # noqa: BLE001 - the display only; the scheduler may be closing
        return 0


class _Progress:
    """Done, failed, running and the estimated time left, over the variants (rich)."""

    def __init__(self, total: int, already: int, enabled: bool):
        self.total, self.already, self.enabled = total, already, enabled
        self.failed = self.done = self.run = 0
        self.t0 = time.perf_counter()

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

            self.p = Progress(TextColumn("variants"), BarColumn(), MofNCompleteColumn(),
                              TextColumn("{task.fields[info]}"),
                              console=Console(stderr=True), transient=False)
            self.p.__enter__()
            self.task = self.p.add_task("sweep", total=self.total, completed=self.already,
                                        info=self._info())
        return self

    def _info(self) -> str:
        left = self.total - self.already - self.done
        eta = "-"
        if self.done:
            per = (time.perf_counter() - self.t0) / self.done
            eta = f"{per * left:.0f} s"
        return f"failed {self.failed}  running {self.run}  left ~{eta}"

    def running(self, n: int) -> None:
        self.run = n
        self._update()

    def advance(self, failed: bool) -> None:
        self.done += 1
        self.failed += bool(failed)
        self._update()

    def _update(self) -> None:
        if self.enabled:
            self.p.update(self.task, completed=self.already + self.done, info=self._info())

    def __exit__(self, *exc):
        if self.enabled:
            self.p.__exit__(*exc)
        return False
