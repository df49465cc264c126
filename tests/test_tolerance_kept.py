"""eta auto aims at the tolerance, not only at J (issue 17: the tolerance in <= 8 cycles, and kept).

J weighs the whole trajectory, the tolerance its worst sample.  Two rules of ``Learner`` act on that:

* far from J's floor, where J's own step is predicted to leave the largest error within 1.5 tolerances, the
  tolerance-weighted step is tried as well and sent if it is predicted within (``Learner._polish``);
* within the tolerance, a step predicted to lift a sample over it is halved until it is predicted to stay
  within, else the tolerance-weighted step that lowers J is sent, else the feedforward is kept
  (``Learner._keep_within``, rule ``within``).

The real-FMU run is the held-out point where the benchmark showed both: before, the tolerance at cycle 9; with
only the first rule, within at 8 and out again (e_x 0.101 mm) from 9 to 14.  The same plant without the ceiling
sits at the tolerance's edge (e_x 0.099 mm), where every step along J's update is predicted over it: keeping the
feedforward there froze J at 1.06, twice what the full steps reach.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "campaigns" / "paper.yaml"


@pytest.mark.slow
def test_eta_auto_gets_within_the_tolerance_by_cycle_8_and_stays_there(injection_fmu, tmp_path):
    """Melt 25 % stiffer, drive x1.2, under 97 bar: within the tolerance by cycle 8 (0.15: 47) and in every cycle
    after it, J never up by more than 1 %, and the rule that kept it there is in the summary."""
    from ilc.api import run
    from ilc.learning.metrics import first_within_tolerance

    plant = {"drive.T_0": "24 ms", "drive.T_1": "36 ms", "mould.K_melt": "1.875 GPa"}
    ov = {"plant": {"parameters": plant}, "model": {"parameters": {}},
          "ilc": {"eta": "auto", "constraints": {"p_max": "97 bar", "u_limits": True}}, "expect": None}
    df = run(PAPER, overrides=ov, out=tmp_path / "run", cycles=12).summary
    show = df[["cycle", "J", "e_x_max", "e_p_max", "step_rule"]]
    first = first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0)
    assert first is not None and first <= 8, show
    after = df[df["cycle"] >= first]
    assert ((after["e_x_max"] <= 0.1) & (after["e_p_max"] <= 1.0)).all(), show
    assert "within" in set(df["step_rule"]), show
    J = df["J"].to_numpy()
    assert not np.any(J[1:] > 1.01 * J[:-1]), show
    assert df["p_peak_bar"].iloc[1:].max() <= 97.5, show          # the ceiling + 0.5 bar, from cycle 2


def _run(tmp_path, name, cycles, **ilc):
    from ilc.api import run

    plant = {"drive.T_0": "24 ms", "drive.T_1": "36 ms", "mould.K_melt": "1.875 GPa"}
    ov = {"plant": {"parameters": plant}, "model": {"parameters": {}}, "ilc": {"eta": "auto", **ilc},
          "expect": None}
    return run(PAPER, overrides=ov, out=tmp_path / name, cycles=cycles).summary


@pytest.mark.slow
def test_at_the_tolerance_edge_eta_auto_stays_within_and_J_still_falls(injection_fmu, tmp_path):
    """Melt 25 % stiffer, drive x1.2, no ceiling: within from cycle 3 or 4 and in every cycle after it, and J at
    cycle 12 below 0.55 (kept feedforwards froze it at 1.06; the full steps, leaving the tolerance, reach 0.49)."""
    from ilc.learning.metrics import first_within_tolerance

    df = _run(tmp_path, "edge", 12)
    show = df[["cycle", "J", "e_x_max", "e_p_max", "step_rule"]]
    first = first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0)
    assert first is not None and first <= 4, show
    after = df[df["cycle"] >= first]
    assert ((after["e_x_max"] <= 0.1) & (after["e_p_max"] <= 1.0)).all(), show
    assert df["J"].iloc[-1] < 0.55, show
    J = df["J"].to_numpy()
    assert not np.any(J[1:] > 1.01 * J[:-1]), show
