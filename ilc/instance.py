"""An instantiated FMU: the raw FMI C calls the plant needs, through ctypes.

As in FMPy, two layers: this one binds the handful of FMI 2.0 / 3.0
functions and calls them with preallocated buffers; :mod:`ilc.plant` steps
the model on top of it.  Everything here is in the FMU's own units.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile

import numpy as np

from ilc.errors import FmuError


class FmuInstance:
    """An instantiated model-exchange FMU and the FMI functions the plant calls.

    Built from an :class:`~ilc.fmi.FmuDescription`: the FMU is extracted to a
    temporary folder and instantiated once; :meth:`initialise` (re)starts it
    at ``t = 0`` for each trial; :meth:`close` frees it and removes the folder.
    The hot functions are called through ``fmu._functions[...]`` with
    preallocated ctypes buffers and the status checked here, so the
    sample loop allocates nothing (fmpy's Python wrappers allocate on every call).
    """

    def __init__(self, description, instance_name: str = "plant"):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Model
        from fmpy.fmi3 import FMU3Model

        md = description.md
        self.description = description
        self.unzipdir = tempfile.mkdtemp(prefix="ilc-fmu-")
        extract(str(description.path), self.unzipdir)
        common = dict(guid=md.guid, unzipDirectory=self.unzipdir,
                      modelIdentifier=md.modelExchange.modelIdentifier, instanceName=instance_name)
        version = md.fmiVersion
        if version.startswith("3"):
            fmu = FMU3Model(**common)
        elif version.startswith("2"):
            fmu = FMU2Model(**common)
        else:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise FmuError(f"{description.path}: FMI {version} is not supported (2.0 or 3.0)")
        fmu.instantiate()
        self.initialised = False
        n = description.n_states
        self.fmu = fmu
        self.v3 = version.startswith("3")
        f = fmu._functions
        p = "fmi3" if self.v3 else "fmi2"
        self._set_time = f[p + "SetTime"]
        self._set_x = f[p + "SetContinuousStates"]
        self._get_x = f[p + "GetContinuousStates"]
        self._get_dx = f[p + ("GetContinuousStateDerivatives" if self.v3 else "GetDerivatives")]
        self._get_nom = f[p + "GetNominalsOfContinuousStates"]
        self._set_real = f[p + ("SetFloat64" if self.v3 else "SetReal")]
        self._get_real = f[p + ("GetFloat64" if self.v3 else "GetReal")]
        self._dirder = f.get(p + "GetDirectionalDerivative")
        self.inst = fmu.component
        self.n = n
        self.xbuf = (ctypes.c_double * max(n, 1))()
        self.dxbuf = (ctypes.c_double * max(n, 1))()
        self.xview = np.ctypeslib.as_array(self.xbuf)[:n]
        self.dxview = np.ctypeslib.as_array(self.dxbuf)[:n]
        self.vr_t = ctypes.c_uint32 if self.v3 else ctypes.c_uint
        self.one = ctypes.c_double()
        self.onevr = self.vr_t()

    # -- lifecycle ----------------------------------------------------------

    def initialise(self, set_parameters) -> None:
        """Reset if needed, call ``set_parameters()`` before initialisation, then enter continuous time."""
        fmu = self.fmu
        if self.initialised:
            fmu.reset()
        self.initialised = False
        set_parameters()
        if self.v3:
            fmu.enterInitializationMode(startTime=0.0)
        else:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._event_iteration()
        fmu.enterContinuousTimeMode()
        self.initialised = True

    def _event_iteration(self) -> None:
        for _ in range(100):
            if self.v3:
                if not self.fmu.updateDiscreteStates()[0]:  # discreteStatesNeedUpdate
                    return
            # fmpy's FMU2Model returns the fmi2EventInfo fields as a tuple
            elif not self.fmu.newDiscreteStates()[0]:
                return
        raise FmuError(f"{self.description.name}: event iteration did not converge in 100 passes")

    def get_fmu_state(self):
        return self.fmu.getFMUState() if self.v3 else self.fmu.getFMUstate()

    def set_fmu_state(self, state) -> None:
        if self.v3:
            self.fmu.setFMUState(state)
        else:
            self.fmu.setFMUstate(state)

    def close(self) -> None:
        if self.fmu is not None:
            try:
                if self.initialised:
                    self.fmu.terminate()
                self.fmu.freeInstance()
            except Exception:  # already broken: freeing is best effort
                pass
            self.fmu = None
        shutil.rmtree(self.unzipdir, ignore_errors=True)

    # -- the hot calls ----------------------------------------------------------

    def _check(self, status: int, what: str):
        if status > 1:  # 0 OK, 1 warning; discard/error/fatal are failures
            raise FmuError(f"{what} failed with FMI status {status}")

    def set_time(self, t: float):
        self._check(self._set_time(self.inst, ctypes.c_double(t)), "SetTime")

    def set_states(self, z: np.ndarray):
        self.xview[:] = z
        self._check(self._set_x(self.inst, self.xbuf, self.n), "SetContinuousStates")

    def get_states(self) -> np.ndarray:
        self._check(self._get_x(self.inst, self.xbuf, self.n), "GetContinuousStates")
        return self.xview.copy()

    def derivatives(self) -> np.ndarray:
        self._check(self._get_dx(self.inst, self.dxbuf, self.n), "GetDerivatives")
        return self.dxview.copy()

    def nominals(self) -> np.ndarray:
        self._check(self._get_nom(self.inst, self.xbuf, self.n), "GetNominalsOfContinuousStates")
        return self.xview.copy()

    def set_real(self, vr: int, value: float):
        self.onevr.value = vr
        self.one.value = value
        self._check(self._set_real(self.inst, ctypes.byref(self.onevr), 1, ctypes.byref(self.one), 1)
                    if self.v3 else
                    self._set_real(self.inst, ctypes.byref(self.onevr), 1, ctypes.byref(self.one)),
                    f"Set real (vr {vr})")

    def get_reals(self, vrs, out) -> None:
        """Fill the ctypes double array ``out`` with the values of ``vrs`` (a ctypes uint array)."""
        n = len(vrs)
        status = (self._get_real(self.inst, vrs, n, out, n) if self.v3
                  else self._get_real(self.inst, vrs, n, out))
        self._check(status, "Get real")

    def directional(self, unknowns, knowns, seed, out) -> None:
        if self._dirder is None:
            raise FmuError("the FMU does not provide directional derivatives")
        nu, nk = len(unknowns), len(knowns)
        if self.v3:
            status = self._dirder(self.inst, unknowns, nu, knowns, nk, seed, nk, out, nu)
        else:
            status = self._dirder(self.inst, unknowns, nu, knowns, nk, seed, out)
        self._check(status, "GetDirectionalDerivative")
