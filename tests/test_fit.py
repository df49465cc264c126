"""model.fit: the learning model's parameters fitted to the machine's cycle 1 (:mod:`ilc.learning.fit`).

Checked against the truth the simulated machine is built with: a plant whose drive is twice as slow as the
model's.  The fit must find that factor, and the fitted model must predict the machine's answer to another
feedforward, which the fit never saw, far better than the nominal model does.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ilc.errors import LearningError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "campaigns" / "paper.yaml"
DRIVE_X2 = {"drive.T_0": "40 ms", "drive.T_1": "60 ms"}     # the FMU's are 20 ms and 30 ms
FIT = ["drive.T_0", "drive.T_1", "mould.K_melt"]
BAR = 1e5


@pytest.fixture(autouse=True)
def _fmu(injection_fmu):
    """Every test here runs the project's FMU: built (once) first."""


def _campaign(plant=DRIVE_X2, fit=FIT, rng=None, **ilc):
    from ilc.runs.session import prepare

    fit_spec = {"parameters": fit, **({"range": rng} if rng is not None else {})}
    return prepare(PAPER, overrides={"plant": {"parameters": plant}, "model": {"parameters": {}, "fit": fit_spec},
                                     "ilc": {"cycles": 3, **ilc}, "expect": None})


def _loop(c):
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references

    ref = references(c)
    return ref, SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                                   c.controller.u_max)


def _fit(c):
    """(the fit of cycle 1, the plant, the model, ref, controller), plant and model open."""
    from ilc.learning.fit import fit_model, nominal_values
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant

    ref, ctl = _loop(c)
    plant, model = open_plant(c.plant, ref.T_a), open_plant(c.model, ref.T_a)
    trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), parameters=c.plant.parameters)
    nominal = nominal_values(c.model, c.model_fit.parameters)
    return fit_model(model, ctl, ref, trial, dict(c.model.parameters), nominal, c.model_fit.range), plant, model, ref, ctl


def test_the_fit_finds_a_drive_twice_as_slow_and_predicts_a_feedforward_it_never_saw():
    from ilc.loop.trial import run_trial

    c = _campaign()
    fit, plant, model, ref, ctl = _fit(c)
    try:
        f = fit.factors()
        assert fit.used and not fit.at_bound
        assert f["drive.T_0"] == pytest.approx(2.0, rel=0.03)          # the truth: 40 ms / 20 ms
        assert f["mould.K_melt"] == pytest.approx(1.0, rel=0.02)       # the melt is the model's
        assert fit.rms_after[1] < 0.05 * fit.rms_before[1]
        # another feedforward: a raised-cosine bump of 300 1/min over the injection (0.2-0.8 s)
        t = ref.t[:-1]
        bump = np.where((t > 0.2) & (t < 0.8), 0.5 * (1 - np.cos(2 * np.pi * (t - 0.2) / 0.6)), 0.0) * 5.0
        truth = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, bump, parameters=c.plant.parameters)
        nominal = run_trial(model, ctl, ref.t, ref.w_x, ref.w_p, bump, parameters=c.model.parameters)
        fitted = run_trial(model, ctl, ref.t, ref.w_x, ref.w_p, bump, parameters={**c.model.parameters, **fit.fitted})
        err = lambda tr: float(np.sqrt(np.mean((tr.p - truth.p) ** 2))) / 1e5  # noqa: E731 - bar RMS
        assert err(fitted) < 0.05 * err(nominal), (err(fitted), err(nominal))
    finally:
        plant.close(), model.close()


def test_a_fit_that_ends_at_its_range_says_so():
    c = _campaign(rng=1.5)       # the drive is x2: beyond x1.5
    fit, plant, model, _, _ = _fit(c)
    plant.close(), model.close()
    assert fit.used and "drive.T_0" in fit.at_bound
    assert fit.fitted["drive.T_0"] == pytest.approx(0.02 * 1.5, rel=1e-3)
    assert "at the end of its range" in fit.line() and "drive.T_0" in fit.line()


def test_a_model_that_already_fits_is_used_as_given():
    c = _campaign(plant={})      # the machine is the nominal model: nothing to gain
    fit, plant, model, _, _ = _fit(c)
    plant.close(), model.close()
    assert not fit.used and fit.fitted == fit.nominal
    assert "used as given" in fit.line()


def test_a_fit_that_still_misses_cycle_1_by_more_than_the_tolerance_is_not_used():
    """A cavity 10 % larger than the model's, which the fit does not name: the best drive, melt and oil leave 0.46 mm
    and 2.3 bar (RMS), one at its range; a model fitted in the wrong parts is not trusted (docs/learning.md)."""
    c = _campaign(plant={"mould.V_cav": "72.6 cm^3"}, fit=FIT + ["chamber.K_prime"])
    fit, plant, model, _, _ = _fit(c)
    plant.close(), model.close()
    assert not fit.used and fit.rms_after[0] > 0.1 and fit.rms_after[0] < 0.2 * fit.rms_before[0]
    assert "still misses it by" in fit.line() and "used as given" in fit.line()


def test_nominal_values_come_from_the_model_else_the_fmu_start():
    from ilc.learning.fit import nominal_values

    c = _campaign()
    nominal = nominal_values(c.model, ["drive.T_0", "mould.K_melt"])
    assert nominal == {"drive.T_0": pytest.approx(0.02), "mould.K_melt": pytest.approx(1.5e9)}
    zero = c.model.model_copy(update={"parameters": {**c.model.parameters, "mould.K_melt": 0.0}})
    with pytest.raises(LearningError, match=r"model.fit.parameters: expected mould.K_melt to have a finite, non-zero"):
        nominal_values(zero, ["mould.K_melt"])


@pytest.mark.parametrize("fit, key, message", [
    ({"parameters": ["drive.T_0", "drive.T_9"]}, "model.fit.parameters[1]", "expected a parameter of"),
    ({"parameters": ["drive.T_0", "drive.T_0"]}, "model.fit.parameters[1]", "expected each parameter once"),
    ({"parameters": []}, "model.fit.parameters", "at least 1"),
    ({"parameters": ["drive.T_0"], "range": 1}, "model.fit.range", "greater than 1"),
])
def test_validate_names_the_fit_key_that_is_wrong(tmp_path, fit, key, message):
    import yaml

    from ilc.campaign.checks import validate_campaign

    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"name": "c", "extends": str(PAPER), "model": {"parameters": {}, "fit": fit}}))
    problems = list(validate_campaign(path))
    assert any(f": {key}: " in p and message in p for p in problems), problems


def test_a_run_fits_once_stores_the_fit_and_resumes_to_the_same_bits(tmp_path):
    import pandas as pd

    from ilc.runs.runner import run_campaign
    from ilc.runs.session import resume
    from ilc.runs.store import RunStore
    from ilc.learning.fit import FIT_FILE

    c = _campaign(eta=0.5, cycles=4)
    whole = run_campaign(c, RunStore.create(tmp_path, "w", c.model_dump(mode="json"), {}, run_dir=tmp_path / "w"))
    stored = json.loads((tmp_path / "w" / FIT_FILE).read_text())
    assert stored == json.loads(json.dumps(whole.model_fit)) and stored["used"] and stored["cycle"] == 1
    assert stored["factor"]["drive.T_0"] == pytest.approx(2.0, rel=0.03)
    part = c.model_copy(update={"ilc": c.ilc.model_copy(update={"cycles": 2})})
    run_campaign(part, RunStore.create(tmp_path, "r", c.model_dump(mode="json"), {}, run_dir=tmp_path / "r"))
    resumed = resume(tmp_path / "r", cycles=4)
    cols = [col for col in whole.summary.columns if col not in ("wall_s", "outcome")]
    pd.testing.assert_frame_equal(resumed.summary[cols], whole.summary[cols], check_exact=True)
    from ilc.api import open_run

    assert open_run(tmp_path / "w").model_fit == stored     # a stored run says what its fit found
    # not vacuous: the fitted model learns otherwise than the nominal one
    nominal = run_campaign(c.model_copy(update={"model_fit": None}))
    assert not np.allclose(nominal.summary["J_ep"].to_numpy()[1:], whole.summary["J_ep"].to_numpy()[1:], rtol=1e-3)


@pytest.mark.slow
def test_with_the_drive_fitted_a_97_bar_ceiling_holds_where_the_nominal_model_broke_it(tmp_path):
    """issue 17: ceiling 97 bar (1 bar above the reference's peak) on a drive twice as slow.  On the nominal model
    eta auto's step at cycle 4 raised the overshoot after the switch-over 2.2 times what the model predicted (94.4
    -> 98.6 bar); on the model fitted to cycle 1 the prediction is the machine's.  (Without model.fit eta auto
    fits by default under a ceiling: the nominal model is asked for with model.fit: false.)"""
    from ilc.api import run

    def peaks(fit):
        ov = {"plant": {"parameters": DRIVE_X2}, "model": {"parameters": {}, "fit": {"parameters": FIT} if fit
                                                           else False},
              "ilc": {"eta": "auto", "constraints": {"p_max": "97 bar", "u_limits": True}}, "expect": None}
        res = run(PAPER, overrides=ov, out=tmp_path / ("fit" if fit else "nominal"), cycles=6)
        df = res.summary
        return [float(np.max(res.trial(j).p)) / BAR for j in range(1, 7)], df

    fitted, df = peaks(True)
    assert max(fitted[1:]) <= 97.0 + 0.5, fitted
    within = df[(df["e_x_max"] <= 0.1) & (df["e_p_max"] <= 1.0)]["cycle"]
    assert len(within) and int(within.iloc[0]) <= 5, df[["cycle", "e_x_max", "e_p_max", "proposal"]]
    nominal, _ = peaks(False)      # not vacuous: the nominal model's learner breaks the ceiling
    assert max(nominal[1:]) > 97.0 + 0.5, nominal


@pytest.mark.slow
def test_a_model_fitted_within_a_tenth_of_the_tolerance_is_polished_as_an_exact_one(tmp_path):
    """A melt 30 % stiffer than the model's, its K_melt fitted: the polish judged the fitted model as a mismatched
    one (at most the paper's step, J to fall by 1 %), which left e_x at 0.102-0.104 mm from cycle 4 to 20.  Fitted
    to within a tenth of the tolerance it is judged as exact: within at cycle 4, J never up."""
    from ilc.api import run

    stiff = {"mould.K_melt": "1.95 GPa"}
    res = run(PAPER, cycles=5, out=tmp_path / "run",
              overrides={"plant": {"parameters": stiff}, "model": {"parameters": {}, "fit": {"parameters": FIT}},
                         "ilc": {"eta": "auto"}, "expect": None})
    f = res.model_fit
    assert f["used"] and f["rms_after_mm_bar"][0] <= 0.01 and f["rms_after_mm_bar"][1] <= 0.1
    assert f["factor"]["mould.K_melt"] == pytest.approx(1.3, rel=1e-3)
    df = res.summary
    within = df[(df["e_x_max"] <= 0.1) & (df["e_p_max"] <= 1.0)]["cycle"]
    assert len(within) and int(within.iloc[0]) <= 4, df[["cycle", "e_x_max", "e_p_max", "proposal"]]
    J = df["J"].to_numpy()
    assert all(b <= a * 1.01 for a, b in zip(J[1:], J[2:])), J


def test_validate_refuses_a_fitted_parameter_the_model_sets_to_zero(tmp_path):
    import yaml

    from ilc.campaign.checks import validate_campaign

    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"name": "c", "extends": str(PAPER), "model": {
        "parameters": {"mould.K_melt": "0 GPa"}, "fit": {"parameters": ["drive.T_0", "mould.K_melt"]}}}))
    problems = list(validate_campaign(path))
    assert any(": model.fit.parameters[1]: expected a parameter the fit can scale" in p and "'mould.K_melt' set to 0"
               in p for p in problems), problems


def test_the_machines_safety_check_predicts_with_the_fitted_model(monkeypatch):
    """On a machine (ilc.machine) every feedforward is checked on the model before it is written: with model.fit,
    on the model fitted to cycle 1 (the runner hands the learner's parameters to the machine)."""
    from ilc.machine import safety
    from ilc.machine.safety import UnsafeFeedforward, check_feedforward
    from ilc.plant.factory import open_plant
    from ilc.runs.session import prepare

    # no feedforward: the nominal model peaks at 87.5 bar, one with a melt 30 % stiffer at 89.5 bar
    c = prepare(PAPER, overrides={"expect": None})
    # the machine's plant.safety.p_max, set where the two models part (an FMU plant has no safety keys)
    monkeypatch.setattr(safety, "limits", lambda campaign: (88.5 * BAR, None))
    ref, ctl = _loop(c)
    u = np.zeros(ref.N)
    with open_plant(c.model, ref.T_a) as model:
        nominal = check_feedforward(u, 1, c, ref, ctl, model)
        assert nominal < 88.5 * BAR
        stiff = {**c.model.parameters, "mould.K_melt": 1.95e9}
        with pytest.raises(UnsafeFeedforward, match=r"the model predicts 89\.\d+ bar .* above p_max = 88\.5 bar"):
            check_feedforward(u, 1, c, ref, ctl, model, stiff)
