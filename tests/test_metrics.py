"""ilc.learning.metrics: errors in the paper's units, J_ex / J_ep (eq. 19), the fitted learning rate."""

from __future__ import annotations

import numpy as np
import pytest

from ilc.learning.metrics import cycle_metrics, errors_eng, fit_rate
from ilc.update.norm_optimal import Weights
from .test_store import synthetic_trial


def test_cycle_metrics_are_eq_19_in_mm_and_bar():
    trial = synthetic_trial(3)
    w = Weights.phased(q_x=1.0, q_p=0.1, q_u=1e-6, N=trial.N, k_switch=trial.N // 2, width=4)
    m = cycle_metrics(trial, w)
    e_x = (trial.w_x[1:] - trial.x[1:]) * 1e3        # m -> mm, independently of ilc.units
    e_p = (trial.w_p[1:] - trial.p[1:]) * 1e-5       # Pa -> bar
    np.testing.assert_allclose(errors_eng(trial), (e_x, e_p), rtol=1e-15)
    assert m.J_ex == pytest.approx(1.0 * np.sum(w.r * e_x ** 2), rel=1e-12)   # Q_x = q_x diag(r), eq. 8
    assert m.J_ep == pytest.approx(0.1 * np.sum(w.s * e_p ** 2), rel=1e-12)   # Q_p = q_p diag(s)
    # the largest errors are taken before (r >= 0.5) and after (s > 0.5) the cost's switch
    assert m.e_x_max == pytest.approx(np.abs(e_x[w.r >= 0.5]).max())
    assert m.e_p_max == pytest.approx(np.abs(e_p[w.s > 0.5]).max())
    assert m.J == m.J_ex + m.J_ep


# -- fit_rate ---------------------------------------------------------------

@pytest.mark.parametrize("r", [0.6, 0.8, 0.97])
def test_fit_rate_exact_geometric(r):
    J = 3.0 * r ** np.arange(60)
    rate, first, last = fit_rate(J)
    # the fit of exact log-linear data is exact up to rounding of 60 logs
    assert rate == pytest.approx(r, abs=1e-12)
    assert first == 2
    # the first cycle with J <= 2 J_min: r**(j-60) <= 2
    assert last == 60 - int(np.floor(np.log(2) / np.log(1 / r)))


def test_fit_rate_stops_at_the_floor():
    """Learning reaches a floor (noise): only the decreasing part is fitted."""
    J = np.concatenate([10.0 * 0.7 ** np.arange(20), np.full(30, 10.0 * 0.7 ** 19)])
    J[25] *= 1.5     # a bump on the floor must not matter
    rate, first, last = fit_rate(J)
    assert rate == pytest.approx(0.7, abs=1e-12)
    assert (first, last) == (2, 19)    # cycle 19 = 0.7**-1 J_min; 0.7**-2 = 2.04 > 2


def test_fit_rate_skips_unusable_cycles():
    J = 5.0 * 0.9 ** np.arange(30)
    J[4], J[7] = np.nan, 0.0
    assert fit_rate(J)[0] == pytest.approx(0.9, abs=1e-12)


def test_fit_rate_diverging_and_degenerate():
    rate, first, last = fit_rate(1.1 ** np.arange(10))
    assert rate == pytest.approx(1.1, abs=1e-12) and (first, last) == (2, 10)
    assert np.isnan(fit_rate(np.array([1.0]))[0])
    assert np.isnan(fit_rate(np.array([]))[0])


