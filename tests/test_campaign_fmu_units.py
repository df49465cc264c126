"""Campaign checks against vendor FMUs: units, parameter maps, co-simulation (ilc.campaign.checks).

Each problem is exact text with file:line, as `ilc validate` prints it.
"""

import yaml

from ilc.campaign import load_campaign, validate_campaign
from ilc.paths import ROOT
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401
from tests.fmus.vendor.build import MOULD_MAP
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

PAPER = str(ROOT / "campaigns" / "paper.yaml")


def _campaign(tmp_path, body: dict, name="c"):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, "extends": PAPER, **body}, sort_keys=False))
    return path


def _vendor(vendor_fmus, kind="me", **extra):  # noqa: F811
    plant = {"fmu": str(vendor_fmus.injection(kind)), "roles": {"u": "nCmd", "x": "sRam", "p": "pHyd"},
             "record": ["TMelt"], "parameter_map": dict(MOULD_MAP)}
    plant.update(extra)
    return {"plant": plant}


def test_the_vendor_port_validates_and_maps(tmp_path, vendor_fmus):  # noqa: F811
    path = _campaign(tmp_path, _vendor(vendor_fmus))
    assert validate_campaign(path) == []
    c = load_campaign(path)
    assert c.plant.parameter_map["mould.K_melt"].name == "Melt.BulkModulus"
    assert c.model.parameter_map == c.plant.parameter_map  # the model shares the plant's FMU


def test_no_unit_anywhere_names_the_key(tmp_path, linear_fmi2_fmu):  # noqa: F811
    fmu = linear_fmi2_fmu(n=2, q=2)
    path = _campaign(tmp_path, {"mould": {"name": "none"},
                                "plant": {"fmu": str(fmu), "roles": {"u": "u", "x": "y1", "p": {"name": "y2", "unit": "bar"}},
                                          "record": []}})
    problems = validate_campaign(path)
    assert problems == [
        f"{path}:8: plant.roles.u: 'u' declares no unit and none is given for it; give it: "
        "plant.roles.u: {name: u, unit: 1/min}",
        f"{path}:9: plant.roles.x: 'y1' declares no unit and none is given for it; give it: "
        "plant.roles.x: {name: y1, unit: mm}"]


def test_parameter_map_problems(tmp_path, vendor_fmus):  # noqa: F811
    bad = dict(MOULD_MAP, **{"mould.V_cav": "Mould.VCav", "mould.K_melt": "Mould.VCavity"})
    path = _campaign(tmp_path, _vendor(vendor_fmus, parameter_map=bad, parameters={"Nozzle.Open": "1 bar"}))
    problems = validate_campaign(path)
    assert any('plant.parameter_map["mould.V_cav"]: expected a parameter of' in p and "'Mould.VCav'" in p
               and "closest: Mould.VCavity" in p for p in problems), problems
    assert any("""mould.parameters["mould.K_melt"]: expected a quantity of m^3 (the unit 'cm3' of 'Mould.VCavity'"""
               in p and "found 1.5 GPa (kg m^-1 s^-2)" in p for p in problems), problems
    assert any('plant.parameters["Nozzle.Open"]: expected a parameter with a unit to convert 1 bar into, found '
               "'Nozzle.Open'" in p and "plant.parameter_map: {Nozzle.Open: {name: Nozzle.Open, unit: <unit>}}" in p
               for p in problems), problems
    assert len(problems) == 3


def test_a_mould_for_other_names_without_a_map(tmp_path, vendor_fmus):  # noqa: F811
    path = _campaign(tmp_path, _vendor(vendor_fmus, parameter_map={}))
    problems = validate_campaign(path)
    assert len(problems) == 9 and all('mould.parameters["mould.' in p and "expected a parameter of" in p
                                      for p in problems)


def test_cosimulation_needs_the_reference_linearisation(tmp_path, vendor_fmus):  # noqa: F811
    path = _campaign(tmp_path, _vendor(vendor_fmus, "cs"))
    (problem,) = validate_campaign(path)
    assert "ilc.linearisation.method: expected reference for" in problem and "found fast" in problem
    ok = _campaign(tmp_path, {**_vendor(vendor_fmus, "cs"), "ilc": {"linearisation": {"method": "reference"}}},
                   name="ok")
    assert validate_campaign(ok) == []
    aware = _campaign(tmp_path, {**_vendor(vendor_fmus, "cs"),
                                 "ilc": {"linearisation": {"method": "reference", "switch": "aware"}}}, name="aware")
    (problem,) = validate_campaign(aware)
    assert "ilc.linearisation.switch: expected fixed for" in problem and "found aware" in problem, problem
    # without get/set state: only with a model-exchange model
    nostate = _campaign(tmp_path, _vendor(vendor_fmus, "cs-nostate"), name="nostate")
    (problem,) = validate_campaign(nostate)
    assert "cannot get and set its state" in problem and "model: {fmu: <model-exchange FMU>}" in problem
    # a model with its own FMU has its own parameter map (here the same names as the plant's)
    with_model = _campaign(tmp_path, {**_vendor(vendor_fmus, "cs-nostate"),
                                      "model": {"fmu": str(vendor_fmus.injection()),
                                                "parameter_map": dict(MOULD_MAP)}}, name="with_model")
    assert validate_campaign(with_model) == []
