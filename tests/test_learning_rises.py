"""eta auto's J without rises (issue 17: "J never up by more than 1 % without noise"), on the LTI FMU.

Two rules are checked against an independent computation:

* a re-linearisation moves the cost's phase switch (eq. 8) only where the trial's J on the new
  definition is at most the larger of its J on the old one and the J recorded last
  (:meth:`Learner._cost_switch_kept`); J is recomputed here from the raised-cosine phase weights
  written out anew, not from :mod:`ilc.learning.update`;
* a step the model foresees raising J gets a second step on the model along its own trial
  (:meth:`ModelLineSearch.through`, rule ``through``): the two sent as one lower the *measured* J
  of the plant (the exact model), where the first alone raised it.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest

from ilc.learning.metrics import cycle_metrics
from ilc.learning.policy import cost_switch as _COST_SWITCH
from ilc.learning.stepsize import RULES
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)
from tests.test_learning import _lti_campaign


@contextmanager
def _learning(c, cycles):
    """Trial -> Learner.observe for ``cycles`` cycles, the model kept open: ``(steps, trials, learner)``."""
    from ilc.learning.policy import Learner
    from ilc.loop.controller import SwitchedController
    from ilc.loop.reference import references
    from ilc.loop.trial import run_trial
    from ilc.plant.factory import open_plant

    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    with open_plant(c.plant, ref.T_a) as plant:
        learner = Learner(c, ref, plant, ctl)
        u, steps, trials = np.zeros(ref.N), [], []
        for j in range(1, cycles + 1):
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u, parameters=c.plant.parameters)
            assert trial.ok and trial.k_switch is not None, trial.message
            steps.append(learner.observe(j, trial)), trials.append(trial)
            u = steps[-1].u_next
        yield steps, trials, learner


def _J(trial, c, k_switch: int) -> float:
    """J = sum q_x r e_x^2 + q_p s e_p^2 with eq. (8)'s phase weights smoothed by a raised cosine (written anew)."""
    width = c.ilc.transition / c.trajectories.T_a
    N = trial.x.size - 1
    k = np.arange(1, N + 1)      # entry i is output sample i + 1
    r = 0.5 * (1.0 + np.cos(np.pi * np.clip((k - (k_switch - 0.5)) / width + 0.5, 0.0, 1.0)))
    e_x = (trial.w_x[1:] - trial.x[1:]) * 1e3      # mm
    e_p = (trial.w_p[1:] - trial.p[1:]) * 1e-5     # bar
    return float(c.ilc.q_x * np.sum(r * e_x ** 2) + c.ilc.q_p * np.sum((1.0 - r) * e_p ** 2))


def test_a_relinearisation_moves_the_cost_switch_only_where_the_trials_J_does_not_rise(
        tmp_path, linear_fmi2_fmu, monkeypatch):
    import ilc.learning.policy as policy

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"})
    with _learning(c, 4) as (steps, trials, learner):
        _switch_rule(c, steps, trials, learner, tmp_path, linear_fmi2_fmu, monkeypatch)


def _switch_rule(c, steps, trials, learner, tmp_path, linear_fmi2_fmu, monkeypatch):
    import ilc.learning.policy as policy

    trial, k0 = trials[-1], learner.k_cost
    # the independent J agrees with the learner's own at the switch in force
    assert _J(trial, c, k0) == pytest.approx(cycle_metrics(trial, learner.weights).J, rel=1e-9)
    J_at = {k: _J(trial, c, k) for k in range(k0 - 3, k0 + 4)}
    outcomes = set()
    for J_ref in (0.0, J_at[k0] * 1.5):
        for k in J_at:
            learner.k_cost, learner.weights = k0, learner.weights_for(k0)
            monkeypatch.setattr(policy, "cost_switch", lambda *a, k=k: k)    # the trial "switched" at k
            learner._linearise(trial, 5, J_ref=J_ref)
            moved = J_at[k] <= max(J_at[k0], J_ref)
            assert learner.k_cost == (k if moved else k0), (k, J_ref, J_at)
            # the weights (and the solver built with them) are the kept definition's
            assert cycle_metrics(trial, learner.weights).J == pytest.approx(J_at[learner.k_cost], rel=1e-9)
            assert learner.solver.weights is learner.weights
            outcomes.add(moved)
    assert outcomes == {True, False}, J_at      # both branches were taken
    # without a J to compare with (the first linearisation, a moved switch-over) it follows the trial
    k_up = max(J_at, key=J_at.get)
    learner.k_cost, learner.weights = k0, learner.weights_for(k0)
    monkeypatch.setattr(policy, "cost_switch", lambda *a: k_up)
    learner._linearise(trial, 5)
    assert learner.k_cost == k_up
    # and with a fixed eta (the paper's math) it always follows the trial
    fixed = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": 0.15})
    monkeypatch.setattr(policy, "cost_switch", _COST_SWITCH)
    with _learning(fixed, 2) as (_, _, lf):
        monkeypatch.setattr(policy, "cost_switch", lambda *a: k_up)
        lf._linearise(trial, 3, J_ref=0.0)
        assert lf.k_cost == k_up


def test_a_step_foreseen_to_raise_J_is_carried_through_by_a_second_step_on_the_model(tmp_path, linear_fmi2_fmu):
    """The first step overshoots (3 x the update: J rises on the plant); the second, linearised along the
    first's model trial, brings the two below the base's J, as predicted, measured on the plant."""
    from ilc.loop.trial import run_trial

    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto"})
    with _learning(c, 2) as (steps, trials, learner):
        _through(c, trials[-1], learner)


def _through(c, base, learner):
    from ilc.loop.trial import run_trial

    search = learner._search()
    base_model = search.base(base.u_ff)
    g = learner._directions(base, own=False)[0]
    u1 = base.u_ff + 3.0 * g
    mt1 = search.model_trial(u1)
    J_base = cycle_metrics(base, learner.weights).J
    J1 = cycle_metrics(mt1, learner.weights).J
    assert J1 > 1.5 * J_base, (J1, J_base)    # the first step alone raises J (the model is the plant)
    learner._free = False
    two = search.through(base, base_model, u1, mt1, learner._model_step, 1.0, None, 0.99 * J_base,
                         learner.gain)
    assert two is not None
    u, mt, J_pred, _ = two
    assert J_pred <= 0.99 * J_base
    # on the plant (the model itself here): what was predicted, below the base
    ref = learner.ref
    measured = run_trial(learner.model, learner.controller, ref.t, ref.w_x, ref.w_p, u,
                         parameters=c.plant.parameters)
    J_meas = cycle_metrics(measured, learner.weights).J
    assert J_meas == pytest.approx(J_pred, rel=1e-6)
    assert J_meas < J_base
    # nothing below J_max: None (the caller keeps the paper's step)
    assert search.through(base, base_model, u1, mt1, learner._model_step, 1.0, None, 1e-12 * J_base,
                          learner.gain) is None
    assert "through" in RULES


def test_a_resumed_run_keeps_the_cost_switch_in_force(tmp_path, linear_fmi2_fmu, monkeypatch):
    """The switch a re-linearisation kept is the summary's ``k_cost``; resume takes it from there, so the resumed
    run equals the uninterrupted one also where the switch differs from the one its last trial says."""
    import pandas as pd

    import ilc.learning.policy as policy
    from ilc.runs.runner import run_campaign
    from ilc.runs.session import resume
    from ilc.runs.store import RunStore

    # the trial "switches" a few samples later or earlier, by a function of its feedforward (the same in both
    # runs): a definition that moves to and fro, as the floor's one-sample moves do
    def shifted(c, ref, trial):
        return _COST_SWITCH(c, ref, trial) + (3 if int(np.abs(trial.u_ff).sum() * 1e3) % 2 else -3)

    monkeypatch.setattr(policy, "cost_switch", shifted)
    c = _lti_campaign(tmp_path, linear_fmi2_fmu(n=2, q=2), {"eta": "auto", "relinearise": 1, "cycles": 8})
    whole = run_campaign(c)
    # broken after cycle 5, whose switch is kept (asserted below)
    first = run_campaign(c.model_copy(update={"ilc": c.ilc.model_copy(update={"cycles": 5})}),
                         RunStore.create(tmp_path, "lti", c.model_dump(mode="json"), {}, run_dir=tmp_path / "run"))
    assert len(first.summary) == 5
    resumed = resume(tmp_path / "run", cycles=8)
    cols = [col for col in whole.summary.columns if col not in ("wall_s", "outcome")]
    pd.testing.assert_frame_equal(resumed.summary[cols], whole.summary[cols], check_exact=True)
    # not vacuous: in some linearised cycle the switch in force is not the one that cycle's trial says
    rows, ref = whole.summary, _references(c)
    kept = [int(j) for j, lin, k in zip(rows["cycle"], rows["linearised"], rows["k_cost"])
            if lin and int(k) != shifted(c, ref, whole.trial(int(j)))]
    assert 5 in kept, (kept, rows[["cycle", "k_cost", "step_rule"]])
    # and J never rose by more than 1 % from one cycle to the next on this exact model
    J = (rows["J_ex"] + rows["J_ep"]).to_numpy()
    assert all(b <= 1.01 * a for a, b in zip(J, J[1:])), J


def _references(c):
    """The campaign's references (cost_switch takes them)."""
    from ilc.loop.reference import references
    return references(c)
