"""The vendor-style fixtures themselves, against fmpy and our own FMU.

The port must be our injection unit in other names and units, so that the
acceptance campaign on it (tests/test_vendor_campaign.py) can demand equality
with ours.  Reference: fmpy.simulate_fmu (CVODE, rtol 1e-9) on both FMUs, open
loop at 500 1/min for 1.5 s (through the fill, into packing).  Tolerance 1e-6
of each signal's range: the two integrations differ by the CVODE tolerance
(measured 2e-8); a wrong unit or a wrong equation is off by far more.
"""

import numpy as np
import pytest
from fmpy import simulate_fmu

from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401

SIGNALS = [("x", "sRam", 1e-3), ("p", "pHyd", 1e5), ("n", "nMotor", 1 / 60), ("p_cav", "pCavity", 1e5),
           ("V_fill", "VFill", 1e-6), ("p_melt", "pMelt", 1e5)]


def test_port_matches_our_fmu(injection_fmu, vendor_fmus):  # noqa: F811
    kw = dict(stop_time=1.5, output_interval=1e-3, relative_tolerance=1e-9)
    ours = simulate_fmu(str(injection_fmu), start_values={"u": 500 / 60}, output=[s[0] for s in SIGNALS], **kw)
    port = simulate_fmu(str(vendor_fmus.injection()), start_values={"nCmd": 500.0},
                        output=[s[1] for s in SIGNALS], **kw)
    for a, b, scale in SIGNALS:
        err = np.abs(ours[a] - port[b] * scale).max() / np.ptp(ours[a])
        assert err < 1e-6, (a, b, err)


def test_cosimulation_port_matches_model_exchange(vendor_fmus):  # noqa: F811
    # doStep takes 4 RK4 steps per 1 ms step; fmpy's ME run is CVODE at rtol 1e-9: agree to the RK4 error
    kw = dict(stop_time=1.0, output_interval=1e-3, start_values={"nCmd": 500.0}, output=["sRam", "pHyd"])
    me = simulate_fmu(str(vendor_fmus.injection()), relative_tolerance=1e-9, **kw)
    for kind in ("cs", "cs-nostate"):
        cs = simulate_fmu(str(vendor_fmus.injection(kind)), **kw)
        for name in ("sRam", "pHyd"):
            assert np.abs(cs[name] - me[name]).max() / np.ptp(me[name]) < 1e-5


def test_array3_is_the_stated_ode(vendor_fmus):  # noqa: F811
    # der(x) = -x + u1 + 10 u2 + 100 u3 with u = (0, 1, 0): x = 10 (1 - exp(-t)), y = [x, 2x] in mm
    res = simulate_fmu(str(vendor_fmus.array3()), stop_time=2.0, output_interval=0.01,
                       start_values={"u": np.array([0.0, 1.0, 0.0])}, relative_tolerance=1e-10, output=["y"])
    t = res["time"]
    y = np.array(res["y"].tolist())
    assert y[:, 1] == pytest.approx(20 * (1 - np.exp(-t)), abs=1e-6)
