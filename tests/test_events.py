"""Events in the plant (state, time and step events; FMI 2.0 and 3.0; Python, kernel, CVODE).

The fixtures (tests/fmus/events_build.py) are small and exact, so each has an
independent answer: the bouncing ball's piecewise parabolas, the end stop's
linear free motion (matrix exponential) and hold, the staircase's floor, the
relay oscillator's switching on the integrator's own step grid, and
fmpy.simulate_fmu (its own event loop) where an input step is involved.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from ilc.loop.controller import SwitchedController
from ilc.errors import FmuError, LinearisationError, NonFiniteError
from ilc.linear.lifted import lifted_matrices
from ilc.linear.linearise import lifted_reference, linearise
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.protocol import Integrator
from ilc.plant.description import VarSpec
from ilc.loop.trial import NOT_FINITE, run_trial
from tests.fmus.fixtures import event_fmu  # noqa: F401 (fixture)

T_A = 0.01
RK4 = Integrator("rk4", 4)
CVODE = Integrator("cvode", rtol=1e-10)
#: (integrator, compiled): the Python reference path, the kernel, CVODE
PATHS = [pytest.param(RK4, False, id="python"), pytest.param(RK4, True, id="kernel"),
         pytest.param(CVODE, False, id="cvode")]
VERSIONS = [pytest.param(2, id="fmi2"), pytest.param(3, id="fmi3")]

# the fixtures declare no units: the roles say SI (scale 1)
ROLES = {model: {r: VarSpec(name, 1.0) for r, name in zip("uxp", names)} for model, names in {
    "ball": ("u", "h", "v"), "endstop": ("u", "x", "p"), "staircase": ("u", "count", "x"),
    "hysteresis": ("u", "x", "s"), "decay": ("u", "x", "y")}.items()}


def plant(event_fmu, model, version, integrator=RK4, compiled=False, **kw):
    p = ModelExchangePlant(event_fmu(model, version, **kw), ROLES[model], T_A, integrator=integrator,
              compiled=None if compiled else False)
    assert p.compiled == bool(compiled)
    return p


def drive(p, u, parameters=None):
    p.reset(parameters)
    out = [p.measure()]
    for uk in u:
        p.step(uk)
        out.append(p.measure())
    return np.array(out)


# ------------------------------------------------------------------- bouncing ball


def ball_exact(t, h0=1.0, g=9.81, e=0.7, v_min=0.5):
    """(h, v) of the ball at times t: parabolas between impacts, at rest after the last."""
    segments, t_hit, v = [(0.0, h0, 0.0)], np.sqrt(2 * h0 / g), np.sqrt(2 * g * h0)
    while True:
        v *= e
        if v < v_min:
            segments.append((t_hit, 0.0, None))
            break
        segments.append((t_hit, 0.0, v))
        t_hit += 2 * v / g
    out = np.empty((len(t), 2))
    for i, ti in enumerate(t):
        ts, hs, vs = next(s for s in reversed(segments) if ti >= s[0])
        out[i] = (0.0, 0.0) if vs is None else (hs + vs * (ti - ts) - g * (ti - ts) ** 2 / 2, vs - g * (ti - ts))
    return out


# RK4 is exact on parabolas and the impacts are located to 1e-12 of a substep, so
# RK4 agrees with the analytic bounces to rounding (2e-13 measured; 1e-9 allowed).
# CVODE (BDF, rtol 1e-10) is within 1.3e-6 (measured); 1e-5 allowed.
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_ball_bounces_as_the_analytic_parabolas(event_fmu, version, integrator, compiled):
    with plant(event_fmu, "ball", version, integrator, compiled) as p:
        y = drive(p, np.zeros(300))
        assert p.has_events and p._calls.state.n_events == 7   # 6 bounces and coming to rest
    tol = 1e-9 if integrator.method == "rk4" else 1e-5
    np.testing.assert_allclose(y, ball_exact(np.arange(301) * T_A), rtol=0, atol=tol)
    assert y[:, 0].min() >= -tol                                 # never through the floor


def test_kernel_events_agree_with_the_python_path(event_fmu):
    """The same algorithm in C and Python: equal to rounding on every fixture."""
    u = np.where(np.arange(120) < 60, 2.0, -1.0)
    for model in ("ball", "endstop", "staircase", "hysteresis"):
        with plant(event_fmu, model, 3, compiled=True) as fast, plant(event_fmu, model, 3) as ref:
            np.testing.assert_allclose(drive(fast, u), drive(ref, u), rtol=1e-12, atol=1e-12, err_msg=model)


# ------------------------------------------------------------------------ end stop

M_, C_, TAU, X_STOP, AREA = 1.0, 10.0, 0.05, 0.05, 1e-3
A_FREE = np.array([[0.0, 1.0, 0.0], [0.0, -C_ / M_, 1.0 / M_], [0.0, 0.0, -1.0 / TAU]])
B_FREE = np.array([0.0, 0.0, 1.0 / TAU])


def free_motion(z0, u, t):
    """The end stop's free linear motion under constant u: exp of the augmented matrix."""
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[:3, 3] = A_FREE, B_FREE * u
    return (expm(aug * t) @ np.append(z0, 1.0))[:3]


def endstop_exact(t, u0):
    """(x, p) under constant u0 > 0 from rest: free until x = x_stop, then held there."""
    t_hit = brentq(lambda s: free_motion(np.zeros(3), u0, s)[0] - X_STOP, 1e-3, 5.0)
    F_hit = free_motion(np.zeros(3), u0, t_hit)[2]
    out = np.empty((len(t), 2))
    for i, ti in enumerate(t):
        if ti < t_hit:
            z = free_motion(np.zeros(3), u0, ti)
            out[i] = (z[0], z[2] / AREA)
        else:
            out[i] = (X_STOP, (u0 + (F_hit - u0) * np.exp(-(ti - t_hit) / TAU)) / AREA)
    return out, t_hit


# RK4 with h = 2.5 ms on tau = 50 ms: relative error ~ (h/tau)^4 / 120 per unit
# time ~ 1e-7 of the values (measured below 2e-8 m in x, 3e-4 Pa in p, with p up to
# 2000 Pa); CVODE at rtol 1e-10 is closer.  Allowed: 1e-7 m and 1e-2 Pa.
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_end_stop_stops_and_holds_the_mass(event_fmu, version, integrator, compiled):
    u0 = 2.0
    with plant(event_fmu, "endstop", version, integrator, compiled) as p:
        y = drive(p, np.full(60, u0))
    exact, t_hit = endstop_exact(np.arange(61) * T_A, u0)
    assert 0.2 < t_hit < 0.5                                     # the stop is reached inside the trial
    np.testing.assert_allclose(y[:, 0], exact[:, 0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(y[:, 1], exact[:, 1], rtol=0, atol=1e-2)
    assert y[:, 0].max() <= X_STOP + 1e-12                        # held at the stop, not driven through


@pytest.mark.parametrize("version", VERSIONS)
def test_end_stop_in_closed_loop_holds_and_switches_to_pressure(event_fmu, version):
    """As in the machine: position control on a reference past the stop, then pressure control.

    The ram stops at x_stop, the pressure builds there, the controller switches
    at sp and settles the pressure; the kernel's closed loop equals the Python
    loop (the same algorithm) to rounding.
    """
    N = 200
    t = np.arange(N + 1) * T_A
    ctl = SwitchedController(K_px=200.0, K_pp=0.004, sp=3000.0, u_min=-20.0, u_max=20.0)
    w_x, w_p = np.minimum(0.1 * t, 0.08), np.full(N + 1, 4000.0)
    trials = []
    for compiled in (False, True):
        with plant(event_fmu, "endstop", version, compiled=compiled) as p:
            trials.append(run_trial(p, ctl, t, w_x, w_p, np.zeros(N)))
    python, kernel = trials
    for tr in trials:
        assert tr.ok and tr.k_switch is not None
        assert tr.x.max() <= X_STOP + 1e-12 and tr.x[tr.k_switch:].min() == X_STOP  # held after the switch
        # P control of the lag F = u at the stop: p -> K_pp w_p / (area + K_pp) = 3200 Pa
        assert tr.p[-1] == pytest.approx(0.004 * 4000.0 / (AREA + 0.004), rel=1e-3)
    np.testing.assert_allclose(kernel.x, python.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kernel.p, python.p, rtol=1e-12, atol=1e-9)
    assert kernel.k_switch == python.k_switch


def fmpy_endstop(fmu, u_of_t, t_end):
    from fmpy import simulate_fmu

    t = np.arange(round(t_end / T_A) + 1) * T_A
    u = u_of_t(t[:-1])
    # a piecewise-constant input: fmpy treats repeated times as input events
    times = np.repeat(t, 2)[1:-1]
    signal = np.array(list(zip(times, np.repeat(u, 2))), dtype=[("time", float), ("u", float)])
    r = simulate_fmu(str(fmu), stop_time=t_end, output_interval=T_A, input=signal,
                     output=["x", "p", "stuck"], relative_tolerance=1e-10)
    return np.interp(t, r["time"], r["x"]), np.interp(t, r["time"], r["p"])


# Pushed into the stop, then pulled off it: fmpy's CVODE loop (rtol 1e-10) is the
# reference; 1e-6 m and 0.05 Pa allow for its tolerance and the differences in
# where the two locate the release (measured 2e-8 m, 5e-3 Pa).
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_end_stop_releases_as_fmpy_simulates_it(event_fmu, version, integrator, compiled):
    u_of_t = lambda t: np.where(t < 0.6 - 1e-9, 2.0, -1.0)  # noqa: E731
    with plant(event_fmu, "endstop", version, integrator, compiled) as p:
        y = drive(p, u_of_t(np.arange(100) * T_A))
    x_ref, p_ref = fmpy_endstop(event_fmu("endstop", version), u_of_t, 1.0)
    assert x_ref.max() == pytest.approx(X_STOP) and x_ref[-1] < X_STOP - 1e-3  # held, then released
    np.testing.assert_allclose(y[:, 0], x_ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(y[:, 1], p_ref, rtol=0, atol=5e-2)


# ----------------------------------------------------------------------- staircase


# The time events (every 25 ms) are exact stop times of the integration, so count
# and its integral x are exact to rounding (1e-12 allowed).
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_staircase_fires_its_time_events_at_the_right_samples(event_fmu, version, integrator, compiled):
    with plant(event_fmu, "staircase", version, integrator, compiled) as p:
        y = drive(p, np.zeros(100))
        assert p.has_events                                      # time events alone switch events on
    t = np.arange(101) * T_A
    count = np.floor(t / 0.025 + 1e-9)        # an event at a sample's end is seen at that sample
    x = np.array([sum(ti - j * 0.025 for j in range(1, int(c) + 1)) for ti, c in zip(t, count)])
    np.testing.assert_array_equal(y[:, 0], count)
    assert y[3, 0] == 1 and y[5, 0] == 2                          # 25 ms inside sample 2, 50 ms at sample 5
    np.testing.assert_allclose(y[:, 1], x, rtol=0, atol=1e-9 if integrator.method == "cvode" else 1e-12)


# ------------------------------------------------------------------ step events


def relay_on_grid(t_grid, rate=1.0, hi=0.101, lo=-0.101):
    """The relay oscillator switched at the ends of the steps t_grid (its own reference)."""
    x, s, out = 0.0, 0, [(0.0, 0)]
    for a, b in zip(t_grid[:-1], t_grid[1:]):
        x += (b - a) * (-rate if s else rate)
        if (s == 0 and x > hi) or (s == 1 and x < lo):
            s = 1 - s
        out.append((x, s))
    return np.array(out)


# completedIntegratorStep is called after every RK4 substep (2.5 ms) and after every
# return of CVODE (at the sample ends), so the switches fall on those grids; the
# motion between them is linear, so exact to rounding.
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_step_events_fire_after_completed_integrator_steps(event_fmu, version, integrator, compiled):
    with plant(event_fmu, "hysteresis", version, integrator, compiled) as p:
        y = drive(p, np.zeros(100))
        assert p.has_events and p._calls.state.n_events >= 2
    h = T_A / 4 if integrator.method == "rk4" else T_A
    grid = np.arange(round(1.0 / h) + 1) * h
    ref = relay_on_grid(grid)[:: round(T_A / h)]
    np.testing.assert_allclose(y[:, 0], ref[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(y[:, 1], ref[:, 1])
    assert y[:, 1].max() == 1 and y[-1, 1] in (0, 1)


# ----------------------------------------------------------------------------- NaN


@pytest.mark.parametrize("model, k_nan", [("decay", 50), ("ball", 30)])
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("integrator, compiled", PATHS)
def test_nan_derivatives_end_the_trial_naming_the_sample(event_fmu, model, k_nan, version, integrator, compiled):
    """decay is smooth (fast path), the ball has events; NaN after 0.5 s / 0.3 s: sample 50 / 30."""
    ctl = SwitchedController(K_px=0.0, K_pp=0.0, sp=1e30, u_min=-1e3, u_max=1e3)
    N = 80
    t = np.arange(N + 1) * T_A
    params = {} if model == "decay" else {"nan_after": 0.3}
    with plant(event_fmu, model, version, integrator, compiled) as p:
        trial = run_trial(p, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.zeros(N), params)
        assert trial.status == NOT_FINITE and trial.k_end == k_nan
        assert f"sample {k_nan}" in trial.message
        assert np.all(np.isfinite(trial.x[:k_nan + 1])) and np.all(np.isnan(trial.x[k_nan + 1:]))
        p.reset(params)
        with pytest.raises(NonFiniteError, match="not finite"):
            for _ in range(N):
                p.step(0.0)


# ------------------------------------------------------------- state, linearisation


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("compiled", [False, True])
def test_saved_state_includes_the_discrete_state(event_fmu, version, compiled):
    """Saved while stuck at the stop, restored after the release: the continuation is the same."""
    u = np.where(np.arange(100) < 50, 2.0, -1.0)
    with plant(event_fmu, "endstop", version, compiled=compiled) as p:
        p.reset()
        for uk in u[:40]:
            p.step(uk)
        saved = p.save()
        first = []
        for uk in u[40:]:
            p.step(uk)
            first.append(p.measure())
        p.restore(saved)
        second = []
        for uk in u[40:]:
            p.step(uk)
            second.append(p.measure())
    np.testing.assert_array_equal(first, second)


@pytest.mark.parametrize("model,events", [("ball", "event indicators"),
                                          # time events show only once the FMU is initialised: refused then
                                          ("staircase", "time events")])
def test_an_event_fmu_that_cannot_save_its_state_is_refused_for_linearisation(event_fmu, model, events):
    ctl = SwitchedController(K_px=10.0, K_pp=0.0, sp=1e30, u_min=-1e3, u_max=1e3)
    N = 80
    t = np.arange(N + 1) * T_A
    with plant(event_fmu, model, 2, can_get_set_state=False) as p:
        trial = run_trial(p, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.zeros(N))
        assert trial.ok                                           # trials run; only saving is refused
        for linearisation in (linearise, lifted_reference):   # refused up front, as ilc validate refuses
            with pytest.raises(LinearisationError, match=rf"has events \([^)]*{events}[^)]*\) but cannot get and "
                                                         r"set its state.*model: {fmu"):
                linearisation(p, ctl, trial)
        with pytest.raises(FmuError, match="canGetAndSetFMUState"):
            p.restore(p.save())


def closed_loop(p, model, N):
    """A closed-loop trial with a moving event: the ball bouncing, the end stop being hit."""
    t = np.arange(N + 1) * T_A
    if model == "ball":
        ctl = SwitchedController(K_px=1.0, K_pp=0.0, sp=1e30, u_min=-50.0, u_max=50.0)
        w_x, w_p = np.full(N + 1, 0.2), np.zeros(N + 1)
    else:  # into the stop under position control, then pressure control (as in the machine)
        ctl = SwitchedController(K_px=200.0, K_pp=0.004, sp=3000.0, u_min=-20.0, u_max=20.0)
        w_x, w_p = np.minimum(0.1 * t, 0.08), np.full(N + 1, 4000.0)
    trial = run_trial(p, ctl, t, w_x, w_p, np.zeros(N))
    assert trial.ok
    return ctl, trial


def ball_loop(p, N):
    return closed_loop(p, "ball", N)


# The ball bounces twice within the trial; the end stop is hit (and its stuck flag,
# a discrete state, set) at 0.5 s, and the loop switches to pressure control at
# 0.71 s.  Every perturbation moves the event inside its sample.  The fast
# Jacobians (event-aware sample maps from the nominal's discrete state at each
# sample) must compose to the lifted matrices that re-simulating each column gives
# (the reference carries the discrete state along).  Forward differences at
# rel_step 1e-6 on maps with curvature, in both: measured 3e-6 (ball) and 3e-8
# (end stop) of the largest entry, forward and central alike; 10x allowed.
@pytest.mark.parametrize("model, tol", [("ball", 3e-5), ("endstop", 3e-7)])
@pytest.mark.parametrize("version", VERSIONS)
# the Python path (3 s a case) is the slow tier's; the compiled one stays in make test-fast
@pytest.mark.parametrize("compiled", [pytest.param(False, marks=pytest.mark.slow), True])
def test_linearisation_across_a_moving_event_matches_the_column_reference(event_fmu, model, tol, version,
                                                                          compiled):
    N = 120
    with plant(event_fmu, model, version, compiled=compiled) as p:
        ctl, trial = closed_loop(p, model, N)
        assert p._calls.state.n_events >= 1                        # events inside the trial
        m = lifted_reference(p, ctl, trial)
        ref = {"x": m.M_x, "p": m.M_p}
        for central in (False, True):
            M = lifted_matrices(linearise(p, ctl, trial, method="fast", central=central))
            for y in ("x", "p"):
                scale = np.abs(ref[y]).max()
                np.testing.assert_allclose(M[y], ref[y], rtol=0, atol=tol * scale, err_msg=f"{y} {central}")
    if model == "ball":  # the bounce reverses the velocity: a smooth-map Jacobian would keep its sign
        assert np.any(ref["p"] < 0) and np.any(ref["p"] > 0)
    else:  # held at the stop: u_ff no longer moves x once stuck
        k_hit = int(np.argmax(trial.x >= X_STOP))
        assert np.all(ref["x"][k_hit + 1:, k_hit + 1:] == 0.0)


def test_smooth_fmus_keep_the_event_free_fast_path(event_fmu, msd_fmi3):
    with plant(event_fmu, "decay", 3, compiled=True) as p:
        p.reset()
        assert not p.has_events and p._kernel.struct.events == 0
    with ModelExchangePlant(msd_fmi3, {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}, T_A) as p:
        p.reset()
        assert not p.has_events


@pytest.mark.parametrize("compiled", [False, True])
def test_the_event_path_on_a_smooth_fmu_equals_the_fast_path(msd_fmi3, compiled):
    """The machinery alone changes nothing: the same RK4 arithmetic, bit for bit."""
    u = np.sin(3 * np.arange(200) * T_A) + 0.5
    roles = {"u": VarSpec("F"), "x": VarSpec("x"), "p": VarSpec("v")}
    with ModelExchangePlant(msd_fmi3, roles, T_A, compiled=None if compiled else False) as p:
        fast = drive(p, u)
        p.reset()
        p.has_events = True
        if compiled:
            p._kernel.struct.events = 1
        out = [p.measure()]
        for uk in u:
            p.step(uk)
            out.append(p.measure())
    np.testing.assert_array_equal(np.array(out), fast)


@pytest.mark.parametrize("compiled", [False, True])
def test_step_events_without_fmu_state_are_watched_during_linearisation(event_fmu, compiled):
    """An FMU that must be asked after every step but cannot save its state (common in FMI 2.0):
    linearised while no step event fires, refused once one does."""
    ctl = SwitchedController(K_px=1.0, K_pp=0.0, sp=1e30, u_min=-1e3, u_max=1e3)
    N = 60
    t = np.arange(N + 1) * T_A
    with plant(event_fmu, "hysteresis", 2, compiled=compiled, can_get_set_state=False) as p:
        quiet = {"hi": 10.0, "lo": -10.0}                      # never switches within the trial
        trial = run_trial(p, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.zeros(N), quiet)
        assert trial.ok and p.has_events and p._calls.state.n_events == 0
        model = linearise(p, ctl, trial, parameters=quiet)
        # x' = rate, independent of u and unaffected by the feedback: A = 1, B = 0
        np.testing.assert_allclose(model.A[:, 0, 0], 1.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.B, 0.0, rtol=0, atol=1e-9)
        trial = run_trial(p, ctl, t, np.zeros(N + 1), np.zeros(N + 1), np.zeros(N))  # switches at 0.1025 s
        assert trial.ok and p._calls.state.n_events >= 1
        with pytest.raises(FmuError, match="a step event .* fired while re-simulating"):
            linearise(p, ctl, trial)


def test_an_event_fmu_in_a_worker_process_gives_the_same_trial_and_linearisation(event_fmu):
    """The FMU snapshots stay in the worker; trials and linearisations are whole calls there."""
    from ilc.plant.isolated import IsolatedPlant

    N = 120
    fmu = event_fmu("ball", 3)
    with plant(event_fmu, "ball", 3, compiled=True) as here, \
            IsolatedPlant(fmu, ROLES["ball"], T_A) as there:
        ctl, a = ball_loop(here, N)
        _, b = ball_loop(there, N)
        np.testing.assert_array_equal(a.x, b.x)
        assert there.has_events
        Ma = lifted_matrices(linearise(here, ctl, a))
        Mb = lifted_matrices(linearise(there, ctl, b))
    np.testing.assert_array_equal(Ma["x"], Mb["x"])


def test_a_campaign_learns_on_an_fmu_with_an_end_stop(event_fmu, tmp_path):
    """ilc run on the end stop (FMI 3.0, state events): the ram never passes the stop and J_ex falls."""
    from ilc.api import run
    from ilc.runs.store import RunStore

    campaign = tmp_path / "endstop.yaml"
    campaign.write_text(f"""
name: endstop
mould: {{name: none, parameters: {{}}}}
plant:
  fmu: {event_fmu("endstop", 3)}
  roles: {{u: {{name: u, unit: 1/s}}, x: {{name: x, unit: m}}, p: {{name: p, unit: Pa}}}}  # it declares none
  record: [{{name: F_contact, unit: N}}]
trajectories:
  T_a: 10 ms
  duration: 1.2 s
  x: {{start: 0 mm, segments: [{{ramp: 100 mm/s, until: 0.8 s}}, {{hold: true, until: 1.2 s}}]}}
  p: {{start: 0.04 bar, steps: []}}
switch: {{sp: 0.03 bar, cost: auto}}
controller: {{K_px: 12 1/min/mm, K_pp: 24000 1/min/bar, u_min: -1200 1/min, u_max: 1200 1/min}}
ilc: {{cycles: 4}}
""")
    res = run(campaign, out=tmp_path / "run")
    assert not res.stopped
    store = RunStore.open(tmp_path / "run")
    df = store.summary()
    assert list(df.status) == ["ok"] * 4 and np.all(np.diff(df.J_ex) < 0)   # learning, across the events
    for j in range(1, 5):
        trial = store.load_cycle(j)
        assert np.nanmax(trial.x) <= X_STOP + 1e-12 and trial.k_switch is not None
        assert np.nanmax(trial.extras["F_contact"]) > 0                     # it did hit the stop
