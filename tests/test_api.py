"""The Python API (ilc.run, ilc.open_run, RunResult, TrialResult.to_frame) on a short paper campaign."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ilc
import ilc.errors
import ilc.runs.summary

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
    # deterministic: the same campaign gives the same frame, bit for bit, wherever it is stored
    # (the same columns in the same order and dtypes: one schema, ilc.runs.summary), but the wall times
    assert list(mem.summary.columns) == list(on_disk.summary.columns) == list(ilc.runs.summary.NAMES)
    pd.testing.assert_frame_equal(mem.summary.drop(columns="wall_s"), on_disk.summary.drop(columns="wall_s"),
                                  check_exact=True)
    assert mem.outcome == on_disk.outcome and mem.outcome.status == "completed"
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
    assert df.attrs["units"] == {"t": "s", "w_x": "m", "w_p": "Pa", "x": "m", "p": "Pa", "u_ff": "1/s",
                                 "u_r": "1/s", "u": "1/s", **{k: df.attrs["units"][k] for k in t2.extras}}


def test_the_result_as_pandas_and_as_a_plot(on_disk):
    df = on_disk.to_pandas()
    assert df.attrs["units"]["J_ex"] == "mm^2" and df.attrs["units"]["e_x_max"] == "mm"
    np.testing.assert_array_equal(df["J"], df["J_ex"] + df["J_ep"])
    import matplotlib

    matplotlib.use("Agg")
    drawn = on_disk.plot()
    x, y = drawn.lines["J_ep"].get_data()
    np.testing.assert_array_equal(y, df["J_ep"])
    np.testing.assert_array_equal(x, df["cycle"])
    assert drawn.axes[0].get_ylabel() == "J_ex [mm^2]"


def test_validate_gives_the_campaign_it_resolved(injection_fmu):
    problems = ilc.validate(PAPER)
    assert problems == [] and problems.campaign == ilc.load_campaign(PAPER)
    broken = ilc.validate(PAPER, overrides={"ilc": {"eta": -1}})
    assert len(broken) == 1 and "ilc.eta" in broken[0] and broken.campaign is None


def test_open_run_gives_back_the_run(on_disk):
    back = ilc.open_run(on_disk.run_dir)
    pd.testing.assert_frame_equal(back.summary, on_disk.summary)
    assert back.outcome == on_disk.outcome          # what the runner recorded in meta.json
    assert back.campaign == on_disk.campaign
    # 3 of paper.yaml's 100 cycles, on disk as in memory: what needs more is skipped, not failed
    assert back.planned_cycles == on_disk.planned_cycles == 100
    assert [(o.key, o.status) for o in back.check()] == [(o.key, o.status) for o in on_disk.check()]
    assert {o.key: o.status for o in back.check()}["expect.within"] == "skipped"


def test_report_needs_a_run_directory():
    with pytest.raises(ilc.errors.RunError, match="give out=DIR"):
        ilc.run(PAPER, cycles=1, report=True)


def test_figures_draw_a_run_in_memory_as_they_draw_it_on_disk(on_disk, injection_fmu):
    """ilc.figure_* take the result of ilc.run as it is, in memory or on disk."""
    mem = ilc.run(PAPER, overrides=SHORT, cycles=3)
    for draw in (ilc.figure_tracking, ilc.figure_transition, ilc.figure_sse, ilc.figure_feedforward):
        a, b = draw(mem), draw(on_disk)
        lines_a = [(ln.get_label(), ln.get_xydata().tobytes()) for ax in a.axes for ln in ax.get_lines()]
        lines_b = [(ln.get_label(), ln.get_xydata().tobytes()) for ax in b.axes for ln in ax.get_lines()]
        assert lines_a == lines_b            # the same run, bit for bit: the same lines
    assert "paper (in memory)" in a.axes[0].get_title()
    assert f"paper - run {on_disk.run_dir.name}" in b.axes[0].get_title()


# ----------------------------------------------------------------- a notebook's view (issue 18)

def test_dir_of_ilc_lists_the_public_api():
    names = set(dir(ilc))
    assert {"run", "open_run", "validate", "load_campaign", "RunResult", "figure_sse"} <= names
    assert set(ilc.__all__) <= names


def test_the_repr_is_one_short_line(on_disk):
    text = repr(on_disk)
    assert "\n" not in text and len(text) < 300
    last = on_disk.summary.iloc[-1]
    assert text.startswith("<RunResult paper: 3 of 100 cycles") and f"{last['J_ex']:.4g}" in text
    assert str(on_disk.run_dir) in text


def test_repr_html_is_a_summary_table_and_the_cost_plot(on_disk):
    import base64
    import re

    page = on_disk._repr_html_()
    assert page.count("<table>") == 1 and "3 of 100" in page
    assert "expectations" in page and "within skipped" in page       # 3 of the campaign's 100 cycles
    [png] = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert base64.b64decode(png)[:8] == b"\x89PNG\r\n\x1a\n"
    assert isinstance(ilc.open_run(on_disk.run_dir), ilc.RunResult)


def test_a_run_shortened_in_python_does_not_speak_of_the_command_line(on_disk):
    skipped = [o for o in on_disk.check() if o.status == "skipped"]
    assert skipped and all("--cycles" not in o.message for o in skipped)
    assert "a shortened try-out" in skipped[0].message
