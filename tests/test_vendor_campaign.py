"""Acceptance: a short ILC campaign on a vendor-style port of our injection unit equals ours.

The port (tests/fmus/vendor/injection.c) has the same equations in vendor
names and units: the speed command in rev/min declared with base unit rad/s
(factor 2π/60), mm, bar, cm3, MPa, its states in those units with other
nominals, and its mould parameters under other names, reached through
``plant.parameter_map``.  Everything the workbench converts -- roles,
recorded variables, parameters -- must come out as on our FMU.

Tolerance 1e-6 relative (the issue's).  Both run RK4 with 4 substeps on the
same equations and differ only by rounding: the open-loop trials of cycle 1
agree to 7e-14.  The learned feedforward differs by what the finite
differences of the linearisation make of that rounding, eps / rel_step
(their steps are relative to each state's range, so scale-free otherwise):
measured, the largest u_ff difference over 2 cycles is 1.2e-7 of its range at
rel_step 1e-5, 1.0e-6 at 1e-6 (the paper's setting; 1.7e-6 after 3 cycles)
and 9.6e-6 at 1e-7.  So the campaign takes rel_step 1e-5, where the rounding
is far inside 1e-6; a wrong unit factor or a wrong parameter is off by percent.
"""

import numpy as np
import pytest
import yaml

from ilc.api import run
from ilc.campaign import validate_campaign
from ilc.paths import ROOT
from tests.fmus.vendor.build import MOULD_MAP
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

SHORT = {
    "extends": str(ROOT / "campaigns" / "paper.yaml"),
    "trajectories": {"duration": "2 s", "p": {"start": "77 bar", "steps": [{"t": "1.38 s", "value": "96 bar"}],
                                             "rise": "80 ms"}},
    "ilc": {"cycles": 3, "relinearise": 2, "linearisation": {"rel_step": 1e-5}},
    "expect": None,         # the paper's are about cycles 15 to 100 (validate refuses them for 3 cycles)
}
VENDOR_PLANT = {"roles": {"u": "nCmd", "x": "sRam", "p": "pHyd"},
                "record": ["nMotor", "pMelt", "pCavity", "VFill", "Zone.T[2]"],
                "parameter_map": dict(MOULD_MAP)}
#: ours -> the port's recorded variable, and the port's value in SI for ours in SI
RECORD = {"n": "nMotor", "p_melt": "pMelt", "p_cav": "pCavity", "V_fill": "VFill"}


def _write(tmp_path, name, campaign):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, **campaign}))
    return path


@pytest.fixture(scope="module")
def both(tmp_path_factory, vendor_fmus, injection_fmu):  # noqa: F811
    tmp = tmp_path_factory.mktemp("vendor_campaign")
    ours = _write(tmp, "ours", SHORT)
    vendor = _write(tmp, "vendor", {**SHORT, "plant": {"fmu": str(vendor_fmus.injection()), **VENDOR_PLANT}})
    assert validate_campaign(vendor) == []
    return run(ours), run(vendor)


def test_costs_and_trajectories_match_ours(both):
    ours, vendor = both
    a, b = ours.summary, vendor.summary
    assert len(a) == len(b) == 3 and not ours.stopped and not vendor.stopped
    for col in ("J_ex", "J_ep", "e_x_max", "e_p_max"):
        np.testing.assert_allclose(b[col], a[col], rtol=1e-6, err_msg=col)
    assert list(a["k_switch"]) == list(b["k_switch"])
    for j in (1, 2, 3):
        ta, tb = ours.trial(j), vendor.trial(j)
        for sig in ("x", "p", "u_ff", "u"):
            sa, sb = getattr(ta, sig), getattr(tb, sig)
            ok = np.isfinite(sa)
            assert np.abs(sb[ok] - sa[ok]).max() <= 1e-6 * np.abs(sa[ok]).max(), (j, sig)
        for mine, theirs in RECORD.items():
            ea, eb = ta.extras[mine], tb.extras[theirs]
            assert np.abs(eb - ea).max() <= 1e-6 * np.abs(ea).max(), (j, mine)


def test_recorded_temperature_has_its_offset(both):
    # Zone.T[2] = 230 degC - 10 K, in SI: 493.15 K (the BaseUnit's offset applied)
    _, vendor = both
    assert vendor.trial(1).extras["Zone.T[2]"] == pytest.approx(493.15, rel=1e-12)


@pytest.mark.slow      # two campaigns of the injection unit with the column-reference linearisation
def test_cosimulation_port_learns_as_the_model_exchange_port(tmp_path, vendor_fmus):  # noqa: F811
    # doStep is the same RK4 map as our rk4 integrator, and the column reference from saved FMU
    # states the same linearisation as from state vectors: equal to rounding (1e-9; measured 1e-12)
    short = {"extends": SHORT["extends"], "switch": {"cost": "0.25 s"},
             "trajectories": {"duration": "0.3 s", "p": {"start": "77 bar", "steps": []}},
             "ilc": {"cycles": 2, "linearisation": {"method": "reference"}}, "expect": None}
    runs = [run(_write(tmp_path, kind, {**short, "plant": {"fmu": str(vendor_fmus.injection(kind)), **VENDOR_PLANT}}))
            for kind in ("me", "cs")]
    a, b = (r.summary for r in runs)
    assert len(a) == len(b) == 2
    np.testing.assert_allclose(b["J_ex"], a["J_ex"], rtol=1e-9)
    np.testing.assert_allclose(b["J_ep"], a["J_ep"], rtol=1e-9)
    np.testing.assert_allclose(runs[1].trial(2).u_ff, runs[0].trial(2).u_ff, rtol=1e-9, atol=1e-12)
