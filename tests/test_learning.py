"""ilc.learning: the learning policy, on a small linear FMU in milliseconds (no campaign runs)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ilc.campaign import load_campaign
from ilc.errors import CampaignError
from ilc.learning import cost_switch
from ilc.reference import references

from tests.test_campaign import PAPER


def test_cost_switch_follows_the_switch_over_position_or_a_time():
    c = load_campaign(PAPER)
    ref = references(c)
    # auto: the sample where w_x reaches the position at which the trial switched
    x_sw = ref.w_x[1000]
    trial = SimpleNamespace(k_switch=1200, x=np.full(ref.N + 1, x_sw))
    assert cost_switch(c, ref, trial) == int(np.searchsorted(ref.w_x, x_sw))
    timed = load_campaign(PAPER, overrides={"switch": {"cost": "1.45 s"}})
    assert timed.switch.cost == pytest.approx(1.45)
    assert cost_switch(timed, ref, trial) == 1450
    with pytest.raises(CampaignError, match=r"switch\.cost: .*never"):
        cost_switch(c, ref, SimpleNamespace(k_switch=None, x=ref.w_x))


# ---------------------------------------------- every number the learner makes is checked (issue 8, item 4)

def _linear_campaign(fmu, path, ilc: str):
    """A 1 s campaign on the linear FMI 2.0 test FMU (a damped oscillator), in process: fast."""
    from tests.fmus.build import linear_start_values

    system = linear_start_values([[0.0, 1.0], [-4.0, -1.0]], [0.0, 1.0], np.eye(2))
    params = "\n".join(f"    {k}: {v}" for k, v in system.items())
    path.write_text(f"""
name: linear
mould: {{name: none, parameters: {{}}}}
plant:
  fmu: {fmu}
  roles: {{u: {{name: u, unit: 1/s}}, x: {{name: y1, unit: m}}, p: {{name: y2, unit: Pa}}}}
  record: []
  parameters:
{params}
trajectories:
  T_a: 10 ms
  duration: 1 s
  x: {{start: 0 mm, segments: [{{ramp: 20 mm/s, until: 1 s}}]}}
  p: {{start: 0 bar, steps: []}}
switch: {{sp: 77 bar, cost: 0.5 s}}
ilc: {ilc}
""")
    return path


@pytest.mark.parametrize("ilc, message", [
    ("{cycles: 4, q_x: 1.0e+308}",
     r"cycle 1: learning step: the feedforward computed for the next cycle has \d+ of 100 values NaN or inf "
     r"\(first at sample \d+, t = .* s\), expected finite values; the update overflowed \(q_x = 1e\+308"),
])
def test_a_learning_step_that_makes_nan_or_nothing_stops_the_run(linear_fmi2_fmu, tmp_path, ilc, message):
    """The learner's output is checked before it is stored or applied: the run stops with exit 1,
    the message names the learning step, cycle 1's trial is kept and no feedforward is saved."""
    import subprocess
    import sys
    from pathlib import Path

    from ilc.store import RunStore

    campaign = _linear_campaign(linear_fmi2_fmu(n=2, q=2), tmp_path / "c.yaml", ilc)
    r = subprocess.run([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(tmp_path / "run"),
                        "--quiet"], capture_output=True, text=True, timeout=300,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 1 and "Traceback" not in r.stderr
    import re
    assert re.search(message, r.stderr), r.stderr
    store = RunStore.open(tmp_path / "run")
    assert list(store.summary().status) == ["learning_failed"]
    assert not list((tmp_path / "run" / "feedforward").iterdir())       # nothing NaN was saved


@pytest.mark.parametrize("value, found", [(0.0, "is zero"), (np.nan, "holds NaN or inf")])
def test_a_zero_or_broken_linearisation_is_a_learning_error(monkeypatch, value, found):
    """rel_step: 1e-300 made the injection unit's differences vanish: 8 cycles without learning, exit 0."""
    from ilc import learning
    from ilc.errors import LearningError
    from ilc.lifted import TimeVaryingModel

    c = load_campaign(PAPER, overrides={"ilc": {"linearisation": {"rel_step": 1e-300}}})
    ref = references(c)
    N, n = ref.N, 2
    def model(*a, **k):     # what linearise returns (or raises) for such a model
        return TimeVaryingModel(A=np.full((N, n, n), value), B=np.full((N, n), value),
                                C=np.full((N + 1, 2, n), value), outputs=("x", "p"), T_a=ref.T_a)

    monkeypatch.setattr(learning, "linearise", model)
    learner = learning.Learner(c, ref, model=None, controller=None)
    trial = SimpleNamespace(k_switch=1200, x=np.full(ref.N + 1, ref.w_x[1000]))
    with pytest.raises(LearningError, match=f"learning step after cycle 3: the linearisation along cycle 3 "
                                            f"{found}.*rel_step = 1e-300 is outside"):
        learner._linearise(trial, 3)
    assert learner.solver is None          # nothing was built from it


from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: E402,F401 (fixture)
