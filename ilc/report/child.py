"""The report of ``ilc run`` drawn in a child process, whose imports overlap the run's cycles.

Drawing the figures needs matplotlib and pandas, about a second of imports
that the cycles do not need.  ``ilc run`` begins a :class:`ReportProcess`
once the campaign is prepared, before the run opens its plant: the child, a
fork of the run's process (``python -m ilc.report.child`` where the OS does
not fork), imports :mod:`ilc.report.pages` on the machine's other core while
the cycles run, then waits for one request, the run directory, and writes that
run's figures and report (:func:`ilc.report.pages.write_report`, the same as
``ilc report DIR``; where a core is free, a fork of the child draws one of the
figures meanwhile).

It answers one JSON line: the two paths, or the error.  The parent raises a
workbench error again as one line (a :class:`StoreWriteError` as such, so
that the CLI can say what is safe); a child that dies without an answer is a
:class:`~ilc.errors.RunError` with its last words.  The child ignores Ctrl-C
(the parent handles it and ends it), and ends when its requests end, so it
never outlives the run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path


class ReportProcess:
    """A child process that imports the report's modules from :meth:`begin` on and draws a run's report
    when asked (:meth:`start`, :meth:`wait`).

    Where the OS forks (POSIX) and this process runs no other thread, the child
    is a fork of this process: it has the campaign's modules already and imports
    only matplotlib and pandas; elsewhere it is ``python -m ilc.report.child``.  Use it as a context manager (or call
    :meth:`close`): a child not asked for a report is ended.  If no child can
    be started, :meth:`wait` draws the report in this process.
    """

    def __init__(self, fork: bool | None = None):
        self._fork = fork       # None: fork where the OS can and this process has no other thread
        self._proc: subprocess.Popen | None = None
        self._pid: int | None = None
        self._requests = self._replies = None
        self._run_dir: Path | None = None

    def __enter__(self) -> "ReportProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._proc is not None or self._pid is not None

    def begin(self) -> None:
        """Start the child (once): call it from the main thread, before the run opens its plant."""
        if self.running:
            return
        import threading

        # a fork copies one thread: another one's locks (imports, logging, malloc) would stay held in it
        fork = (hasattr(os, "fork") and threading.active_count() == 1) if self._fork is None else self._fork
        try:
            self._fork_child() if fork else self._spawn_child()
        except OSError:
            self._proc = self._pid = None

    def _spawn_child(self) -> None:
        # single-threaded BLAS: the child forks (no BLAS threads to leave behind), and draws, not solves
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self._proc = subprocess.Popen([sys.executable, "-m", "ilc.report.child"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                      encoding="utf-8", env=env)
        self._requests, self._replies = self._proc.stdin, self._proc.stdout

    def _fork_child(self) -> None:
        requests_r, requests_w = os.pipe()
        replies_r, replies_w = os.pipe()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:                                   # the child: serves one request, then ends
            code = 1
            try:
                os.close(requests_w)
                os.close(replies_r)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)                    # its words come back in its reply, not on the terminal,
                os.dup2(devnull, 2)                    # and it holds no pipe of whoever reads the run's output
                code = _serve(os.fdopen(requests_r, "r", encoding="utf-8"),
                              os.fdopen(replies_w, "w", encoding="utf-8"))
            finally:
                os._exit(code)
        os.close(requests_r)
        os.close(replies_w)
        self._pid = pid
        self._requests = os.fdopen(requests_w, "w", encoding="utf-8")
        self._replies = os.fdopen(replies_r, "r", encoding="utf-8")

    def start(self, run_dir: Path) -> None:
        """Ask the child for the figures, ``report.md`` and ``report.html`` of ``run_dir`` (a finished run);
        :meth:`wait` gives them.  The caller goes on meanwhile."""
        self._run_dir = Path(run_dir)
        if self.running:
            try:
                self._requests.write(json.dumps({"run_dir": str(run_dir)}) + "\n")
                self._requests.close()
            except OSError:       # the child is gone: what it left is read by wait()
                pass

    def wait(self) -> tuple[Path, Path]:
        """The report :meth:`start` asked for: ``(report.md, report.html)``, or its error raised here."""
        run_dir = self._run_dir
        if not self.running:
            from ilc.report.pages import write_report
            from ilc.runs.store import RunStore

            return write_report(RunStore.open(run_dir, verify=False))
        try:
            out = self._replies.read()
            err, status = self._end(kill=False)
        except BaseException:
            self._end(kill=True)
            raise
        lines = out.strip().splitlines()
        try:
            reply = json.loads(lines[-1])
        except (IndexError, ValueError):
            last = (err.strip().splitlines() or [f"exit status {status}"])[-1]
            raise _error(f"{run_dir}: drawing the report failed in its child process ({last[:200]})") from None
        if "error" not in reply:
            return Path(reply["md"]), Path(reply["html"])
        write = reply.get("write")
        if write is not None:
            from ilc.runs.store import StoreWriteError

            raise StoreWriteError(Path(write["path"]), OSError(write["errno"], write["strerror"]), write["safe"])
        raise _error(reply["error"])

    def write(self, run_dir: Path) -> tuple[Path, Path]:
        """:meth:`begin`, :meth:`start` and :meth:`wait`."""
        self.begin()
        self.start(run_dir)
        return self.wait()

    def close(self) -> None:
        """End the child if it was not asked for a report, or its report is not awaited (an error
        on the way); it writes nothing until it is asked."""
        if self.running:
            self._end(kill=True)

    def _end(self, kill: bool) -> tuple[str, int]:
        """Reap the child (killed first with ``kill``): its stderr (spawned children) and exit status."""
        proc, pid = self._proc, self._pid
        self._proc = self._pid = None
        if kill:
            try:
                proc.kill() if proc is not None else os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        err = ""
        try:
            if proc is not None:
                err = proc.stderr.read()
                status = proc.wait()
            else:
                status = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
        finally:
            for f in (self._requests, self._replies, proc.stderr if proc is not None else None):
                try:
                    if f is not None:
                        f.close()
                except OSError:     # a request never read: the pipe is broken, nothing to flush
                    pass
        return err, status


def _error(message: str):
    from ilc.errors import RunError

    return RunError(message)


#: the figures the forked process draws (about half of the drawing time); this process draws the others
FORKED_FIGURES = ("tracking",)


def _error_reply(exc: BaseException) -> dict:
    from ilc.errors import IlcError
    from ilc.runs.store import StoreWriteError

    if isinstance(exc, StoreWriteError):
        return {"error": str(exc), "write": {"path": str(exc.path), "errno": exc.error.errno,
                                             "strerror": exc.error.strerror, "safe": exc.safe}}
    if isinstance(exc, IlcError):
        return {"error": str(exc)}
    return {"error": f"drawing the report failed: {type(exc).__name__}: {exc}"}


def _draw_in_two(store) -> list[Path]:
    """The run's figures, drawn by this process and a fork of it (the modules imported and the drawn
    cycles loaded once, before the fork), where a core is free (else by this process alone): the
    figures' paths, in the report's order."""
    import os

    from ilc.report import figures as plots

    data = plots.run_data(store)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if cores < 2 or os.getloadavg()[0] > cores + 0.5:    # no core to spare: a fork would only add its copying
        return plots.plot_all(store, data)
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:                                   # the fork: its figures, then its error, if any, on the pipe
        os.close(read)
        reply = b""
        try:
            plots.plot_all(store, data, names=FORKED_FIGURES)
        except BaseException as exc:  # noqa: BLE001 - handed to the process that forked it
            reply = json.dumps(_error_reply(exc)).encode()
        finally:
            os.write(write, reply)
            os._exit(0)
    os.close(write)
    try:
        plots.plot_all(store, data, names=[n for n in plots.FIGURES if n not in FORKED_FIGURES])
    finally:
        with os.fdopen(read, "rb") as pipe:
            said = pipe.read()
        _, status = os.waitpid(pid, 0)
    if said:
        raise _Forked(json.loads(said))
    if status:
        raise RuntimeError(f"the process drawing {', '.join(FORKED_FIGURES)} ended with status {status}")
    return [store.figures_dir / f"{name}.png" for name in plots.FIGURES]


class _Forked(Exception):
    """The error of the forked process, as its reply."""

    def __init__(self, reply: dict):
        super().__init__(reply["error"])
        self.reply = reply


def _answer(request: dict) -> dict:
    from ilc.report.pages import write_report
    from ilc.runs.store import RunStore

    try:
        # the parent has just written and checked every file; each file the figures read is checked again
        store = RunStore.open(Path(request["run_dir"]), verify=False)
        figures = _draw_in_two(store) if store.options.figures and store.completed_cycles() else None
        md, html = write_report(store, figures=figures)
        return {"md": str(md), "html": str(html)}
    except _Forked as exc:
        return exc.reply
    except Exception as exc:  # noqa: BLE001 - said in one line (a bug with its type)
        return _error_reply(exc)


def _serve(requests, replies) -> int:
    """The child's work: the report's modules imported now (while the parent's cycles run), then one
    request answered (none if ``requests`` ends first: the run ended without asking)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C is the parent's; it ends us
    failed = None
    try:
        # with what the report imports on its way (the store reads campaign.yaml with the campaign
        # package's limits)
        import ilc.campaign  # noqa: F401
        import ilc.report.pages  # noqa: F401
        import ilc.report.quantities  # noqa: F401
        import ilc.runs.expect  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - said when the report is asked for
        failed = {"error": f"drawing the report failed: {type(exc).__name__}: {exc}"}
    line = requests.readline()
    if not line.strip():
        return 0
    replies.write(json.dumps(failed or _answer(json.loads(line))) + "\n")
    replies.flush()
    return 0


def main() -> int:
    return _serve(sys.stdin, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
