"""One conformance suite for every kind of plant (:mod:`ilc.plant.protocol`).

Every kind runs the same checks on the same FMU, the vendor-style port of
the injection unit (tests/fmus/vendor): its co-simulation ``doStep`` is the
same RK4 map (4 substeps per sample) as the model-exchange port integrated
by our RK4, so every kind must give the trial of the reference kind (model
exchange on the Python path) to rounding, 1e-12 relative.

A new kind of plant (a machine adapter, ...) is added to :data:`KINDS` with
how it is opened and what it can do (``restores``: whether a state saved
through the interface can be restored; a plant that cannot says so with an
:class:`~ilc.errors.FmuError`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from ilc.errors import FmuError
from ilc.loop.controller import SwitchedController
from ilc.loop.trial import run_trial
from ilc.plant.co_simulation import CoSimPlant
from ilc.plant.description import VarSpec
from ilc.plant.factory import open_fmu
from ilc.plant.isolated import IsolatedPlant
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.protocol import ColumnPlant, Plant, StatePlant, TrialPlant
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401 (fixture)

T_A = 1e-3
ROLES = {"u": VarSpec("nCmd"), "x": VarSpec("sRam"), "p": VarSpec("pHyd")}
RECORD = {"TMelt": VarSpec("TMelt")}
N = 200


@dataclass(frozen=True)
class Kind:
    open: Callable  # (vendor_fmus) -> plant
    restores: bool = True     #: a state from save() can be restored through the interface


KINDS = {
    "model_exchange": Kind(lambda v: ModelExchangePlant(v.injection(), ROLES, T_A, record=RECORD)),
    "model_exchange_python": Kind(lambda v: ModelExchangePlant(v.injection(), ROLES, T_A, record=RECORD,
                                                               compiled=False)),
    "co_simulation": Kind(lambda v: CoSimPlant(v.injection("cs"), ROLES, T_A, record=RECORD)),
    # an FMU snapshot cannot cross the worker's pipe: this FMU has (step) events, so its state
    # is not complete without one; a co-simulation FMU has no state vector at all
    "isolated_model_exchange": Kind(lambda v: IsolatedPlant(v.injection(), ROLES, T_A, record=RECORD,
                                                            timeout=60), restores=False),
    "isolated_co_simulation": Kind(lambda v: IsolatedPlant(v.injection("cs"), ROLES, T_A, record=RECORD,
                                                           timeout=60), restores=False),
}

CTL = SwitchedController(K_px=1.5, K_pp=1 / 6e6, sp=77e5, u_min=-41.6, u_max=41.6)


def _trial(plant, parameters=None):
    t = np.arange(N + 1) * T_A
    u_ff = 5.0 * np.sin(np.arange(N) * T_A * 20)
    return run_trial(plant, CTL, t, 0.055 * t, np.full(N + 1, 77e5), u_ff, parameters=parameters)


@pytest.fixture(scope="module")
def reference(vendor_fmus):  # noqa: F811
    with ModelExchangePlant(vendor_fmus.injection(), ROLES, T_A, record=RECORD, compiled=False) as plant:
        trial = _trial(plant)
    assert trial.ok and trial.k_switch is None or trial.k_switch > 0
    return trial


@pytest.fixture(params=list(KINDS))
def kind(request, vendor_fmus):  # noqa: F811
    k = KINDS[request.param]
    plant = k.open(vendor_fmus)
    yield k, plant
    plant.close()


def test_every_kind_is_a_plant_of_the_protocol(kind):
    _, plant = kind
    assert isinstance(plant, TrialPlant) and isinstance(plant, Plant)
    # linearised from its state, or column by column from saved FMU states
    assert isinstance(plant, ColumnPlant if plant.cosimulation else StatePlant)
    assert plant.T_a == T_A and plant.record_names == ("TMelt",)


def test_every_kind_runs_the_reference_trial(kind, reference):
    _, plant = kind
    trial = _trial(plant)
    assert trial.ok, trial.message
    for name in ("x", "p", "u", "u_r"):
        np.testing.assert_allclose(getattr(trial, name), getattr(reference, name), rtol=1e-12, atol=1e-12,
                                   err_msg=name)
    np.testing.assert_allclose(trial.extras["TMelt"], reference.extras["TMelt"], rtol=1e-12)
    assert trial.k_switch == reference.k_switch


def test_every_kind_saves_and_restores_exactly(kind):
    k, plant = kind
    plant.reset()
    for _ in range(30):
        plant.step(3.0)
    state = plant.save(full=isinstance(plant, CoSimPlant))
    ahead = []
    for _ in range(20):
        plant.step(-2.0)
        ahead.append(plant.measure())
    if not k.restores:
        with pytest.raises(FmuError, match="cannot cross process boundaries|saved snapshot"):
            plant.restore(state)
        return
    plant.restore(state)
    assert plant.t == pytest.approx(30 * T_A, abs=1e-15)
    again = []
    for _ in range(20):
        plant.step(-2.0)
        again.append(plant.measure())
    np.testing.assert_allclose(again, ahead, rtol=1e-12, atol=0)


def test_every_kind_raises_typed_errors(kind):
    _, plant = kind
    with pytest.raises(FmuError, match=r"parameter nope: expected a parameter of .*found 'nope'"):
        plant.reset({"nope": 1.0})
    plant.reset({"Test.failAfter": 0.0})           # the port's derivatives fail once t > failAfter
    with pytest.raises(FmuError):
        plant.step(1.0)
    # a whole trial does not raise for the plant's failures: it ends with its status
    trial = _trial(plant, {"Test.failAfter": 0.05})
    assert not trial.ok and trial.status == "integration_failed" and "t = 0.05" in trial.message


def test_open_fmu_picks_the_kind_from_the_description(vendor_fmus):  # noqa: F811
    with open_fmu(vendor_fmus.injection(), ROLES, T_A) as me, open_fmu(vendor_fmus.injection("cs"), ROLES, T_A) as cs:
        assert type(me) is ModelExchangePlant and type(cs) is CoSimPlant
    with pytest.raises(FmuError, match=r"role x: expected a variable of .*found 'sRamm'.*closest: sRam"):
        open_fmu(vendor_fmus.injection(), {**ROLES, "x": VarSpec("sRamm")}, T_A)
