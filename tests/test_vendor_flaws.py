"""Vendor FMUs that could fool the learner (issue 15): each flaw of tests/fmus/vendor/injection.c
is refused at validate and at run with one line, and a run leaves no folder behind.

The flawless port passes the same probes (so the checks do not refuse good FMUs), and the
flawed ports really are flawed (checked against the flawless one through fmpy directly),
so a test cannot pass because the fixture lost its flaw.
"""

from __future__ import annotations

import pytest
import yaml

from ilc.paths import ROOT
from tests.fmus.vendor.build import MOULD_MAP
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

PLANT = {"roles": {"u": "nCmd", "x": "sRam", "p": "pHyd"}, "record": [], "parameter_map": dict(MOULD_MAP)}
BASE = {"extends": str(ROOT / "campaigns" / "paper.yaml"),
        "trajectories": {"duration": "0.3 s", "p": {"start": "77 bar", "steps": []}},
        "switch": {"cost": "0.25 s"},
        "ilc": {"cycles": 2, "linearisation": {"method": "reference"}}, "expect": None}


def _campaign(tmp_path, fmu, name="vendor"):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, **BASE, "plant": {"fmu": str(fmu), **PLANT}}))
    return path


def _cli(*args):
    """``ilc ARGS`` in this process: the probes run in a child process of their own, so a crashing
    binary cannot end this one (which is what the crash test shows)."""
    from tests.test_hardening import ilc

    return ilc(*args)


def _refused(tmp_path, fmu, *parts):
    """validate and run both exit 1 with the parts in one problem line; the run leaves no folder."""
    path = _campaign(tmp_path, fmu)
    r = _cli("validate", path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("  * ")]
    assert len(lines) == 1, r.stderr
    for p in parts:
        assert p in lines[0], (p, lines[0])
    out = tmp_path / "run"
    r = _cli("run", path, "--out", out, "--no-report")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert all(p in r.stderr for p in parts), r.stderr
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize("kind", ["me", "cs"])
def test_the_flawless_port_passes_the_probes(vendor_fmus, kind):  # noqa: F811
    from ilc.plant.probe import probe_fmu

    assert probe_fmu(vendor_fmus.injection(kind), "nCmd", ["sRam", "pHyd"], 1e-3) == []


def test_a_binary_that_does_not_load(tmp_path, vendor_fmus):  # noqa: F811
    fmu = vendor_fmus.flawed("missing_symbol", "me")
    _refused(tmp_path, fmu, "plant.fmu:", "its binary does not load or instantiate here",
             "vendor_runtime_licence")


def test_a_binary_that_crashes_when_loaded_does_not_kill_validate(tmp_path, vendor_fmus):  # noqa: F811
    fmu = vendor_fmus.flawed("crash_on_load", "me")
    _refused(tmp_path, fmu, "plant.fmu:", "its binary crashed (SIGSEGV) while it was loaded")


@pytest.mark.parametrize("kind", ["me", "cs"])
def test_direct_feedthrough_is_refused(tmp_path, vendor_fmus, kind):  # noqa: F811
    fmu = vendor_fmus.flawed("feedthrough", kind)
    line = _refused(tmp_path, fmu, "expected outputs without direct feedthrough, found pHyd depending on the "
                                   "input nCmd at the same instant", "algebraic loop")
    assert "a probe: pHyd moved with nCmd alone" in line


def test_declared_feedthrough_is_refused_from_the_model_description(tmp_path, vendor_fmus):  # noqa: F811
    """A dependency in <ModelStructure> is enough, even if the binary does not show it."""
    import zipfile

    src = vendor_fmus.injection("me")
    fmu = tmp_path / "Declared.fmu"
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as out:
        for info in z.infolist():
            data = z.read(info)
            if info.filename == "modelDescription.xml":
                text = data.decode()
                index = [ln for ln in text.splitlines() if "<ScalarVariable" in ln].index(
                    next(ln for ln in text.splitlines() if 'name="pHyd"' in ln)) + 1
                text = text.replace(f'<Unknown index="{index}"/>', f'<Unknown index="{index}" dependencies="1"/>', 1)
                data = text.encode()
            out.writestr(info, data)
    from ilc.plant.probe import probe_fmu

    problems = probe_fmu(fmu, "nCmd", ["sRam", "pHyd"], 1e-3)
    assert len(problems) == 1 and "found pHyd depending on the input nCmd" in problems[0]
    assert "its modelDescription.xml declares it" in problems[0]


def test_an_incomplete_state_restore_is_refused(tmp_path, vendor_fmus):  # noqa: F811
    fmu = vendor_fmus.flawed("partial_restore", "cs")
    _refused(tmp_path, fmu, "expected fmi2SetFMUstate to restore the state fmi2GetFMUstate saved",
             "canGetAndSetFMUstate", "its state handling is incomplete")


def test_the_flaws_are_real(vendor_fmus):  # noqa: F811
    """Through fmpy, without the workbench: the flawed ports differ from the flawless one as stated."""
    from fmpy import instantiate_fmu, read_model_description

    from ilc.plant.instance import unpacked

    def open_(fmu, kind):
        md = read_model_description(str(fmu))
        inst = instantiate_fmu(str(unpacked(fmu)), md, fmi_type=kind)
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        return inst, vr

    # feedthrough: pHyd moves with nCmd by 0.01 bar per rev/min, the flawless one does not
    for fmu, slope in ((vendor_fmus.injection("me"), 0.0), (vendor_fmus.flawed("feedthrough", "me"), 0.01)):
        inst, vr = open_(fmu, "ModelExchange")
        p0 = inst.getReal([vr["pHyd"]])[0]
        inst.setReal([vr["nCmd"]], [100.0])
        assert inst.getReal([vr["pHyd"]])[0] - p0 == pytest.approx(100.0 * slope, abs=1e-12)
        inst.freeInstance()

    # partial restore: the flawless port replays bit for bit, the flawed one does not
    replay = {}
    for name, fmu in (("good", vendor_fmus.injection("cs")), ("bad", vendor_fmus.flawed("partial_restore", "cs"))):
        inst, vr = open_(fmu, "CoSimulation")
        inst.setReal([vr["nCmd"]], [1000.0])
        for k in range(20):
            inst.doStep(k * 1e-3, 1e-3)
        s = inst.getFMUstate()
        inst.doStep(0.02, 1e-3)
        first = inst.getReal([vr["sRam"], vr["pHyd"]])
        inst.setFMUstate(s)
        inst.doStep(0.02, 1e-3)
        replay[name] = (first, inst.getReal([vr["sRam"], vr["pHyd"]]))
        inst.freeInstance()
    assert replay["good"][0] == replay["good"][1]
    assert replay["bad"][0] != replay["bad"][1]
