"""Units from the FMU's unit definitions (ilc.fmu_units), checked against pint.

pint is the independent reference: each FMU unit is also written as a pint
unit name (in revolutions where the FMU counts radians) and must convert the
same, to 1e-12 relative (the factors are products of a few doubles).
"""

import math

import pint
import pytest
from fmpy import read_model_description

from ilc.errors import FmuError
from ilc.plant.description import conversion, from_pint, resolve, ROLE_DIMENSIONS, si_by_rule
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

UREG = pint.UnitRegistry()

#: vendor variable -> the same unit in pint's words, our SI in pint's words (revolutions for angles)
PINT_NAMES = {
    "nCmd": ("revolution/minute", "revolution/second"),
    "sRam": ("millimeter", "meter"),
    "pHyd": ("bar", "pascal"),
    "VFill": ("cm**3", "m**3"),
    "Pump.Gp": ("liter/minute/bar", "m**3/s/Pa"),
    "Ram.d": ("N*s/mm", "kg/s"),
    "Drive.T0": ("ms", "s"),
}


@pytest.fixture(scope="module")
def vendor_md(vendor_fmus):  # noqa: F811
    md = read_model_description(str(vendor_fmus.injection()))
    return md, {v.name: v for v in md.modelVariables}


@pytest.mark.parametrize("name", sorted(PINT_NAMES))
def test_factor_agrees_with_pint(vendor_md, name):
    md, v = vendor_md
    unit, si = PINT_NAMES[name]
    expected = UREG.Quantity(1.0, unit).to(si).magnitude
    assert conversion(md, v[name]).factor == pytest.approx(expected, rel=1e-12)


def test_rev_per_min_on_rad_per_s_is_one_sixtieth(vendor_md):
    # the case: rev/min declared as rad/s with factor 2 pi/60 is 1/60 rev/s, not 0.10472
    md, v = vendor_md
    c = conversion(md, v["nCmd"])
    assert c.factor == pytest.approx(1 / 60, rel=1e-15)
    assert c.matches(ROLE_DIMENSIONS["u"])
    assert c.to_si(2496.0) == pytest.approx(41.6, rel=1e-15)


def test_offset_agrees_with_pint(vendor_md):
    md, v = vendor_md
    c = conversion(md, v["TMelt"])
    assert c.to_si(230.0) == pytest.approx(UREG.Quantity(230.0, "degC").to("K").magnitude, rel=1e-15)
    assert c.from_si(c.to_si(230.0)) == pytest.approx(230.0, rel=1e-15)


@pytest.mark.parametrize("unit, factor", [("1/min", 1 / 60), ("rpm", 1 / 60), ("rad/s", 1 / (2 * math.pi)),
                                          ("bar", 1e5), ("mm", 1e-3)])
def test_campaign_units_count_revolutions(unit, factor):
    assert from_pint(unit, unit).factor == pytest.approx(factor, rel=1e-15)


def test_no_unit_anywhere_is_an_error_naming_the_key(vendor_md):
    md, v = vendor_md
    with pytest.raises(FmuError, match=r"plant.parameters.Nozzle.Open: 'Nozzle.Open' declares no unit and none is given for it; give it:.*unit:"):
        resolve(md, v["Nozzle.Open"], "plant.parameters.Nozzle.Open", expected={"m": 1})


def test_wrong_dimension_is_an_error(vendor_md):
    md, v = vendor_md
    with pytest.raises(FmuError, match=r"plant.roles.x: 'pHyd' has the unit 'bar' \(kg m\^-1 s\^-2\), expected a unit of m"):
        resolve(md, v["pHyd"], "plant.roles.x", expected=ROLE_DIMENSIONS["x"])


def test_campaign_unit_wins(vendor_md):
    md, v = vendor_md
    assert resolve(md, v["sRam"], "plant.roles.x", "cm", ROLE_DIMENSIONS["x"]).factor == pytest.approx(1e-2)


def test_our_exporter_is_si_by_rule(injection_fmu):
    md = read_model_description(str(injection_fmu))
    assert si_by_rule(md)
    x = next(v for v in md.modelVariables if v.name == "x")
    assert resolve(md, x, "plant.roles.x", expected=ROLE_DIMENSIONS["x"]).factor == 1.0


@pytest.mark.parametrize("unit, pint_unit", [("m3", "m**3"), ("cm3", "cm**3"), ("kg.m2", "kg*m**2"),
                                             ("m/s2", "m/s**2"), ("N.m", "N*m"), ("1/(V.s)", "1/(V*s)")])
def test_modelica_unit_names_without_a_base_unit(unit, pint_unit):
    # FMUs may declare a unit by its Modelica name only; read with Modelica's syntax, checked against pint
    expected = UREG.Quantity(1.0, pint_unit).to_base_units().magnitude
    assert from_pint(unit, unit).factor == pytest.approx(expected, rel=1e-12)


def test_rev_without_a_base_unit_counts_revolutions():
    assert from_pint("rev/min", "rev/min").factor == pytest.approx(1 / 60, rel=1e-15)
