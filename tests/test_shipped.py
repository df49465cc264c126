"""Every shipped campaign passes its own expectations as shipped, and every shipped sweep validates (issue 18).

A user who gates CI on a shipped campaign (or one that ``extends:`` it) gets green checks out of the box:
the slow tests run each campaign whole, through the same path as ``ilc run``, and require every
expectation to pass (none failed, none skipped).  The fast ones check what ``ilc validate`` says.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from ilc.api import run
from ilc.campaign import validate_campaign
from ilc.runs.expect import PASSED
from ilc.sweep.spec import validate_sweep

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = sorted((ROOT / "campaigns").glob("*.yaml"))
SWEEPS = sorted((ROOT / "campaigns" / "sweeps").glob("*.yaml"))


def test_there_is_something_to_check():
    assert len(CAMPAIGNS) >= 7 and len(SWEEPS) >= 2


@pytest.mark.parametrize("path", CAMPAIGNS, ids=[p.stem for p in CAMPAIGNS])
def test_each_shipped_campaign_validates_and_states_expectations(path, injection_fmu):
    assert validate_campaign(path) == []
    from ilc.campaign import load_campaign

    assert load_campaign(path).expect is not None, f"{path.name}: a shipped campaign states what it must show"


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_each_shipped_sweep_validates(path, injection_fmu):
    assert validate_sweep(path, check_fmu=True) == []


@pytest.mark.slow
@pytest.mark.parametrize("path", CAMPAIGNS, ids=[p.stem for p in CAMPAIGNS])
def test_each_shipped_campaign_passes_its_own_expectations_as_shipped(path, tmp_path, injection_fmu):
    import yaml

    if (yaml.safe_load(path.read_text()).get("plant") or {}).get("kind", "fmu") != "fmu":
        pytest.skip("a machine campaign: tests/test_machine.py runs it whole against the virtual machine")
    result = run(path, out=tmp_path / "run")
    outcomes = result.check()
    bad = [o.line() for o in outcomes if o.status != PASSED]
    assert not bad, "\n".join(bad)
    assert len(outcomes) >= 3          # run, and at least two expectations judged
