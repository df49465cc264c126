"""The prerequisites of each linearisation method, checked by `ilc validate` and at run time alike
(ilc.plant.prerequisites; issue 14, item 4).

Each unmet prerequisite is one problem line at the key to change, and the run-time refusal of the
same campaign is the same predicate's text (a LinearisationError before any perturbation).
"""

import numpy as np
import pytest
import yaml

from ilc.campaign import load_campaign, validate_campaign
from ilc.errors import LinearisationError
from ilc.linear.linearise import check_prerequisites
from ilc.paths import ROOT
from ilc.plant import prerequisites
from ilc.plant.factory import open_plant
from tests.fmus.fixtures import event_fmu  # noqa: F401
from tests.fmus.vendor.build import MOULD_MAP
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

PAPER = str(ROOT / "campaigns" / "paper.yaml")
SI = {"u": {"name": "u", "unit": "1/s"}, "x": {"name": "x", "unit": "m"}, "p": {"name": "p", "unit": "Pa"}}


def _campaign(tmp_path, body: dict, name="c"):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, "extends": PAPER, **body}, sort_keys=False))
    return path


def _vendor(vendor_fmus, kind="me"):  # noqa: F811
    return {"fmu": str(vendor_fmus.injection(kind)), "roles": {"u": "nCmd", "x": "sRam", "p": "pHyd"},
            "record": ["TMelt"], "parameter_map": dict(MOULD_MAP)}


def _endstop(event_fmu, state=True):  # noqa: F811
    """The end-stop fixture (two event indicators, outputs x and p) as the plant, SI roles."""
    return {"mould": {"name": "none"},
            "plant": {"fmu": str(event_fmu("endstop", 3, can_get_set_state=state)), "roles": SI, "record": []}}


def _method(method, **ilc):
    return {"ilc": {"linearisation": {"method": method}, **ilc}}


def _at(problems, key):
    """The texts of the problems at ``key`` (``FILE:LINE: key: text``)."""
    return [p.split(f": {key}: ", 1)[1] for p in problems if f": {key}: " in p]


def test_directional_needs_the_fmus_directional_derivatives(tmp_path, vendor_fmus):  # noqa: F811
    # FMI 2.0 ME without providesDirectionalDerivative, nor completedIntegratorStepNotNeeded (step events)
    fmu = vendor_fmus.injection()
    problems = validate_campaign(_campaign(tmp_path, {"plant": _vendor(vendor_fmus), **_method("directional")}))
    assert sorted(_at(problems, "ilc.linearisation.method")) == [
        f"expected a smooth FMU for directional, found {fmu}, which has events (step events): directional "
        "linearisation differentiates the smooth RK4 map and would miss them; use ilc.linearisation.method: fast",
        f"expected an FMU that provides directional derivatives for directional, found {fmu}, which does not "
        "(providesDirectionalDerivative is not true); use ilc.linearisation.method: fast"], problems
    assert len(problems) == 2
    ok = _campaign(tmp_path, {"plant": _vendor(vendor_fmus), **_method("fast")}, name="ok")
    assert validate_campaign(ok) == []


def test_directional_needs_rk4_on_the_model(tmp_path):
    # the project's FMU provides directional derivatives: only the integrator is wrong
    plant = {"plant": {"integrator": {"method": "cvode"}}}
    problems = validate_campaign(_campaign(tmp_path, {**plant, **_method("directional")}))
    assert _at(problems, "ilc.linearisation.method") == [
        "expected plant.integrator.method: rk4 for directional (it differentiates the RK4 sample map), found "
        "cvode; set plant.integrator.method: rk4, or use ilc.linearisation.method: fast"], problems
    assert len(problems) == 1
    # the model's own integrator is the one linearised, and named as such
    problems = validate_campaign(_campaign(tmp_path, {"model": {"integrator": {"method": "cvode"}},
                                                      **_method("directional")}, name="model"))
    assert len(problems) == 1 and "expected model.integrator.method: rk4 for directional" in problems[0], problems
    # a cvode plant with an rk4 model is fine; so is fast on cvode (it differentiates the RK4 map anyway)
    assert validate_campaign(_campaign(tmp_path, {**plant, "model": {"integrator": {"method": "rk4"}},
                                                  **_method("directional")}, name="rk4model")) == []
    assert validate_campaign(_campaign(tmp_path, {**plant, **_method("fast")}, name="fast")) == []


def test_directional_refuses_events_and_events_need_the_fmu_state(tmp_path, event_fmu):  # noqa: F811
    fmu = event_fmu("endstop", 3)
    problems = validate_campaign(_campaign(tmp_path, {**_endstop(event_fmu), **_method("directional")}))
    texts = _at(problems, "ilc.linearisation.method")
    assert f"expected a smooth FMU for directional, found {fmu}, which has events (2 event indicators): " \
           "directional linearisation differentiates the smooth RK4 map and would miss them; use " \
           "ilc.linearisation.method: fast" in texts, problems
    assert any("provides directional derivatives" in t for t in texts)   # the fixture declares none either
    assert len(problems) == 2
    # fast goes through the events from saved FMU states: without canGetAndSetFMUstate no method can
    nostate = event_fmu("endstop", 3, can_get_set_state=False)
    for method in ("fast", "reference"):
        problems = validate_campaign(_campaign(tmp_path, {**_endstop(event_fmu, state=False), **_method(method)},
                                               name=f"nostate_{method}"))
        assert _at(problems, "plant.fmu") == [
            f"expected a model the learning can linearise, found {nostate}, which has events (2 event "
            "indicators) but cannot get and set its state (canGetAndSetFMUstate is not true), so the perturbed "
            "samples cannot restore its discrete state; re-export the FMU with FMU-state support, or give a "
            "smooth FMU for the linearisation: model: {fmu: <smooth FMU>}"], problems
        assert len(problems) == 1
    # ... unless a smooth model is linearised instead
    smooth = {**_endstop(event_fmu, state=False), "model": {"fmu": str(fmu)}, **_method("fast")}
    assert _at(validate_campaign(_campaign(tmp_path, smooth, name="model")), "plant.fmu") == []


def test_the_reference_method_has_no_constrained_qp(tmp_path):
    bad = _campaign(tmp_path, _method("reference", constraints={"p_max": "120 bar"}))
    problems = validate_campaign(bad, check_fmu=False)
    assert _at(problems, "ilc.constraints") == [
        "expected a state-space linearisation (the QP is sparse in the states), found ilc.linearisation.method "
        "'reference'; use 'fast' or 'directional'"], problems
    assert validate_campaign(_campaign(tmp_path, _method("fast", constraints={"p_max": "120 bar"}), name="ok"),
                             check_fmu=False) == []


def test_a_campaign_that_meets_them_validates(tmp_path, event_fmu, vendor_fmus):  # noqa: F811
    for i, body in enumerate([_method("directional"), {"ilc": {"linearisation": {"method": "fast", "central": True}}},
                              {**_endstop(event_fmu), **_method("fast")},
                              {"plant": _vendor(vendor_fmus, "cs"), **_method("reference")}]):
        assert validate_campaign(_campaign(tmp_path, body, name=f"ok{i}")) == [], body


@pytest.mark.parametrize("case", ["no_directional", "no_directional_isolated", "events_without_state",
                                  "cosimulation_fast"])
def test_the_run_time_refusal_is_validates_problem(tmp_path, case, event_fmu, vendor_fmus):  # noqa: F811
    body, key = {
        "no_directional": ({"plant": _vendor(vendor_fmus), **_method("directional")}, "ilc.linearisation.method"),
        "no_directional_isolated": ({"plant": {**_vendor(vendor_fmus), "isolate": True}, **_method("directional")},
                                    "ilc.linearisation.method"),   # the worker's capabilities, forwarded
        "events_without_state": ({**_endstop(event_fmu, state=False), **_method("fast")}, "plant.fmu"),
        "cosimulation_fast": ({"plant": _vendor(vendor_fmus, "cs"), **_method("fast")}, "ilc.linearisation.method"),
    }[case]
    path = _campaign(tmp_path, body)
    texts = _at(validate_campaign(path), key)
    c = load_campaign(path)
    with open_plant(c.model, c.trajectories.T_a) as plant:
        plant.reset(c.model.parameters)
        with pytest.raises(LinearisationError) as err:
            check_prerequisites(plant, c.ilc.linearisation.method)
    assert texts and str(err.value) in [m for t in texts for m in (t, f"{key}: {t}")], (err.value, texts)


def test_validate_and_the_run_time_check_share_each_predicate(tmp_path, monkeypatch, vendor_fmus):  # noqa: F811
    """Replace one predicate: validate and the run-time check both say what the replacement says."""
    from ilc.linear.linearise import linearise

    def stand_in(method, caps):
        return prerequisites.Unmet(prerequisites.METHOD, f"stand-in for {method} on {caps.name}")

    monkeypatch.setattr(prerequisites, "directional_derivatives", stand_in)
    path = _campaign(tmp_path, {"plant": _vendor(vendor_fmus), **_method("fast")})
    fmu = vendor_fmus.injection()
    assert _at(validate_campaign(path), "ilc.linearisation.method") == [f"stand-in for fast on {fmu}"]
    c = load_campaign(path)
    with open_plant(c.model, c.trajectories.T_a) as plant:
        with pytest.raises(LinearisationError, match=f"^ilc.linearisation.method: stand-in for fast on {fmu}$"):
            linearise(plant, None, _ok_trial())   # refused before the trial is re-simulated


def _ok_trial():
    from types import SimpleNamespace

    return SimpleNamespace(ok=True, N=1, t=np.zeros(2), u=np.zeros(1))
