"""A crashing FMU in a worker process ends the trial, not the campaign."""

import numpy as np
import pytest

from ilc.controller import SwitchedController
from ilc.errors import FmuError
from ilc.plant import Plant, VarSpec
from ilc.trial import INTEGRATION_FAILED, OK, run_trial
from ilc.worker import IsolatedPlant
from tests.fmus.build import linear_start_values
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

T_A, N = 0.01, 100
ROLES = {"u": VarSpec("u"), "x": VarSpec("y1"), "p": VarSpec("y2")}
CTL = SwitchedController(1.0, 1.0, 1e9, -10.0, 10.0)


def trial(plant, params):
    t = np.arange(N + 1) * T_A
    return run_trial(plant, CTL, t, t, t, np.ones(N), params)


def test_isolated_plant_gives_the_same_trial(linear_fmi2_fmu):
    params = linear_start_values([[-1.0, 0.5], [0.0, -2.0]], [1.0, 1.0], np.eye(2))
    fmu = linear_fmi2_fmu(n=2, q=2)
    with Plant(fmu, ROLES, T_A) as here, IsolatedPlant(fmu, ROLES, T_A) as there:
        assert there.compiled and there.n_states == 2
        a, b = trial(here, params), trial(there, params)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)


def test_a_crashing_fmu_ends_the_trial_and_the_worker_restarts(linear_fmi2_fmu):
    fmu = linear_fmi2_fmu(n=2, q=2)
    crash = linear_start_values(-np.eye(2), [1.0, 1.0], np.eye(2)) | {"crash_after": 0.5}
    with IsolatedPlant(fmu, ROLES, T_A) as plant:
        tr = trial(plant, crash)          # abort() inside the FMU after t = 0.5 s
        assert tr.status == INTEGRATION_FAILED
        assert "worker process died (signal SIGABRT)" in tr.message
        ok = trial(plant, crash | {"crash_after": 1e300})   # a fresh worker serves the next trial
        assert ok.status == OK


def test_errors_in_the_worker_keep_their_message(linear_fmi2_fmu):
    with pytest.raises(FmuError, match="role x: expected a variable of .*found 'nope'"):
        IsolatedPlant(linear_fmi2_fmu(n=2, q=2), {**ROLES, "x": VarSpec("nope")}, T_A)


def test_campaign_with_a_vendor_fmu_that_crashes_stops_cleanly(linear_fmi2_fmu, tmp_path):
    """A vendor FMU (FMI 2.0, its own names) swapped in by YAML, isolated; it crashes in cycle 3."""
    from ilc.runner import run_campaign_file
    from ilc.store import RunStore

    fmu = linear_fmi2_fmu(n=2, q=2)
    system = linear_start_values([[0.0, 1.0], [-4.0, -1.0]], [0.0, 1.0], np.eye(2))
    params = "\n".join(f"    {k}: {v}" for k, v in system.items())
    campaign = tmp_path / "vendor.yaml"
    campaign.write_text(f"""
name: vendor
mould: {{name: none, parameters: {{}}}}
plant:
  fmu: {fmu}
  roles: {{u: u, x: y1, p: y2}}
  record: []
  isolate: true
  parameters:
{params}
trajectories:
  T_a: 10 ms
  duration: 1 s
  x: {{start: 0 mm, segments: [{{ramp: 20 mm/s, until: 1 s}}]}}
  p: {{start: 0 bar, steps: []}}
switch: {{sp: 77 bar, cost: 0.5 s}}
ilc: {{cycles: 5}}
disturbances:
  - {{kind: parameters, cycles: [3], parameters: {{crash_after: 0.5}}}}
""")
    res = run_campaign_file(campaign, out=tmp_path / "run", progress=False)
    assert "cycle 3" in res.stopped and "worker process died (signal SIGABRT)" in res.stopped
    store = RunStore.open(tmp_path / "run")
    df = store.summary()
    assert list(df.cycle) == [1, 2, 3] and list(df.status) == ["ok", "ok", "integration_failed"]
    assert (tmp_path / "run" / "report.html").exists()
