"""Tests of ilc.export: Modelica → FMI 3.0 model-exchange FMU.

Every FMU is built once per module (gcc takes about a second each) and
checked against analytic answers or central differences, with the
tolerance and its reason stated next to each assert.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
import scipy.signal
from fmpy.fmi3 import FMU3Model
from fmpy.validation import validate_fmu

from ilc.errors import ModelicaError
from ilc.export import build_fmu, fmu_source_hash, source_hash

MODELS = Path(__file__).parent / "models"
BAD = MODELS / "bad"


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmus")


@pytest.fixture(scope="module")
def lag_fmu(fmu_dir):
    return build_fmu(MODELS / "FirstOrderLag.mo", "FirstOrderLag", fmu_dir / "lag.fmu")


@pytest.fixture(scope="module")
def msd_fmu(fmu_dir):
    return build_fmu(MODELS / "MassSpringDamper.mo", "MassSpringDamper", fmu_dir / "msd.fmu")


@pytest.fixture(scope="module")
def rc_fmu(fmu_dir):
    return build_fmu(MODELS / "Circuit", "Circuit.RCCharge", fmu_dir / "rc.fmu")


@pytest.fixture(scope="module")
def nonlinear_fmu(fmu_dir):
    return build_fmu(MODELS / "Nonlinear.mo", "Nonlinear", fmu_dir / "nonlinear.fmu")


def _variables(fmu):
    return {v.name: v for v in fmpy.read_model_description(fmu).modelVariables}


# --- the FMUs against analytic answers ------------------------------------


@pytest.mark.parametrize("solver", ["CVode", "Euler"])
def test_first_order_lag_matches_analytic_step_response(lag_fmu, solver):
    # T y' + y = K u with u = 1 held: y(t) = K + (y0 - K) exp(-t/T).
    K, T, y0, u = 2.0, 0.5, 0.25, 1.0
    # fmpy's Euler steps once per output interval, so both are h = 1e-3.
    res = fmpy.simulate_fmu(lag_fmu, stop_time=2.0, solver=solver, step_size=1e-3,
                            output_interval=1e-3, relative_tolerance=1e-8, start_values={"u": u})
    exact = K * u + (y0 - K * u) * np.exp(-res["time"] / T)
    # CVode at rtol 1e-8 on a signal of size 2 accumulates a global error of
    # a few 1e-8; forward Euler with h = 1e-3 has global error
    # ≈ h/(2T^2)*|y0-Ku|*t*e^(-t/T) ≤ h/(2T)*|y0-Ku|/e ≈ 6.4e-4.
    tol = 1e-6 if solver == "CVode" else 1e-3
    np.testing.assert_allclose(res["y"], exact, atol=tol)


def test_mass_spring_damper_matches_lsim(msd_fmu):
    m, k, d, F = 2.0, 8.0, 1.6, 3.0
    res = fmpy.simulate_fmu(msd_fmu, stop_time=5.0, solver="CVode", output_interval=1e-2,
                            relative_tolerance=1e-8, start_values={"F": F})
    sys = scipy.signal.StateSpace([[0, 1], [-k / m, -d / m]], [[0], [1 / m]], [[1, 0]], [[0]])
    _, y, _ = scipy.signal.lsim(sys, np.full(res["time"].shape, F), res["time"])
    # lsim is exact for a held input (matrix exponential); CVode at rtol 1e-8
    # stays within ~1e-7 of a response of amplitude F/k = 0.375 m.
    np.testing.assert_allclose(res["x"], y, atol=1e-6)


def test_package_with_subpackages_connectors_function_matches_hand_computation(rc_fmu):
    # Source V0 = 2 V (if-expression keeps it), R = 2*R0 = 1 Ohm, C = 0.25 F:
    # vC(t) = V0 (1 - exp(-t/(R C))); tau from the user function = R*C = 0.25 s.
    res = fmpy.simulate_fmu(rc_fmu, stop_time=1.0, solver="CVode", output_interval=1e-2,
                            relative_tolerance=1e-8)
    np.testing.assert_allclose(res["vC"], 2.0 * (1 - np.exp(-res["time"] / 0.25)), atol=1e-6)
    np.testing.assert_allclose(res["tau"], 0.25, rtol=1e-12)  # pure arithmetic
    names = _variables(rc_fmu)
    # flattened Modelica names; the dependent parameters resistor.R and
    # source.V are substituted, only independent ones remain
    assert {"V0", "R0", "capacitor.C", "capacitor.v", "vC", "tau"} <= set(names)
    assert "resistor.R" not in names and "source.V" not in names
    assert names["V0"].causality == "parameter" and names["V0"].variability == "tunable"
    assert names["capacitor.v"].initial == "exact"


def test_parameters_are_tunable_including_inside_parameter_expressions(rc_fmu):
    # R0 only enters via resistor.R = 2*R0, V0 via source.V = V0: both must act.
    res = fmpy.simulate_fmu(rc_fmu, stop_time=1.0, solver="CVode", output_interval=1e-2,
                            relative_tolerance=1e-8,
                            start_values={"R0": 1.0, "V0": 3.0, "capacitor.C": 0.5})
    tau = 2 * 1.0 * 0.5
    np.testing.assert_allclose(res["vC"], 3.0 * (1 - np.exp(-res["time"] / tau)), atol=1e-6)
    np.testing.assert_allclose(res["tau"], tau, rtol=1e-12)


def test_low_level_fmi3_api(lag_fmu):
    md = fmpy.read_model_description(lag_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = fmpy.extract(lag_fmu)
    try:
        fmu = FMU3Model(guid=md.guid, unzipDirectory=unzipped,
                        modelIdentifier=md.modelExchange.modelIdentifier, instanceName="t")
        fmu.instantiate()
        fmu.enterInitializationMode()
        fmu.setFloat64([vr["K"], vr["u"]], [4.0, 0.5])
        fmu.exitInitializationMode()
        fmu.enterContinuousTimeMode()
        x, dx = np.zeros(1), np.zeros(1)
        fmu.getContinuousStates(x.ctypes.data_as(fmpy.fmi3.POINTER(fmpy.fmi3.c_double)), 1)
        assert x[0] == 0.25  # the start value, initial="exact"
        x[0] = 1.0
        fmu.setContinuousStates(x.ctypes.data_as(fmpy.fmi3.POINTER(fmpy.fmi3.c_double)), 1)
        fmu.getContinuousStateDerivatives(dx.ctypes.data_as(fmpy.fmi3.POINTER(fmpy.fmi3.c_double)), 1)
        assert dx[0] == pytest.approx((4.0 * 0.5 - 1.0) / 0.5, rel=1e-15)
        assert fmu.getFloat64([vr["y"]]) == [1.0]
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)


def test_directional_derivatives_match_central_differences(nonlinear_fmu):
    md = fmpy.read_model_description(nonlinear_fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = fmpy.extract(nonlinear_fmu)
    states, unknowns = ["x1", "x2"], ["der(x1)", "der(x2)", "y"]
    try:
        fmu = FMU3Model(guid=md.guid, unzipDirectory=unzipped,
                        modelIdentifier=md.modelExchange.modelIdentifier, instanceName="t")
        fmu.instantiate()
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.enterContinuousTimeMode()
        point = {"x1": 0.4, "x2": -0.3, "u": 0.8}
        fmu.setFloat64([vr[n] for n in point], list(point.values()))

        def f(**kw):
            fmu.setFloat64([vr[n] for n in kw], list(kw.values()))
            return np.array(fmu.getFloat64([vr[n] for n in unknowns]))

        for known in states + ["u", "a"]:
            base = dict(point, a=1.5)
            ad = np.array(fmu.getDirectionalDerivative([vr[n] for n in unknowns], [vr[known]], [1.0]))
            h = 1e-5 * max(1.0, abs(base[known]))
            fd = (f(**{known: base[known] + h}) - f(**{known: base[known] - h})) / (2 * h)
            f(**{known: base[known]})
            # central differences: truncation O(h^2) ~ 1e-10, rounding
            # ~ eps/h ~ 1e-11, so 1e-6 relative leaves a wide margin.
            np.testing.assert_allclose(ad, fd, rtol=1e-6, atol=1e-9, err_msg=f"d/d{known}")
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)


def test_fmpy_validation_passes(lag_fmu, msd_fmu, rc_fmu, nonlinear_fmu):
    for fmu in (lag_fmu, msd_fmu, rc_fmu, nonlinear_fmu):
        assert validate_fmu(str(fmu)) == [], fmu


def test_start_on_scaled_copy_of_state_is_carried_over(fmu_dir):
    # pos_mm(start=5, fixed) with pos_mm = 1000*pos, pos the state: pos(0) = 5e-3.
    fmu = build_fmu(MODELS / "AliasStart.mo", "AliasStart", fmu_dir / "alias.fmu")
    assert float(_variables(fmu)["pos"].start) == pytest.approx(5e-3, rel=1e-15)


# --- rebuild detection and atomic output ----------------------------------


@pytest.mark.slow      # two FMU builds
def test_rebuild_only_when_sources_change(tmp_path):
    pkg = tmp_path / "Circuit"
    shutil.copytree(MODELS / "Circuit", pkg)
    out = tmp_path / "out" / "rc.fmu"
    build_fmu(pkg, "Circuit.RCCharge", out)
    assert fmu_source_hash(out) == source_hash(pkg, "Circuit.RCCharge")
    first = out.stat().st_mtime_ns
    os.utime(out, ns=(first - 10**9, first - 10**9))  # make a rewrite visible
    stamp = out.stat().st_mtime_ns
    build_fmu(pkg, "Circuit.RCCharge", out)
    assert out.stat().st_mtime_ns == stamp  # untouched

    resistor = pkg / "Components" / "Resistor.mo"
    resistor.write_text(resistor.read_text().replace("R = 1.0", "R = 1.5"))
    assert source_hash(pkg, "Circuit.RCCharge") != fmu_source_hash(out)
    build_fmu(pkg, "Circuit.RCCharge", out)
    assert out.stat().st_mtime_ns != stamp
    assert fmu_source_hash(out) == source_hash(pkg, "Circuit.RCCharge")
    with zipfile.ZipFile(out) as z:
        assert "resources/ilc_source_hash.txt" in z.namelist()
    assert list(out.parent.iterdir()) == [out]  # no temp files left behind

    stamp = out.stat().st_mtime_ns
    build_fmu(pkg, "Circuit.RCCharge", out, force=True)
    assert out.stat().st_mtime_ns != stamp


# --- every failure is a ModelicaError naming the culprit ------------------


@pytest.mark.parametrize("model, match", [
    ("SyntaxError", r"SyntaxError\.mo:5:\d+: Modelica syntax error"),
    ("Unbalanced", r"(?s)1 equations for 2 unknowns.*not determined.*zFree"),
    ("HighIndex", r"structurally singular(?s:.*)\(x1-x2\)"),
    ("NonAffine", r"not affine in its unknowns \['zCubic'\]"),
    ("WhenClause", r"WhenClause\.mo:6: when-clause is not supported"),
    ("PreOperator", r"PreOperator\.mo:6: pre\(\) is not supported"),
    ("MslReference", r"MslReference\.mo:2: a Modelica Standard Library reference"),
    ("RecordConstructor", r"RecordConstructor\.mo:5: record 'P' is bound by the record constructor"),
    ("ShortConnector", r"ShortConnector\.mo:15: connect\(\) of 'g1\.y', whose type is a short-class"),
    ("LostStart", r"variable 's' has start=2.0 with fixed=true, but it did not become a state"),
    ("DerivedCausality", r"DerivedCausality\.mo:3: input 'u' is declared with the derived type Speed"),
    ("SameNameModifier", r"SameNameModifier\.mo:9: modifier drive\(T = T\) binds drive\.T to itself"),
])
def test_errors_name_file_construct_or_variable(tmp_path, model, match):
    with pytest.raises(ModelicaError, match=match):
        build_fmu(BAD / f"{model}.mo", model, tmp_path / f"{model}.fmu")
    assert not (tmp_path / f"{model}.fmu").exists()


def test_unknown_model_name_is_a_modelica_error(tmp_path):
    with pytest.raises(ModelicaError, match="Circuit.NoSuchModel"):
        build_fmu(MODELS / "Circuit", "Circuit.NoSuchModel", tmp_path / "x.fmu")


# --- units (issue 8, item 3): the FMU declares what the Modelica types say ----------------------

@pytest.fixture(scope="module")
def units_fmu(fmu_dir):
    return build_fmu(MODELS / "UnitsTank.mo", "UnitsTank", fmu_dir / "units.fmu")


def test_units_of_the_modelica_types_reach_the_model_description(units_fmu):
    md = fmpy.read_model_description(units_fmu)
    v = {x.name: x for x in md.modelVariables}
    assert (v["p"].unit, v["p"].displayUnit) == ("Pa", "bar")
    assert (v["n"].unit, v["n"].displayUnit) == ("1/s", "1/min")
    assert (v["G"].unit, v["V"].unit, v["open"].unit, v["time"].unit) == ("m5/(N.s)", "m3", "1", "s")
    assert v["plain"].unit is None and v["G"].displayUnit is None
    units = {u.name: u for u in md.unitDefinitions}
    assert set(units) == {"Pa", "m5/(N.s)", "1/s", "m3", "1", "s"}

    def exponents(name):
        b = units[name].baseUnit
        return {k: getattr(b, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad") if getattr(b, k)}

    # by hand: Pa = kg m^-1 s^-2; m^5/(N s) = m^5 / (kg m s^-2 s) = kg^-1 m^4 s
    assert exponents("Pa") == {"kg": 1, "m": -1, "s": -2}
    assert exponents("m5/(N.s)") == {"kg": -1, "m": 4, "s": 1}
    assert exponents("1/s") == {"s": -1} and exponents("1") == {} and exponents("m3") == {"m": 3}
    assert all(u.baseUnit.factor == 1 and u.baseUnit.offset == 0 for u in units.values())   # all SI
    display = {d.name: d for u in units.values() for d in u.displayUnits}
    # 1 Pa = 1e-5 bar, 1 1/s = 60 1/min, 1 m3 = 1e6 cm3 (value_display = factor * value_unit)
    assert display["bar"].factor == pytest.approx(1e-5, rel=1e-15)
    assert display["1/min"].factor == pytest.approx(60.0, rel=1e-15)
    assert display["cm3"].factor == pytest.approx(1e6, rel=1e-15)
    assert validate_fmu(str(units_fmu)) == []


def test_the_project_fmu_declares_its_units(injection_fmu):
    v = {x.name: x for x in fmpy.read_model_description(injection_fmu).modelVariables}
    assert (v["mould.K_melt"].unit, v["mould.K_melt"].displayUnit) == ("Pa", "bar")
    assert (v["x"].unit, v["x"].displayUnit) == ("m", "mm")
    assert (v["u"].unit, v["u"].displayUnit) == ("1/s", "1/min")
    assert v["mould.open"].unit == "1"


def test_a_unit_the_exporter_cannot_read_is_named(tmp_path):
    bad = tmp_path / "BadUnit.mo"
    bad.write_text('model BadUnit\n  parameter Real k(unit="furlong.fortnight-") = 1;\n'
                   '  output Real x(start = 0, fixed = true);\nequation\n  der(x) = -k*x;\nend BadUnit;\n')
    with pytest.raises(ModelicaError, match="unit 'furlong.fortnight-' is not a Modelica unit string"):
        build_fmu(bad, "BadUnit", tmp_path / "bad.fmu")
