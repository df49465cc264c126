"""The benchmark's count of flat learning (bench/bench_learning.py flat_cycles): a step sent every cycle and yet no
progress outside the tolerance, the stall that learning_stalls (a kept feedforward) cannot see."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bl():
    spec = importlib.util.spec_from_file_location("bench_learning", ROOT / "bench" / "bench_learning.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(J, e_x=0.161, eta=0.075, noise_free=True, fixed=40):
    n = len(J)
    return {"name": "p", "auto_J": list(J), "auto_eta": [eta] * n, "auto_e_x_max": [e_x] * n,
            "auto_e_p_max": [0.3] * n, "noise_free": noise_free, "fixed_first_within": fixed}


def test_a_step_every_cycle_that_moves_J_by_nothing_outside_the_tolerance_is_flat(bl):
    J = [100.0, 10.0, 1.0, 0.72] + [0.6087 * (1 + 4e-6 * k) for k in range(10)]   # the fitted melt -10 %, leakage x2
    assert bl.flat_cycles(_row(J)) == list(range(10, 15))      # five cycles after it reached the floor (cycle 5)
    assert bl.flat_everywhere([_row(J)]) == (1, {"p": list(range(10, 15))})


def test_progress_the_tolerance_noise_or_a_point_the_fixed_step_cannot_reach_are_not_flat(bl):
    flat = [100.0, 10.0, 1.0] + [0.6] * 8
    assert bl.flat_cycles(_row([0.6 * 0.99 ** k for k in range(12)])) == []    # 5 % in 5 cycles: progress
    assert bl.flat_cycles(_row([0.6 * 0.999 ** k for k in range(12)])) != []   # 0.5 %: flat (FLAT_DECREASE 1 %)
    assert bl.flat_cycles(_row(flat, e_x=0.09)) == []                           # within the tolerance: the floor
    assert bl.flat_cycles(_row(flat, noise_free=False)) == []                  # the noise's floor
    assert bl.flat_cycles(_row(flat, fixed=None)) == []                        # 0.15 does not get there either
    assert bl.flat_cycles(_row(flat, eta=0.0)) == []                           # a kept feedforward: learning_stalls


def test_a_miss_the_run_did_not_warn_of_is_counted_as_unwarned(bl):
    """bench_learning.unwarned: noise-free points that end outside the tolerance, raise J or are flat, with no
    warning from the run (policy.LearningStep.notice); a warned, refused or noisy one is not silent."""
    J = [100.0, 10.0, 1.0, 0.72] + [0.6087 * (1 + 4e-6 * k) for k in range(10)]

    def row(**kw):
        r = {**_row(J), "auto_first_within": None, "auto_rises": 0, "auto_rise_cycles": [], "auto_notices": []}
        return {**r, **kw}

    assert bl.unwarned([row()]) == (1, {"p": ["never within", "flat"]})
    assert bl.unwarned([row(auto_first_within=4, auto_e_x_max=[0.05] * len(J), auto_rises=1,
                            auto_rise_cycles=[9])]) == (1, {"p": ["rises [9]"]})
    assert bl.unwarned([row(auto_notices=[[12, "cycle 12: learning is flat outside the tolerance: ..."]])]) == (0, {})
    assert bl.unwarned([row(refused="eta auto after cycle 1: ...")]) == (0, {})
    assert bl.unwarned([row(noise_free=False)]) == (0, {})
    assert bl.unwarned([row(auto_first_within=4, auto_e_x_max=[0.05] * len(J))]) == (0, {})


def test_a_point_that_passed_through_the_tolerance_is_counted_as_having_left_it(bl):
    """bench_learning.left_tolerance: within in cycle 5, 0.146 mm in the last (ceiling 97 bar, cavity -5 %, melt
    +15 %, before the step was kept within); a point still within, one never within or a noisy one is not counted;
    within8_everywhere counts the first cycle within against 8 where 0.15 gets there, a refused run aside."""
    ex = [5.9, 4.8, 4.0, 0.096, 0.093, 0.175, 0.174, 0.143, 0.135, 0.141, 0.146]

    def row(**kw):
        return {**_row([1.0] * len(ex)), "auto_e_x_max": ex, "auto_first_within": 5, **kw}

    assert bl.left_tolerance([row()]) == (1, {"p": {"first_within": 5, "e_x_max_last": 0.146, "e_p_max_last": 0.3}})
    assert bl.left_tolerance([row(auto_e_x_max=ex[:5] + [0.09] * 6)]) == (0, {})
    assert bl.left_tolerance([row(auto_first_within=None)]) == (0, {})
    assert bl.left_tolerance([row(noise_free=False)]) == (0, {})
    rows = [row(name="a"), row(name="b", auto_first_within=9), row(name="c", auto_first_within=None),
            row(name="d", fixed_first_within=None, auto_first_within=None),
            row(name="e", auto_first_within=None, refused="eta auto after cycle 1: ...")]
    assert bl.within8_everywhere(rows) == {"within8_everywhere": 1 / 3, "within8_everywhere_of": 3,
                                           "within8_everywhere_misses": ["b", "c"]}
