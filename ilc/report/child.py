"""The report of ``ilc run`` drawn in a child process, whose imports overlap the run's cycles.

Drawing the figures needs matplotlib and pandas, about a second of imports
that the cycles do not need.  ``ilc run`` starts :class:`ReportProcess`
before it loads the campaign: the child (``python -m ilc.report.child``)
imports :mod:`ilc.report.pages` on the machine's other core while the run
prepares and runs its cycles, then waits for one request on stdin, the run
directory, and writes that run's figures and report
(:func:`ilc.report.pages.write_report`, the same as ``ilc report DIR``).

It answers one JSON line on stdout: the two paths, or the error.  The
parent raises a workbench error again as one line (a :class:`StoreWriteError`
as such, so that the CLI can say what is safe); a child that dies without an
answer is a :class:`~ilc.errors.RunError` with its last words.  The child
ignores Ctrl-C (the parent handles it) and ends when its stdin closes, so it
never outlives the run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


class ReportProcess:
    """A child process that imports the report's modules now and draws a run's report on :meth:`write`.

    Use it as a context manager (or call :meth:`close`): a child not asked for a
    report is ended.  If the child cannot be started, :meth:`write` draws the
    report in this process.
    """

    def __init__(self):
        try:
            # single-threaded BLAS: the child forks (no BLAS threads to leave behind), and draws, not solves
            env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
            self._proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "ilc.report.child"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, encoding="utf-8", env=env)
        except OSError:
            self._proc = None
        self._run_dir: Path | None = None

    def __enter__(self) -> "ReportProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, run_dir: Path) -> None:
        """Ask the child for the figures, ``report.md`` and ``report.html`` of ``run_dir`` (a finished run);
        :meth:`wait` gives them.  The caller goes on meanwhile."""
        self._run_dir = Path(run_dir)
        if self._proc is not None:
            try:
                self._proc.stdin.write(json.dumps({"run_dir": str(run_dir)}) + "\n")
                self._proc.stdin.flush()
            except OSError:       # the child is gone: its last words are read by wait()
                pass

    def wait(self) -> tuple[Path, Path]:
        """The report :meth:`start` asked for: ``(report.md, report.html)``, or its error raised here."""
        run_dir = self._run_dir
        if self._proc is None:
            from ilc.report.pages import write_report
            from ilc.runs.store import RunStore

            return write_report(RunStore.open(run_dir, verify=False))
        proc, self._proc = self._proc, None
        try:
            out, err = proc.communicate()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        lines = out.strip().splitlines()
        try:
            reply = json.loads(lines[-1])
        except (IndexError, ValueError):
            last = (err.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
            raise _error(f"{run_dir}: drawing the report failed in its child process ({last[:200]})") from None
        if "error" not in reply:
            return Path(reply["md"]), Path(reply["html"])
        write = reply.get("write")
        if write is not None:
            from ilc.runs.store import StoreWriteError

            raise StoreWriteError(Path(write["path"]), OSError(write["errno"], write["strerror"]), write["safe"])
        raise _error(reply["error"])

    def write(self, run_dir: Path) -> tuple[Path, Path]:
        """:meth:`start` and :meth:`wait`."""
        self.start(run_dir)
        return self.wait()

    def close(self) -> None:
        """End the child if it was not asked for a report, or its report is not awaited (an error
        on the way); it writes nothing until it is asked."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        proc.kill()
        proc.communicate()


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


def main() -> int:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C is the parent's; it closes our stdin
    # the point: imported while the parent's cycles run, with what the report imports on its way
    # (the store reads campaign.yaml with the campaign package's limits)
    import ilc.campaign  # noqa: F401
    import ilc.report.pages  # noqa: F401
    import ilc.report.quantities  # noqa: F401
    import ilc.runs.expect  # noqa: F401

    line = sys.stdin.readline()
    if not line.strip():
        return 0                                     # the run ended without asking for a report
    reply = _answer(json.loads(line))
    sys.stdout.write(json.dumps(reply) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
