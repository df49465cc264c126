"""The plant on vendor-style FMUs: array elements, units, the FMU's own words, co-simulation.

References: analytic answers (the array fixture's ODE), the model-exchange
port (the co-simulation port's doStep is the same RK4 map), and the port's
own log message text.
"""

import numpy as np
import pytest

from ilc.loop.controller import SwitchedController
from ilc.plant.co_simulation import CoSimPlant
from ilc.plant.factory import open_fmu
from ilc.errors import FmuError, LinearisationError
from ilc.linear.linearise import lifted_reference
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.trial import run_trial
from ilc.plant.isolated import IsolatedPlant
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

T_A = 1e-3
VENDOR_ROLES = {"u": VarSpec("nCmd"), "x": VarSpec("sRam"), "p": VarSpec("pHyd")}
RECORD = {"TMelt": VarSpec("TMelt"), "Zone.T[3]": VarSpec("Zone.T[3]")}


# ------------------------------------------------------------------ arrays

def test_array_element_roles_match_the_analytic_response(vendor_fmus):  # noqa: F811
    # der(x) = -x + u1 + 10 u2 + 100 u3, u = (0, u2, 0) held: x(t) = 10 u2 (1 - e^-t); y[2] = 2x in mm
    roles = {"u": VarSpec("u[2]"), "x": VarSpec("y[2]"), "p": VarSpec("y[1]", scale=1.0)}
    with ModelExchangePlant(vendor_fmus.array3(), roles, 0.01, compiled=None) as plant:
        assert not plant.compiled  # array elements take whole-array Get/Set: the Python path
        plant.reset()
        for _ in range(100):
            plant.step(0.5)
        x_mm = 10 * 0.5 * (1 - np.exp(-plant.t))
        # RK4 with 4 substeps of 2.5 ms on a time constant of 1 s: error ~ 1e-12 relative
        assert plant.measure()[0] == pytest.approx(2 * x_mm * 1e-3, rel=1e-9)
        assert plant.measure()[1] == pytest.approx(x_mm, rel=1e-9)  # scale 1 given: the campaign's unit wins


@pytest.mark.parametrize("name, message", [
    ("u[4]", r"found 'u\[4\]', outside u's shape \[3\] \(indices 1..3\)"),
    ("u", r"found 'u', an array of shape \[3\]; bind one element, e.g. u\[1\]"),
])
def test_array_binding_errors_show_the_shape(vendor_fmus, name, message):  # noqa: F811
    with pytest.raises(FmuError, match=message):
        ModelExchangePlant(vendor_fmus.array3(), {"u": VarSpec(name), "x": VarSpec("y[1]"), "p": VarSpec("y[2]")}, T_A)


def test_flattened_fmi2_array_lists_its_elements(vendor_fmus):  # noqa: F811
    with pytest.raises(FmuError, match=r"found 'Zone.T\[4\]', which it does not have; Zone.T has the elements "
                                       r"Zone.T\[1\], Zone.T\[2\], Zone.T\[3\]"):
        ModelExchangePlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, record={"z": VarSpec("Zone.T[4]")})


# ------------------------------------------------------------------- units

def test_units_and_offsets_reach_si(vendor_fmus):  # noqa: F811
    with ModelExchangePlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, record=RECORD) as plant:
        assert plant.roles["u"].scale == pytest.approx(1 / 60, rel=1e-15)
        plant.reset({"Melt.Temperature": 250 + 273.15})  # SI in: K, set as 250 degC
        plant.step(500 / 60)
        plant.measure()
        assert plant.record() == pytest.approx([523.15, 523.15], rel=1e-12)


def test_a_role_of_the_wrong_dimension_is_refused(vendor_fmus):  # noqa: F811
    with pytest.raises(FmuError, match=r"role x: 'pHyd' has the unit 'bar' \(kg m\^-1 s\^-2\), expected a unit of m"):
        ModelExchangePlant(vendor_fmus.injection(), {**VENDOR_ROLES, "x": VarSpec("pHyd")}, T_A)


# --------------------------------------------------------- the FMU's words

SAID = r"the FMU said: \[error\] Cylinder: oil model left its validity range at t = 0.05"


@pytest.mark.parametrize("compiled", [False, None])
def test_the_fmus_log_is_in_the_trial_message(vendor_fmus, compiled):  # noqa: F811
    ctl = SwitchedController(K_px=1.5 / 1e-3 / 60 * 60, K_pp=1e-4, sp=1e9, u_min=-40, u_max=40)
    N = 100
    t = np.arange(N + 1) * T_A
    with ModelExchangePlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, compiled=compiled) as plant:
        trial = run_trial(plant, ctl, t, 0.01 * t, np.zeros(N + 1), np.full(N, 5.0),
                          parameters={"Test.failAfter": 0.05})
    assert trial.status != "ok"
    assert "fmi2GetDerivatives failed with status error at t = 0.05" in trial.message
    assert "sample 50" in trial.message
    assert "Cylinder: oil model left its validity range" in trial.message


def test_the_fmus_log_crosses_the_worker(vendor_fmus):  # noqa: F811
    with IsolatedPlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, compiled=False) as plant:
        plant.reset({"Test.failAfter": 0.0})
        with pytest.raises(FmuError, match="fmi2GetDerivatives failed.*" + SAID[:40].replace("0.05", "")):
            plant.step(1.0)


def test_the_log_is_not_printed(vendor_fmus, capfd):  # noqa: F811
    with ModelExchangePlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, compiled=False) as plant:
        plant.reset({"Test.failAfter": 0.0})
        with pytest.raises(FmuError):
            plant.step(1.0)
    assert "Cylinder" not in capfd.readouterr().out


# ------------------------------------------------------------ co-simulation

def test_cosimulation_steps_the_same_map_as_model_exchange(vendor_fmus):  # noqa: F811
    # doStep = 4 RK4 steps per 1 ms, as our rk4 integrator: the same trial to rounding
    ctl = SwitchedController(K_px=90 * 60 / 60 / 1e-3 / 60, K_pp=10 / 60 / 1e5, sp=77e5, u_min=-41.6, u_max=41.6)
    N = 400
    t = np.arange(N + 1) * T_A
    w_x = 0.055 * t
    args = (ctl, t, w_x, np.full(N + 1, 77e5), np.zeros(N))
    with open_fmu(vendor_fmus.injection("cs"), VENDOR_ROLES, T_A, record=RECORD) as cs, \
            ModelExchangePlant(vendor_fmus.injection(), VENDOR_ROLES, T_A, record=RECORD) as me:
        assert isinstance(cs, CoSimPlant)
        a, b = run_trial(me, *args), run_trial(cs, *args)
        assert a.ok and b.ok
        np.testing.assert_allclose(b.x, a.x, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b.u, a.u, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(b.extras["TMelt"], 503.15, rtol=1e-12)
        # the column reference from saved FMU states equals the state-vector one (same map)
        n = 60
        short = run_trial(me, ctl, t[: n + 1], w_x[: n + 1], np.full(n + 1, 77e5), np.zeros(n))
        Ma = lifted_reference(me, ctl, short)
        Mb = lifted_reference(cs, ctl, short)
        np.testing.assert_allclose(Mb.M_x, Ma.M_x, rtol=1e-6, atol=1e-9 * np.abs(Ma.M_x).max())
        # its columns keep the trial's schedule: a moving switch is refused, not silently fixed
        with pytest.raises(LinearisationError, match=r"ilc.linearisation.switch: expected fixed for .*found aware"):
            lifted_reference(cs, ctl, short, switch="aware")


def test_cosimulation_without_state_points_to_model(vendor_fmus):  # noqa: F811
    ctl = SwitchedController(K_px=1.0, K_pp=1e-6, sp=77e5, u_min=-41.6, u_max=41.6)
    N = 10
    t = np.arange(N + 1) * T_A
    with open_fmu(vendor_fmus.injection("cs-nostate"), VENDOR_ROLES, T_A) as cs:
        trial = run_trial(cs, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.zeros(N))
        with pytest.raises(LinearisationError, match=r"cannot get and set its state.*model-exchange FMU.*model:"):
            lifted_reference(cs, ctl, trial)   # refused up front (ilc.plant.prerequisites, as ilc validate)


def test_integer_parameters_are_set_as_integers(vendor_fmus):  # noqa: F811
    # Solver.substeps is Integer vr 1, nCmd Real vr 1: FMI keeps one vr space per type, so setting it
    # through SetReal would move the speed command instead.  One RK4 step per doStep is a coarser map.
    with open_fmu(vendor_fmus.injection("cs"), VENDOR_ROLES, T_A) as cs:
        ends = []
        for m in (4, 1):
            cs.reset({"Solver.substeps": m})
            for _ in range(50):
                cs.step(500 / 60)
            ends.append(cs.measure()[1])
        assert ends[0] != ends[1] and ends[1] == pytest.approx(ends[0], rel=1e-3)
        with pytest.raises(FmuError, match=r"parameter 'Solver.substeps' is Integer, found the value 2.5"):
            cs.reset({"Solver.substeps": 2.5})


def test_fmi3_log_is_buffered_with_the_call(vendor_fmus):  # noqa: F811
    # a wrongly sized fmi3SetFloat64 (u is an array of 3): the FMU logs why, and the error shows it
    import ctypes

    roles = {"u": VarSpec("u[1]"), "x": VarSpec("y[1]"), "p": VarSpec("y[2]", 1.0)}
    with ModelExchangePlant(vendor_fmus.array3(), roles, T_A) as plant:
        plant.reset()
        f = plant._fmi
        vrs, buf = (f.vr_t * 1)(1), (ctypes.c_double * 1)(0.0)
        with pytest.raises(FmuError, match=r"fmi3SetFloat64 of u \(vr 1\) failed with status error at t = 0 s; "
                                           r"the FMU said: \[error\] fmi3SetFloat64: u takes 3 values"):
            f._check(f._set_real(f.inst, vrs, 1, buf, 1), "SetFloat64 of u (vr 1)")


def test_an_isolated_cosimulation_plant(vendor_fmus):  # noqa: F811
    # the worker builds a CoSimPlant for a co-simulation-only FMU (ilc.plant.co_simulation.plant_for): same outputs
    with IsolatedPlant(vendor_fmus.injection("cs"), VENDOR_ROLES, T_A) as iso, \
            CoSimPlant(vendor_fmus.injection("cs"), VENDOR_ROLES, T_A) as cs:
        assert iso.cosimulation and not iso.compiled
        for plant in (iso, cs):
            plant.reset()
            for _ in range(20):
                plant.step(500 / 60)
        np.testing.assert_array_equal(iso.measure(), cs.measure())
