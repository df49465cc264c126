"""The learning policy through the runner, on a small linear FMU: the fast tier's campaigns.

What the slow acceptance runs (tests/test_campaigns.py, 4 s cycles of the
injection unit) show of the policy, each in a fraction of a second: 100
samples of a second-order linear plant (FMI 2.0, tests/fmus), in memory.
Outlier rejection, the re-linearisation schedule, the input limits, the
divergence guard and resume are checked against what the policy says
(:mod:`ilc.learning.policy`), not against recorded numbers.
"""

from __future__ import annotations

import textwrap

import numpy as np
import pandas as pd
import pytest

from ilc.campaign import load_campaign
from ilc.runs.runner import run_campaign
from ilc.runs.session import resume
from ilc.runs.store import RunStore
from tests.fmus.build import linear_start_values
from tests.fmus.fixtures import linear_fmi2_fmu  # noqa: F401 (fixture)

#: x'' = -4 x - x' + u: a mass on a spring, the ram position x = y1 (m), its speed y2 in the p role
PLANT = linear_start_values([[0.0, 1.0], [-4.0, -1.0]], [0.0, 1.0], np.eye(2))


def _mapping(params: dict) -> str:
    return "{" + ", ".join(f"{k}: {v}" for k, v in params.items()) + "}"


def campaign(tmp_path, fmu, ilc="{}", extra=""):
    params = "\n".join(f"    {k}: {v}" for k, v in PLANT.items())
    path = tmp_path / "small.yaml"
    path.write_text(textwrap.dedent("""
        name: small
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
          x: {{start: 0 mm, segments: [{{ramp: 20 mm/s, until: 1 s}}], smooth: 100 ms}}
          p: {{start: 0 bar, steps: []}}
        switch: {{sp: 77 bar, cost: 0.5 s}}     # y2 (a speed) never reaches sp: position control throughout
        controller: {{K_px: 1 1/min/mm, K_pp: 1 1/min/bar, u_min: -2000 1/min, u_max: 2000 1/min}}
        ilc: {ilc}
        """).format(fmu=fmu, params=params, ilc=ilc) + textwrap.dedent(extra))
    return load_campaign(path)


@pytest.fixture
def fmu(linear_fmi2_fmu):
    return linear_fmi2_fmu(n=2, q=2)


def test_an_exact_model_learns_and_the_cost_falls_every_cycle(tmp_path, fmu):
    """A linear plant is its own exact linearisation: with eta <= 1 the norm-optimal
    update cannot raise the cost (eq. 10-13), so J falls at every cycle."""
    res = run_campaign(campaign(tmp_path, fmu, "{cycles: 6, relinearise: 0, eta: 0.5}"))
    df = res.summary
    assert not res.stopped and len(df) == 6
    J = (df.J_ex + df.J_ep).to_numpy()
    assert np.all(np.diff(J) < 0), J
    assert J[-1] < 1e-2 * J[0]              # eta = 0.5 on an exact model: about halved per cycle
    assert list(df.linearised) == [True] + [False] * 5      # relinearise: 0 = once, after cycle 1


def test_relinearisation_follows_the_schedule(tmp_path, fmu):
    df = run_campaign(campaign(tmp_path, fmu, "{cycles: 8, relinearise: 3}")).summary
    assert list(df.cycle[df.linearised]) == [1, 4, 7]


def test_an_outlier_is_recorded_but_not_learned_from(tmp_path, fmu):
    """A faulty shot (cycle 4: the plant's input gain halved) is rejected: the next
    cycle repeats cycle 4's feedforward, and the cost is back where it was."""
    faulty = "disturbances:\n  - {kind: parameters, cycles: [4], parameters: {x0_1: 0.01}}\n"
    res = run_campaign(campaign(tmp_path, fmu, "{cycles: 6, relinearise: 0, reject: 3}", faulty))
    df = res.summary.set_index("cycle")
    J = df.J_ex + df.J_ep
    recent = np.median(J.loc[1:3])              # the median of the learned cycles before it
    assert J[4] > 3 * recent                    # the faulty cycle (the ram 10 mm off) is an outlier ...
    assert list(df.learned) == [True, True, True, False, True, True]    # ... and only it is rejected
    np.testing.assert_array_equal(res.trial(5).u_ff, res.trial(4).u_ff)   # not learned from
    # deterministic: cycle 5 is the cycle 4 that a run without the fault would have had
    clean = run_campaign(campaign(tmp_path, fmu, "{cycles: 4, relinearise: 0}")).summary.set_index("cycle")
    assert J[5] == clean.J_ex[4] + clean.J_ep[4]
    kept = run_campaign(campaign(tmp_path, fmu, "{cycles: 5, relinearise: 0}", faulty)).summary
    assert kept.learned.all()                    # without ilc.reject every cycle is learned from


def test_the_update_stays_within_the_input_limits(tmp_path, fmu):
    """u_max far below what tracking needs: every learned feedforward is clipped to it."""
    free = campaign(tmp_path, fmu, "{cycles: 4, relinearise: 0, eta: 1}")
    limit = 0.3 * np.abs(run_campaign(free).feedforward).max()
    tight = free.model_copy(update={"controller": free.controller.model_copy(
        update={"u_min": -limit, "u_max": limit})})
    res = run_campaign(tight)
    for j in range(2, 5):
        u_ff = res.trial(j).u_ff
        assert np.all(np.abs(u_ff) <= limit) and np.isclose(np.abs(u_ff).max(), limit), j
    assert np.all(np.abs(res.feedforward) <= limit)


def test_divergence_stops_the_run_with_every_cycle_kept(tmp_path, fmu):
    """The learning model believes the input gain 50x smaller than it is, and eta = 1:
    every update overshoots (by about 10x, the feedback taking some), so J grows
    geometrically until the guard stops it."""
    wrong = f"model: {{parameters: {_mapping(PLANT | {'b_2': 0.02})}}}\n"
    res = run_campaign(campaign(tmp_path, fmu, "{cycles: 12, relinearise: 0, eta: 1, q_u: 1.0e-9}", wrong))
    assert res.stopped.startswith("learning diverged at cycle ")
    n = len(res.summary)
    J = (res.summary.J_ex + res.summary.J_ep).to_numpy()
    assert 2 <= n < 12 and J[-1] > 10 * J.min()            # ilc.divergence = 10 x the best J
    assert J[-2] <= 10 * J.min()                             # and it stopped at the first such cycle


def test_a_diverged_run_records_why_and_is_not_resumed(tmp_path, fmu):
    """The runner writes the outcome once (the stopping row, meta.json); resume reads it."""
    from ilc.errors import RunError
    from ilc.runs.session import create_store

    wrong = f"model: {{parameters: {_mapping(PLANT | {'b_2': 0.02})}}}\n"
    c = campaign(tmp_path, fmu, "{cycles: 12, relinearise: 0, eta: 1, q_u: 1.0e-9}", wrong)
    res = run_campaign(c, create_store(c, tmp_path / "run"))
    n = len(res.summary)
    assert res.outcome.status == "diverged" and res.outcome.cycle == n and res.stopped == res.outcome.message
    assert res.summary["outcome"].iloc[-1] == "diverged" and res.summary["outcome"].iloc[:-1].isna().all()
    meta = RunStore.open(tmp_path / "run").meta["outcome"]
    assert meta == {"status": "diverged", "message": res.outcome.message, "cycle": n}
    with pytest.raises(RunError, match=rf"stopped at cycle {n} because learning diverged \(learning diverged at"):
        resume(tmp_path / "run", cycles=14)


def test_a_finished_run_above_the_factor_resumes(tmp_path, fmu):
    """divergence_cycles: 3 and the run ends after the first cycle above the factor: it completed
    (the guard needs three in a row), so a resume carries on; the last row alone would say diverged."""
    wrong = f"model: {{parameters: {_mapping(PLANT | {'b_2': 0.02})}}}\n"
    ilc = "{{cycles: {}, relinearise: 0, eta: 1, q_u: 1.0e-9, divergence_cycles: 3}}"
    probe = run_campaign(campaign(tmp_path, fmu, ilc.format(12), wrong))
    J = (probe.summary.J_ex + probe.summary.J_ep).to_numpy()
    above = int(np.argmax(J > 10 * np.minimum.accumulate(J))) + 1      # the first cycle above 10 x the best
    assert above >= 2 and probe.outcome.status == "diverged" and probe.outcome.cycle == above + 2

    from ilc.runs.session import create_store

    c = campaign(tmp_path, fmu, ilc.format(above), wrong)
    first = run_campaign(c, create_store(c, tmp_path / "run"))
    last = first.summary.iloc[-1]
    assert first.outcome.status == "completed" and last["outcome"] == "completed"
    assert last["J"] > 10 * first.summary["J"].min()                # above the factor, and finished
    more = resume(tmp_path / "run", cycles=above + 1)
    assert more.outcome.status == "completed" and len(more.summary) == above + 1
    # the same cycles as the run that went on without a break (up to its divergence)
    np.testing.assert_array_equal(more.summary["J"].to_numpy(), J[: above + 1])


def test_a_store_that_fails_stops_the_run_as_interrupted(tmp_path, fmu, monkeypatch):
    """Cycle j is stored while cycle j+1 runs: a failure to store it still stops the run, with the
    error it raised, every cycle before it on disk and the outcome interrupted."""
    from ilc.errors import RunError
    from ilc.runs.session import create_store

    c = campaign(tmp_path, fmu, "{cycles: 6, relinearise: 0}")
    store = create_store(c, tmp_path / "run")
    real = RunStore.write_cycle

    def full_disk(self, j, *args):
        if j == 3:
            raise RunError("disk full (test)")
        return real(self, j, *args)

    monkeypatch.setattr(RunStore, "write_cycle", full_disk)
    with pytest.raises(RunError, match=r"disk full \(test\)"):
        run_campaign(c, store)
    back = RunStore.open(tmp_path / "run")
    assert back.completed_cycles() == 2
    assert back.meta["outcome"]["status"] == "interrupted" and back.meta["outcome"]["cycle"] == 2
    assert "RunError: disk full (test)" in back.meta["outcome"]["message"]


def test_a_resumed_run_equals_an_uninterrupted_one(tmp_path, fmu):
    """Resume rebuilds the learning state from the stored run (re-linearised along the
    stored trial): the same rows and feedforwards as one run without a break."""
    c = campaign(tmp_path, fmu, "{cycles: 7, relinearise: 3}")
    whole = run_campaign(c)
    first = run_campaign(c.model_copy(update={"ilc": c.ilc.model_copy(update={"cycles": 5})}),
                         RunStore.create(tmp_path, "small", c.model_dump(mode="json"), {},
                                         run_dir=tmp_path / "run"))
    assert len(first.summary) == 5
    resumed = resume(tmp_path / "run", cycles=7)
    # the same frame, but for the wall times and the first run's end recorded on its last row
    cols = [col for col in whole.summary.columns if col not in ("wall_s", "outcome")]
    pd.testing.assert_frame_equal(resumed.summary[cols], whole.summary[cols], check_exact=True)
    assert resumed.summary["outcome"].tolist()[4:] == ["completed", pd.NA, "completed"]
    for j in (5, 6, 7):
        np.testing.assert_array_equal(resumed.trial(j).u_ff, whole.trial(j).u_ff)
    np.testing.assert_array_equal(resumed.feedforward, whole.feedforward)
