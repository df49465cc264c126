"""CVODE plants are linearised through the fixed-step RK4 map (issue 11, the CVODE item).

The cause, measured on our FMU (1 ms samples, rtol 1e-6): finite differences
of the CVODE sample map with perturbations of 1e-6 of each state's range give
a B that is consistently wrong -- 16x too large in the ram position, the same
for 10x larger steps -- because the perturbations lie below CVODE's tolerance
(rtol x the FMU's state nominals), where its Newton iteration stops before it
has corrected them: the quotient measures the corrector, not the model.  And
it depends on the nominals, so two FMUs of the same machine learned apart
(the issue: J_ep up to 23x).  Now the linearisation differentiates the RK4
map with ``substeps`` per sample whatever the trial's integrator.
"""

import copy

import numpy as np
import pytest

from ilc.api import run
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.protocol import Integrator
from ilc.plant.description import VarSpec
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401
from tests.test_vendor_campaign import SHORT, VENDOR_PLANT, _write

ROLES = {"u": VarSpec("u"), "x": VarSpec("x"), "p": VarSpec("p")}


def test_cvode_plant_linearises_the_rk4_map(injection_fmu):
    T_a, N = 1e-3, 300
    u = np.full(N, 500 / 60)
    t = np.arange(N + 1) * T_a
    with ModelExchangePlant(injection_fmu, ROLES, T_a, integrator=Integrator("cvode", rtol=1e-6)) as cv, \
            ModelExchangePlant(injection_fmu, ROLES, T_a) as rk:
        cv.reset()
        Z = cv.states_along(t, cv.z, u)  # the trial's states come from CVODE ...
        dz = 1e-6 * np.abs(Z).max(axis=0)
        A1, B1, C1 = cv.sample_jacobians(t, Z, u, dz, 1e-6 * 8.33)
        A2, B2, C2 = rk.sample_jacobians(t, Z, u, dz, 1e-6 * 8.33)
    # ... and the Jacobians are the RK4 map's along them: the same kernel call, so equal to rounding
    np.testing.assert_allclose(A1, A2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(B1, B2, rtol=1e-12, atol=0)


@pytest.mark.slow      # three campaigns of the injection unit, two on CVODE
def test_two_fmus_of_one_machine_learn_alike_on_cvode(tmp_path, vendor_fmus, injection_fmu):  # noqa: F811
    # Ours and the vendor port (other state units and nominals) on CVODE: their trials differ by the
    # integration tolerance (measured 3e-5 of p's range), and so may their costs: 1e-3 relative.
    # Before the fix they drifted apart by factors (the 23x).
    short = copy.deepcopy(SHORT)
    cvode = {"integrator": {"method": "cvode", "rtol": 1e-6}}
    a = run(_write(tmp_path, "ours_cv", {**short, "plant": cvode}))
    b = run(_write(tmp_path, "vendor_cv", {**short, "plant": {"fmu": str(vendor_fmus.injection()),
                                                             **VENDOR_PLANT, **cvode}}))
    np.testing.assert_allclose(b.summary["J_ep"], a.summary["J_ep"], rtol=1e-3)
    np.testing.assert_allclose(b.summary["J_ex"], a.summary["J_ex"], rtol=1e-3)
    # and the learning on CVODE follows the all-RK4 run (the lead: 15 005 vs 10 648 before)
    c = run(_write(tmp_path, "ours_rk", short))
    assert a.summary["J_ep"].iloc[-1] == pytest.approx(c.summary["J_ep"].iloc[-1], rel=1e-3)


def test_column_reference_of_a_cvode_plant_uses_the_rk4_map(injection_fmu):
    # the column reference of a CVODE plant equals that of an RK4 plant along the same trial (both
    # differentiate the RK4 map; the CVODE plant re-propagates its nominal column with it).  They
    # linearise along nominal states that differ by CVODE's error (rtol 1e-8): measured 3e-8 of the
    # largest entry in M_x, 2e-7 in M_p; 1e-6 of the largest entry is asked.  Through CVODE itself
    # (before) the columns were off by O(1).
    from ilc.loop.controller import SwitchedController
    from ilc.linear.linearise import lifted_reference
    from ilc.loop.trial import run_trial

    T_a, N = 1e-3, 40
    t = np.arange(N + 1) * T_a
    ctl = SwitchedController(K_px=90 / 1e-3 / 60, K_pp=10 / 60 / 1e5, sp=77e5, u_min=-41.6, u_max=41.6)
    with ModelExchangePlant(injection_fmu, ROLES, T_a, integrator=Integrator("cvode", rtol=1e-8)) as cv, \
            ModelExchangePlant(injection_fmu, ROLES, T_a) as rk:
        trial = run_trial(rk, ctl, t, 0.055 * t, np.full(N + 1, 77e5), np.zeros(N))
        Ma, Mb = lifted_reference(rk, ctl, trial), lifted_reference(cv, ctl, trial)
    for a, b in ((Ma.M_x, Mb.M_x), (Ma.M_p, Mb.M_p)):
        assert np.abs(b - a).max() <= 1e-6 * np.abs(a).max()
