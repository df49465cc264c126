"""The compiled kernel (``kernel.c``, ``riccati.c``): built with gcc on first use, loaded with ctypes.

It runs RK4 samples, one-sample Jacobians and whole closed-loop trials
against the FMU's own C functions, which removes Python from the inner loop
(about 50 ctypes calls and as many small numpy operations per sample);
``riccati.c`` does the same for the O(N) update's recursions.  The
shared library is cached under ``$XDG_CACHE_HOME/ilc`` (default
``~/.cache/ilc``) by the hash of its source, so an edit rebuilds it.  Where
no C compiler is found, :func:`load` returns ``None`` and the plant falls back
to its Python implementation, which is the reference the tests compare with.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

from ilc.paths import cache_dir

#: the C sources, built into one shared library
SOURCES = (Path(__file__).with_name("kernel.c"), Path(__file__).with_name("riccati.c"))

c_double_p = ctypes.POINTER(ctypes.c_double)
c_uint_p = ctypes.POINTER(ctypes.c_uint)
c_long_p = ctypes.POINTER(ctypes.c_long)


class PlantStruct(ctypes.Structure):
    """Mirror of ``ilc_plant`` in kernel.c."""

    _fields_ = [
        ("v3", ctypes.c_int),
        ("inst", ctypes.c_void_p),
        ("set_time", ctypes.c_void_p), ("set_x", ctypes.c_void_p), ("get_dx", ctypes.c_void_p),
        ("set_real", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
        ("n", ctypes.c_size_t),
        ("u_vr", ctypes.c_uint), ("u_scale", ctypes.c_double),
        ("y_vr", ctypes.c_uint * 2), ("y_scale", ctypes.c_double * 2),
        ("nrec", ctypes.c_size_t), ("rec_vr", c_uint_p), ("rec_scale", c_double_p),
        ("substeps", ctypes.c_int), ("T_a", ctypes.c_double),
        ("work", c_double_p),
        ("events", ctypes.c_int), ("nz", ctypes.c_size_t), ("needs_cis", ctypes.c_int),
        ("get_z", ctypes.c_void_p), ("enter_event", ctypes.c_void_p), ("update", ctypes.c_void_p),
        ("enter_cont", ctypes.c_void_p), ("completed", ctypes.c_void_p), ("get_x", ctypes.c_void_p),
        ("set_state", ctypes.c_void_p), ("get_state", ctypes.c_void_p),
        ("ev", ctypes.c_void_p),  # ilc.plant.events.EventState
        ("zwork", c_double_p), ("event_tol", ctypes.c_double),
        ("max_iterations", ctypes.c_int), ("max_events", ctypes.c_int),
    ]


class ControllerStruct(ctypes.Structure):
    """Mirror of ``ilc_controller`` in kernel.c."""

    _fields_ = [("K_px", ctypes.c_double), ("K_pp", ctypes.c_double), ("sp", ctypes.c_double),
                ("u_min", ctypes.c_double), ("u_max", ctypes.c_double)]


#: kernel.c's status codes
OK, FMI_ERROR, NOT_FINITE, TERMINATE, NO_CONVERGENCE, CHATTER, TIME_EVENT_PAST, NOT_REPRODUCED = range(8)

_MESSAGES = {
    FMI_ERROR: "an FMI call returned an error",
    NOT_FINITE: "the state became non-finite",
    TERMINATE: "the FMU asked to terminate the simulation (terminateSimulation), which a trial cannot do",
    NO_CONVERGENCE: "the event iteration did not converge (newDiscreteStatesNeeded stayed true)",
    CHATTER: "too many events in one sample (chattering)",
    TIME_EVENT_PAST: "the FMU's next time event is not after the current event",
    NOT_REPRODUCED: ("re-simulating the nominal trajectory from the restored FMU state did not reproduce "
                     "it bit for bit (the FMU's state save/restore or its arithmetic is not deterministic)"),
}


def kernel_message(status: int) -> str:
    """What a kernel status code means, in words."""
    return _MESSAGES.get(status, f"kernel status {status}")


def _build(target: Path) -> None:
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        raise OSError("no C compiler (gcc or cc) on PATH")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        subprocess.run([cc, "-O3", "-shared", "-fPIC", "-o", tmp, *map(str, SOURCES), "-lm"],
                       check=True, capture_output=True, text=True)
        os.replace(tmp, target)  # atomic: a concurrent process sees the old file or the new one
    except subprocess.CalledProcessError as exc:
        raise OSError(f"compiling {', '.join(s.name for s in SOURCES)} failed: {exc.stderr.strip()}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@lru_cache(maxsize=1)
def load():
    """The kernel library with its prototypes set, or ``None`` if it cannot be built."""
    digest = hashlib.sha256(b"".join(s.read_bytes() for s in SOURCES)).hexdigest()[:16]
    target = cache_dir() / f"kernel-{digest}.so"
    try:
        if not target.exists():
            _build(target)
        lib = ctypes.CDLL(str(target))
    except OSError:
        return None
    P = ctypes.POINTER(PlantStruct)
    lib.ilc_rk4_sample.argtypes = [P, ctypes.c_double, c_double_p, ctypes.c_double, c_double_p]
    lib.ilc_sample_jacobian.argtypes = [P, ctypes.c_double, c_double_p, ctypes.c_double, c_double_p,
                                        ctypes.c_double, ctypes.c_int, c_double_p, c_double_p, c_double_p,
                                        ctypes.c_void_p, ctypes.c_void_p, c_double_p]
    lib.ilc_trial.argtypes = [P, ctypes.POINTER(ControllerStruct), ctypes.c_size_t, c_double_p,
                              c_double_p, c_double_p, c_double_p, c_double_p, ctypes.c_long, c_double_p,
                              c_double_p, c_double_p, c_double_p, c_double_p, c_double_p,
                              c_double_p, c_double_p, c_long_p, c_long_p, c_double_p]
    lib.ilc_nominal.argtypes = [P, ctypes.c_size_t, c_double_p, c_double_p, c_double_p, c_double_p]
    lib.ilc_jacobians.argtypes = [P, ctypes.c_size_t, c_double_p, c_double_p, c_double_p, c_double_p,
                                  ctypes.c_double, ctypes.c_int, c_double_p, c_double_p, c_double_p, c_double_p,
                                  ctypes.c_int, ctypes.c_void_p, ctypes.c_int]
    sz, d = ctypes.c_size_t, ctypes.c_double
    lib.ilc_riccati_gains.argtypes = [sz, sz, c_double_p, c_double_p, c_double_p, c_double_p, d,
                                      c_double_p, c_double_p, c_double_p, c_double_p, c_double_p]
    lib.ilc_riccati_step.argtypes = [sz, sz, c_double_p, c_double_p, c_double_p, c_double_p, c_double_p,
                                     c_double_p, c_double_p, c_double_p, d, c_double_p, c_double_p, c_double_p]
    lib.ilc_ltv_outputs.argtypes = [sz, sz, c_double_p, c_double_p, c_double_p, c_double_p, c_double_p, c_double_p]
    for f in (lib.ilc_rk4_sample, lib.ilc_sample_jacobian, lib.ilc_trial, lib.ilc_nominal, lib.ilc_jacobians,
              lib.ilc_riccati_gains, lib.ilc_riccati_step, lib.ilc_ltv_outputs):
        f.restype = ctypes.c_int
    return lib


class Binding:
    """A plant bound to the kernel: the library and the filled ``ilc_plant`` struct.

    Filled from the plant's public :class:`~ilc.plant.model_exchange.KernelView`
    (its FMI instance, role and record bindings, event calls and integrator);
    holds the numpy buffers the struct points into, so they live as long as it.
    """

    def __init__(self, lib, view):
        import numpy as np

        f, p = view.instance, PlantStruct()
        fn = f.c_functions()
        p.v3, p.inst = int(f.version == 3), f.inst
        p.set_time, p.set_x, p.get_dx = fn["set_time"], fn["set_x"], fn["get_dx"]
        p.set_real, p.get_real = fn["set_real"], fn["get_real"]
        p.n = view.n_states
        u, x, pr = view.roles["u"], view.roles["x"], view.roles["p"]
        p.u_vr, p.u_scale = u.vr, u.scale
        p.y_vr[0], p.y_vr[1] = x.vr, pr.vr
        p.y_scale[0], p.y_scale[1] = x.scale, pr.scale
        self._rec_vr = np.array([r.vr for r in view.record] or [0], dtype=np.uintc)
        self._rec_scale = np.array([r.scale for r in view.record] or [1.0])
        p.nrec = len(view.record)
        p.rec_vr = self._rec_vr.ctypes.data_as(c_uint_p)
        p.rec_scale = ptr(self._rec_scale)
        p.substeps, p.T_a = view.substeps, view.T_a
        self._work = np.zeros(8 * max(view.n_states, 1))
        p.work = ptr(self._work)
        c = view.events  # the event calls (ilc.plant.events.EventCalls), with their tolerances
        ev = c.c_functions()
        p.events, p.nz, p.needs_cis = int(view.has_events), c.nz, int(c.needs_cis)
        p.get_z, p.enter_event, p.update = ev["get_z"], ev["enter_event"], ev["update"]
        p.enter_cont, p.completed, p.get_x = ev["enter_cont"], ev["completed"], fn["get_x"]
        p.set_state, p.get_state = ev["set_state"], ev["get_state"]
        p.ev = ctypes.addressof(c.state)
        self._zwork = np.zeros(3 * max(c.nz, 1))
        p.zwork = ptr(self._zwork)
        p.event_tol, p.max_iterations, p.max_events = c.event_tol, c.max_iterations, c.max_events
        self.lib = lib
        self.struct = p
        self.ref = ctypes.byref(p)


def bind(view) -> Binding | None:
    """Fill kernel.c's plant struct from a plant's :class:`~ilc.plant.model_exchange.KernelView`; None without a compiler."""
    lib = load()
    return None if lib is None else Binding(lib, view)


def ptr(a) -> c_double_p:
    """A double pointer to a C-contiguous float64 numpy array (the caller keeps it alive)."""
    return a.ctypes.data_as(c_double_p)
