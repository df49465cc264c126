"""What a plant must offer: the interface trials, linearisation and learning use, written down.

Two protocols, one inside the other:

* :class:`TrialPlant` -- what :func:`ilc.loop.trial.run_trial` and the runner
  need: reset with parameters, hold an input over a sample, measure ``[x, p]``
  and the recorded extras, save and restore.  A plant that can only run whole
  trials (a machine behind OPC UA, a folder of measured cycles) implements this
  one, and ``compiled = True`` with :meth:`TrialPlant.closed_loop` if it runs a
  trial in one call;
* :class:`Plant` -- a :class:`TrialPlant` that can also be saved, restored and
  linearised (:mod:`ilc.linear.linearise`), and says what it is; either a
  :class:`StatePlant` (a state vector: the sample map from any state, the
  states along a trial, per-sample Jacobians, the right-hand side and its
  directional derivatives) or a :class:`ColumnPlant` (no state vector: the
  lifted matrices column by column from saved FMU states).

Kinds (each in its own module): :class:`ilc.plant.model_exchange.ModelExchangePlant`,
:class:`ilc.plant.co_simulation.CoSimPlant` (no state vector: linearised column
by column through :meth:`ColumnPlant.column_responses`),
:class:`ilc.plant.isolated.IsolatedPlant` (either of them in a worker
process).  :func:`ilc.plant.factory.open_plant` makes the right one;
``tests/test_plant_conformance.py`` runs the same checks against every kind.

Everything crossing these interfaces is SI.  Conventions: sample index ``k``,
the input ``u[k]`` is held over ``[t_k, t_k + T_a)``, ``y[k+1]`` depends on ``u[k]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Protocol, runtime_checkable

import numpy as np

from ilc.errors import FmuError
from ilc.plant.prerequisites import Capabilities


@dataclass(frozen=True)
class Integrator:
    """How one sample is integrated."""

    method: str = "rk4"      # "rk4" | "cvode"
    substeps: int = 4        # rk4: steps per sample
    rtol: float = 1e-6       # cvode: relative tolerance

    def __post_init__(self):
        if self.method not in ("rk4", "cvode"):
            raise FmuError(f"integrator.method: expected 'rk4' or 'cvode', found {self.method!r}")
        if self.substeps < 1:
            raise FmuError(f"integrator.substeps: expected >= 1, found {self.substeps}")


@dataclass(frozen=True)
class PlantState:
    """The complete state of the plant at one instant.

    ``(t, z)`` is complete for an FMU without events, which is what the
    linearisation saves thousands of times; ``fmu_state`` is an opaque FMU
    snapshot (:class:`ilc.plant.events.Snapshot`), taken when asked for, and always
    for an FMU with events, if the FMU offers it.  ``complete`` is False for
    the state of an FMU with events that cannot save its state: it cannot
    be restored.
    """

    t: float
    z: np.ndarray
    fmu_state: object | None = field(default=None, compare=False)
    complete: bool = field(default=True, compare=False)


@runtime_checkable
class TrialPlant(Protocol):
    """What a trial needs (:func:`ilc.loop.trial.run_trial`) and the runner; SI throughout.

    Sample by sample (:meth:`step`, :meth:`measure`, :meth:`record`), or, where
    :attr:`compiled` is True, a whole closed-loop trial in one call
    (``closed_loop(controller, t, w_x, w_p, u_ff, noise, force_switch)``, see
    :meth:`ilc.plant.model_exchange.ModelExchangePlant.closed_loop`).  A plant that
    can only run whole trials (a machine) sets ``compiled = True``, implements
    ``closed_loop`` and may refuse :meth:`step` with an :class:`~ilc.errors.FmuError`.
    """

    fmu_path: Path          #: what the plant is (an FMU file, or a machine's address): for messages
    T_a: float              #: sample time, s
    record_names: tuple[str, ...]  #: the recorded extras, in :meth:`record`'s order
    compiled: bool          #: whether ``closed_loop`` runs a whole trial in one call

    def reset(self, parameters: Mapping[str, float] | None = None) -> PlantState:
        """Re-initialise at ``t = 0`` with ``parameters`` (SI, by campaign name) set first."""

    def step(self, u: float) -> None:
        """Hold ``u`` over one sample; raises :class:`~ilc.errors.FmuError` on failure."""

    def measure(self) -> np.ndarray:
        """``[x, p]`` now."""

    def record(self) -> np.ndarray:
        """The recorded extras now, after :meth:`measure`."""

    def close(self) -> None:
        """Free what the plant holds; the plant is a context manager too."""

    def __enter__(self): ...

    def __exit__(self, *exc): ...


@runtime_checkable
class Plant(TrialPlant, Protocol):
    """A :class:`TrialPlant` that can be saved, restored and linearised (:mod:`ilc.linear.linearise`).

    Linearised either from its state (:class:`StatePlant`: per-sample
    Jacobians) or, without a state vector (:attr:`cosimulation`), column by
    column from saved FMU states (:class:`ColumnPlant`).
    """

    integrator: Integrator
    n_states: int               #: 0 for a co-simulation FMU: no state vector to perturb
    state_names: tuple[str, ...]
    cosimulation: bool          #: linearised by ``column_responses`` instead of per-sample Jacobians
    provides_directional: bool
    can_save_fmu_state: bool
    capabilities: Capabilities  #: what the linearisation methods need of it (:mod:`ilc.plant.prerequisites`)
    fmi_version: str

    @property
    def t(self) -> float:
        """The time now, on the sample grid."""

    @property
    def z(self) -> np.ndarray:
        """The continuous state now (a copy; empty without a state vector)."""

    @property
    def has_events(self) -> bool:
        """Whether state, time or step events are handled inside the samples."""

    def save(self, full: bool = False) -> PlantState:
        """The state now (with ``full``, the FMU's own snapshot too)."""

    def restore(self, state: PlantState) -> None:
        """Go back to a state from :meth:`save`."""

    def state_nominals(self) -> np.ndarray:
        """The states' nominal magnitudes (1 where the FMU gives none)."""

    def check_stiffness(self, states, inputs, times) -> float:
        """``max |lambda| h`` along a trajectory; raises where RK4 would be unstable."""


@runtime_checkable
class StatePlant(Plant, Protocol):
    """A :class:`Plant` with a state vector: the sample map and its Jacobians (model exchange)."""

    def outputs_at(self, z: np.ndarray, u: float = 0.0, t: float | None = None) -> np.ndarray:
        """``[x, p]`` at state ``z``."""

    def derivatives(self, z: np.ndarray, u: float, t: float | None = None) -> np.ndarray:
        """``dz/dt`` at state ``z`` and input ``u``."""

    def directional_jacobian(self, z, u, t=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(df/dz, df/du, dy/dz)`` from the FMU's directional derivatives."""

    def sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """The one-sample map ``z(k+1) = F(z(k), u(k))`` from any state, without moving the plant."""

    def rk4_sample(self, t: float, z: np.ndarray, u: float) -> np.ndarray:
        """The RK4 sample map (what the linearisation differentiates)."""

    def sample_jacobian(self, t, z, u, dz, du, central=False) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of one sample by finite differences."""

    def states_along(self, t, z0, u) -> np.ndarray:
        """The states of the trial with inputs ``u`` from ``z0``, shape ``(N+1, n)``."""

    def sample_jacobians(self, t, Z, u, dz, du, central=False):
        """Per-sample ``(A, B, C)`` along ``Z``."""

    def restore_along(self, k: int) -> None:
        """Restore the full state of sample ``k`` of the last :meth:`states_along` (FMUs with events)."""

    def spectral_radius(self, z, u, t, dz) -> float:
        """Largest ``|eigenvalue|`` of ``df/dz`` at ``(z, u)``."""

    def closed_loop(self, controller, t, w_x, w_p, u_ff, noise=None, force_switch=None) -> dict:
        """A whole closed-loop trial in the compiled kernel (where :attr:`compiled`)."""


@runtime_checkable
class ColumnPlant(Plant, Protocol):
    """A :class:`Plant` without a state vector, linearised from saved FMU states (co-simulation)."""

    def column_responses(self, controller, trial, modes, du: float, parameters=None) -> dict[str, np.ndarray]:
        """The closed loop's lifted matrices ``{"x": M_x, "p": M_p}``, column by column."""


def members(protocol: type) -> tuple[str, ...]:
    """The names ``protocol`` declares (its methods, properties and attributes), its bases' included."""
    names: list[str] = []
    for cls in reversed(protocol.__mro__):
        if cls in (object, Protocol) or not getattr(cls, "_is_protocol", False):
            continue
        for name in [*getattr(cls, "__annotations__", {}), *vars(cls)]:
            if not name.startswith("_") and name not in names:
                names.append(name)
    return tuple(names)
