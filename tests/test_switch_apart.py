"""eta auto refuses a model that switches over apart from the machine (issue 17: ceilings that hold on the plant).

A cavity 10 % larger than the model's fills 125 ms later: the model's pressure overshoot (59 ms from its
switch-over to its first maximum) and the machine's do not overlap, and the sample-wise prediction of the
machine's peak misses it (predicted 96.6 bar, measured 102.0 bar under a 98 bar ceiling; a 10 % smaller cavity
reached 108.8 bar under 97 bar).  Without ``model.fit`` eta auto fits the model to cycle 1 with the cavity
(``ilc.learning.fit.apart_fit``): no longer apart, the run learns and the ceiling holds.  Where the fit cannot
bring the model to the machine, or with ``model.fit: false``, the run stops after cycle 1 with an error that says
why and what to do.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "campaigns" / "paper.yaml"
CAVITY = {"mould.V_cav": "72.6 cm^3"}      # the FMU's is 66 cm^3
CEILING = {"p_max": "98 bar", "u_limits": True}


@pytest.fixture(autouse=True)
def _fmu(injection_fmu):
    """Every test here runs the project's FMU: built (once) first."""


def _overrides(plant, fit=None, **ilc):
    """``fit``: the names model.fit fits, False for ``model.fit: false``, None for no model.fit."""
    model = {"parameters": {}, **({"fit": {"parameters": fit} if fit else fit} if fit is not None else {})}
    return {"plant": {"parameters": plant}, "model": model, "ilc": {"eta": "auto", **ilc}, "expect": None}


def _first_trials(plant):
    """The machine's and the model's trial with no feedforward (cycle 1)."""
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant
    from ilc.runs.session import prepare

    c = prepare(PAPER, overrides=_overrides(plant))
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    out = []
    for spec in (c.plant, c.model):
        with open_plant(spec, ref.T_a) as p:
            out.append(run_trial(p, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), parameters=spec.parameters))
    return out


def test_the_switch_over_apart_is_measured_against_the_models_overshoot():
    from ilc.learning.policy import switch_apart

    machine, model = _first_trials(CAVITY)
    k_mach, k_model, lead = switch_apart(machine, model)
    assert (k_mach, k_model) == (machine.k_switch, model.k_switch)
    assert k_mach - k_model > 100                      # the larger cavity fills later: 125 samples of 1 ms
    # the lead is where the model's pressure first falls after its switch-over (an independent count)
    p = model.p[k_model:]
    first_fall = next(i for i in range(len(p) - 1) if p[i + 1] < p[i])
    assert lead == first_fall and 40 <= lead <= 90
    # a melt 15 % stiffer switches over 13 ms earlier: within the overshoot, not apart
    machine, model = _first_trials({"mould.K_melt": "1.725 GPa"})
    assert machine.k_switch != model.k_switch and switch_apart(machine, model) is None


def test_eta_auto_stops_after_cycle_1_on_a_model_apart_and_says_why(tmp_path):
    """With model.fit: false (the model as given, never fitted)."""
    from ilc.api import run
    from ilc.runs.outcome import LEARNING_FAILED

    res = run(PAPER, overrides=_overrides(CAVITY, fit=False, constraints=CEILING), out=tmp_path / "run", cycles=4)
    assert res.outcome.status == LEARNING_FAILED
    msg = res.outcome.message
    assert "cycle 1" in msg and "125 ms later" in msg and "59 ms" in msg, msg
    assert "model.fit" in msg and "mould.V_cav" in msg and "ilc.eta" in msg, msg
    assert list(res.summary["cycle"]) == [1]        # cycle 1 is kept; no learned step was sent
    row = res.summary.iloc[0]                       # with its errors, measured as any cycle's
    assert row["e_x_max"] > 1.0 and row["J"] == pytest.approx(row["J_ex"] + row["J_ep"], rel=1e-12)
    assert float(np.max(res.trial(1).p)) / 1e5 < 98.0


def test_fitted_to_cycle_1_the_model_is_no_longer_apart_and_the_ceiling_holds(tmp_path):
    from ilc.api import run
    from ilc.runs.outcome import COMPLETED

    res = run(PAPER, overrides=_overrides(CAVITY, fit=["mould.V_cav"], constraints=CEILING), out=tmp_path / "run",
              cycles=5)
    assert res.outcome.status == COMPLETED, res.outcome.message
    assert res.model_fit["used"] and res.model_fit["factor"]["mould.V_cav"] == pytest.approx(1.1, rel=0.01)
    peaks = [float(np.max(res.trial(j).p)) / 1e5 for j in range(2, 6)]
    assert max(peaks) <= 98.0 + 0.5, peaks
    J = res.summary["J"].to_numpy()
    assert J[-1] < 0.05 * J[0], J                 # it learns


def test_without_model_fit_eta_auto_fits_the_cavity_and_the_ceiling_holds(tmp_path):
    """No model.fit: the model apart after cycle 1 is fitted to it with the cavity (apart_fit), said in the log's
    record (model_fit.json, its reason), and learns under the ceiling."""
    import json

    from ilc.api import run
    from ilc.learning.fit import APART_FIT_PARAMETERS, APART_FIT_WHY, FIT_FILE
    from ilc.runs.outcome import COMPLETED

    res = run(PAPER, overrides=_overrides(CAVITY, constraints=CEILING), out=tmp_path / "run", cycles=5)
    assert res.outcome.status == COMPLETED, res.outcome.message
    fit = json.loads((tmp_path / "run" / FIT_FILE).read_text())
    assert fit["default"] == APART_FIT_WHY and fit["used"] and list(fit["nominal"]) == list(APART_FIT_PARAMETERS)
    assert fit["factor"]["mould.V_cav"] == pytest.approx(1.1, rel=0.01), fit["factor"]
    peaks = [float(np.max(res.trial(j).p)) / 1e5 for j in range(2, 6)]
    assert max(peaks) <= 98.0 + 0.5, peaks
    J = res.summary["J"].to_numpy()
    assert J[-1] < 0.05 * J[0], J


def test_a_machine_the_fit_cannot_reach_is_still_refused_and_the_error_says_what_was_fitted(tmp_path):
    """Cavity 10 % larger and friction five times the model's (a part the fit does not name): the fit with the
    cavity misses cycle 1, is not used, and the model stays apart: refused after cycle 1, the fit in the message."""
    from ilc.api import run
    from ilc.runs.outcome import LEARNING_FAILED

    res = run(PAPER, overrides=_overrides({**CAVITY, "ram.d": "1e5 N*s/m"}, constraints=CEILING),
              out=tmp_path / "run", cycles=3)
    assert res.outcome.status == LEARNING_FAILED
    msg = res.outcome.message
    assert "eta auto after cycle 1: the learning model switches over" in msg and \
        "even after the fit with the cavity (the model fitted to cycle 1 (" in msg and "mould.V_cav x" in msg, msg
    assert "a part the fit does not name" in msg and "name the parts in model.fit" in msg, msg
    assert list(res.summary["cycle"]) == [1]


def test_a_run_branched_onto_eta_auto_is_checked_too(tmp_path):
    """A fixed-eta run on the larger cavity, branched with eta auto: fitted with the cavity on resuming, as the first
    cycle would have been (recorded in the branch), and learning goes on; with model.fit: false refused, said as a
    learning failure of the resume, no cycle run."""
    import json

    import yaml

    from ilc.api import run
    from ilc.learning.fit import APART_FIT_WHY, FIT_FILE
    from ilc.runs.outcome import COMPLETED, LEARNING_FAILED
    from ilc.runs.session import branch

    ov = _overrides(CAVITY, constraints=CEILING)
    ov["ilc"]["eta"] = 0.15
    first = run(PAPER, overrides=ov, out=tmp_path / "fixed", cycles=2)
    assert first.outcome.status == COMPLETED
    path = tmp_path / "fixed" / "campaign.yaml"
    c = yaml.safe_load(path.read_text())
    c["ilc"]["eta"] = "auto"
    path.write_text(yaml.safe_dump(c))
    res = branch(tmp_path / "fixed", out=tmp_path / "auto", cycles=3)
    assert res.outcome.status == COMPLETED, res.outcome.message
    fit = json.loads((tmp_path / "auto" / FIT_FILE).read_text())
    assert fit["default"] == APART_FIT_WHY and fit["used"] and fit["cycle"] == 1, fit
    assert list(res.summary["cycle"]) == [1, 2, 3]

    c["model_fit"] = {"parameters": [], "range": 4.0}     # model.fit: false, as the resolved campaign says it
    path.write_text(yaml.safe_dump(c))
    res = branch(tmp_path / "fixed", out=tmp_path / "off", cycles=4)
    assert res.outcome.status == LEARNING_FAILED
    assert res.outcome.message.startswith("resuming after cycle 2: eta auto after cycle 1: the learning model "
                                          "switches over"), res.outcome.message
    assert list(res.summary["cycle"]) == [1, 2]


def test_a_model_that_never_switches_over_where_the_machine_does_is_refused(tmp_path):
    """A model whose leakage is a hundred times the machine's: its pressure stays at 20 bar, the machine's reaches
    sp.  (The converse, a machine that never reaches sp, is refused before: switch.cost cannot be placed.)"""
    from ilc.api import run
    from ilc.learning.policy import switch_apart
    from ilc.runs.outcome import LEARNING_FAILED

    ov = _overrides({})
    ov["model"]["parameters"] = {"pump.G_p": "9.3e-10 m^5/(N*s)"}
    res = run(PAPER, overrides=ov, out=tmp_path / "run", cycles=3)
    assert res.outcome.status == LEARNING_FAILED
    assert ("the machine switches over at 1.501 s, the learning model does not (its pressure never reaches sp = "
            "77 bar)" in res.outcome.message), res.outcome.message
    machine, model = _first_trials({"pump.G_p": "9.3e-10 m^5/(N*s)"})     # the same pair, the other way round
    assert machine.k_switch is None and switch_apart(model, machine) == (model.k_switch, None, 0)


def test_a_fixed_eta_on_a_model_apart_runs_and_ilc_run_warns(tmp_path):
    """A fixed eta is the user's choice and is not refused; ``ilc run`` says what the model misses."""
    import json
    import subprocess
    import sys

    import yaml

    from ilc.learning.policy import NOTICE_FILE

    campaign = tmp_path / "c.yaml"
    campaign.write_text(yaml.safe_dump({"name": "cavity", "extends": str(PAPER), "plant": {"parameters": CAVITY},
                                        "model": {"parameters": {}}, "ilc": {"eta": 0.15, "cycles": 2},
                                        "expect": None}))
    r = subprocess.run([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(tmp_path / "run"),
                        "--no-report"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "warning: cycle 1: the learning model switches over at 1.501 s, the machine at 1.626 s (125 ms later)" \
        in r.stderr, r.stderr
    assert json.loads((tmp_path / "run" / NOTICE_FILE).read_text())["cycle"] == 1
    # the model that is the machine's: no warning, no file
    campaign.write_text(yaml.safe_dump({"name": "same", "extends": str(PAPER), "ilc": {"eta": 0.15, "cycles": 2},
                                        "expect": None}))
    r = subprocess.run([sys.executable, "-m", "ilc.cli", "run", str(campaign), "--out", str(tmp_path / "same"),
                        "--no-report"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0 and "switches over" not in r.stderr, r.stderr
    assert not (tmp_path / "same" / NOTICE_FILE).exists()


def test_a_machine_that_never_reaches_sp_stops_after_cycle_1_with_the_cycle_kept(tmp_path):
    """The converse: the machine's pressure stays at 20 bar, so the cost's phase switch cannot be placed.  The run
    used to end with no directory at all (the shot lost); now cycle 1 is kept and the outcome says why."""
    from ilc.api import run
    from ilc.runs.outcome import LEARNING_FAILED

    res = run(PAPER, overrides=_overrides({"pump.G_p": "9.3e-10 m^5/(N*s)"}), out=tmp_path / "run", cycles=3)
    assert res.outcome.status == LEARNING_FAILED
    assert "switch.cost: expected the linearised trial to reach sp = 77 bar" in res.outcome.message
    assert list(res.summary["cycle"]) == [1] and res.summary["p_peak_bar"].iloc[0] < 30.0


def test_under_a_ceiling_eta_auto_fits_the_model_by_default_and_warns_where_it_cannot(tmp_path):
    """eta auto under p_max on a mismatched model (a drive twice as slow) fits the default parameters to cycle 1
    without model.fit (ilc.learning.fit.default_fit): the drive's time constants come out about twice the model's,
    and no warning.  With model.fit: false it holds the ceiling on the model as given and says so once, after
    cycle 1; where the machine differs in a part the default fit does not name (friction x5) the fit is not used and
    the warning says that; on the machine's own model, or with a fixed eta, nothing is fitted."""
    import json

    from ilc.api import run
    from ilc.learning.fit import DEFAULT_FIT_PARAMETERS, FIT_FILE
    from ilc.learning.policy import NOTICE_FILE

    slow = {"drive.T_0": "0.04 s", "drive.T_1": "0.06 s"}     # the FMU's: 0.02 s, 0.03 s
    res = run(PAPER, overrides=_overrides(slow, constraints=CEILING), out=tmp_path / "default", cycles=2)
    assert not (tmp_path / "default" / NOTICE_FILE).exists()
    fit = json.loads((tmp_path / "default" / FIT_FILE).read_text())
    assert fit["default"] and fit["used"] and list(fit["nominal"]) == list(DEFAULT_FIT_PARAMETERS), fit
    assert fit["factor"]["drive.T_0"] == pytest.approx(2.0, rel=0.1) and \
        fit["factor"]["drive.T_1"] == pytest.approx(2.0, rel=0.1), fit["factor"]
    assert res.model_fit == fit and len(res.summary) == 2

    off = _overrides(slow, constraints=CEILING)
    off["model"]["fit"] = False
    res = run(PAPER, overrides=off, out=tmp_path / "off", cycles=2)
    notice = json.loads((tmp_path / "off" / NOTICE_FILE).read_text())
    assert notice["cycle"] == 1 and "ilc.constraints.p_max = 98 bar is held on the learning model's predictions" \
        in notice["warning"] and "was not fitted to it" in notice["warning"], notice
    assert len(res.summary) == 2 and not (tmp_path / "off" / FIT_FILE).exists()     # a warning, not a refusal

    run(PAPER, overrides=_overrides({"ram.d": "1e5 N*s/m"}, constraints=CEILING), out=tmp_path / "friction",
        cycles=2)
    fit = json.loads((tmp_path / "friction" / FIT_FILE).read_text())
    notice = json.loads((tmp_path / "friction" / NOTICE_FILE).read_text())
    assert fit["default"] and not fit["used"], fit
    assert "its fit (drive.T_0, drive.T_1, mould.K_melt" in notice["warning"] and "did not match cycle 1" \
        in notice["warning"], notice

    run(PAPER, overrides={"ilc": {"eta": "auto", "constraints": CEILING}, "expect": None}, out=tmp_path / "same",
        cycles=2)
    assert not (tmp_path / "same" / NOTICE_FILE).exists() and not (tmp_path / "same" / FIT_FILE).exists()
    run(PAPER, overrides=_overrides(slow, constraints=CEILING, eta=0.15), out=tmp_path / "fixed", cycles=2)
    assert not (tmp_path / "fixed" / FIT_FILE).exists()




