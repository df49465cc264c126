"""The plant model ``InjectionMoulding.InjectionUnit`` (modelica/), through its FMU.

Checks, each against something independent of the FMU:

* the FMU against rumoca simulating ``Tests.OpenLoopBench`` (a second
  compiler reading the same source);
* physics computed here from the paper's Table 1 (eqs. 15-17): steady ram
  speed in free motion, pressure build-up against a blocked ram, the pump
  leakage equilibrium, and the direction of the mould parameters' effects;
* the mould parameter sets in campaigns/moulds/*.yaml against the Modelica
  modifiers in ``Moulds.*``;
* the operating point of the paper's section 5 under the P controllers
  (55 mm/s ramp, switch at 77 bar, pressure control at 96 bar).

The FMU is driven sample by sample through fmpy's FMI 3 wrapper with RK4
substeps (:class:`_Stepper`), or with fmpy's CVode where stated.
"""

from __future__ import annotations

import ctypes
import re
from pathlib import Path

import numpy as np
import pint
import pytest
import yaml
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi3 import FMU3Model

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIR = ROOT / "modelica" / "InjectionMoulding"
MOULDS_YAML = ROOT / "campaigns" / "moulds"

BAR, MM, RPM = 1e5, 1e-3, 1.0 / 60.0

# Table 1 of the paper in SI, typed in here again so that a wrong value or
# unit in the Modelica source shows up as a disagreement.
A_A = 7461.1e-6      # m2
G_P = 9.3e-12        # m5/(N s)
K_PRIME = 6e3 * BAR  # Pa
V_G = 50.6e-6        # m3 per revolution
K_SY = 4.16          # 1/(V s)
V_DEAD = 0.5e-3      # m3, chosen dimension (modelica/README.md)

# Section 5: sample time, P controllers, ramp, switching point.
T_A = 1e-3
K_PX = 90 * RPM / MM   # (rev/s) per m
K_PP = 10 * RPM / BAR  # (rev/s) per Pa
V_RAMP = 55 * MM       # m/s
SP = 77 * BAR


def bench_speed(t):
    """u(t) of ``Tests.OpenLoopBench`` (same parameters as its defaults)."""
    u_1, t_1, u_2, t_2, w_2 = 8.0, 0.1, 2.0, 1.7, 0.05
    return u_1 * (1 - np.exp(-(t / t_1) ** 2)) - (u_1 - u_2) * (1 + np.tanh((t - t_2) / w_2)) / 2


class _Stepper:
    """Drives the ME FMU with classical RK4 through fmpy's thin FMI 3 wrapper.

    ``u`` is either a number (held over the step, as a sampled controller
    does) or a function of time evaluated at every RK4 stage.
    """

    def __init__(self, fmu_path: Path, parameters: dict[str, float] | None = None):
        md = read_model_description(str(fmu_path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.start = {v.name: v.start for v in md.modelVariables}
        self.nx = len(md.derivatives)
        self._fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(str(fmu_path)),
                              modelIdentifier=md.modelExchange.modelIdentifier, instanceName="plant")
        self._fmu.instantiate()
        self._fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            self._fmu.setFloat64([self.vr[name]], [float(value)])
        self._fmu.exitInitializationMode()
        self._fmu.enterContinuousTimeMode()
        self._x = (ctypes.c_double * self.nx)()
        self._dx = (ctypes.c_double * self.nx)()
        self._fmu.fmi3GetContinuousStates(self._fmu.component, self._x, self.nx)
        self.x0 = np.array(self._x[:])

    def rhs(self, t: float, x: np.ndarray, u: float) -> np.ndarray:
        self._fmu.setTime(t)
        self._x[:] = x
        self._fmu.fmi3SetContinuousStates(self._fmu.component, self._x, self.nx)
        self._fmu.setFloat64([self.vr["u"]], [float(u)])
        self._fmu.fmi3GetContinuousStateDerivatives(self._fmu.component, self._dx, self.nx)
        return np.array(self._dx[:])

    def outputs(self, t: float, x: np.ndarray, u: float, names: list[str]) -> list[float]:
        self.rhs(t, x, u)
        return self._fmu.getFloat64([self.vr[n] for n in names])

    def step(self, t: float, x: np.ndarray, u, dt: float, substeps: int) -> np.ndarray:
        ufun = u if callable(u) else (lambda _t: u)
        h = dt / substeps
        for i in range(substeps):
            s = t + i * h
            k1 = self.rhs(s, x, ufun(s))
            k2 = self.rhs(s + h / 2, x + h / 2 * k1, ufun(s + h / 2))
            k3 = self.rhs(s + h / 2, x + h / 2 * k2, ufun(s + h / 2))
            k4 = self.rhs(s + h, x + h * k3, ufun(s + h))
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def jacobian_eigenvalues(self, t: float, x: np.ndarray, u: float) -> np.ndarray:
        """Eigenvalues of df/dx by central differences, scaled per state."""
        scale = np.maximum(np.abs(x), 1e-3) * 1e-6
        jac = np.empty((self.nx, self.nx))
        for i in range(self.nx):
            d = np.zeros(self.nx)
            d[i] = scale[i]
            jac[:, i] = (self.rhs(t, x + d, u) - self.rhs(t, x - d, u)) / (2 * scale[i])
        return np.linalg.eigvals(jac)

    def terminate(self):
        self._fmu.terminate()
        self._fmu.freeInstance()


@pytest.fixture
def stepper_factory(injection_fmu):
    made = []

    def make(parameters=None):
        s = _Stepper(injection_fmu, parameters)
        made.append(s)
        return s

    yield make
    for s in made:
        s.terminate()


def _cvode(fmu, u, stop_time, parameters=None, outputs=("x", "p", "p_melt", "V_fill", "n")):
    """fmpy/CVode with a constant speed command (the FMU starts at rest)."""
    start = {"u": u, **(parameters or {})}
    return simulate_fmu(str(fmu), stop_time=stop_time, output_interval=1e-3, start_values=start,
                        relative_tolerance=1e-8, output=list(outputs))


# --------------------------------------------------------------------------
# FMU against rumoca


@pytest.fixture(scope="module")
def rumoca_bench():
    rumoca = pytest.importorskip("rumoca")
    model = rumoca.Session(roots=[str(PACKAGE_DIR.parent)]).load(
        str(PACKAGE_DIR / "Tests" / "OpenLoopBench.mo"), model="InjectionMoulding.Tests.OpenLoopBench")
    res = model.simulate(t=2.5, dt=1e-3, config=rumoca.SimConfig(rtol=1e-8, atol=1e-10))
    data = res.to_numpy()
    return np.asarray(res.time), {n: data[i] for i, n in enumerate(res.names)}


def test_fmu_matches_rumoca_bench_rk4(stepper_factory, rumoca_bench):
    """Same u(t), exact at every RK4 stage: the two readings of the source must agree closely.

    Tolerance: RK4 at 0.25 ms (|lambda|*h < 0.2 on this trajectory) and
    rumoca at rtol 1e-8 each contribute well under 0.1 um and 1e-3 bar
    (measured 0.7 nm and 4e-6 bar with 50 us steps); 1 um and 0.01 bar leave
    room for that while still catching any difference in the equations
    (a 1 % change of one parameter moves x by tens of um).
    """
    t_r, r = rumoca_bench
    s = stepper_factory()
    x, names, out = s.x0, ["x", "p", "p_melt", "V_fill"], []
    for k in range(2500):
        out.append(s.outputs(k * T_A, x, bench_speed(k * T_A), names))
        x = s.step(k * T_A, x, bench_speed, T_A, 4)
    out.append(s.outputs(2.5, x, bench_speed(2.5), names))
    out = np.array(out)
    t = np.arange(2501) * T_A
    assert np.allclose(t_r, t)
    # The bench must actually go through filling and the pressure rise.
    assert out[:, 3].max() > 66e-6 and out[:, 1].max() > 100 * BAR
    np.testing.assert_allclose(out[:, 0], r["unit.x"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(out[:, 1], r["unit.p"], rtol=0, atol=0.01 * BAR)
    np.testing.assert_allclose(out[:, 2], r["unit.p_melt"], rtol=0, atol=0.05 * BAR)


def test_fmu_cvode_matches_rumoca_bench(injection_fmu, rumoca_bench):
    """fmpy's simulate_fmu (CVode) with u(t) as an input table.

    fmpy holds the input over each 1 ms output interval, so the table gives
    each interval its mid-point value u(t_k + T_a/2), which makes the hold
    error second order.  The remaining difference (measured 4.4 um, 0.04
    bar, 0.3 bar melt) sits at the instant the cavity fills and comes from
    CVode integrating across the per-interval input changes; tolerance 5x.
    """
    t_r, r = rumoca_bench
    t = np.arange(2501) * T_A
    table = np.array(list(zip(t, bench_speed(t + T_A / 2))), dtype=[("time", float), ("u", float)])
    res = simulate_fmu(str(injection_fmu), stop_time=2.5, output_interval=T_A, input=table,
                       relative_tolerance=1e-8, output=["x", "p", "p_melt"])
    np.testing.assert_allclose(res["time"], t_r, atol=1e-9)
    np.testing.assert_allclose(res["x"], r["unit.x"], rtol=0, atol=0.025 * MM)
    np.testing.assert_allclose(res["p"], r["unit.p"], rtol=0, atol=0.2 * BAR)
    np.testing.assert_allclose(res["p_melt"], r["unit.p_melt"], rtol=0, atol=1.5 * BAR)


# --------------------------------------------------------------------------
# Physics from Table 1


def test_start_is_at_rest(stepper_factory):
    """All states zero with u = 0 is an equilibrium: nothing moves at t = 0."""
    s = stepper_factory()
    assert np.all(s.x0 == 0)
    assert np.max(np.abs(s.rhs(0.0, s.x0, 0.0))) < 1e-12


def test_free_motion_steady_speed(injection_fmu):
    """No melt load (screw.A_screw = 0): v = (V_g*n - G_p*p)/A_A and n = u (eqs. 15-17).

    At 5 rev/s the inverter voltage is 1.2 V, where the smooth limit deviates
    from the identity by 5e-9; after 0.5 s (> 20 motor time constants and
    > 5 hydraulic ones) the states are steady to 1e-6.
    """
    u = 5.0
    res = _cvode(injection_fmu, u, 0.5, {"screw.A_screw": 0.0}, outputs=("x", "p", "n"))
    v = np.gradient(res["x"], res["time"])[-5]
    n, p = res["n"][-5], res["p"][-5]
    assert n == pytest.approx(u, rel=1e-6)
    assert v == pytest.approx((V_G * n - G_P * p) / A_A, rel=1e-5)
    # ...and the friction it works against is small and positive (p > 0).
    assert 0 < p < 5 * BAR
    assert v == pytest.approx(V_G * u / A_A, rel=0.01)  # 33.9 mm/s


def test_speed_limit(injection_fmu):
    """The inverter limits to +-10 V: n stays just below K_sy*10 V = 41.6 rev/s."""
    res = _cvode(injection_fmu, 100.0, 0.3, {"screw.A_screw": 0.0}, outputs=("n",))
    assert 0.99 * K_SY * 10 < res["n"][-1] < K_SY * 10


def test_blocked_ram_pressure_build_up(injection_fmu):
    """Frozen sprue with near-rigid melt: dp/dt = K'/V_A*(V_g*n - G_p*p), p -> V_g*n/G_p.

    mould.K_melt = 1e13 Pa makes the melt column 1000x stiffer than the oil
    (its compliance is 0.1 % of the oil's), so the ram stays within a few um;
    it also checks that screw.K_melt follows mould.K_melt in the FMU.
    Tolerance 0.5 % on the rate: the melt compliance plus the central
    difference of a 1 ms output grid.
    """
    u = 1.0
    res = _cvode(injection_fmu, u, 1.0, {"mould.open": 0.0, "mould.K_melt": 1e13})
    t, p, n, x = res["time"], res["p"], res["n"], res["x"]
    assert np.max(np.abs(x)) < 5e-6
    dpdt = np.gradient(p, t)
    for k in (30, 100, 200):
        expected = K_PRIME / (V_DEAD + A_A * x[k]) * (V_G * n[k] - G_P * p[k])
        assert dpdt[k] == pytest.approx(expected, rel=5e-3), f"t = {t[k]} s"
    # Leakage equilibrium (54.4 bar), reached after > 10 time constants V_A/(K' G_p).
    assert p[-1] == pytest.approx(V_G * u / G_P, rel=1e-4)


def _fill_time(res, v_cav):
    full = res["V_fill"] >= v_cav
    assert full.any(), "the cavity did not fill"
    return res["time"][np.argmax(full)]


def test_larger_cavity_fills_later(injection_fmu):
    """At constant ram speed the fill time grows in proportion to V_cav (plus the melt compression)."""
    times = [_fill_time(_cvode(injection_fmu, 8.0, 2.2, {"mould.V_cav": v}), v) for v in (50e-6, 66e-6, 80e-6)]
    assert times[0] < times[1] < times[2]
    # 8 rev/s puts about 52 cm3/s through the nozzle: 14 cm3 more takes about 0.27 s.
    assert times[2] - times[1] == pytest.approx(14e-6 / 52e-6, rel=0.1)


def test_lower_q_ref_raises_filling_pressure(injection_fmu):
    """Power-law nozzle: at the same flow, dp = dp_ref*(Q/Q_ref)^n_flow rises as Q_ref falls."""
    p = {q: _cvode(injection_fmu, 8.0, 0.8, {"mould.Q_ref": q})["p_melt"][-1] for q in (50e-6, 30e-6)}
    assert p[30e-6] > p[50e-6]
    # Same flow and same cavity pressure, so the melt pressures differ by the nozzle drops:
    # 150 bar*((Q/30)^0.35 - (Q/50)^0.35) at Q = 52 cm3/s is about 29 bar.
    q = 52e-6
    expected = 150 * BAR * ((q / 30e-6) ** 0.35 - (q / 50e-6) ** 0.35)
    assert p[30e-6] - p[50e-6] == pytest.approx(expected, rel=0.1)


# --------------------------------------------------------------------------
# Mould parameter sets


def _mould_modifiers(mo_file: Path) -> dict[str, float]:
    text = mo_file.read_text(encoding="utf-8")
    m = re.search(r"mould\s*\((.*?)\)\s*\)", text, re.DOTALL)
    assert m, f"{mo_file}: no mould(...) modifier"
    return {f"mould.{k}": float(v) for k, v in re.findall(r"(\w+)\s*=\s*([-+0-9.eE]+)", m.group(1))}


def _mould_defaults() -> dict[str, float]:
    text = (PACKAGE_DIR / "Components" / "Mould.mo").read_text(encoding="utf-8")
    return {f"mould.{k}": float(v)
            for k, v in re.findall(r"parameter\s+[\w.]+\s+(\w+)\s*=\s*([-+0-9.eE]+)", text)}


_UREG = pint.UnitRegistry()


def _yaml_si(path: Path) -> dict[str, float]:
    """The YAML parameter set converted to SI with pint (bare numbers are dimensionless)."""
    ureg = _UREG
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert data["name"] == path.stem and data["description"]
    out = {}
    for name, value in data["parameters"].items():
        if isinstance(value, str):
            out[name] = ureg.Quantity(value).to_base_units().magnitude
        else:
            out[name] = float(value)
    return out


@pytest.mark.parametrize("stem, model", [("technical_part", "TechnicalPart"), ("thin_wall", "ThinWall")])
def test_mould_yaml_equals_modelica(stem, model):
    from_yaml = _yaml_si(MOULDS_YAML / f"{stem}.yaml")
    from_mo = _mould_modifiers(PACKAGE_DIR / "Moulds" / f"{model}.mo")
    assert set(from_yaml) == set(from_mo) == set(_mould_defaults())
    for name in from_mo:
        assert from_yaml[name] == pytest.approx(from_mo[name], rel=1e-12), name


def test_technical_part_is_the_default_mould(injection_fmu):
    """Moulds.TechnicalPart restates the defaults of mould, and the FMU starts from them."""
    tech = _mould_modifiers(PACKAGE_DIR / "Moulds" / "TechnicalPart.mo")
    assert tech == _mould_defaults()
    start = {v.name: float(v.start) for v in read_model_description(str(injection_fmu)).modelVariables
             if v.name.startswith("mould.") and v.causality == "parameter"}
    assert start == pytest.approx(tech, rel=1e-12)


# --------------------------------------------------------------------------
# Closed loop at the operating point of section 5


def _closed_loop(stepper, t_end=4.0, steps=((0.0, 96 * BAR), (1.5, 60 * BAR)), substeps=4):
    """P control of x, switched at the first sample with p >= sp to P control of p.

    ``steps``: pressure reference staircase, times relative to the switch.
    Returns per sample k: t, x, p, V_fill, u, the switching sample and the
    largest |eigenvalue| of the Jacobian seen along the way.
    """
    n_samples = int(round(t_end / T_A))
    x = stepper.x0
    rec = np.zeros((n_samples + 1, 3))
    u_rec = np.zeros(n_samples)
    k_switch, lam = None, 0.0
    for k in range(n_samples + 1):
        t = k * T_A
        ram, p, v_fill = stepper.outputs(t, x, 0.0, ["x", "p", "V_fill"])
        rec[k] = ram, p, v_fill
        if k == n_samples:
            break
        if k_switch is None and p >= SP:
            k_switch = k
        if k_switch is None:
            u = K_PX * (V_RAMP * t - ram)
        else:
            w_p = [w for t0, w in steps if (k - k_switch) * T_A >= t0][-1]
            u = K_PP * (w_p - p)
        u_rec[k] = u
        if k % 25 == 0:
            lam = max(lam, np.max(np.abs(stepper.jacobian_eigenvalues(t, x, u))))
        x = stepper.step(t, x, u, T_A, substeps)
    t = np.arange(n_samples + 1) * T_A
    return t, rec[:, 0], rec[:, 1], rec[:, 2], u_rec, k_switch, lam


@pytest.fixture(scope="module")
def closed_loop_run(injection_fmu):
    s = _Stepper(injection_fmu)
    try:
        yield _closed_loop(s)
    finally:
        s.terminate()


def test_closed_loop_follows_ramp(closed_loop_run):
    """Steady ramp following under P control: n = K_px*e and V_g*n - G_p*p = A_A*v_ramp, so

    e = (A_A*v_ramp + G_p*p)/(V_g*K_px)   (about 5.4 mm + 0.5 mm leakage share).

    Checked on 0.4-1.1 s, after the start transient and before the cavity
    is full; 1 % covers the slow drift of p (1 bar/s on an offset of 0.5 mm).
    """
    t, x, p, _, _, _, _ = closed_loop_run
    sel = (t >= 0.4) & (t <= 1.1)
    lag = V_RAMP * t[sel] - x[sel]
    expected = (A_A * V_RAMP + G_P * p[sel]) / (V_G * K_PX)
    np.testing.assert_allclose(lag, expected, rtol=0.01)
    assert V_RAMP / (K_PX * V_G / A_A) == pytest.approx(5.4 * MM, rel=0.01)


def test_closed_loop_filling_and_switch(closed_loop_run):
    """Moderate pressure while filling, the steep rise after it, the switch between 1.2 and 1.7 s."""
    t, _, p, v_fill, _, k_switch, _ = closed_loop_run
    k_full = int(np.argmax(v_fill >= 66e-6))
    assert 1.3 <= t[k_full] <= 1.5
    filling = (t >= 0.3) & (t <= t[k_full] - 0.05)
    assert 20 * BAR <= p[filling].min() and p[filling].max() <= 50 * BAR
    assert k_switch is not None and 1.2 <= t[k_switch] <= 1.7
    # Steep: from the end of filling to sp within 0.1 s.
    assert t[k_switch] - t[k_full] < 0.1


def test_closed_loop_pressure_control_is_stable(closed_loop_run):
    """P control of p settles at the leakage-limited value, without sustained oscillation.

    Steady state of u = K_pp*(w - p) with V_g*n = G_p*p (ram at rest):
    p = w / (1 + G_p/(V_g*K_pp)), 86.4 bar for w = 96 bar, 54.0 bar for 60 bar.
    """
    t, _, p, _, _, k_switch, _ = closed_loop_run
    t_sw = t[k_switch]
    for w, t0, t1 in ((96 * BAR, t_sw + 1.0, t_sw + 1.5), (60 * BAR, t_sw + 2.0, 4.0)):
        seg = p[(t >= t0) & (t <= t1)]
        expected = w / (1 + G_P / (V_G * K_PP))
        assert seg.mean() == pytest.approx(expected, abs=0.5 * BAR)
        assert np.ptp(seg) < 0.5 * BAR
    assert p[t >= t_sw].max() < 96 * BAR  # no overshoot beyond the reference


def test_closed_loop_stiffness_within_rk4_bound(closed_loop_run):
    """The stiffest mode allows RK4 with 4 substeps per 1 ms sample (|lambda|*h < 2.7)."""
    lam = closed_loop_run[-1]
    assert lam * T_A / 4 < 1.0


def test_thin_wall_is_harder(stepper_factory):
    """The thin-walled mould fills sooner at a higher filling pressure and still switches after filling."""
    s = stepper_factory(_yaml_si(MOULDS_YAML / "thin_wall.yaml"))
    t, _, p, v_fill, _, k_switch, _ = _closed_loop(s, t_end=1.5, steps=((0.0, 96 * BAR),))
    k_full = int(np.argmax(v_fill >= 45e-6))
    assert 0.9 <= t[k_full] <= 1.2
    assert p[int(0.9 * k_full)] > 45 * BAR
    assert k_switch is not None and k_switch > k_full
