"""A run says what accuracy its integrator gives (ilc/runs/accuracy.py, issue 15).

The record in integrator.json is checked against an independent computation:
the same campaign run again, in memory, with the tighter integrator.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ilc.api import run
from tests.fmus.build import build_linear_fmi2, linear_campaign_yaml

ILC = [sys.executable, "-m", "ilc.cli"]


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    return build_linear_fmi2(tmp_path_factory.mktemp("acc"), n=2, q=2)


def _campaign(tmp_path, fmu, integrator: str, tail: str = ""):
    path = tmp_path / "c.yaml"
    path.write_text(linear_campaign_yaml(fmu, "acc", "{cycles: 2}", plant_extra=f"  integrator: {integrator}\n",
                                         tail=tail))
    return path


@pytest.mark.parametrize("integrator, tighter", [
    ("{method: rk4, substeps: 1}", {"method": "rk4", "substeps": 2}),
    ("{method: cvode, rtol: 0.01}", {"method": "cvode", "rtol": 1e-4}),
])
def test_the_record_is_the_difference_to_the_tighter_integrator(tmp_path, fmu, integrator, tighter):
    path = _campaign(tmp_path, fmu, integrator)
    coarse = run(path, out=tmp_path / "run")
    record = json.loads((tmp_path / "run" / "integrator.json").read_text())
    fine = run(path, overrides={"plant": {"integrator": tighter}}, cycles=1)      # independent: a run of its own
    a, b = coarse.trial(1), fine.trial(1)
    assert record["checked"] is True
    assert record["dx_max_mm"] == pytest.approx(np.max(np.abs(a.x - b.x)) * 1e3, rel=1e-9, abs=1e-15)
    assert record["dp_max_bar"] == pytest.approx(np.max(np.abs(a.p - b.p)) * 1e-5, rel=1e-9, abs=1e-15)
    J, Jf = coarse.summary.iloc[0], fine.summary.iloc[0]
    assert record["J_ex_rel"] == pytest.approx(abs(J.J_ex - Jf.J_ex) / Jf.J_ex, rel=1e-9)
    assert record["J_ep_rel"] == pytest.approx(abs(J.J_ep - Jf.J_ep) / Jf.J_ep, rel=1e-9)


def test_rk4_halving_the_step_shows_its_fourth_order(tmp_path, fmu):
    """The difference to the halved step falls ~16x per halving: it measures the integrator's error."""
    dx = []
    for substeps in (1, 2):
        d = tmp_path / str(substeps)
        d.mkdir()
        run(_campaign(d, fmu, f"{{method: rk4, substeps: {substeps}}}"), out=d / "run")
        dx.append(json.loads((d / "run" / "integrator.json").read_text())["dx_max_mm"])
    assert 10 < dx[0] / dx[1] < 20


def test_a_coarse_integrator_is_warned_about(tmp_path, fmu):
    path = _campaign(tmp_path, fmu, "{method: cvode, rtol: 0.01}")
    r = subprocess.run([*ILC, "run", str(path), "--out", str(tmp_path / "run"), "--no-report"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "integrator: cvode with rtol 0.01 against cvode with rtol 0.0001 on cycle 1: max |dx|" in r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1
    assert ("warning: plant.integrator: cvode with rtol 0.01 is off by up to" in warnings[0]
            and "more than 0.1 of the tolerance the campaign aims for (0.1 mm, 1 bar)" in warnings[0]
            and "lower plant.integrator.rtol" in warnings[0])


def test_a_fine_integrator_is_not_warned_about_and_the_tolerance_is_the_campaigns(tmp_path, fmu):
    path = _campaign(tmp_path, fmu, "{method: rk4, substeps: 4}")
    r = subprocess.run([*ILC, "run", str(path), "--out", str(tmp_path / "run"), "--no-report"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "warning:" not in r.stderr, r.stderr
    record = json.loads((tmp_path / "run" / "integrator.json").read_text())
    assert record["warning"] == "" and record["tolerance_mm"] == 0.1
    tight = tmp_path / "tight"
    tight.mkdir()
    path = _campaign(tight, fmu, "{method: rk4, substeps: 1}",
                     tail="expect: {within: {x: 1.0e-9 mm, p: 1 bar, by_cycle: 2}}\n")
    run(path, out=tight / "run")
    record = json.loads((tight / "run" / "integrator.json").read_text())
    assert record["tolerance_mm"] == pytest.approx(1e-9)
    assert record["dx_max_mm"] > 1e-10 and "raise plant.integrator.substeps" in record["warning"]


def test_runs_in_memory_and_lean_runs_skip_it(tmp_path, fmu):
    path = _campaign(tmp_path, fmu, "{method: rk4, substeps: 4}", tail="store: {trajectories: none}\n")
    run(path, out=tmp_path / "lean")
    assert not (tmp_path / "lean" / "integrator.json").exists()
