"""A plant in a worker process, so that a crashing FMU cannot take a campaign down.

Vendor FMUs are binaries we did not write: one that dereferences a null
pointer or calls ``abort()`` kills the process that loaded it.
:class:`IsolatedPlant` runs the :class:`~ilc.plant.Plant` in a child process
(``spawn``: a clean interpreter, no inherited library state) and forwards the
narrow stepping interface to it over a pipe.  Whole trials and whole
linearisations are single calls (the compiled kernel does the loop inside the
worker), so the pipe costs little.

If the worker dies, the call raises :class:`~ilc.errors.FmuError` naming the
signal and the call.  A trial then ends with status ``integration_failed``
and the campaign stops cleanly with every completed cycle on disk.  The next
call starts a fresh worker.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from typing import Any

from ilc.errors import FmuError, FmuTimeoutError, NonFiniteError

#: attributes read once from the worker's plant after it starts
_STATIC = ("fmu_path", "T_a", "integrator", "n_states", "state_names", "record_names", "compiled",
           "provides_directional", "can_save_fmu_state", "fmi_version")


def _serve(conn, args, kwargs) -> None:
    """The worker's loop: build the plant, then answer (method, args, kwargs) requests."""
    from ilc.plant import Plant

    try:
        plant = Plant(*args, **kwargs)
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
            conn.send(("ok", attr(*a, **kw) if callable(attr) else attr))
        except Exception as exc:
            conn.send(("err", type(exc).__name__, str(exc)))
    plant.close()


class IsolatedPlant:
    """The :class:`~ilc.plant.Plant` interface, served by a worker process.

    Takes the same arguments as :class:`~ilc.plant.Plant`.  Use it where the
    FMU is not trusted (``plant.isolate: true`` in a campaign).
    """

    def __init__(self, *args, **kwargs):
        self._args, self._kwargs = args, kwargs
        self._proc = None
        self._conn = None
        self._start()

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self._args, self._kwargs), daemon=True,
                                 name="ilc-plant")
        self._proc.start()
        child.close()
        self._conn = parent
        status = self._receive("starting the plant")
        self.__dict__.update(status)

    def _receive(self, what: str) -> Any:
        try:
            reply = self._conn.recv()
        except (EOFError, ConnectionResetError, OSError):
            self._proc.join(5)
            code = self._proc.exitcode
            how = (f"signal {signal.Signals(-code).name}" if code is not None and code < 0
                   else f"exit code {code}")
            self._proc = None
            raise FmuError(f"the FMU's worker process died ({how}) while {what}; "
                           "the FMU crashed, the campaign did not") from None
        if reply[0] == "ok":
            return reply[1]
        kind, message = reply[1], reply[2]
        typed = {cls.__name__: cls for cls in (FmuError, NonFiniteError, FmuTimeoutError)}
        if kind in typed:
            raise typed[kind](message)
        raise FmuError(f"{kind} in the plant worker while {what}: {message}")

    def _call(self, name: str, *args, **kwargs) -> Any:
        if self._proc is None or not self._proc.is_alive():
            self._start()  # a new worker after a crash: the FMU is re-extracted and re-instantiated
        self._conn.send((name, args, kwargs))
        return self._receive(f"calling {name}")

    # the narrow stepping interface (see ilc.plant)
    def reset(self, parameters=None):
        return self._call("reset", parameters)

    def save(self, full: bool = False):
        if full:
            raise FmuError("a full FMU snapshot cannot cross process boundaries; use save(full=False)")
        return self._call("save")

    def restore(self, state):
        return self._call("restore", state)

    def step(self, u: float):
        return self._call("step", u)

    def measure(self):
        return self._call("measure")

    def record(self):
        return self._call("record")

    def state_nominals(self):
        return self._call("state_nominals")

    @property
    def z(self):
        return self._call("z")

    @property
    def t(self):
        return self._call("t")

    def sample(self, t, z, u):
        return self._call("sample", t, z, u)

    def outputs_at(self, z, u=0.0, t=None):
        return self._call("outputs_at", z, u, t)

    def derivatives(self, z, u, t=None):
        return self._call("derivatives", z, u, t)

    def directional_jacobian(self, z, u, t=None):
        return self._call("directional_jacobian", z, u, t)

    def sample_jacobian(self, t, z, u, dz, du, central=False):
        return self._call("sample_jacobian", t, z, u, dz, du, central)

    def states_along(self, t, z0, u):
        return self._call("states_along", t, z0, u)

    def sample_jacobians(self, t, Z, u, dz, du, central=False):
        return self._call("sample_jacobians", t, Z, u, dz, du, central)

    def closed_loop(self, controller, t, w_x, w_p, u_ff, noise=None, force_switch=None):
        return self._call("closed_loop", controller, t, w_x, w_p, u_ff, noise, force_switch)

    def check_stiffness(self, states, inputs, times):
        return self._call("check_stiffness", states, inputs, times)

    def spectral_radius(self, z, u, t, dz):
        return self._call("spectral_radius", z, u, t, dz)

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
