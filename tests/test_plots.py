"""ilc.report.figures: the figures, on a synthetic run (no FMU)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from ilc.report import figures as plots
from ilc.errors import RunError
from ilc.units import BAR, MM
from .test_store import RATE, SP as SP_PA, synthetic_run, synthetic_trial

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return synthetic_run(tmp_path_factory.mktemp("runs"), cycles=50)


# -- figures ---------------------------------------------------------------

def test_plot_all_writes_pngs(run):
    paths = plots.plot_all(run)
    assert [p.name for p in paths] == ["tracking.png", "transition.png", "sse.png",
                                       "feedforward.png"]
    for p in paths:
        assert p.parent == run.figures_dir
        width, height = png_size(p)
        assert width >= 800 and height >= 500
        assert p.stat().st_size > 20_000      # a real plot, not an empty canvas
    assert not list(run.figures_dir.glob(".*.tmp"))


def test_tracking_figure_data(run):
    fig = plots.figure_tracking(run)
    ax_x, ax_p, ax_ex, ax_ep, bar = fig.axes          # the last: the colour bar of the cycles
    assert bar.get_ylabel().startswith("cycle j")
    lines = {(ax, ln.get_label()): ln for ax in fig.axes for ln in ax.get_lines()}
    assert {lab for (ax, lab) in lines if ax is ax_x} >= {"cycle 1", "cycle 10", "cycle 45",
                                                          "cycle 50", "w_x"}
    trial = synthetic_trial(10)
    ks = trial.k_switch
    # before the switch: samples 0..k_switch, in mm
    t, x = lines[(ax_x, "cycle 10")].get_data()
    np.testing.assert_array_equal(t, trial.t[: ks + 1])
    np.testing.assert_allclose(x, trial.x[: ks + 1] / MM, rtol=1e-15)
    _, e_x = lines[(ax_ex, "e_x cycle 10")].get_data()
    np.testing.assert_allclose(e_x, (trial.w_x - trial.x)[: ks + 1] / MM, rtol=1e-12, atol=1e-12)
    # after the switch: samples k_switch..N, in bar
    t, p = lines[(ax_p, "cycle 10")].get_data()
    np.testing.assert_array_equal(t, trial.t[ks:])
    np.testing.assert_allclose(p, trial.p[ks:] / BAR, rtol=1e-15)
    _, e_p = lines[(ax_ep, "e_p cycle 10")].get_data()
    np.testing.assert_allclose(e_p, (trial.w_p - trial.p)[ks:] / BAR, rtol=1e-12, atol=1e-12)
    # the switch is a circle at (t_switch, x(k_switch))
    circles = [ln for ln in ax_x.get_lines() if ln.get_marker() == "o"]
    assert any(ln.get_xdata()[0] == trial.t[ks] and ln.get_ydata()[0] == x[-1] for ln in circles)
    assert "Ram position before the switch" == ax_x.get_title()
    assert ax_p.get_ylabel() == "p [bar]" and ax_ex.get_ylabel() == "e_x [mm]"


def test_tracking_chosen_cycles_and_errors(run):
    fig = plots.figure_tracking(run, cycles=[3, 2])
    labels = [ln.get_label() for ln in fig.axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert labels == ["cycle 2", "cycle 3", "w_x"]
    with pytest.raises(RunError, match=r"cannot plot cycle\(s\) \[51\]: completed cycles are 1\.\.50"):
        plots.figure_tracking(run, cycles=[1, 51])


def test_default_cycles_of_a_short_run(tmp_path):
    store = synthetic_run(tmp_path, cycles=5)
    assert plots.choose_cycles(store) == [1, 5]
    empty = synthetic_run(tmp_path / "empty", cycles=0)
    with pytest.raises(RunError, match="no completed cycles; nothing to plot"):
        plots.plot_all(empty)


def test_sse_figure_data_and_rate(run):
    fig = plots.figure_sse(run)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    labels = [ln.get_label() for ln in ax.get_lines()]
    # J scales with the error squared: RATE**2 per cycle
    assert f"J_ex: x{RATE ** 2:.3f} per cycle, fitted over cycles 2-49" in labels
    assert any(lab.startswith("J_ep: x0.640") for lab in labels)
    marks = [ln for ln in ax.get_lines() if ln.get_label() == "not learned from"]
    assert len(marks) == 1 and list(marks[0].get_xdata()) == [12]
    J = run.summary()["J_ex"].to_numpy()
    j_line = next(ln for ln in ax.get_lines() if ln.get_label().startswith("J_ex"))
    np.testing.assert_array_equal(j_line.get_ydata(), J)


def test_transition_window(run):
    trial = synthetic_trial(1)
    fig = plots.figure_transition(run, cycles=[1], window=0.05)
    ax = fig.axes[0]
    t, _ = next(ln for ln in ax.get_lines() if ln.get_label() == "cycle 1").get_data()
    t_s = trial.t[trial.k_switch]
    assert t.min() >= t_s - 0.05 - 1e-12 and t.max() <= t_s + 0.05 + 1e-12
    sp = next(ln for ln in ax.get_lines() if ln.get_label().startswith("sp ="))
    assert sp.get_ydata()[0] == pytest.approx(77.0)
    with pytest.raises(RunError, match="window: expected > 0 s"):
        plots.figure_transition(run, window=0)


def test_feedforward_in_rpm(run):
    fig = plots.figure_feedforward(run, cycles=[2])
    ax = fig.axes[0]
    line = next(ln for ln in ax.get_lines() if ln.get_label() == "u_ff cycle 2")
    np.testing.assert_allclose(line.get_ydata()[:-1], synthetic_trial(2).u_ff * 60, rtol=1e-15)
    assert ax.get_ylabel() == "u [1/min]"


# -- figures from memory -----------------------------------------------------

def _line_data(fig) -> dict:
    """Every labelled line of a figure: (axes index, label) -> (x, y)."""
    return {(i, ln.get_label()): (np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata()))
            for i, ax in enumerate(fig.axes) for ln in ax.get_lines()
            if not ln.get_label().startswith("_")}


def _same_lines(a, b) -> None:
    da, db = _line_data(a), _line_data(b)
    assert da.keys() == db.keys()
    for key in da:          # the same numbers drawn, bit for bit: one code path
        for va, vb in zip(da[key], db[key]):
            np.testing.assert_array_equal(va, vb, err_msg=str(key))


class _InMemory:
    """A run result as the API gives it: a summary DataFrame, trial(j) and the
    resolved campaign (its name and switch.sp are drawn), no files."""

    def __init__(self, store):
        from types import SimpleNamespace

        self.summary = store.summary()
        self._trials = {j: store.load_cycle(j) for j in range(1, len(self.summary) + 1)}
        self.campaign = SimpleNamespace(name="synthetic", switch=SimpleNamespace(sp=SP_PA))

    def trial(self, j):
        return self._trials[j]


def test_figures_from_memory_draw_what_the_store_draws(run):
    """A run in memory (duck-typed summary + trial(j)) and a RunData built by hand
    give the same figures as the run directory they were read from."""
    mem = _InMemory(run)
    by_hand = plots.RunData(run.summary(), {j: run.load_cycle(j) for j in (2, 7)}, sp=SP_PA)
    for draw in (plots.figure_tracking, plots.figure_transition, plots.figure_feedforward):
        _same_lines(draw(run), draw(mem))
        _same_lines(draw(run, cycles=[2, 7]), draw(by_hand))     # RunData: the trials it holds
    _same_lines(plots.figure_sse(run), plots.figure_sse(mem))
    _same_lines(plots.figure_sse(run), plots.figure_sse(by_hand))
    assert "synthetic (in memory)" in plots.figure_sse(mem).axes[0].get_title()
    assert set(plots.figures(mem)) == {"tracking", "transition", "sse", "feedforward"}


def test_run_data_errors():
    df = synthetic_summary(3)
    data = plots.RunData(df, {1: synthetic_trial(1)})
    with pytest.raises(RunError, match=r"in memory: no trial of cycle 3 in this run data \(it holds cycles \[1\]\)"):
        plots.figure_tracking(data, cycles=[1, 3])
    with pytest.raises(RunError, match=r"cannot plot cycle\(s\) \[4\]: completed cycles are 1\.\.3"):
        plots.figure_tracking(data, cycles=[4])
    with pytest.raises(TypeError, match="cannot draw 'dict': the figures need a RunStore, a RunData"):
        plots.figure_sse({"summary": df})


def test_plot_all_reads_each_cycle_and_the_summary_once(tmp_path, monkeypatch):
    """The report's figures load each drawn cycle once, not once per figure."""
    from ilc.runs.store import RunStore

    store = synthetic_run(tmp_path, cycles=12)
    loads, summaries = [], []
    real_load, real_summary = RunStore.load_cycle, RunStore.summary
    monkeypatch.setattr(RunStore, "load_cycle", lambda self, j: loads.append(j) or real_load(self, j))
    monkeypatch.setattr(RunStore, "summary", lambda self: summaries.append(1) or real_summary(self))
    monkeypatch.setattr(plots, "_png", lambda fig: b"")      # what is read is the question, not the pixels
    plots.plot_all(store)
    assert sorted(loads) == [1, 10, 12] and len(summaries) == 1


def synthetic_summary(cycles: int):
    import pandas as pd

    from .test_store import summary_row

    return pd.DataFrame([summary_row(j, synthetic_trial(j)) for j in range(1, cycles + 1)])


def test_a_lean_run_draws_the_cycles_it_kept_and_no_figures_when_told(tmp_path, monkeypatch):
    """store.trajectories: first_last keeps cycles 1 and 12 of 12: the default cycles are
    those of 1, 10, 45, last that exist on disk; store.figures: false draws nothing."""
    from ilc.runs.store import RunStore, StoreOptions

    from .test_store import RESOLVED, summary_row

    def lean(root, **options):
        store = RunStore.create(root, "lean", RESOLVED, {"fmu_sha256": {}}, options=StoreOptions(**options))
        for j in range(1, 13):
            trial = synthetic_trial(j)
            store.write_cycle(j, trial, summary_row(j, trial), synthetic_trial(j + 1).u_ff)
        return store

    store = lean(tmp_path / "a", trajectories="first_last")
    assert 10 not in store.stored_cycles()
    assert plots.choose_cycles(store) == [1, 12] == sorted(plots.run_data(store).trials)
    monkeypatch.setattr(plots, "_png", lambda fig: b"")
    assert len(plots.plot_all(store)) == 4
    assert plots.plot_all(lean(tmp_path / "b", figures=False)) == []
