"""ilc.learning.policy: the learning policy, on a small linear FMU in milliseconds (no campaign runs)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ilc.campaign import load_campaign
from ilc.errors import CampaignError
from ilc.learning.policy import cost_switch
from ilc.loop.reference import references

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


# --------------------------------------------------------------------------- the policy on a small linear FMU
#
# An FMI 2.0 LTI FMU (tests/fmus/build.py) as a stand-in injection unit: the ram
# x1 [m] driven through a first-order drive by the speed command u [1/s],
# dx1 = x2, dx2 = -20 x2 + b u, and a "cavity" p = 1e9 Pa/m * x1 (77 bar at
# 7.7 mm).  Linear, so the linearisation is exact except at the switch, and a
# cycle of 80 samples takes about a millisecond.

from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: E402,F401  (the fixture)

LTI = {"a_11": 0, "a_12": 1, "a_21": 0, "a_22": -20, "b_1": 0, "b_2": 0.4,
       "c_11": 1, "c_12": 0, "c_21": 1e9, "c_22": 0}


def _lti_campaign(tmp_path, fmu, ilc=None, model=None):
    from ilc.campaign import load_campaign as load

    text = {
        "name": "lti",
        "plant": {"fmu": str(fmu), "record": [],
                  "roles": {"u": {"name": "u", "unit": "1/s"}, "x": {"name": "y1", "unit": "m"},
                            "p": {"name": "y2", "unit": "Pa"}},
                  "parameters": LTI},
        "model": model,
        "mould": {"name": "lti", "parameters": {}},
        "trajectories": {"T_a": "5 ms", "duration": "0.4 s",
                         "x": {"start": "0 mm", "segments": [{"ramp": "30 mm/s", "until": "0.4 s"}],
                               "smooth": "20 ms"},
                         "p": {"start": "77 bar", "steps": [{"t": "0.3 s", "value": "90 bar"}], "rise": "20 ms"}},
        "switch": {"sp": "77 bar", "cost": "auto"},
        "controller": {"K_px": "90 1/min/mm", "K_pp": "10 1/min/bar", "u_min": "-2496 1/min",
                       "u_max": "2496 1/min"},
        "ilc": {"q_x": 1, "q_p": 0.1, "q_u": 1e-6, "relinearise": 1, "cycles": 6, **(ilc or {})},
    }
    if model is None:
        del text["model"]
    path = tmp_path / "lti.yaml"
    import yaml as _yaml

    path.write_text(_yaml.safe_dump(text))
    return load(path)


def _learn(c, cycles):
    """Trial -> Learner.observe for ``cycles`` cycles; the steps and the trials."""
    from ilc.loop.controller import SwitchedController
    from ilc.learning.policy import Learner
    from ilc.plant.factory import open_plant
    from ilc.loop.trial import run_trial

    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    steps, trials = [], []
    with open_plant(c.plant, ref.T_a) as plant, open_plant(c.model, ref.T_a) as model:
        learner = Learner(c, ref, model, ctl)
        u = np.zeros(ref.N)
        for j in range(1, cycles + 1):
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u, parameters=c.plant.parameters)
            assert trial.ok and trial.k_switch is not None, trial.message
            step = learner.observe(j, trial)
            steps.append(step), trials.append(trial)
            u = step.u_next
    return steps, trials, learner


def test_eta_auto_lowers_J_every_cycle_on_an_exact_model(tmp_path, linear_fmi2_fmu):
    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"})
    steps, _, _ = _learn(c, 5)
    J = [s.metrics.J for s in steps]
    print("J per cycle:", " ".join(f"{v:.4g}" for v in J), "eta:", [s.eta for s in steps])
    # the model is the plant: what the line search predicts is what the next cycle does,
    # so J never rises (1e-9: rounding), and it falls by orders of magnitude
    assert all(b <= a * (1 + 1e-9) for a, b in zip(J, J[1:])), J
    assert J[-1] < 1e-2 * J[0]
    assert steps[0].eta in c.ilc.line_search.candidates
    # a candidate, the paper's step or its halvings (stepcontrol.propose), the smallest radius, or kept
    halved = {c.ilc.line_search.fixed_eta * 0.5 ** k for k in range(3)} | {0.04}
    assert all(s.eta == 0 or s.eta in c.ilc.line_search.candidates or s.eta in halved for s in steps), \
        [(s.eta, s.control["proposal"]) for s in steps]


def test_eta_auto_corrects_a_mismatched_model_by_the_measured_error(tmp_path, linear_fmi2_fmu):
    """The model's drive is 25 % weaker than the plant's (b = 0.3 against 0.4)."""
    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"},
                      model={"parameters": {**LTI, "b_2": 0.3}})
    steps, _, learner = _learn(c, 6)
    J = [s.metrics.J for s in steps]
    print("J per cycle:", " ".join(f"{v:.4g}" for v in J), "eta:", [s.eta for s in steps],
          "gain:", learner.gain)
    # the measured error carries what the model gets wrong: J falls 90-fold (the exact model's
    # run 190-fold) and then holds: no step predicted to gain 1 % is risked
    assert J[-1] < 2e-2 * J[0], J
    assert min(J[1:]) == J[-1] or J[-1] <= 1.01 * min(J[1:])
    # a step that raised J is undone: the next cycle is back at (or below) the cycle before it
    for k in range(2, len(J)):
        if steps[k - 1].control["verdict"] != "reject" and steps[k].control["verdict"] == "reject":
            assert k + 1 == len(J) or J[k + 1] <= J[k - 1] * 1.01, (k, J)
    # the plant responds more strongly than the model: the gain correction sees it, about the
    # drives' 0.4/0.3 (the feedback lowers the closed loop's ratio, the switch moving by whole
    # samples adds to the ridge estimate: 10 %)
    assert 1.05 < learner.gain[0] < 1.1 * 0.4 / 0.3, learner.gain


def test_fixed_eta_is_the_paper_update(tmp_path, linear_fmi2_fmu):
    """eta = 0.5: u_{j+1} = u_j + eta g_j (eq. 10), g from the Riccati solver, clipped to the input limits."""
    from ilc.learning.metrics import errors_eng

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": 0.5})
    steps, trials, learner = _learn(c, 2)
    e_x, e_p = errors_eng(trials[1])
    g = learner.solver.cost.step(e_x, e_p, trials[1].u_ff * 60) / 60    # the unconstrained solver in the cost units
    expected = np.clip(trials[1].u_ff + 0.5 * g, c.controller.u_min, c.controller.u_max)
    np.testing.assert_allclose(steps[1].u_next, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert [s.eta for s in steps] == [0.5, 0.5]


def test_constraints_hold_in_the_next_cycle(tmp_path, linear_fmi2_fmu):
    """A pressure ceiling at the packing level, a rate limit and the input limits, with eta: auto."""
    from ilc.loop.controller import SwitchedController
    from ilc.plant.factory import open_plant
    from ilc.loop.trial import run_trial

    fmu = linear_fmi2_fmu(n=2, q=2)
    ref = references(_lti_campaign(tmp_path, fmu))

    def peaks_and_steps(ilc):
        c = _lti_campaign(tmp_path, fmu, ilc)
        steps, trials, _ = _learn(c, 4)
        ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                                 c.controller.u_max)
        with open_plant(c.plant, ref.T_a) as plant:
            last = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, steps[-1].u_next, parameters=c.plant.parameters)
        return [float(np.max(t.p)) / 1e5 for t in trials[1:] + [last]], steps

    free, _ = peaks_and_steps({"eta": "auto"})
    cons = {"p_max": "90 bar", "du_max": "2 1/min/ms", "u_limits": True}
    peaks, steps = peaks_and_steps({"eta": "auto", "constraints": cons})
    rates = [float(np.abs(np.diff(s.u_next)).max()) * 60 / 5 for s in steps]   # 1/min per ms
    print("peaks [bar]: free", free, "constrained", peaks, "largest rate [1/min/ms]:", rates)
    assert max(free) > 90.0 + 0.1                 # the ceiling matters here
    # linear plant, exact model: the prediction (measured p + the model's change) is the next p,
    # up to the switch moving by whole samples; 0.1 bar covers that here
    assert max(peaks) <= 90.0 + 0.1
    assert max(rates) <= 2.0 * (1 + 1e-6)
    assert all(np.all(np.abs(s.u_next) <= 2496 / 60 * (1 + 1e-9)) for s in steps)
    J = [s.metrics.J for s in steps]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(J, J[1:])) and J[-1] < 0.2 * J[0], J


def test_divergence_needs_the_configured_cycles_and_a_rise(tmp_path, linear_fmi2_fmu):
    """One faulty shot (J x 1e5, then falling) trips the paper's guard but not divergence_cycles: 3."""
    from ilc.learning.policy import Learner

    c1 = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2))
    c3 = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"divergence_cycles": 3})
    ref = references(c1)
    shot = [10.0, 5.0, 2.0, 2e5, 7e4, 5e4, 5.4e4, 4e4]     # the frozen sprue at the 4th cycle
    rising = [10.0, 5.0, 2.0, 30.0, 60.0, 200.0]            # diverging: above 10 x best and rising

    def verdicts(c, Js):
        learner = Learner(c, ref, None, None)
        out = []
        for j, J in enumerate(Js, start=1):
            learner._J.append(J), learner._learned.append(True)
            out.append(bool(learner._divergence(j, J, True)))
        return out
    assert verdicts(c1, shot).index(True) == 3               # the paper's guard stops at the shot
    assert not any(verdicts(c3, shot))                        # survives it: J falls over every 3 cycles
    assert verdicts(c3, rising).index(True) == 5              # but stops 2 cycles later than c1 would
    assert verdicts(c1, rising).index(True) == 3


# ---------------------------------------------- every number the learner makes is checked (issue 8, item 4)

def _linear_campaign(fmu, path, ilc: str):
    """A 1 s campaign on the linear FMI 2.0 test FMU (a damped oscillator), in process: fast."""
    from tests.fmus.build import linear_campaign_yaml

    path.write_text(linear_campaign_yaml(fmu, "linear", ilc))
    return path


@pytest.mark.slow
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

    from ilc.runs.store import RunStore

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
    from ilc.learning import policy as learning
    from ilc.errors import LearningError
    from ilc.linear.lifted import TimeVaryingModel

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




def test_a_linearisation_that_cannot_be_done_is_reported_with_its_cause(monkeypatch, tmp_path, linear_fmi2_fmu):
    """No directional derivatives, CVODE, events: a LinearisationError, reported as such (not 'NaN ... rel_step')."""
    from ilc.errors import FmuError, LearningError, LinearisationError
    from ilc.linear import linearise as lin
    from ilc.learning import policy as learning
    from ilc.loop.controller import SwitchedController
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"linearisation": {"method": "fast"}})
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), parameters=c.plant.parameters)

        def cvode_fails(*a, **k):
            raise FmuError("CVode failed in the sample starting at t = 0.1 s: too much work")
        monkeypatch.setattr(plant, "sample_jacobians", cvode_fails)
        with pytest.raises(LinearisationError, match="linearisation \\(fast\\) along the trial failed: CVode failed"):
            lin.linearise(plant, ctl, trial)
        learner = learning.Learner(c, ref, plant, ctl)
        with pytest.raises(LearningError) as err:
            learner._linearise(trial, 1)
    text = str(err.value)
    assert "learning step after cycle 1:" in text and "CVode failed" in text and "rel_step" not in text, text
    assert isinstance(err.value.__cause__, LinearisationError)
