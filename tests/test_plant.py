"""Plant stepping on FMI 2.0 and 3.0 model-exchange FMUs with known answers.

Reference: the exact zero-order-hold discretisation of a linear system
(scipy.signal.cont2discrete), which is what holding the input over each
sample and integrating exactly must give.
"""

import numpy as np
import pytest
from scipy.signal import cont2discrete

from ilc.errors import FmuError
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.protocol import Integrator
from ilc.plant.description import VarSpec
from tests.fmus.build import linear_start_values
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

M, K, D = 2.0, 8.0, 1.6                       # tests/models/MassSpringDamper.mo
A = np.array([[0.0, 1.0], [-K / M, -D / M]])
B = np.array([0.0, 1.0 / M])
C = np.eye(2)
T_A = 0.01


def exact_states(u, z0=(0.0, 0.0)):
    Ad, Bd, *_ = cont2discrete((A, B[:, None], C, np.zeros((2, 1))), T_A)
    z = np.array(z0, float)
    out = [z]
    for uk in u:
        z = Ad @ z + Bd[:, 0] * uk
        out.append(z)
    return np.array(out)


def fmi3_plant(fmu, **kw):
    return ModelExchangePlant(fmu, {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}, T_A, **kw)


def fmi2_plant(fmu, **kw):
    return ModelExchangePlant(fmu, {"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}, T_A, **kw)


def drive(plant, u, parameters=None):
    plant.reset(parameters)
    out = [plant.measure()]
    for uk in u:
        plant.step(uk)
        out.append(plant.measure())
    return np.array(out)


U = np.sin(3 * np.arange(200) * T_A) + 0.5


# RK4 with 4 substeps of 2.5 ms on a mode at 2 rad/s: local error ~ (w h)^5/120
# ~ 1e-13 per step, so 1e-10 over 200 samples is a wide margin; CVode at
# rtol 1e-10 is within 1e-7.
@pytest.mark.parametrize("integrator, tol", [
    (Integrator("rk4", 4), 1e-10), (Integrator("cvode", rtol=1e-10), 1e-7)])
@pytest.mark.parametrize("compiled", [None, False])
def test_fmi3_steps_equal_the_exact_zoh_discretisation(msd_fmi3, integrator, tol, compiled):
    with fmi3_plant(msd_fmi3, integrator=integrator, compiled=compiled) as plant:
        np.testing.assert_allclose(drive(plant, U), exact_states(U), rtol=0, atol=tol)


@pytest.mark.parametrize("compiled", [None, False])
def test_fmi2_steps_equal_the_exact_zoh_discretisation(linear_fmi2_fmu, compiled):
    params = linear_start_values(A, B, C, x0=[0.1, -0.2])
    with fmi2_plant(linear_fmi2_fmu(n=2, q=2), compiled=compiled) as plant:
        y = drive(plant, U, params)
    np.testing.assert_allclose(y, exact_states(U, (0.1, -0.2)), rtol=0, atol=1e-10)


def test_compiled_kernel_is_bit_identical_to_python(msd_fmi3):
    with fmi3_plant(msd_fmi3) as fast, fmi3_plant(msd_fmi3, compiled=False) as ref:
        assert fast.compiled and not ref.compiled
        np.testing.assert_array_equal(drive(fast, U), drive(ref, U))


@pytest.mark.parametrize("full", [False, True])
def test_save_and_restore_reproduce_the_continuation(linear_fmi2_fmu, full):
    params = linear_start_values(A, B, C)
    with fmi2_plant(linear_fmi2_fmu(n=2, q=2)) as plant:
        assert plant.can_save_fmu_state
        plant.reset(params)
        for uk in U[:50]:
            plant.step(uk)
        saved = plant.save(full=full)
        first = [plant.step(uk) or plant.measure() for uk in U[50:100]]
        plant.restore(saved)
        again = [plant.step(uk) or plant.measure() for uk in U[50:100]]
    np.testing.assert_array_equal(first, again)


def test_directional_derivatives_give_A_B_C(msd_fmi3, linear_fmi2_fmu):
    A3 = np.array([[0.0, 1.0], [-3.0, -0.5]])
    params = linear_start_values(A3, [0.0, 2.0], [[1.0, 0.0], [0.0, 1.0]])
    with fmi2_plant(linear_fmi2_fmu(n=2, q=2)) as p2:
        p2.reset(params)
        Az, Bu, Cz = p2.directional_jacobian(np.array([0.3, -0.1]), 0.7)
        np.testing.assert_allclose(Az, A3, atol=1e-14)
        np.testing.assert_allclose(Bu, [0.0, 2.0], atol=1e-14)
        np.testing.assert_allclose(Cz, np.eye(2), atol=1e-14)
    with fmi3_plant(msd_fmi3) as p3:
        p3.reset()
        assert p3.provides_directional   # read from the XML: fmpy drops FMI 3's attribute
        Az, Bu, Cz = p3.directional_jacobian(np.array([0.3, -0.1]), 0.7)
        np.testing.assert_allclose(Az, A, atol=1e-12)
        np.testing.assert_allclose(Bu, B, atol=1e-12)
        np.testing.assert_allclose(Cz, np.eye(2), atol=1e-12)


def test_role_scale_converts_fmu_units_to_si(linear_fmi2_fmu):
    # a "vendor" FMU that reports the state in mm (C = 1000 I): the role's scale
    # 1e-3 turns it back into metres, so the plant must measure the SI state
    params = linear_start_values(A, B, 1000 * C, x0=[0.1, 0.0])
    roles = {"u": VarSpec("u", 1.0), "x": VarSpec("y1", scale=1e-3), "p": VarSpec("y2", scale=1e-3)}
    with ModelExchangePlant(linear_fmi2_fmu(n=2, q=2), roles, T_A) as plant:
        y = drive(plant, U[:20], params)
    np.testing.assert_allclose(y, exact_states(U[:20], (0.1, 0.0)), rtol=0, atol=1e-10)


def test_unknown_variable_names_the_closest(msd_fmi3):
    with pytest.raises(FmuError, match=r"role x: expected a variable of .*MassSpringDamper.fmu, found 'xx', which it does not have; closest: x"):
        ModelExchangePlant(msd_fmi3, {"u": VarSpec("F"), "x": VarSpec("xx"), "p": VarSpec("v")}, T_A)
    with fmi3_plant(msd_fmi3) as plant:
        with pytest.raises(FmuError, match=r"parameter mass: expected a parameter of .*MassSpringDamper.fmu, found 'mass'.*closest: m"):
            plant.reset({"mass": 3.0})


def test_cosimulation_only_fmu_is_refused(linear_fmi2_fmu):
    with pytest.raises(FmuError, match="offers no model exchange .*only coSimulation"):
        fmi2_plant(linear_fmi2_fmu.cosim_only())


def test_missing_fmu_file(tmp_path):
    with pytest.raises(FmuError, match="no such FMU file"):
        ModelExchangePlant(tmp_path / "nope.fmu", {"u": VarSpec("u"), "x": VarSpec("x"), "p": VarSpec("p")}, T_A)


def test_stiffness_check_names_the_substeps_needed(linear_fmi2_fmu):
    # a mode at -4000 1/s with h = 2.5 ms: |lambda| h = 10, far past RK4's 2.785
    params = linear_start_values(np.diag([-4000.0, -1.0]), [1.0, 1.0], np.eye(2))
    with fmi2_plant(linear_fmi2_fmu(n=2, q=2)) as plant:
        plant.reset(params)
        z = np.array([[1.0, 1.0]])
        with pytest.raises(FmuError, match=r"\|lambda\|\*h = 10\.00 .*substeps >= 29"):
            plant.check_stiffness(z, [0.0], [0.0])
    with fmi2_plant(linear_fmi2_fmu(n=2, q=2), integrator=Integrator("rk4", 40)) as plant:
        plant.reset(params)                        # h = 0.25 ms: |lambda| h = 1.0, stable
        assert plant.check_stiffness(z, [0.0], [0.0]) == pytest.approx(1.0, rel=1e-4)
