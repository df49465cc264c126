"""An instantiated FMU: the raw FMI C calls the plant needs, through ctypes.

As in FMPy, two layers: this one binds the handful of FMI 2.0 / 3.0
functions and calls them with preallocated buffers; :mod:`ilc.plant.model_exchange` steps
the model on top of it.  Everything here is in the FMU's own units.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import tempfile
import time
import weakref
from collections import deque
from pathlib import Path

import numpy as np

from ilc.errors import FmuError

_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


class FmuLog:
    """The FMU's own log messages, buffered instead of printed to stdout.

    FMI hands every message to a logger callback; fmpy's default prints it.
    Ours keeps the last ``maxlen``, so that an error can show what the FMU
    said (:meth:`said`).  FMI 2.0's variadic message is formatted by fmpy's
    native logger proxy before it reaches us.
    """

    def __init__(self, maxlen: int = 20):
        self.messages: deque[tuple[int, str, str]] = deque(maxlen=maxlen)

    def __call__(self, status: int, category, message) -> None:
        dec = lambda b: b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b or "")  # noqa: E731
        self.messages.append((int(status), dec(category), dec(message).strip()))

    def fmi2(self, env, instance_name, status, category, message) -> None:
        self(status, category, message)

    def fmi3(self, env, status, category, message) -> None:
        self(status, category, message)

    def clear(self) -> None:
        self.messages.clear()

    def said(self, last: int = 3) -> str:
        """``'; the FMU said: [error] ...'`` with its last messages, or '' if it said nothing."""
        if not self.messages:
            return ""
        items = list(self.messages)[-last:]
        text = " | ".join(f"[{_STATUS[s] if 0 <= s < len(_STATUS) else s}] {m}" for s, _, m in items)
        return f"; the FMU said: {text}"


#: FmuLog of each FMI 2.0 instance, by the componentEnvironment its callbacks carry
_FMI2_LOGS: "weakref.WeakValueDictionary[int, FmuLog]" = weakref.WeakValueDictionary()
_FMI2_LOGGER = None  # the one Python logger behind fmpy's native proxy; immortal (see below)


def _fmi2_dispatch(env, instance_name, status, category, message) -> None:
    log = _FMI2_LOGS.get(env or 0)
    if log is not None:
        log(status, category, message)
    else:  # an FMU instantiated by fmpy itself: print, as fmpy would
        from fmpy.fmi1 import printLogMessage

        printLogMessage(env, instance_name, status, category, message)


def _fmi2_callbacks(log: FmuLog):
    """fmi2CallbackFunctions with our buffering logger (and fmpy's memory functions).

    fmpy's native proxy formats FMI 2.0's variadic messages and forwards them
    to one static Python logger (the last one registered), so there is one,
    :func:`_fmi2_dispatch`, created once and never freed, and each instance's
    callbacks carry its own key in ``componentEnvironment``.
    """
    global _FMI2_LOGGER
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

    if _FMI2_LOGGER is None:
        _FMI2_LOGGER = fmi2CallbackLoggerTYPE(_fmi2_dispatch)
    key = id(log)
    _FMI2_LOGS[key] = log
    cb = fmi2CallbackFunctions()
    cb.logger = _FMI2_LOGGER
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb.componentEnvironment = key
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(cb))  # formats the variadic message in C, then calls _FMI2_LOGGER
    except Exception:  # no proxy on this platform: messages arrive unformatted, still buffered
        pass
    return cb


#: unpacked FMUs kept in the cache at most; older ones beyond this are removed (not in use for a day)
_CACHE_ENTRIES = 64


def fmu_cache_dir() -> Path:
    """Where unpacked FMUs live: ``$ILC_FMU_CACHE``, else ``$XDG_CACHE_HOME/ilc/fmus`` (``~/.cache``)."""
    if os.environ.get("ILC_FMU_CACHE"):
        return Path(os.environ["ILC_FMU_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ilc" / "fmus"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _tidy(root: Path) -> None:
    """Remove half-made entries of dead processes, and the oldest entries beyond :data:`_CACHE_ENTRIES`."""
    entries = []
    for d in root.iterdir():
        if d.name.startswith("."):             # .<sha>.<pid>.<random>: an unpacking in progress
            parts = d.name.split(".")
            if len(parts) >= 3 and parts[2].isdigit() and not _pid_alive(int(parts[2])):
                shutil.rmtree(d, ignore_errors=True)
        elif d.is_dir():
            entries.append(d)
    if len(entries) > _CACHE_ENTRIES:
        day_ago = time.time() - 86400
        for d in sorted(entries, key=lambda d: d.stat().st_mtime)[: len(entries) - _CACHE_ENTRIES]:
            if d.stat().st_mtime < day_ago:
                shutil.rmtree(d, ignore_errors=True)


def unpacked(fmu_path) -> Path:
    """The FMU unpacked once into a folder named by its sha256 (:func:`fmu_cache_dir`), shared by processes.

    Nothing is extracted to the temporary directory, so a process killed with
    SIGKILL leaves no folder behind, and a second plant of the same FMU skips
    the unzip.  An unpacking is made in a hidden folder and renamed into place
    (atomic), so a reader never sees half an FMU; a dead process's half-made
    folder is removed by the next one.
    """
    from fmpy import extract

    from ilc.plant.archive import check_archive

    check_archive(fmu_path)
    h = hashlib.sha256()
    with open(fmu_path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    digest = h.hexdigest()
    root = fmu_cache_dir()
    target = root / digest
    if target.is_dir():
        os.utime(target)                        # recently used: kept by _tidy
        return target
    root.mkdir(parents=True, exist_ok=True)
    _tidy(root)
    tmp = Path(tempfile.mkdtemp(prefix=f".{digest[:16]}.{os.getpid()}.", dir=root))
    try:
        extract(str(fmu_path), str(tmp))
        try:
            os.rename(tmp, target)
        except OSError:                         # another process put it there first
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


class FmuInstance:
    """An instantiated FMU and the FMI functions the plant calls: what every version and interface shares.

    One class per FMI version and interface, as in FMPy: :class:`FMU2Model`,
    :class:`FMU2Slave`, :class:`FMU3Model`, :class:`FMU3Slave`, made by
    :func:`instantiate_fmu`.  The version classes (:class:`_FMU2`,
    :class:`_FMU3`) hold the calls whose signatures differ between FMI 2.0
    and 3.0; the interface classes (:class:`_ModelExchange`,
    :class:`_CoSimulation`) what differs between stepping a model and a slave.

    Built from an :class:`~ilc.plant.description.FmuDescription`: the FMU is unpacked once
    into the FMU cache (:func:`unpacked`) and instantiated once; :meth:`initialise`
    (re)starts it at ``t = 0`` for each trial; :meth:`close` frees it.
    The hot functions are called through ``fmu._functions[...]`` with
    preallocated ctypes buffers and the status checked here, so the
    sample loop allocates nothing (fmpy's Python wrappers allocate on every call).
    """

    #: FMI major version (2 or 3); the kernel's struct and the event calls read it
    version: int = 0
    #: whether this is a co-simulation slave
    cosimulation: bool = False
    #: the prefix of this version's C functions
    prefix: str = ""
    #: the ctypes type of a value reference
    vr_t = ctypes.c_uint
    #: this version's names of the calls that differ only in name
    names: dict[str, str] = {}

    def __init__(self, description, instance_name: str = "plant"):
        md = description.md
        self.description = description
        self.unzipdir = str(unpacked(description.path))
        interface = md.coSimulation if self.cosimulation else md.modelExchange
        common = dict(guid=md.guid, unzipDirectory=self.unzipdir,
                      modelIdentifier=interface.modelIdentifier, instanceName=instance_name)
        try:   # loads the shared library: fmpy raises a plain Exception if it is missing or broken
            fmu = self._fmpy_class()(**common)
        except Exception as exc:
            raise FmuError(f"{description.path}: expected a binary for this platform that loads, found: "
                           f"{exc}; the FMU's binaries/ folder lacks it or it is damaged: rebuild the FMU "
                           "(`ilc build-fmu` for the project's) or get one built for this platform") from None
        self.log = FmuLog()
        try:
            self._instantiate(fmu)
        except Exception as exc:  # fmpy raises a plain Exception when instantiate returns NULL
            raise FmuError(f"{description.name}: instantiating the FMU failed{self.log.said()}") from exc
        self.initialised = False
        self.time = 0.0
        self._names = {v.valueReference: v.name for v in md.modelVariables
                       if v.type in ("Real", "Float64", "Float32")}
        self._arrays: dict[int, np.ndarray] = {}
        n = description.n_states
        self.fmu = fmu
        f = fmu._functions
        p = self.prefix
        # model exchange only (None for co-simulation, which has no continuous states to set)
        self._set_time = f.get(p + "SetTime")
        self._set_x = f.get(p + "SetContinuousStates")
        self._get_x = f.get(p + "GetContinuousStates")
        self._get_dx = f.get(p + self.names["derivatives"])
        self._get_nom = f.get(p + "GetNominalsOfContinuousStates")
        self._set_real = f[p + self.names["set_real"]]
        self._get_real = f[p + self.names["get_real"]]
        self._dirder = f.get(p + "GetDirectionalDerivative")
        self.inst = fmu.component
        self.n = n
        self.xbuf = (ctypes.c_double * max(n, 1))()
        self.dxbuf = (ctypes.c_double * max(n, 1))()
        self.xview = np.ctypeslib.as_array(self.xbuf)[:n]
        self.dxview = np.ctypeslib.as_array(self.dxbuf)[:n]
        self.one = ctypes.c_double()
        self.onevr = self.vr_t()

    def c_functions(self) -> dict[str, int]:
        """The addresses of the hot C functions, for the compiled kernel's struct."""
        addr = lambda fn: ctypes.cast(fn, ctypes.c_void_p).value  # noqa: E731
        return {"set_time": addr(self._set_time), "set_x": addr(self._set_x), "get_dx": addr(self._get_dx),
                "get_x": addr(self._get_x), "set_real": addr(self._set_real), "get_real": addr(self._get_real)}

    # -- what each version and interface says -----------------------------------

    def _fmpy_class(self):
        raise NotImplementedError

    def _instantiate(self, fmu) -> None:
        raise NotImplementedError

    def _enter_initialization(self) -> None:
        raise NotImplementedError

    def _after_initialization(self, event_iteration) -> None:
        """Model exchange: the event iteration and continuous-time mode; co-simulation: nothing."""

    def _discrete_states_need_update(self) -> bool:
        raise NotImplementedError

    def _set_reals(self, vrs, n: int, values, nvalues: int) -> int:
        raise NotImplementedError

    def _get_reals(self, vrs, n: int, out, nvalues: int) -> int:
        raise NotImplementedError

    def _directional(self, unknowns, nu: int, knowns, nk: int, seed, out) -> int:
        raise NotImplementedError

    # -- lifecycle ----------------------------------------------------------

    def initialise(self, set_parameters, event_iteration=None) -> None:
        """Reset if needed, call ``set_parameters()`` before initialisation, then enter continuous time.

        ``event_iteration()`` replaces the initial event iteration (the plant's
        keeps the first time event, :meth:`ilc.plant.events.EventCalls.iterate`).
        """
        from fmpy.fmi1 import FMICallException

        fmu = self.fmu
        self.time = 0.0
        try:
            if self.initialised:
                fmu.reset()
            self.initialised = False
            self._arrays.clear()  # a reset restores the start values
            self.log.clear()
            set_parameters()
            self._enter_initialization()
            fmu.exitInitializationMode()
            self._after_initialization(event_iteration or self._event_iteration)
        except FMICallException as exc:  # fmpy's wrappers raise it; say which call and what the FMU logged
            raise FmuError(f"{self.description.name}: {exc} while initialising at t = 0{self.log.said()}") from None
        self.initialised = True

    def _event_iteration(self) -> None:
        for _ in range(100):
            if not self._discrete_states_need_update():
                return
        raise FmuError(f"{self.description.name}: event iteration did not converge in 100 passes")

    def get_fmu_state(self):
        return getattr(self.fmu, self.names["get_state"])()

    def free_fmu_state(self, state) -> None:
        if state is not None:
            getattr(self.fmu, self.names["free_state"])(state)

    def set_fmu_state(self, state) -> None:
        getattr(self.fmu, self.names["set_state"])(state)

    def close(self) -> None:
        if self.fmu is not None:
            try:
                if self.initialised:
                    self.fmu.terminate()
                self.fmu.freeInstance()
            except Exception:  # already broken: freeing is best effort
                pass
            self.fmu = None

    # -- the hot calls ----------------------------------------------------------

    def do_step(self, t: float, h: float) -> None:
        raise FmuError(f"{self.description.name}: doStep is a co-simulation call; this is a model-exchange "
                       "instance")

    def _check(self, status: int, what: str):
        if status > 1:  # 0 OK, 1 warning; discard/error/fatal are failures
            raise self.error(what, status)

    def error(self, what: str, status: int | None = None) -> FmuError:
        """An FmuError for the failed call ``what``, with the model time and what the FMU logged."""
        name = _STATUS[status] if status is not None and 0 <= status < len(_STATUS) else status
        st = f" with status {name}" if status is not None else ""
        err = FmuError(f"{self.description.name}: {self.prefix}{what} failed{st} at t = {self.time:.6g} s"
                       f"{self.log.said()}")
        self.log.clear()
        return err

    def _vr_names(self, vrs) -> str:
        return ", ".join(f"{self._names.get(int(v), '?')} (vr {int(v)})" for v in vrs)

    def set_time(self, t: float):
        self.time = t
        self._check(self._set_time(self.inst, ctypes.c_double(t)), "SetTime")

    def set_states(self, z: np.ndarray):
        self.xview[:] = z
        self._check(self._set_x(self.inst, self.xbuf, self.n), "SetContinuousStates")

    def get_states(self) -> np.ndarray:
        self._check(self._get_x(self.inst, self.xbuf, self.n), "GetContinuousStates")
        return self.xview.copy()

    def derivatives(self) -> np.ndarray:
        self._check(self._get_dx(self.inst, self.dxbuf, self.n), self.names["derivatives"])
        return self.dxview.copy()

    def nominals(self) -> np.ndarray:
        self._check(self._get_nom(self.inst, self.xbuf, self.n), "GetNominalsOfContinuousStates")
        return self.xview.copy()

    def set_real(self, vr: int, value: float):
        self.onevr.value = vr
        self.one.value = value
        self._check(self._set_reals(ctypes.byref(self.onevr), 1, ctypes.byref(self.one), 1),
                    f"{self.names['set_real']} of {self._vr_names([vr])}")

    def get_reals(self, vrs, out) -> None:
        """Fill the ctypes double array ``out`` with the values of ``vrs`` (a ctypes uint array)."""
        n = len(vrs)
        self._check(self._get_reals(vrs, n, out, n), f"{self.names['get_real']} of {self._vr_names(vrs)}")

    def set_parameter(self, vr: int, type_: str, value: float, name: str) -> None:
        """Set a real, integer or boolean parameter (FMI keeps a value-reference space per type)."""
        from fmpy.fmi1 import FMICallException

        if type_ in ("Real", "Float64", "Float32"):
            return self.set_real(vr, value)
        setters = {"Integer": "setInteger", "Int32": "setInt32", "Int64": "setInt64", "Boolean": "setBoolean"}
        if type_ not in setters:
            raise FmuError(f"{self.description.name}: parameter {name!r} is {type_}; only real, integer and "
                           "boolean parameters can be set from a campaign")
        if value != round(value) or (type_ == "Boolean" and value not in (0.0, 1.0)):
            raise FmuError(f"{self.description.name}: parameter {name!r} is {type_}, found the value {value:g}")
        v = bool(value) if type_ == "Boolean" else int(round(value))
        try:
            getattr(self.fmu, setters[type_])([vr], [v])
        except FMICallException as exc:
            raise self.error(f"{setters[type_][3:]} of {name} (vr {vr})", exc.status) from None

    # -- FMI 3.0 arrays: Get/Set move every element --------------------------------

    def _array(self, vr: int, size: int) -> np.ndarray:
        buf = self._arrays.get(vr)
        if buf is None:  # the array's current values (its start values after instantiation)
            buf = self._arrays[vr] = np.zeros(size)
            self.get_array(vr, buf)
        return buf

    def get_array(self, vr: int, out: np.ndarray) -> None:
        vrs = (self.vr_t * 1)(vr)
        status = self._get_reals(vrs, 1, out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), len(out))
        self._check(status, f"{self.names['get_real']} of {self._vr_names([vr])}[{len(out)}]")

    def set_element(self, vr: int, index: int, size: int, value: float) -> None:
        """Set element ``index`` (0-based) of the array ``vr``, keeping the others."""
        buf = self._array(vr, size)
        buf[index] = value
        vrs = (self.vr_t * 1)(vr)
        status = self._set_reals(vrs, 1, buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), size)
        self._check(status, f"{self.names['set_real']} of {self._vr_names([vr])}[{index + 1}]")

    def get_element(self, vr: int, index: int, size: int) -> float:
        out = np.empty(size)
        self.get_array(vr, out)
        return float(out[index])

    def directional(self, unknowns, knowns, seed, out) -> None:
        if self._dirder is None:
            raise FmuError("the FMU does not provide directional derivatives")
        self._check(self._directional(unknowns, len(unknowns), knowns, len(knowns), seed, out),
                    "GetDirectionalDerivative")


class _FMU2(FmuInstance):
    """FMI 2.0: ``fmi2SetReal`` without a value count, ``setupExperiment``, ``newDiscreteStates``."""

    version, prefix, vr_t = 2, "fmi2", ctypes.c_uint
    names = {"derivatives": "GetDerivatives", "set_real": "SetReal", "get_real": "GetReal",
             "get_state": "getFMUstate", "set_state": "setFMUstate", "free_state": "freeFMUstate"}

    def _instantiate(self, fmu) -> None:
        fmu._ilc_callbacks = cb = _fmi2_callbacks(self.log)  # kept alive with the instance
        fmu.instantiate(callbacks=cb)

    def _enter_initialization(self) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()

    def _discrete_states_need_update(self) -> bool:
        return bool(self.fmu.newDiscreteStates()[0])  # fmpy returns the fmi2EventInfo fields as a tuple

    def _set_reals(self, vrs, n, values, nvalues):
        return self._set_real(self.inst, vrs, n, values)

    def _get_reals(self, vrs, n, out, nvalues):
        return self._get_real(self.inst, vrs, n, out)

    def _directional(self, unknowns, nu, knowns, nk, seed, out):
        return self._dirder(self.inst, unknowns, nu, knowns, nk, seed, out)


class _FMU3(FmuInstance):
    """FMI 3.0: ``fmi3SetFloat64`` with a value count (arrays), start time at initialisation."""

    version, prefix, vr_t = 3, "fmi3", ctypes.c_uint32
    names = {"derivatives": "GetContinuousStateDerivatives", "set_real": "SetFloat64",
             "get_real": "GetFloat64", "get_state": "getFMUState", "set_state": "setFMUState",
             "free_state": "freeFMUState"}

    def _instantiate(self, fmu) -> None:
        fmu.instantiate(logMessage=self.log.fmi3)

    def _enter_initialization(self) -> None:
        self.fmu.enterInitializationMode(startTime=0.0)

    def _discrete_states_need_update(self) -> bool:
        return bool(self.fmu.updateDiscreteStates()[0])

    def _set_reals(self, vrs, n, values, nvalues):
        return self._set_real(self.inst, vrs, n, values, nvalues)

    def _get_reals(self, vrs, n, out, nvalues):
        return self._get_real(self.inst, vrs, n, out, nvalues)

    def _directional(self, unknowns, nu, knowns, nk, seed, out):
        return self._dirder(self.inst, unknowns, nu, knowns, nk, seed, nk, out, nu)


class _ModelExchange:
    """Model exchange: after initialisation, the event iteration and continuous-time mode."""

    cosimulation = False

    def _after_initialization(self, event_iteration) -> None:
        event_iteration()
        self.fmu.enterContinuousTimeMode()


class _CoSimulation:
    """Co-simulation: the FMU integrates itself between ``doStep`` calls."""

    cosimulation = True

    def do_step(self, t: float, h: float) -> None:
        """Advance the FMU from ``t`` by ``h`` (fmi2DoStep / fmi3DoStep)."""
        from fmpy.fmi1 import FMICallException

        self.time = t
        try:
            result = self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            raise self.error("DoStep", exc.status) from None
        self._step_ended(t, result)

    def _step_ended(self, t: float, result) -> None:
        """FMI 2.0's doStep returns nothing more; FMI 3.0's says whether it stopped early."""


class FMU2Model(_ModelExchange, _FMU2):
    """An FMI 2.0 model-exchange instance."""

    def _fmpy_class(self):
        from fmpy.fmi2 import FMU2Model as cls
        return cls


class FMU2Slave(_CoSimulation, _FMU2):
    """An FMI 2.0 co-simulation instance."""

    def _fmpy_class(self):
        from fmpy.fmi2 import FMU2Slave as cls
        return cls


class FMU3Model(_ModelExchange, _FMU3):
    """An FMI 3.0 model-exchange instance."""

    def _fmpy_class(self):
        from fmpy.fmi3 import FMU3Model as cls
        return cls


class FMU3Slave(_CoSimulation, _FMU3):
    """An FMI 3.0 co-simulation instance; ``fmi3DoStep`` may end early, which a trial cannot use."""

    def _fmpy_class(self):
        from fmpy.fmi3 import FMU3Slave as cls
        return cls

    def _step_ended(self, t: float, result) -> None:
        if result is not None and (result[1] or result[2]):  # terminate, early return
            raise FmuError(f"{self.description.name}: fmi3DoStep from t = {t:.6g} s stopped early "
                           f"(terminateSimulation {bool(result[1])}, earlyReturn {bool(result[2])})"
                           f"{self.log.said()}")


#: the instance class of each (FMI major version, co-simulation)
_CLASSES = {(2, False): FMU2Model, (2, True): FMU2Slave, (3, False): FMU3Model, (3, True): FMU3Slave}


def instantiate_fmu(description, cosimulation: bool = False, instance_name: str = "plant") -> FmuInstance:
    """The instance of ``description``'s FMU for its FMI version and the interface asked for (FMPy's factory)."""
    version = description.md.fmiVersion
    if not version.startswith(("2", "3")):
        raise FmuError(f"{description.path}: FMI {version} is not supported (2.0 or 3.0)")
    return _CLASSES[(int(version[0]), bool(cosimulation))](description, instance_name)
