"""ilc.learning: the learning policy, on a small linear FMU in milliseconds (no campaign runs)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from ilc.campaign import load_campaign
from ilc.errors import CampaignError
from ilc.learning import cost_switch
from ilc.reference import references

from tests.test_campaign import PAPER


def test_cost_switch_follows_the_switch_over_position_or_a_time():
    c = load_campaign(PAPER)
    ref = references(c)
    # auto: the sample where w_x reaches the position at which the trial switched
    x_sw = ref.w_x[1000]
    trial = SimpleNamespace(k_switch=1200, x=np.full(ref.N + 1, x_sw))
    assert cost_switch(c, ref, trial) == int(np.searchsorted(ref.w_x, x_sw))
    timed = load_campaign(PAPER, overrides={"switch": {"cost": "1.45 s"}})
    assert timed.switch.cost == pytest.approx(1.45)
    assert cost_switch(timed, ref, trial) == 1450
    with pytest.raises(CampaignError, match=r"switch\.cost: .*never"):
        cost_switch(c, ref, SimpleNamespace(k_switch=None, x=ref.w_x))
