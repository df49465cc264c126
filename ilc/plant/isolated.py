"""A plant in a worker process, so that a crashing or hanging FMU cannot take a campaign down.

Vendor FMUs are binaries we did not write: one that dereferences a null
pointer or calls ``abort()`` kills the process that loaded it, and one that
loops forever inside its C code cannot be interrupted in that process (not
even by Ctrl-C: Python handles signals only between its own bytecodes).
:class:`IsolatedPlant` runs the plant (:func:`ilc.plant.factory.open_fmu`) in a child process
(``spawn``: a clean interpreter, no inherited library state) and forwards the
plant's interface (:mod:`ilc.plant.protocol`) to it over a pipe.  Whole trials and whole
linearisations are single calls (the compiled kernel does the loop inside the
worker), so the pipe costs little.

What can go wrong, and what happens:

* the worker dies (a signal, an exit): the call raises
  :class:`~ilc.errors.FmuError` naming the signal and the call;
* a call does not answer within ``timeout`` seconds (``plant.timeout`` in a
  campaign; per call, and a whole trial is one call): the worker is killed
  and the call raises :class:`~ilc.errors.FmuTimeoutError`;
* Ctrl-C in the campaign: the worker ignores SIGINT; the parent kills it
  and the ``KeyboardInterrupt`` goes on, so Ctrl-C works even while the FMU
  hangs;
* the campaign's process is killed (SIGKILL): the worker follows it.  On
  Linux the kernel sends it SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``); everywhere, a watchdog thread in the worker
  exits the process once its parent's pid changes (it runs while the FMU
  hangs: ctypes releases the GIL during foreign calls).

In the first two cases a trial ends with status ``integration_failed`` and
the campaign stops cleanly with every completed cycle on disk.  The next call
starts a fresh worker.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from typing import Any

from ilc.errors import FmuError, FmuTimeoutError, NonFiniteError
from ilc.plant.protocol import ColumnPlant, Plant, PlantState, StatePlant, TrialPlant, members

#: attributes read once from the worker's plant after it starts: the protocols' data attributes
_STATIC = tuple(name for cls in (TrialPlant, Plant) for name in cls.__annotations__)
#: properties asked of the worker at every access (they change as the plant moves)
_LIVE = ("t", "z", "has_events")
#: methods forwarded as they are: every other callable of the protocols
_FORWARDED = tuple(name for name in dict.fromkeys((*members(StatePlant), *members(ColumnPlant)))
                   if name not in _STATIC and name not in _LIVE and name not in ("save", "close"))

#: seconds between the watchdog's looks at the parent
_WATCH_PERIOD = 0.5
#: PR_SET_PDEATHSIG of <linux/prctl.h>
_PR_SET_PDEATHSIG = 1


def _follow_parent(parent_pid: int) -> None:
    """Make this worker die with the process that started it (see the module docstring)."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass                      # the watchdog below still covers it

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:     # re-parented: the campaign is gone
                os._exit(1)
            time.sleep(_WATCH_PERIOD)

    # also catches a parent that died before prctl took effect
    threading.Thread(target=watch, name="ilc-plant-watchdog", daemon=True).start()


def _serve(conn, parent_pid, args, kwargs) -> None:
    """The worker's loop: build the plant, then answer (method, args, kwargs) requests."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C is the parent's to handle
    _follow_parent(parent_pid)
    from ilc.plant.factory import open_fmu

    try:
        plant = open_fmu(*args, **kwargs)  # model exchange, or co-simulation only
    except Exception as exc:  # report construction errors (unknown variable, ...) as they are
        conn.send(("err", type(exc).__name__, str(exc)))
        return
    conn.send(("ok", {name: getattr(plant, name) for name in _STATIC}))
    while True:
        try:
            request = conn.recv()
        except EOFError:
            break
        if request is None:
            break
        name, a, kw = request
        try:
            attr = getattr(plant, name)
            result = attr(*a, **kw) if callable(attr) else attr
            if isinstance(result, PlantState) and result.fmu_state is not None:
                # an FMU snapshot lives in the worker's memory: it cannot cross the pipe
                result = PlantState(result.t, result.z, None, complete=False)
            conn.send(("ok", result))
        except Exception as exc:
            conn.send(("err", type(exc).__name__, str(exc)))
    plant.close()


class IsolatedPlant:
    """The :class:`~ilc.plant.protocol.Plant` interface, served by a worker process.

    Takes the arguments of :func:`ilc.plant.factory.open_fmu` (without ``isolate``), and ``timeout``:
    the seconds one call may take before the worker is killed (``None``: no
    limit).  Use it where the FMU is not trusted (``plant.isolate`` in a
    campaign).
    """

    def __init__(self, *args, timeout: float | None = None, **kwargs):
        if timeout is not None and not timeout > 0:
            raise ValueError(f"IsolatedPlant: timeout must be > 0 seconds or None, got {timeout!r}")
        self._args, self._kwargs = args, kwargs
        self.timeout = timeout
        self._proc = None
        self._conn = None
        self._start()

    @property
    def worker_pid(self) -> int | None:
        """The pid of the worker process now serving the plant (None between workers)."""
        return self._proc.pid if self._proc is not None else None

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, os.getpid(), self._args, self._kwargs),
                                 daemon=True, name="ilc-plant")
        self._proc.start()
        child.close()
        self._conn = parent
        status = self._receive("starting the plant")
        self.__dict__.update(status)

    def _kill(self) -> None:
        """End the worker now (it may be spinning inside the FMU) and forget it."""
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.join(5)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _receive(self, what: str) -> Any:
        try:
            if self.timeout is not None and not self._conn.poll(self.timeout):
                self._kill()
                raise FmuTimeoutError(
                    f"{self._fmu_name()}: no answer within {self.timeout:g} s while {what} "
                    "(plant.timeout); the FMU hangs or is slower than that, so its worker process "
                    "was killed. Raise plant.timeout if the FMU is just slow")
            reply = self._conn.recv()
        except (EOFError, ConnectionResetError, OSError):
            self._died(what)
        except BaseException as exc:
            if not isinstance(exc, FmuTimeoutError):
                self._kill()          # Ctrl-C while the FMU runs (perhaps hangs): end its worker too
            raise
        if reply[0] == "ok":
            return reply[1]
        kind, message = reply[1], reply[2]
        typed = {cls.__name__: cls for cls in (FmuError, NonFiniteError, FmuTimeoutError)}
        if kind in typed:
            raise typed[kind](message)
        raise FmuError(f"{kind} in the plant worker while {what}: {message}")

    def _fmu_name(self) -> str:
        return str(self.__dict__.get("fmu_path") or (self._args or [self._kwargs.get("fmu_path")])[0])

    def _died(self, what: str) -> None:
        """The worker is gone without a reply: raise an FmuError saying how it died."""
        self._proc.join(5)
        code = self._proc.exitcode
        how = (f"signal {signal.Signals(-code).name}" if code is not None and code < 0
               else f"exit code {code}")
        self._proc = None
        raise FmuError(f"the FMU's worker process died ({how}) while {what}; "
                       "the FMU crashed, the campaign did not") from None

    def _call(self, name: str, *args, **kwargs) -> Any:
        if self._proc is None or not self._proc.is_alive():
            self._start()  # a new worker after a crash: the FMU is re-extracted and re-instantiated
        self._conn.send((name, args, kwargs))
        return self._receive(f"calling {name}")

    # the protocols' methods are forwarded as they are (below the class); these differ
    def save(self, full: bool = False):
        if full:
            raise FmuError("a full FMU snapshot cannot cross process boundaries; use save(full=False)")
        return self._call("save")

    def close(self):
        if self._proc is not None and self._proc.is_alive():
            try:
                self._conn.send(None)
            except OSError:
                pass
            self._proc.join(5)
            if self._proc.is_alive():
                self._proc.kill()
        self._proc = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _forward(name: str):
    def method(self, *args, **kwargs):
        return self._call(name, *args, **kwargs)

    method.__name__ = method.__qualname__ = name
    method.__doc__ = f"``{name}`` of the plant in the worker (see :class:`ilc.plant.protocol.StatePlant`)."
    return method


def _live(name: str):
    return property(lambda self: self._call(name), doc=f"``{name}`` of the plant in the worker, now.")


for _name in _FORWARDED:
    setattr(IsolatedPlant, _name, _forward(_name))
for _name in _LIVE:
    setattr(IsolatedPlant, _name, _live(_name))
