"""The trial loop: the switched controller G_r of Figure 3, latching, limits, failures."""

import numpy as np
import pytest

from ilc.loop.controller import SwitchedController
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec
from ilc.loop.trial import INTEGRATION_FAILED, NOT_FINITE, OK, Noise, run_trial
from tests.fmus.build import linear_start_values
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

T_A = 0.01
N = 100


def integrator_plant(fmu, compiled):
    # one state z, dz/dt = u; both outputs read z: x = p = z, exactly z(k+1) = z(k) + T_a u(k)
    return ModelExchangePlant(fmu, {"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}, T_A, compiled=compiled)


PARAMS = linear_start_values([[0.0]], [1.0], [[1.0], [1.0]])


@pytest.mark.parametrize("compiled", [None, False])
def test_switches_at_the_first_sample_with_p_at_sp_and_stays_switched(linear_fmi2_fmu, compiled):
    ctl = SwitchedController(K_px=3.0, K_pp=5.0, sp=0.305, u_min=-10.0, u_max=10.0)
    t = np.arange(N + 1) * T_A
    w_x, w_p = 0.8 * t, np.full(N + 1, 0.1)       # after the switch p is driven back below sp
    u_ff = np.where(np.arange(N) < 25, 1.5, 0.0)
    with integrator_plant(linear_fmi2_fmu(n=1, q=2), compiled) as plant:
        tr = run_trial(plant, ctl, t, w_x, w_p, u_ff, PARAMS)
    assert tr.status == OK and tr.k_end == N
    ks = int(np.argmax(tr.p >= ctl.sp))
    assert tr.k_switch == ks and 0 < ks < N
    assert np.any(tr.p[ks:] < ctl.sp)             # p falls below sp again: the mode is latched
    before, after = np.arange(N) < ks, np.arange(N) >= ks
    np.testing.assert_allclose(tr.u_r[before], 3.0 * (w_x[:-1] - tr.x[:-1])[before], rtol=1e-14)
    np.testing.assert_allclose(tr.u_r[after], 5.0 * (w_p[:-1] - tr.p[:-1])[after], rtol=1e-14)
    # an independent simulation of the same loop: z(k+1) = z(k) + T_a u(k)
    z, mode = 0.0, 0
    for k in range(N):
        assert tr.x[k] == pytest.approx(z, abs=1e-12)
        if mode == 0 and z >= ctl.sp:
            mode = 1
        u = u_ff[k] + (3.0 * (w_x[k] - z) if mode == 0 else 5.0 * (w_p[k] - z))
        z += T_A * min(max(u, -10.0), 10.0)


@pytest.mark.parametrize("compiled", [None, False])
def test_applied_input_is_limited(linear_fmi2_fmu, compiled):
    ctl = SwitchedController(K_px=100.0, K_pp=0.0, sp=1e9, u_min=-0.5, u_max=2.0)
    t = np.arange(N + 1) * T_A
    with integrator_plant(linear_fmi2_fmu(n=1, q=2), compiled) as plant:
        tr = run_trial(plant, ctl, t, np.ones(N + 1), np.zeros(N + 1), np.zeros(N), PARAMS)
    np.testing.assert_array_equal(tr.u, np.clip(tr.u_ff + tr.u_r, -0.5, 2.0))
    assert tr.u.max() == 2.0 and tr.k_switch is None


@pytest.mark.parametrize("compiled", [None, False])
def test_a_nan_ends_the_trial_with_its_sample_and_time(linear_fmi2_fmu, compiled):
    params = linear_start_values([[-1.0]], [1.0], [[1.0], [1.0]], nan_after=0.5)
    ctl = SwitchedController(1.0, 1.0, 1e9, -10.0, 10.0)
    t = np.arange(N + 1) * T_A
    with integrator_plant(linear_fmi2_fmu(n=1, q=2), compiled) as plant:
        tr = run_trial(plant, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.ones(N), params)
    # the sample from t = 0.5 s evaluates derivatives after 0.5 s: its end state is NaN
    assert tr.status == NOT_FINITE and not tr.ok
    assert tr.k_end == 50
    assert "sample 50 (t = 0.5000 s to 0.5100 s)" in tr.message
    assert np.all(np.isfinite(tr.x[:51])) and np.all(np.isnan(tr.x[51:]))


def test_noise_is_added_to_the_measurement_and_reproducible(linear_fmi2_fmu):
    ctl = SwitchedController(1.0, 1.0, 1e9, -10.0, 10.0)
    t = np.arange(N + 1) * T_A
    noise = Noise(sigma_x=0.01, sigma_p=0.02, seed=7)
    runs = []
    for compiled in (None, False):
        with integrator_plant(linear_fmi2_fmu(n=1, q=2), compiled) as plant:
            runs.append(run_trial(plant, ctl, t, t, t, np.zeros(N), PARAMS, noise=noise, cycle=3))
    a, b = runs
    np.testing.assert_array_equal(a.x, b.x)         # same draws in both implementations
    e = a.x - a.extras["x_true"]
    assert e.std() == pytest.approx(0.01, rel=0.25)  # 101 draws: the sample std is within 25 %
    assert not np.array_equal(e, (a.p - a.extras["p_true"]) / 2)


def test_references_must_have_n_plus_one_samples(linear_fmi2_fmu):
    with integrator_plant(linear_fmi2_fmu(n=1, q=2), None) as plant:
        with pytest.raises(ValueError, match="references need N\\+1 = 101 samples"):
            run_trial(plant, SwitchedController(1, 1, 1, -1, 1), np.zeros(100), np.zeros(100),
                      np.zeros(100), np.zeros(N), PARAMS)


assert INTEGRATION_FAILED != NOT_FINITE  # both are reported distinctly (see ilc.loop.trial)
