"""A co-simulation-only FMU as the plant: stepped by ``doStep``, linearised through its saved state.

Vendors often export co-simulation only: the FMU brings its own solver and
the importer can only set inputs, advance time and read outputs.
:class:`CoSimPlant` offers the part of :class:`ilc.plant.model_exchange.ModelExchangePlant`'s interface
that this allows:

* ``step(u)`` holds ``u`` (SI) and calls ``doStep(t_k, T_a)``: one
  communication step per sample, so the FMU's solver sees the input jump at
  the sample, as the zero-order hold of the paper's sampled loop;
* ``measure()`` / ``record()`` read the outputs after the step;
* there is no continuous state to perturb (``n_states == 0``), so the
  closed loop is linearised column by column (:meth:`column_responses`):
  save the FMU's state at every sample of the trial, then for each sample
  ``l`` restore it, perturb ``u_ff(l)`` and step on to the end.  That needs
  ``canGetAndSetFMUstate``; an FMU without it can be the plant only together
  with a model-exchange ``model:`` for the linearisation (the campaign
  checks say so).  The cost is N²/2 ``doStep`` calls: for long cycles give
  a ``model:`` anyway.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from ilc.errors import FmuError, NonFiniteError
from ilc.plant.description import BoundVariable, FmuDescription, VarSpec
from ilc.plant.instance import instantiate_fmu
from ilc.plant.model_exchange import FmuPlant
from ilc.plant.prerequisites import cosimulation_without_state
from ilc.plant.protocol import Integrator, PlantState


class CoSimPlant(FmuPlant):
    """A co-simulation FMU (FMI 2.0 or 3.0) stepped at the controller's sample time.

    Takes :class:`ilc.plant.model_exchange.ModelExchangePlant`'s arguments; ``integrator`` and
    ``compiled`` are accepted and unused (the FMU integrates itself).
    """

    cosimulation = True
    compiled = False
    n_states = 0
    state_names: tuple[str, ...] = ()
    provides_directional = False
    has_events = False      # whatever happens inside the FMU's own solver is its business

    def __init__(self, fmu_path: Path | str, roles: Mapping[str, VarSpec], T_a: float,
                 record: Mapping[str, VarSpec] | None = None, integrator: Integrator = Integrator(),
                 compiled: bool | None = None, parameter_map: Mapping[str, VarSpec] | None = None,
                 description: FmuDescription | None = None):
        self.fmu_path = Path(fmu_path)
        self.T_a = float(T_a)
        self.integrator = integrator
        self._fmi = None
        desc = self._description(self.fmu_path, description)
        if desc.md.coSimulation is None:
            raise FmuError(f"{desc.name}: offers no co-simulation; use "
                           "ilc.plant.model_exchange.ModelExchangePlant for model exchange")
        self._describe(desc, roles, record, parameter_map)
        self._fmi = instantiate_fmu(desc, cosimulation=True)
        self._t, self._k = 0.0, 0

    # -- lifecycle ----------------------------------------------------------

    def reset(self, parameters: Mapping[str, float] | None = None) -> PlantState:
        """Re-initialise at ``t = 0`` with ``parameters`` (SI, by campaign name) set first."""
        self._fmi.initialise(self._parameter_setter(parameters))
        self._t, self._k = 0.0, 0
        return self.save()

    # -- state --------------------------------------------------------------

    @property
    def t(self) -> float:
        return self._t

    @property
    def z(self) -> np.ndarray:
        return np.zeros(0)

    def save(self, full: bool = False) -> PlantState:
        """The time, and with ``full`` the FMU's own snapshot (if it can give one)."""
        snap = self._fmi.get_fmu_state() if full and self.can_save_fmu_state else None
        return PlantState(self._t, np.zeros(0), snap)

    def restore(self, state: PlantState) -> None:
        if state.fmu_state is None:
            if state.t != self._t:
                raise FmuError(f"{self.fmu_path.name}: a co-simulation FMU can be moved only to a saved "
                               "snapshot (save(full=True)); it has no state vector to set")
            return
        self._fmi.set_fmu_state(state.fmu_state)
        self._t = float(state.t)
        self._k = int(round(self._t / self.T_a))

    def state_nominals(self) -> np.ndarray:
        return np.zeros(0)

    # -- stepping -----------------------------------------------------------

    def _set_input(self, u: float) -> None:
        b = self.roles["u"]
        if b.index is None:
            self._fmi.set_real(b.vr, b.from_si(u))
        else:
            self._fmi.set_element(b.vr, b.index, b.size, b.from_si(u))

    def _get(self, bound: list[BoundVariable]) -> np.ndarray:
        f = self._fmi
        return np.array([b.to_si(f.get_element(b.vr, b.index if b.index is not None else 0, b.size))
                         for b in bound])

    def step(self, u: float) -> None:
        """Hold ``u`` (SI) over one sample: one ``doStep(t_k, T_a)``."""
        self._set_input(u)
        self._fmi.do_step(self._t, self.T_a)
        self._k += 1
        self._t = self._k * self.T_a  # on the sample grid

    def measure(self) -> np.ndarray:
        """``[x, p]`` (SI) now."""
        y = self._get([self.roles["x"], self.roles["p"]])
        if not np.all(np.isfinite(y)):
            raise NonFiniteError(f"{self.fmu_path.name}: the outputs are not finite at t = {self._t:.6g} s: {y}")
        return y

    def record(self) -> np.ndarray:
        return self._get(self._record) if self._record else np.zeros(0)

    def check_stiffness(self, states, inputs, times) -> float:
        return 0.0  # the FMU's own solver: nothing of ours to check

    # -- linearisation --------------------------------------------------------

    def column_responses(self, controller, trial, modes, du: float, parameters=None) -> dict[str, np.ndarray]:
        """The closed loop's lifted matrices along ``trial``, column by column from saved FMU states.

        For :func:`ilc.linear.linearise.lifted_reference` (which computes ``modes``
        and the perturbation ``du``): save the FMU's state at every sample of
        the trial, then for each sample ``l`` restore it, perturb ``u_ff(l)``
        by ``du`` and step on to the end with the mode schedule fixed and the
        P controller acting on the output deviation.  Returns ``{"x": M_s,x,
        "p": M_s,p}`` (N x N, SI).
        """
        problem = cosimulation_without_state(self.capabilities, "model")
        if problem is not None:
            raise FmuError(problem.message())
        N = trial.N
        self.reset(parameters)
        snaps, Y = [], np.empty((N + 1, 2))
        try:
            for k in range(N + 1):
                snaps.append(self.save(full=True))
                Y[k] = self.measure()
                if k < N:
                    self.step(trial.u[k])
            M = {"x": np.zeros((N, N)), "p": np.zeros((N, N))}
            for l in range(N):
                self.restore(snaps[l])
                y = Y[l]
                for k in range(l, N):
                    G = np.array(controller.gain_row(modes[k]))
                    u = controller.limit(trial.u_ff[k] + (du if k == l else 0.0) + trial.u_r[k] + G @ (y - Y[k]))
                    self.step(u)
                    y = self.measure()
                    M["x"][k, l], M["p"][k, l] = (y - Y[k + 1]) / du
        finally:
            for s in snaps:
                self._fmi.free_fmu_state(s.fmu_state)
        return M

