"""Running a sweep: every variant on a ``dask.distributed`` cluster (or serially), failures as data.

The sweep directory::

    runs/sweeps/<name>/           (or --out DIR; the same command again continues it)
      sweep.lock                  the pid of the sweep running into it (held with flock)
      sweep.yaml                  the sweep file as given
      sweep.json                  the sweep's settings and its variants (label, key, values)
      results/<key>.json          one record per finished variant (ilc.sweep.results): its commit marker
      variants/<key>/             the variant's run directory, lean (its store options)
      faults/<key>.txt            what a process that died running the variant said (faulthandler)
      results.parquet, results.csv, figures/*.png, report.html, report.md

A variant runs in a worker process (:func:`run_variant`, a pure function of
its resolved campaign); the driver writes its record, atomically and
fsynced, as it completes.  A variant that diverges, whose trial fails or
whose FMU raises is recorded with its status and reason (:func:`classify`),
and the others go on.  Restarted, a sweep skips every variant with a record
(keyed by the hash of its resolved campaign, so a changed variant is a new
one) and gives the same table.

A worker process that dies (:func:`_death`): if the variant's own code
faulted (an ``abort()`` or a segfault in its FMU: ``faulthandler`` wrote
``faults/<key>.txt``), the variant is ``failed`` with that fault and is not
tried again.  Otherwise the process was killed from outside (``SIGKILL``,
the OOM killer, a lost host) and the variant is submitted again, up to
:data:`TRIES` tries in all; only then is it recorded as ``lost``, which a
rerun of the sweep tries again.  At most one variant is on a worker thread
at a time (:func:`_run_dask` submits only to free threads), so a worker's
death touches no other variant's record.

Where the work runs: a ``LocalCluster`` of worker processes on 127.0.0.1 with
one thread each, one per core by default (``workers``), or an existing
scheduler (``scheduler``, e.g. ``tcp://10.0.0.5:8786``, checked up front
within :data:`SCHEDULER_TIMEOUT_S`) whose workers see the same file system
and the same ``ilc``; or, with ``workers=0``, serially in one child process
(:class:`_SerialWorker`), so that an aborting FMU costs that variant, not the
sweep.  Ctrl-C stops the sweep within seconds, even with a variant hanging
inside its FMU: the workers ignore SIGINT (the driver alone decides) and the
driver kills the processes it started; every record written stays.
"""

from __future__ import annotations

import fcntl
import faulthandler
import json
import os
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ilc.campaign import Campaign
from ilc.errors import IlcError, RunError
from ilc.runs import outcome as outcomes
from ilc.runs.store import StoreOptions, atomic_write_text
from ilc.sweep.results import (read_records, results_table, variant_record, write_record, write_table)
from ilc.sweep.spec import Sweep, Variant

VARIANTS_DIR = "variants"
FAULTS_DIR = "faults"
SWEEP_JSON = "sweep.json"
LOCK_FILE = "sweep.lock"
#: tries of a variant whose worker process is killed from outside, before it is recorded as lost
TRIES = 3
#: how long the address given as --scheduler has to answer as a Dask scheduler
SCHEDULER_TIMEOUT_S = 10.0
#: how long a sweep on an existing scheduler waits for a worker when it has none
NO_WORKER_TIMEOUT_S = 120.0
#: the dashboard's address when --dashboard is given without one
DASHBOARD_DEFAULT = "127.0.0.1:8787"
#: the local cluster's settings: a dead worker fails its task at once (the driver tries it again, TRIES
#: in all, and tells a fault from a kill); the workers may start processes of their own (plant.isolate),
#: so they are not daemonic
DASK_CONFIG = {"distributed.scheduler.allowed-failures": 0, "distributed.worker.daemon": False}


@dataclass(frozen=True)
class SweepResult:
    """What a sweep run left: the table (every variant with a record) and what this call ran."""

    path: Path
    table: pd.DataFrame
    ran: tuple[str, ...]         #: keys of the variants run by this call
    skipped: tuple[str, ...]     #: keys already done before it
    report_html: Path | None = None
    timings: dict = field(default_factory=dict)
    dashboard: str | None = None  #: the dashboard's link, if one was started


def default_out(sweep: Sweep) -> Path:
    from ilc.paths import runs_dir
    return runs_dir() / "sweeps" / sweep.name


def _payload(v: Variant, out: Path) -> dict:
    # plain data only: what a worker on another host unpickles without the sweep file
    return {"campaign": v.campaign.model_dump(mode="json"), "key": v.key, "label": v.label,
            "index": v.index, "shown": v.shown, "run_dir": str(out / VARIANTS_DIR / v.key),
            "fault_file": str(out / FAULTS_DIR / f"{v.key}.txt")}


@dataclass(frozen=True)
class _V:
    """A variant as a worker sees it (enough for :func:`variant_record`)."""
    label: str
    index: int
    key: str
    shown: dict


def _v(p: dict) -> _V:
    return _V(p["label"], p["index"], p["key"], p["shown"])


#: a variant's status in the sweep's results for each run outcome
VARIANT_STATUS = {outcomes.COMPLETED: "ok", outcomes.DIVERGED: "diverged", outcomes.TRIAL_FAILED: "failed",
                  outcomes.LEARNING_FAILED: "failed", outcomes.INTERRUPTED: "failed"}


def classify(result) -> tuple[str, str]:
    """The status and reason of a run that returned: ``ok``, ``diverged`` or ``failed``.

    Read from the outcome the runner recorded (:mod:`ilc.runs.outcome`,
    :data:`VARIANT_STATUS`), never re-derived from the numbers: ``diverged``:
    the divergence guard stopped learning; ``failed``: a trial or a learning
    step failed (or the run was interrupted).
    """
    return VARIANT_STATUS[result.outcome.status], result.stopped


def run_variant(payload: dict) -> dict:
    """Run one variant into its run directory; its record, whatever happens in the run.

    The run's outcome decides its status (:func:`classify`).  An exception of
    the run is ``failed`` with its type and message; an unexpected one too:
    one variant's bug must not cost the sweep the others.  A fatal signal (an
    FMU's ``abort()``, a segfault) cannot be caught: the Python traceback goes
    to ``faults/<key>.txt``, which the driver reads.
    """
    from ilc.runs.runner import run_campaign
    from ilc.runs.session import create_store

    t0, c0 = time.perf_counter(), time.process_time()
    v = _v(payload)
    run_dir = Path(payload["run_dir"])
    fault = Path(payload["fault_file"])
    fault.parent.mkdir(parents=True, exist_ok=True)
    summary, status, reason, model_fit = None, "ok", "", None
    was_enabled = faulthandler.is_enabled()
    with open(fault, "w", encoding="utf-8") as fh:
        faulthandler.enable(file=fh)
        try:
            campaign = Campaign.model_validate(payload["campaign"])
            options = StoreOptions.of(campaign)   # the sweep's store: (lean by default)
            if run_dir.exists():  # an unfinished attempt (no record): start it again
                shutil.rmtree(run_dir)
            # as every run's store: the FMUs' and the campaign's sha256 in meta.json
            store = create_store(campaign, run_dir, meta={"sweep_variant": v.label, "sweep_key": v.key},
                                 options=options)
            result = run_campaign(campaign, store)
            summary, model_fit = result.summary, result.model_fit
            status, reason = classify(result)
            if options.lean:   # a finished variant is never resumed: a restart runs it again
                store.discard_resume_state()
        except IlcError as exc:
            status, reason = "failed", f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # noqa: BLE001 - recorded, not hidden: see the docstring
            status, reason = "failed", f"unexpected {type(exc).__name__}: {exc}"
        finally:
            faulthandler.disable()
            if was_enabled:
                faulthandler.enable()
    fault.unlink(missing_ok=True)
    # the reason names the variant's directory relative to the sweep's: the same wherever it ran
    reason = reason.replace(str(run_dir), f"{VARIANTS_DIR}/{v.key}")
    rec = variant_record(v, status, reason, summary, time.perf_counter() - t0, model_fit)
    rec["cpu_s"] = time.process_time() - c0   # this process's CPU time: what the variant cost, load aside
    return rec


def _death(p: dict, tries: int, how: str) -> dict | None:
    """The record of a variant whose process died (``how``: what the driver saw), or None: try again.

    A fault of its own (``faults/<key>.txt`` not empty) fails it at once; a
    kill from outside is tried :data:`TRIES` times, then recorded as ``lost``.
    """
    fault = Path(p["fault_file"])
    text = fault.read_text(encoding="utf-8", errors="replace").strip() if fault.is_file() else ""
    if text:
        first = text.splitlines()[0]
        return variant_record(_v(p), "failed", f"the process running it died: {first} ({how}); a crashing "
                              f"FMU? set plant.isolate: true to contain it; see {FAULTS_DIR}/{p['key']}.txt",
                              None, float("nan")) | {"tries": tries}
    if tries < TRIES:
        return None
    return variant_record(_v(p), "lost", f"its worker process died {tries} times while running it ({how}), "
                          "each time killed from outside, with no fault of its own (the OOM killer? a lost "
                          "host?); rerun the sweep to try it again", None, float("nan")) | {"tries": tries}


# --------------------------------------------------------------------------
# the sweep directory

class SweepLock:
    """``sweep.lock`` in the sweep directory, held (``flock``) while a sweep runs into it."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_FILE
        self.fd: int | None = None

    def __enter__(self) -> "SweepLock":
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunError(f"{self.path.parent}: another sweep (pid {holder}) is running into this directory; "
                           "wait for it to end, or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return self

    def __exit__(self, *exc) -> bool:
        if self.fd is not None:
            os.close(self.fd)   # releases the flock; the file stays (removing it would race a new holder)
            self.fd = None
        return False


def _prepare(sweep: Sweep, out: Path, sweep_file: Path | None) -> None:
    doc = {**sweep.to_dict(), "variants": [{"variant": v.label, "key": v.key, "values": v.values}
                                           for v in sweep.variants]}
    atomic_write_text(out / SWEEP_JSON, json.dumps(doc, indent=2, default=str) + "\n")
    if sweep_file is not None:
        atomic_write_text(out / "sweep.yaml", Path(sweep_file).read_text(encoding="utf-8"))


def done_records(out: Path, keys) -> dict[str, dict]:
    """The records of ``out`` that count as done: every one but ``lost`` (a rerun tries those again)."""
    return {k: r for k, r in read_records(out, keys).items() if r["status"] != "lost"}


def check_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address``, or a one-line :class:`RunError`."""
    from distributed import Client
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise RunError(f"--scheduler {address}: expected a Dask scheduler address such as "
                       f"tcp://10.0.0.5:8786, found {address!r} ({exc})") from None
    if scheme in ("tcp", "tls"):   # nothing listening is said at once, not after the handshake's time limit
        import socket
        try:
            socket.create_connection((host, port), timeout=timeout).close()
        except OSError as exc:
            raise RunError(f"--scheduler {address}: nothing answers at {host}:{port} within {timeout:g} s "
                           f"({exc.strerror or type(exc).__name__})") from None
    import threading
    got: dict = {}

    def connect():
        try:
            got["client"] = Client(address, timeout=timeout, set_as_default=False)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
            got["error"] = exc

    # the whole handshake within the time limit: a server that accepts and stays silent would
    # keep Client() waiting for ever (its connect timeout covers the TCP connection only)
    th = threading.Thread(target=connect, daemon=True, name="ilc-scheduler-check")
    th.start()
    th.join(timeout + 5)
    if th.is_alive():
        raise RunError(f"--scheduler {address}: something answers at {host}:{port}, but no Dask scheduler "
                       f"handshake came within {timeout + 5:g} s")
    if "client" in got:
        return got["client"]
    try:
        raise got["error"]
    except OSError as exc:
        raise RunError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                       f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    except Exception as exc:  # noqa: BLE001 - whatever a non-Dask server makes the handshake raise
        raise RunError(f"--scheduler {address}: something answers there, but not as a Dask scheduler "
                       f"({type(exc).__name__})") from None


# --------------------------------------------------------------------------
# running

def run_sweep(sweep: Sweep, out: Path | None = None, workers: int | None = None,
              scheduler: str | None = None, progress: bool | str = True, report: bool = True,
              client=None, dashboard: str | None = None) -> SweepResult:
    """Run every variant of ``sweep`` without a record in ``out``; write the table (and report).

    ``workers``: worker processes of a ``LocalCluster`` (default: one per core),
    0 = serially in a child process; ``scheduler``: the address of an existing
    cluster instead (checked before anything is written); ``client``: an
    existing ``distributed.Client`` (tests, notebooks); ``dashboard``: the
    address of the local cluster's dashboard (None: none; nothing listens on
    8787).  ``progress``: True (a bar on a terminal, a line per variant
    otherwise), ``"bar"``, ``"lines"`` or False.  A KeyboardInterrupt ends it
    within seconds, the records written kept.
    """
    out = Path(out) if out is not None else default_out(sweep)
    own_client = None
    if scheduler is not None and client is None:
        client = own_client = check_scheduler(scheduler)   # before anything is written in out
    try:
        out.mkdir(parents=True, exist_ok=True)
        with SweepLock(out):
            return _locked(sweep, out, workers, client, progress, report, dashboard)
    finally:
        if own_client is not None:
            own_client.close(timeout=5)


def _locked(sweep, out, workers, client, progress, report, dashboard) -> SweepResult:
    _prepare(sweep, out, Path(sweep.source))
    done = done_records(out, [v.key for v in sweep.variants])
    todo = [v for v in sweep.variants if v.key not in done]
    ran: list[str] = []
    t0 = time.perf_counter()
    payloads = [_payload(v, out) for v in todo]
    link = None
    from ilc.sweep.progress import Progress
    with Progress(len(sweep.variants), len(done), out, progress) as bar:
        def finished(rec: dict) -> None:
            write_record(out, rec)
            done[rec["key"]] = rec
            ran.append(rec["key"])
            bar.finished(rec)

        if not payloads:
            pass
        elif workers == 0 and client is None:
            _run_serial(payloads, finished, bar)
        else:
            link = _run_dask(payloads, finished, bar, workers, client, dashboard)
    elapsed = time.perf_counter() - t0
    cols = [a.column for a in sweep.axes]
    records = read_records(out, [v.key for v in sweep.variants])
    table = results_table([records[v.key] for v in sweep.variants if v.key in records], cols)
    write_table(out, table)
    html = None
    if report:
        from ilc.sweep.report import write_sweep_report
        html = write_sweep_report(out)[1]
    return SweepResult(out, table, tuple(ran), tuple(k for k in done if k not in ran), html,
                       {"elapsed_s": elapsed, "variants_run": len(ran)}, link)


# -- serially, in one child process at a time

def _serial_child(conn) -> None:
    """The child of :class:`_SerialWorker`: run the payloads it is sent until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the driver's to handle
    while True:
        try:
            payload = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(run_variant(payload))


class _SerialWorker:
    """One child process that runs variants one after another, started again when it dies."""

    def __init__(self):
        import multiprocessing
        self.ctx = multiprocessing.get_context("spawn")
        self.proc = self.conn = None

    def _start(self) -> None:
        parent, child = self.ctx.Pipe()
        # not daemonic: a variant with plant.isolate starts a process of its own
        self.proc = self.ctx.Process(target=_serial_child, args=(child,), name="ilc-sweep-variant")
        self.proc.start()
        child.close()
        self.conn = parent

    def run(self, payload: dict) -> dict | str:
        """The variant's record, or how the process died (``'SIGABRT'``, ``'exit code 3'``)."""
        if self.proc is None or not self.proc.is_alive():
            self._start()
        try:
            self.conn.send(payload)
            while True:
                if self.conn.poll(0.2):
                    return self.conn.recv()
                if not self.proc.is_alive():
                    break
        except (EOFError, OSError, BrokenPipeError):
            pass
        self.proc.join(5)
        code = self.proc.exitcode
        self.proc = None
        if code is not None and code < 0:
            try:
                return f"killed by {signal.Signals(-code).name}"
            except ValueError:
                return f"killed by signal {-code}"
        return f"exit code {code}"

    def close(self) -> None:
        if self.proc is not None:
            if self.conn is not None:
                self.conn.close()
            self.proc.join(1)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join(5)
            self.proc = None


def _run_serial(payloads: list[dict], finished, bar) -> None:
    worker = _SerialWorker()
    try:
        for p in payloads:
            tries = 0
            while True:
                tries += 1
                bar.started(p, 1)
                rec = worker.run(p)
                if isinstance(rec, dict):
                    break
                rec = _death(p, tries, f"its process was {rec}" if rec.startswith("killed") else rec)
                if rec is not None:
                    break
                bar.retry(p, tries)
            finished(rec | {"tries": tries})
    finally:
        worker.close()


# -- on Dask

def dask_setup(worker) -> None:
    """Preloaded into the local cluster's workers: Ctrl-C (SIGINT to the terminal's process group)
    is the driver's to handle; a worker would otherwise print its tracebacks."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _free_threads(client) -> int:
    try:
        return sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
    except Exception:  # noqa: BLE001 - a scheduler in trouble: try again at the next poll
        return 0


def _run_dask(payloads: list[dict], finished, bar, workers, client, dashboard) -> str | None:
    import dask
    import threading

    from distributed import Client, LocalCluster

    own_cluster = own_client = None
    with dask.config.set(DASK_CONFIG):
        if client is None:
            n = workers or os.cpu_count() or 1
            own_cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=dashboard, silence_logs=50, preload=["ilc.sweep.execute"],
                # no dashboard: the scheduler's HTTP server (health, metrics) on a free port, not 8787
                scheduler_kwargs=None if dashboard else {"dashboard_address": "127.0.0.1:0"})
            client = own_client = Client(own_cluster, set_as_default=False)
        link = client.dashboard_link if dashboard else None
        if link:
            bar.note(f"dashboard: {link}", always=True)
        pending = list(reversed(payloads))   # popped from the end: in variant order
        tries: dict[str, int] = {}
        inflight: dict = {}
        changed = threading.Event()   # set (in the client's thread) when a future is done
        interrupted = False
        no_worker_since = None
        threads, asked = 0, 0.0
        try:
            while pending or inflight:
                if pending and (len(inflight) >= threads or time.monotonic() - asked > 1.0):
                    # the scheduler asked at most once a second: a round trip per variant is overhead
                    threads, asked = _free_threads(client), time.monotonic()
                free = threads - len(inflight)
                while pending and free > 0:
                    p = pending.pop()
                    tries[p["key"]] = tries.get(p["key"], 0) + 1
                    f = client.submit(run_variant, p, key=f"variant-{p['key']}-{tries[p['key']]}", pure=False)
                    inflight[f] = p
                    f.add_done_callback(lambda _: changed.set())
                    free -= 1
                if not inflight:   # no worker: wait for one (a LocalCluster restarts its own)
                    no_worker_since = no_worker_since or time.monotonic()
                    if time.monotonic() - no_worker_since > NO_WORKER_TIMEOUT_S:
                        raise RunError(f"the Dask scheduler has had no worker for {NO_WORKER_TIMEOUT_S:g} s; "
                                       "the records written are kept: rerun the sweep to continue")
                    time.sleep(0.2)
                    continue
                no_worker_since = None
                bar.running(len(inflight))
                changed.wait(0.5)   # a timeout: poll the workers again (one may have joined)
                changed.clear()
                for f in [f for f in inflight if f.done()]:
                    p = inflight.pop(f)
                    rec = None
                    if f.status == "finished":
                        try:
                            rec = f.result()
                        except Exception:  # noqa: BLE001 - lost on its way back: as a dead worker
                            rec = None
                    if rec is None:
                        rec = _death(p, tries[p["key"]], _how(f))
                        if rec is None:
                            asked = 0.0   # a worker died: ask how many there are now
                            bar.retry(p, tries[p["key"]])
                            pending.append(p)
                            continue
                    f.release()
                    finished(rec | {"tries": tries[p["key"]]})
        except BaseException:
            interrupted = True
            raise
        finally:
            _shutdown(client, inflight, own_client, own_cluster, interrupted)
    return link


def _how(f) -> str:
    try:
        exc = f.exception(timeout=1)
    except Exception as e:  # noqa: BLE001 - a cancelled future raises its CancelledError here
        exc = e
    return f"Dask: {type(exc).__name__}" if exc is not None else f"Dask: {f.status}"


def _shutdown(client, inflight, own_client, own_cluster, interrupted: bool) -> None:
    """Close what this sweep started; interrupted, within seconds, killing workers that hang.

    Interrupted, the killed workers' connections close under Dask's feet, and its loggers in this
    process would print their tracebacks (``Batched Comm Closed``, ``CommClosedError``) around the
    one line the CLI prints: they are silenced for the rest of this process, which is ending."""
    if interrupted:
        import logging

        logging.getLogger("distributed").setLevel(logging.CRITICAL + 1)
        try:
            client.cancel(list(inflight), force=True)
        except Exception:  # noqa: BLE001 - the scheduler may be gone already
            pass
        if own_cluster is not None:
            for nanny in list(own_cluster.workers.values()):
                try:
                    nanny.close_gracefully()   # no restart of the process killed next
                    if nanny.pid:
                        os.kill(nanny.pid, signal.SIGKILL)
                except Exception:  # noqa: BLE001 - already gone
                    pass
    if own_client is not None:
        try:
            own_client.close(timeout=5)
        except Exception:  # noqa: BLE001
            pass
    if own_cluster is not None:
        try:
            own_cluster.close(timeout=10)
        except Exception:  # noqa: BLE001
            pass
