"""The Python API (ilc.run, ilc.open_run, RunResult, TrialResult.to_frame) on a short paper campaign."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ilc
import ilc.errors

PAPER = Path(__file__).resolve().parents[1] / "campaigns" / "paper.yaml"
SHORT = {"trajectories": {"duration": "1.6 s", "p": {"steps": [{"t": "1.38 s", "value": "96 bar"}]}}}


@pytest.fixture(scope="module")
def on_disk(tmp_path_factory, injection_fmu):
    out = tmp_path_factory.mktemp("api") / "run"
    return ilc.run(PAPER, overrides=SHORT, cycles=3, out=out)


def test_a_run_in_memory_equals_the_same_run_on_disk(on_disk, injection_fmu):
    rows = []
    mem = ilc.run(PAPER, overrides=SHORT, cycles=3, on_cycle=rows.append)
    assert mem.run_dir is None and not mem.stopped
    assert [r["cycle"] for r in rows] == [1, 2, 3]
    cols = ["cycle", "J_ex", "J_ep", "e_x_max", "e_p_max", "k_switch", "learned", "linearised"]
    # deterministic: the same campaign gives the same numbers, bit for bit, wherever it is stored
    pd.testing.assert_frame_equal(mem.summary[cols], on_disk.summary[cols], check_dtype=False)
    np.testing.assert_array_equal(mem.feedforward, on_disk.feedforward)
    assert (on_disk.run_dir / "summary.csv").is_file() and not (on_disk.run_dir / "report.html").exists()


def test_trajectories_are_one_long_frame_with_a_cycle_column(on_disk):
    df = on_disk.trajectories()
    N = on_disk.campaign.trajectories.N
    assert len(df) == 3 * (N + 1) and list(df.columns[:3]) == ["cycle", "k", "t"]
    t2 = on_disk.trial(2)
    part = df[df.cycle == 2]
    np.testing.assert_array_equal(part.x.to_numpy(), t2.x)
    np.testing.assert_array_equal(part.u_ff.to_numpy()[:-1], t2.u_ff)
    assert np.isnan(part.u_ff.to_numpy()[-1])        # no input after the last sample


def test_open_run_gives_back_the_run(on_disk):
    back = ilc.open_run(on_disk.run_dir)
    pd.testing.assert_frame_equal(back.summary, on_disk.summary)
    assert back.campaign == on_disk.campaign


def test_report_needs_a_run_directory():
    with pytest.raises(ilc.errors.RunError, match="give out=DIR"):
        ilc.run(PAPER, cycles=1, report=True)
