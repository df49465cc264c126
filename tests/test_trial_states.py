"""The linearisation takes a compiled trial's own states instead of integrating them again.

The kernel's trial (``ilc_trial``) integrates the closed loop by the same
samples as its nominal re-simulation (``ilc_nominal``) of the applied inputs:
the states it keeps are the nominal states bit for bit.  They are taken only
for the same inputs, start state and parameters; anything else is
integrated again.
"""

from dataclasses import replace

import numpy as np

from ilc.linear.linearise import nominal_states
from ilc.loop.trial import Noise, run_trial
from ilc.plant.factory import open_plant
from tests.test_linearise import _short_paper


def _counting(monkeypatch, plant) -> list:
    """Count the kernel's nominal re-simulations of ``plant``."""
    lib = plant._kernel.lib
    real, calls = lib.ilc_nominal, []

    def counted(*args):
        calls.append(1)
        return real(*args)
    monkeypatch.setattr(lib, "ilc_nominal", counted)
    return calls


def test_the_trials_own_states_are_the_nominal_states_bit_for_bit(monkeypatch, injection_fmu):
    c, ref, ctl = _short_paper("0.3 s")
    params = c.plant.parameters
    with open_plant(c.plant, ref.T_a) as plant:
        assert plant.compiled and not plant.has_events
        calls = _counting(monkeypatch, plant)
        # noisy measurements: the applied inputs carry the noise, the states follow them
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.full(ref.N, 3.0), params,
                          noise=Noise(sigma_x=2e-5, sigma_p=3e4, seed=5), cycle=2)
        assert trial.ok
        Z = nominal_states(plant, trial, params)
        assert calls == []                                     # the trial's own
        assert plant._is_nominal(trial.t, Z, trial.u)           # and the Jacobians' nominal, as after ilc_nominal
        plant._trial_states = None
        again = nominal_states(plant, trial, params)
        assert len(calls) == 1 and np.array_equal(Z, again)   # integrated: the same bits


def test_other_parameters_or_inputs_are_integrated_again(monkeypatch, injection_fmu):
    c, ref, ctl = _short_paper("0.3 s")
    params = c.plant.parameters
    softer = {**params, "mould.K_melt": 0.8 * params["mould.K_melt"]}
    with open_plant(c.plant, ref.T_a) as plant:
        calls = _counting(monkeypatch, plant)
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.full(ref.N, 3.0), params)
        own = nominal_states(plant, trial, params)
        assert calls == []
        for k in (0, 100, ref.N):                               # they are the trial's: its outputs (noise-free)
            np.testing.assert_allclose(plant.outputs_at(own[k], 0.0, trial.t[k]), [trial.x[k], trial.p[k]],
                                       rtol=1e-12, atol=0)
        other = nominal_states(plant, trial, softer)           # the model's parameters differ from the trial's
        assert len(calls) == 1 and not np.array_equal(other, own)
        plant._trial_states = None
        assert np.array_equal(other, nominal_states(plant, trial, softer))
        # a trial on these parameters, then the states of other inputs
        trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.full(ref.N, 3.0), params)
        shifted = replace(trial, u=trial.u + 1e-3)
        nominal_states(plant, shifted, params)
        assert len(calls) == 3
