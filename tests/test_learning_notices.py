"""The warnings a learning run gives where its answer may not be what the user wants (issue 17: no silent stall).

* the pressure grazes sp before it switches over (``policy.switch_graze``): the switch-over, and J with it, jumps
  between cycles with changes of the feedforward far below the tolerance;
* learning is flat outside the tolerance (``Learner._flat_notice``): a step every cycle and J no longer falling;
* every warning of a run is kept in ``learning_notice.json`` (``notices``), not only the last.

The synthetic pressures test the rule against hand-made answers; the real-FMU runs are the two held-out points
where the benchmark met each (docs/learning.md), and the same points with the change the warning advises.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "campaigns" / "paper.yaml"
BAR = 1e5
SP = 77 * BAR


def _trial(p_bar: np.ndarray) -> SimpleNamespace:
    """What switch_graze reads of a trial: the pressure and the first sample at or above sp."""
    p = np.asarray(p_bar, dtype=float) * BAR
    hit = np.flatnonzero(p >= SP)
    return SimpleNamespace(p=p, k_switch=int(hit[0]) if hit.size else None)


def test_a_pressure_that_comes_within_half_a_bar_of_sp_and_falls_back_grazes_it():
    from ilc.learning.policy import switch_graze

    rise = np.linspace(60.0, 76.9, 101)                     # to 76.9 bar at sample 100
    dip = np.linspace(76.9, 76.4, 11)[1:]                   # falls back by 0.5 bar (samples 101-110)
    again = np.linspace(76.4, 78.0, 17)[1:]                 # and rises through sp later
    k, p_k, d = switch_graze(_trial(np.concatenate([rise, dip, again])), SP)
    assert k == 100 and p_k == pytest.approx(76.9 * BAR) and d == pytest.approx(0.5 * BAR)
    # a maximum 1 bar below sp is no graze; nor is a straight crossing; nor a run that never switches over
    low = np.concatenate([np.linspace(60, 76, 101), np.linspace(76, 75.5, 11)[1:], np.linspace(75.5, 78, 17)[1:]])
    assert switch_graze(_trial(low), SP) is None
    assert switch_graze(_trial(np.linspace(60.0, 80.0, 201)), SP) is None
    assert switch_graze(_trial(np.linspace(60.0, 76.0, 201)), SP) is None


def test_sensor_noise_on_a_straight_crossing_is_no_graze():
    from ilc.learning.policy import switch_graze

    rng = np.random.default_rng(3)
    for sigma in (0.1, 0.3, 1.0):
        p = np.linspace(60.0, 80.0, 2001) + rng.normal(0.0, sigma, 2001)
        assert switch_graze(_trial(p), SP) is None, sigma


def test_every_warning_of_a_run_is_kept(tmp_path):
    from ilc.learning.policy import NOTICE_FILE, Notice, notice_record

    class Store:
        path = tmp_path

        def read_json(self, name):
            return json.loads((tmp_path / name).read_text())

    store = Store()
    first = notice_record(store, [Notice(1, "flat", "first")])
    (tmp_path / NOTICE_FILE).write_text(json.dumps(first))
    second = notice_record(store, [Notice(8, "changed", "second")])
    assert (second["cycle"], second["warning"]) == (1, "first")
    assert second["notices"] == [{"cycle": 1, "kind": "flat", "warning": "first"},
                                 {"cycle": 8, "kind": "changed", "warning": "second"}]
    (tmp_path / NOTICE_FILE).write_text(json.dumps(second))
    assert notice_record(store, [Notice(8, "changed", "second")])["notices"] == second["notices"]   # resumed: not twice


def _notices(out: Path) -> list[dict]:
    from ilc.learning.policy import NOTICE_FILE

    f = out / NOTICE_FILE
    return json.loads(f.read_text())["notices"] if f.is_file() else []


def _ceiling_point(tmp_path, name, plant, cycles, **more):
    from ilc.api import run

    ov = {"plant": {"parameters": plant}, "model": {"parameters": {}},
          "ilc": {"eta": "auto", "constraints": {"p_max": "97 bar", "u_limits": True}}, "expect": None}
    for key, value in more.items():
        ov[key] = {**ov.get(key, {}), **value}
    res = run(PAPER, overrides=ov, out=tmp_path / name, cycles=cycles)
    return res, _notices(tmp_path / name)


def test_a_rise_as_the_switch_over_jumps_after_a_graze_is_warned_of_once():
    """Learner._graze_notice on two synthetic cycles: cycle 8 grazes sp (76.9 bar at sample 100, back to 76.4) and
    switches over at 116; cycle 9 switches over at 100 with J up 92 %: the warning, once, naming the graze."""
    from ilc.learning.metrics import CycleMetrics
    from ilc.learning.policy import Learner

    rise, dip, again = np.linspace(60.0, 76.9, 101), np.linspace(76.9, 76.4, 11)[1:], np.linspace(76.4, 78.0, 17)[1:]
    grazed = _trial(np.concatenate([rise, dip, again]))
    crossed = _trial(np.concatenate([np.linspace(60.0, 77.1, 101), np.full(26, 78.0)]))
    assert (grazed.k_switch, crossed.k_switch) == (116, 100)
    state = SimpleNamespace(c=SimpleNamespace(switch=SimpleNamespace(sp=SP)), ref=SimpleNamespace(T_a=1e-3),
                            _graze_said=False, _graze_last=None, _J=[], _k_last=None, _jumped=Learner._jumped)
    near = lambda J: CycleMetrics(J_ex=J, J_ep=0.0, e_x_max=0.11, e_p_max=1.2)     # noqa: E731 (within 3 x)
    assert Learner._graze_notice(state, grazed, 8, near(5.6)) == ""
    state._J.append(5.6)
    text = Learner._graze_notice(state, crossed, 9, near(10.8))
    assert text.startswith("cycle 9: J rose by 93 % as the switch-over moved from 0.116 s to 0.100 s: in cycle 8 the "
                           "pressure came to 76.90 bar at 0.100 s, 0.10 bar below sp = 77 bar, fell back by 0.50 bar"), text
    state._J.append(10.8)
    assert Learner._graze_notice(state, grazed, 10, near(5.6)) == ""          # once a run
    state._J.append(5.6)
    assert Learner._graze_notice(state, crossed, 11, near(10.8)) == ""


@pytest.mark.slow
def test_a_step_that_would_lower_the_pressure_below_sp_at_the_cost_switch_is_not_sent(injection_fmu, tmp_path):
    """Melt 25 % stiffer, drive x1.2, under 97 bar (fitted by default): the pressure's local maximum at the cost's
    phase switch is within 0.1 bar of sp.  The step chosen after cycle 7 used to lower it below sp on the model too
    (its trial switched over 24 ms later): the machine then flipped between switch-overs 18 ms apart, J between 3
    and 11 (rises at 9, 11 and 14, the tolerance never reached).  Such a candidate is refused now: no rise, no
    graze, and the tolerance by cycle 9 (0.15: 47)."""
    from ilc.learning.metrics import first_within_tolerance

    plant = {"drive.T_0": "24 ms", "drive.T_1": "36 ms", "mould.K_melt": "1.875 GPa"}
    res, notes = _ceiling_point(tmp_path, "graze", plant, 10)
    assert not [n for n in notes if "grazes sp" in n["warning"]], notes
    df = res.summary
    J = df["J"].to_numpy()
    assert not np.any(J[1:] > 1.01 * J[:-1]), J
    first = first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0)
    assert first is not None and first <= 9, df[["cycle", "J", "e_x_max", "e_p_max", "proposal"]]
    k_cost = df["k_cost"].to_numpy()
    # from cycle 7 on the machine switches over at the cost's phase switch (within 5 samples), every cycle
    assert all(abs(res.trial(c).k_switch - k_cost[c - 1]) <= 5 for c in range(7, 11)), \
        [(res.trial(c).k_switch, k_cost[c - 1]) for c in range(7, 11)]


@pytest.mark.slow
def test_a_floor_the_rules_left_outside_the_tolerance_is_reached_and_nothing_is_warned(injection_fmu, tmp_path):
    """Melt 10 % softer, leakage x2, under 97 bar (the model fitted by default): the rule-based step control stayed
    at J 0.609 from cycle 7 with e_x at 0.161 mm and warned that learning was flat.  The one step control prefers
    a candidate predicted within the tolerance that does not raise J beyond a tie: within by cycle 6 (measured: 5),
    and no flat-learning warning on a run that reaches the tolerance and stays."""
    plant = {"mould.K_melt": "1.35 GPa", "pump.G_p": "1.86e-11 m^5/(N*s)"}
    res, notes = _ceiling_point(tmp_path, "flat", plant, 10)
    assert not [n for n in notes if "flat" in n["warning"]], notes
    df = res.summary
    inside = ((df["e_x_max"] <= 0.1) & (df["e_p_max"] <= 1.0)).to_numpy()
    first = int(np.argmax(inside))
    assert inside[first] and first + 1 <= 6 and inside[first:].all(), df[["cycle", "e_x_max", "e_p_max"]]


def test_the_flat_warning_names_the_input_limit_where_the_feedforward_sits_at_it():
    """Where learning is flat with the feedforward at the controller's input limit (cavity +10 %: u_max on the 11-12
    samples before the switch-over, every step clipped to it), the warning says which limit, where and what to do,
    not the cost's transition; without the limit it gives the cost's advice as before."""
    from ilc.learning.policy import Learner
    from ilc.update.norm_optimal import Weights
    from ilc.units import TO_ENG

    N, T = 100, 1e-3
    u_max = 2496 / TO_ENG["u"]
    ctl = SimpleNamespace(u_min=-u_max, u_max=u_max)
    w = Weights(q_x=1.0, q_p=0.1, q_u=1e-6, r=np.ones(N), s=np.zeros(N))

    def state():
        st = SimpleNamespace(_flat_said=False, _J=[27.0, 27.1, 27.2, 27.3, 27.4, 27.5], _etas=[0.04] * 6, weights=w,
                             ref=SimpleNamespace(T_a=T),
                             c=SimpleNamespace(controller=ctl, ilc=SimpleNamespace(transition=0.02, constraints=None)))
        st._excess = [11.0] * 6                             # the largest error (1.1 mm) did not fall either
        st.tolerance = lambda: (0.1, 1.0)
        st._flat = lambda: Learner._flat(st)
        st._worst_sample = lambda trial, m: Learner._worst_sample(st, trial, m)
        st._at_input_limit = lambda trial: Learner._at_input_limit(st, trial)
        st._u_clip = lambda: Learner._u_clip(st)
        return st

    u = np.zeros(N)
    u[40:52] = u_max                                         # samples 40..51: 0.040 s to 0.051 s
    x = np.zeros(N + 1)
    x[60:] = -1.1e-3                                         # the ram 1.1 mm behind from sample 60
    trial = SimpleNamespace(u_ff=u, w_x=np.zeros(N + 1), x=x, w_p=np.zeros(N + 1), p=np.zeros(N + 1))
    m = SimpleNamespace(e_x_max=1.1, e_p_max=0.0)
    said = Learner._flat_notice(state(), trial, 6, m)
    assert "learning is flat outside the tolerance" in said
    assert "controller.u_max = 2496 1/min on 12 samples from 0.040 s to 0.051 s" in said, said
    assert "ilc.transition" not in said
    trial.u_ff = np.full(N, 0.5 * u_max)                     # below the limit: the cost's advice
    said = Learner._flat_notice(state(), trial, 6, m)
    assert "u_max" not in said and "Narrow ilc.transition" in said, said
