"""Proves the FMI 2.0 LTI test FMU (tests/fmus) against exact answers.

The system is dx/dt = A x + B u, y = C x.  For a constant input u the exact
solution is x(t) = e^{At} x0 + integral_0^t e^{As} ds B u, evaluated below
with the block-matrix exponential expm([[A, B u, x0-column...]]) trick.
"""

from __future__ import annotations

import math
from ctypes import POINTER, c_double

import fmpy
import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.validation import validate_fmu

from tests.fmus.build import (
    NMAX,
    QMAX,
    VR_NAN_AFTER,
    VR_U,
    default_start_values,
    linear_start_values,
    set_linear_system,
    variable_names,
    vr_c,
    vr_der,
    vr_x,
    vr_y,
)
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401  (pytest fixture)

# mass-spring-damper: m x'' + d x' + k x = u
M, K, D = 2.0, 8.0, 1.2
A_MSD = np.array([[0.0, 1.0], [-K / M, -D / M]])
B_MSD = np.array([0.0, 1.0 / M])
C_MSD = np.array([[1.0, 0.0]])
X0_MSD = np.array([0.1, -0.2])
U_MSD = 1.0

# a 3-state, 2-output system with a real and a complex pole pair, non-trivial B and C
A_3 = np.array([[-0.5, 2.0, 0.0], [-2.0, -0.5, 1.0], [0.0, 0.0, -3.0]])
B_3 = np.array([0.0, 0.5, 2.0])
C_3 = np.array([[1.0, 0.0, 0.5], [0.0, -1.0, 2.0]])
X0_3 = np.array([1.0, 0.0, -0.5])
U_3 = -0.7

# CVode at rtol 1e-10 (fmpy's default absolute tolerance is rtol * nominal) reaches
# ~1e-8 against the exact solution (measured 8e-9); 1e-7 leaves margin without hiding real errors
# (a wrong matrix entry or a lost input shows up at >= 1e-3).
SIM_ATOL = 1e-7


def exact_response(A, B, C, x0, u, t):
    """Exact x(t), y(t) for a constant input, via the matrix exponential of [[A, B u], [0, 0]]."""
    n = A.shape[0]
    Z = np.zeros((n + 1, n + 1))
    Z[:n, :n] = A
    Z[:n, n] = B * u
    xs = np.empty((len(t), n))
    for k, tk in enumerate(t):
        E = scipy.linalg.expm(Z * tk)
        xs[k] = E[:n, :n] @ x0 + E[:n, n]
    return xs, xs @ C.T


def simulate(fmu_path, A, B, C, x0, u, stop_time=10.0, interval=0.01, **kwargs):
    n, q = A.shape[0], C.shape[0]
    names = [f"x{i}" for i in range(1, n + 1)] + [f"y{j}" for j in range(1, q + 1)]
    res = fmpy.simulate_fmu(
        str(fmu_path),
        stop_time=stop_time,
        output_interval=interval,
        start_values={**linear_start_values(A, B, C, x0), "u": u},
        output=names,
        **kwargs,
    )
    xs = np.column_stack([res[f"x{i}"] for i in range(1, n + 1)])
    ys = np.column_stack([res[f"y{j}"] for j in range(1, q + 1)])
    return res["time"], xs, ys


def ptr(a: np.ndarray):
    """ctypes double* into a contiguous float64 array (what fmpy's ME wrappers take)."""
    assert a.dtype == np.float64 and a.flags.c_contiguous
    return a.ctypes.data_as(POINTER(c_double))


class Instance:
    """An fmpy FMU2Model of the linear FMU, extracted into tmp_path, freed on exit."""

    def __init__(self, fmu_path, tmp_path):
        self.md = fmpy.read_model_description(str(fmu_path))
        unzip = fmpy.extract(str(fmu_path), unzipdir=str(tmp_path / "unzipped"))
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=unzip,
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName="lti")
        self.n = self.md.numberOfContinuousStates
        self.fmu.instantiate()

    def start(self, A, B, C, x0, u=0.0, t0=0.0, **kw):
        f = self.fmu
        set_linear_system(f, A, B, C, x0, **kw)
        f.setReal([VR_U], [u])
        f.setupExperiment(startTime=t0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        info = f.newDiscreteStates()
        assert not info[0] and not info[1] and not info[4]  # no iteration, no termination, no time event
        f.enterContinuousTimeMode()

    def rk4(self, t, t_end, h):
        """Fixed-step RK4 through the ME interface; returns times and states."""
        f, n = self.fmu, self.n
        x = np.empty(n)
        dx = np.empty(n)

        def deriv(tt, xx):
            f.setTime(tt)
            f.setContinuousStates(ptr(np.ascontiguousarray(xx)), n)
            f.getDerivatives(ptr(dx), n)
            return dx.copy()

        f.getContinuousStates(ptr(x), n)
        ts, xs = [t], [x.copy()]
        steps = int(round((t_end - t) / h))
        for _ in range(steps):
            k1 = deriv(t, x)
            k2 = deriv(t + h / 2, x + h / 2 * k1)
            k3 = deriv(t + h / 2, x + h / 2 * k2)
            k4 = deriv(t + h, x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t = t + h
            f.setTime(t)
            f.setContinuousStates(ptr(x), n)
            f.completedIntegratorStep()
            ts.append(t)
            xs.append(x.copy())
        return np.array(ts), np.array(xs)

    def close(self):
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()
        self.fmu.freeLibrary()


@pytest.fixture
def msd_instance(linear_fmi2_fmu, tmp_path):
    inst = Instance(linear_fmi2_fmu(2, 1), tmp_path)
    yield inst
    inst.close()


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize("n,q", [(1, 1), (2, 1), (3, 2), (NMAX, QMAX)])
def test_validate_fmu_has_no_problems(linear_fmi2_fmu, n, q):
    assert validate_fmu(str(linear_fmi2_fmu(n, q))) == []


def test_validate_cosim_only_fmu_has_no_problems(linear_fmi2_fmu):
    assert validate_fmu(str(linear_fmi2_fmu.cosim_only())) == []


@pytest.mark.parametrize("n,q", [(2, 1), (3, 2)])
def test_model_description_declares_the_lti_structure(linear_fmi2_fmu, n, q):
    md = fmpy.read_model_description(str(linear_fmi2_fmu(n, q)))
    assert md.fmiVersion == "2.0"
    assert md.coSimulation is None
    me = md.modelExchange
    assert me.canGetAndSetFMUstate and me.canSerializeFMUstate and me.providesDirectionalDerivative
    assert md.numberOfEventIndicators == 0
    assert md.numberOfContinuousStates == n
    assert [d.variable.name for d in md.derivatives] == [f"der(x{i})" for i in range(1, n + 1)]
    assert [d.variable.derivative.name for d in md.derivatives] == [f"x{i}" for i in range(1, n + 1)]
    assert [o.variable.name for o in md.outputs] == [f"y{j}" for j in range(1, q + 1)]
    # outputs depend on the states only, derivatives on the states and u
    states = {f"x{i}" for i in range(1, n + 1)}
    for o in md.outputs:
        assert {v.name for v in o.dependencies} == states
    for d in md.derivatives:
        assert {v.name for v in d.dependencies} == states | {"u"}
    # every variable's value reference is the documented one
    assert {v.name: v.valueReference for v in md.modelVariables} == variable_names(n, q)
    u = next(v for v in md.modelVariables if v.name == "u")
    assert (u.causality, u.variability) == ("input", "continuous")
    pars = {v.name for v in md.modelVariables if v.causality == "parameter"}
    assert pars == set(linear_start_values(np.eye(n), np.ones(n), np.ones((q, n)), np.zeros(n))) \
        | {"n", "q", "nan_after", "crash_after", "hang_after"}


def test_model_description_start_values_are_the_binary_defaults(linear_fmi2_fmu, tmp_path):
    """What the XML declares as start values is what the binary holds after fmi2Instantiate."""
    fmu_path = linear_fmi2_fmu(3, 2)
    md = fmpy.read_model_description(str(fmu_path))
    xml_starts = {v.name: float(v.start) for v in md.modelVariables if v.start is not None}
    assert xml_starts.keys() == default_start_values(3, 2).keys()
    inst = Instance(fmu_path, tmp_path)
    try:
        names = variable_names(3, 2)
        for name, start in xml_starts.items():
            if name in ("n", "q"):
                assert inst.fmu.getInteger([names[name]]) == [int(start)]
            else:
                assert inst.fmu.getReal([names[name]]) == [start], name
    finally:
        inst.close()


# ------------------------------------------------------------- simulation


def test_msd_cvode_equals_exact_and_lsim(linear_fmi2_fmu):
    t, xs, ys = simulate(linear_fmi2_fmu(2, 1), A_MSD, B_MSD, C_MSD, X0_MSD, U_MSD,
                         solver="CVode", relative_tolerance=1e-10)
    assert t[0] == 0.0 and math.isclose(t[-1], 10.0)
    x_ex, y_ex = exact_response(A_MSD, B_MSD, C_MSD, X0_MSD, U_MSD, t)
    np.testing.assert_allclose(xs, x_ex, rtol=0, atol=SIM_ATOL)
    np.testing.assert_allclose(ys, y_ex, rtol=0, atol=SIM_ATOL)

    # independent reference: scipy.signal.lsim (exact ZOH discretisation for a constant input)
    sys = scipy.signal.StateSpace(A_MSD, B_MSD.reshape(2, 1), C_MSD, np.zeros((1, 1)))
    _, y_lsim, x_lsim = scipy.signal.lsim(sys, U=np.full(len(t), U_MSD), T=t, X0=X0_MSD)
    np.testing.assert_allclose(ys[:, 0], y_lsim, rtol=0, atol=SIM_ATOL)
    np.testing.assert_allclose(xs, x_lsim, rtol=0, atol=SIM_ATOL)

    # the test is not vacuous: the response moves from x0 towards the static gain u/k
    assert abs(ys[0, 0] - X0_MSD[0]) < 1e-15
    assert abs(ys[-1, 0] - U_MSD / K) < 5e-3 and np.ptp(ys) > 0.05


def test_n3_q2_cvode_equals_exact(linear_fmi2_fmu):
    t, xs, ys = simulate(linear_fmi2_fmu(3, 2), A_3, B_3, C_3, X0_3, U_3,
                         stop_time=5.0, solver="CVode", relative_tolerance=1e-10)
    x_ex, y_ex = exact_response(A_3, B_3, C_3, X0_3, U_3, t)
    np.testing.assert_allclose(xs, x_ex, rtol=0, atol=SIM_ATOL)
    np.testing.assert_allclose(ys, y_ex, rtol=0, atol=SIM_ATOL)


def test_cosim_only_fmu_has_no_model_exchange(linear_fmi2_fmu):
    md = fmpy.read_model_description(str(linear_fmi2_fmu.cosim_only()))
    assert md.modelExchange is None
    assert md.coSimulation is not None and md.coSimulation.modelIdentifier == "LinearCS"


def test_cosim_only_fmu_simulates_with_rk4_do_step(linear_fmi2_fmu):
    """Not required of the fixture, but the binary's fmi2DoStep is correct too (RK4, h <= 1 ms)."""
    t, xs, ys = simulate(linear_fmi2_fmu.cosim_only(), A_MSD, B_MSD, C_MSD, X0_MSD, U_MSD,
                         stop_time=5.0, interval=0.05)
    x_ex, _ = exact_response(A_MSD, B_MSD, C_MSD, X0_MSD, U_MSD, t)
    np.testing.assert_allclose(xs, x_ex, rtol=0, atol=1e-10)


# --------------------------------------------------------------- FMU state


def test_fmu_state_round_trip_is_bitwise_identical(msd_instance):
    inst, f = msd_instance, msd_instance.fmu
    inst.start(A_MSD, B_MSD, C_MSD, X0_MSD, u=U_MSD)
    inst.rk4(0.0, 1.0, 0.01)

    saved = f.getFMUstate()
    x_saved = f.getReal([vr_x(1), vr_x(2)])
    t1, xs1 = inst.rk4(1.0, 2.0, 0.01)
    y1 = f.getReal([vr_y(1)])

    f.setReal([VR_U], [-3.0])  # perturb the input; the saved state must restore it
    inst.rk4(2.0, 2.5, 0.01)

    f.setFMUstate(saved)
    assert f.getReal([vr_x(1), vr_x(2)]) == x_saved
    assert f.getReal([VR_U]) == [U_MSD]
    t2, xs2 = inst.rk4(1.0, 2.0, 0.01)
    assert np.array_equal(t1, t2)
    assert np.array_equal(xs1, xs2)
    assert f.getReal([vr_y(1)]) == y1
    assert not np.array_equal(xs1[0], xs1[-1])  # it did move

    # serialised states round-trip as well
    blob = f.serializeFMUstate(saved)
    f.freeFMUstate(saved)
    restored = f.deSerializeFMUstate(blob)
    f.setFMUstate(restored)
    t3, xs3 = inst.rk4(1.0, 2.0, 0.01)
    assert np.array_equal(xs1, xs3)
    f.freeFMUstate(restored)

    # and RK4 through the FMU is the exact solution to RK4 accuracy
    x_ex, _ = exact_response(A_MSD, B_MSD, C_MSD, X0_MSD, U_MSD, t3)
    np.testing.assert_allclose(xs3, x_ex, rtol=0, atol=1e-9)


# ------------------------------------------------- directional derivatives


@pytest.mark.parametrize("n,q", [(2, 1), (3, 2)])
def test_directional_derivatives_are_exactly_A_B_C(linear_fmi2_fmu, tmp_path, n, q):
    A, B, C, x0 = (A_MSD, B_MSD, C_MSD, X0_MSD) if n == 2 else (A_3, B_3, C_3, X0_3)
    inst = Instance(linear_fmi2_fmu(n, q), tmp_path)
    try:
        inst.start(A, B, C, x0, u=0.3)
        f = inst.fmu
        ders = [vr_der(i) for i in range(1, n + 1)]
        ys = [vr_y(j) for j in range(1, q + 1)]
        xs = [vr_x(i) for i in range(1, n + 1)]
        J_A = np.column_stack([f.getDirectionalDerivative(ders, [xs[j]], [1.0]) for j in range(n)])
        J_B = np.array(f.getDirectionalDerivative(ders, [VR_U], [1.0]))
        J_C = np.column_stack([f.getDirectionalDerivative(ys, [xs[j]], [1.0]) for j in range(n)])
        J_D = np.array(f.getDirectionalDerivative(ys, [VR_U], [1.0]))
        assert np.array_equal(J_A, A)
        assert np.array_equal(J_B, B)
        assert np.array_equal(J_C, C)
        assert np.array_equal(J_D, np.zeros(q))
        # a combined seed is the matching linear combination
        seed = np.arange(1.0, n + 2.0)
        got = f.getDirectionalDerivative(ders, xs + [VR_U], list(seed))
        np.testing.assert_allclose(got, A @ seed[:n] + B * seed[n], rtol=1e-15, atol=1e-15)
    finally:
        inst.close()


# ------------------------------------------------------------------ NaN


def test_nan_after_makes_derivatives_nan(msd_instance):
    inst, f = msd_instance, msd_instance.fmu
    inst.start(A_MSD, B_MSD, C_MSD, X0_MSD, u=U_MSD, nan_after=0.5)
    dx = np.empty(2)
    for t, expect_nan in [(0.0, False), (0.4, False), (0.5, False), (0.5000001, True), (3.0, True)]:
        f.setTime(t)
        f.getDerivatives(ptr(dx), 2)
        assert np.isnan(dx).all() == expect_nan, t
        assert np.isnan(f.getReal([vr_der(1), vr_der(2)])).all() == expect_nan, t
        assert not np.isnan(f.getReal([vr_y(1)])[0])  # only the derivatives
    assert f.getReal([VR_NAN_AFTER]) == [0.5]


def test_nan_after_shows_up_in_a_fixed_step_simulation(linear_fmi2_fmu):
    res = fmpy.simulate_fmu(
        str(linear_fmi2_fmu(2, 1)), stop_time=1.0, solver="Euler", step_size=0.01, output_interval=0.01,
        start_values={**linear_start_values(A_MSD, B_MSD, C_MSD, X0_MSD, nan_after=0.5), "u": U_MSD},
        output=["x1"],
    )
    first_nan = res["time"][np.isnan(res["x1"])][0]
    assert 0.5 < first_nan <= 0.52 + 1e-12


# ------------------------------------------------------- state machine, reset


def test_parameters_are_fixed_after_initialisation(msd_instance):
    inst, f = msd_instance, msd_instance.fmu
    inst.start(A_MSD, B_MSD, C_MSD, X0_MSD)
    with pytest.raises(FMICallException):
        f.setReal([vr_c(1, 1)], [2.0])
    f.setReal([VR_U], [2.0])  # the input stays settable
    with pytest.raises(FMICallException):
        f.setReal([vr_x(1)], [1.0])  # states go through fmi2SetContinuousStates
    with pytest.raises(FMICallException):
        f.getReal([vr_x(3)])  # n = 2


def test_set_time_before_initialisation_is_an_error(msd_instance):
    with pytest.raises(FMICallException):
        msd_instance.fmu.setTime(0.0)


def test_reset_restores_defaults_and_allows_a_rerun(msd_instance):
    inst, f = msd_instance, msd_instance.fmu
    inst.start(A_MSD, B_MSD, C_MSD, X0_MSD, u=U_MSD)
    _, xs1 = inst.rk4(0.0, 1.0, 0.01)
    f.reset()
    names = variable_names(2, 1)
    for name, start in default_start_values(2, 1).items():
        if name not in ("n", "q"):
            assert f.getReal([names[name]]) == [start], name
    inst.start(A_MSD, B_MSD, C_MSD, X0_MSD, u=U_MSD)
    _, xs2 = inst.rk4(0.0, 1.0, 0.01)
    assert np.array_equal(xs1, xs2)


def test_linear_start_values_names_and_shape_checks():
    sv = linear_start_values(A_MSD, B_MSD, C_MSD, X0_MSD)
    assert sv == {"a_11": 0.0, "a_12": 1.0, "a_21": -4.0, "a_22": -0.6, "b_1": 0.0, "b_2": 0.5,
                  "c_11": 1.0, "c_12": 0.0, "x0_1": 0.1, "x0_2": -0.2}
    with pytest.raises(ValueError):
        linear_start_values(np.eye(2), [1.0, 2.0, 3.0], C_MSD, X0_MSD)
    with pytest.raises(ValueError):
        linear_start_values(np.eye(2), B_MSD, np.ones((1, 3)), X0_MSD)
    with pytest.raises(ValueError):
        linear_start_values(np.eye(NMAX + 1), np.ones(NMAX + 1), np.ones((1, NMAX + 1)), None)
