"""ilc.report.pages: the run report and the comparison of runs, on synthetic runs (no FMU)."""

from __future__ import annotations

import base64
import re

import pytest

from ilc.errors import RunError
from ilc.report.pages import compare, first_within_tolerance, write_report
from ilc.runs.store import RunStore
from .test_plots import PNG_MAGIC
from .test_store import RESOLVED, synthetic_run

#: any reference to a resource the page would fetch
EXTERNAL = re.compile(r"""(src|href)\s*=\s*["']?\s*(https?:|//)|url\(\s*["']?(https?:|//)|@import""",
                      re.IGNORECASE)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return synthetic_run(tmp_path_factory.mktemp("runs"), cycles=50)


@pytest.fixture(scope="module")
def report(run):
    return write_report(run)


def expected_first_within(df) -> int:
    """Independent of ilc.report.pages: scan the rows in order."""
    for _, rec in df.iterrows():
        if rec["e_x_max"] <= 0.1 and rec["e_p_max"] <= 1.0:
            return int(rec["cycle"])
    raise AssertionError("the synthetic run should reach the tolerance")


def test_report_files(run, report):
    md, page = report
    assert (md, page) == (run.path / "report.md", run.path / "report.html")
    assert {p.name for p in run.figures_dir.glob("*.png")} == {
        "tracking.png", "transition.png", "sse.png", "feedforward.png"}


def test_html_is_self_contained(report):
    text = report[1].read_text()
    assert text.startswith("<!DOCTYPE html>") and "<style>" in text
    assert not EXTERNAL.search(text)
    assert "http://" not in text and "https://" not in text
    images = re.findall(r'<img [^>]*src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 4
    for data in images:
        assert base64.b64decode(data)[:8] == PNG_MAGIC


def test_markdown_lists_the_table_values(run, report):
    md = report[0].read_text()
    df = run.summary()
    for c in (1, 10, 45, 50):
        rec = df.loc[df["cycle"] == c].iloc[0]
        cells = [str(c)] + [f"{rec[k]:.4g}" for k in ("J_ex", "J_ep", "e_x_max", "e_p_max", "p_peak_bar")]
        assert "| " + " | ".join(cells) + " | ok |" in md, c
    assert "| 2 | " not in md           # only the first, 10th, 45th and last cycles
    hit = expected_first_within(df)
    assert f"e_p_max <= 1 bar: cycle {hit}." in md
    later = df[df["cycle"] >= 2]
    top = later.loc[later["p_peak_bar"].idxmax()]
    assert f"Largest measured pressure from cycle 2: {top['p_peak_bar']:.2f} bar, at cycle {top['cycle']}." in md
    assert "| J_ex | 0.64 | 2-49 |" in md           # RATE**2, fitted over cycles 2..49
    assert "Cycles not learned from: 12." in md
    assert "](figures/sse.png)" in md


def test_markdown_shows_campaign_and_meta(run, report):
    md = report[0].read_text()
    assert md.startswith("# ILC run: synthetic")
    assert RESOLVED["description"] in md
    assert "| FMU sha256 | InjectionUnit.fmu: " + "ab" * 32 + " |" in md
    assert "| ilc version | 0.1.0 |" in md
    # sp and the gains are stored in SI and shown in the paper's units
    for row in ("| switch.sp | 77 | bar |", "| controller.K_px | 90 | 1/min/mm |",
                "| controller.K_pp | 10 | 1/min/bar |",
                "| ilc.q_u | 1e-06 | 1 |", "| ilc.eta | 0.15 | 1 |", "| ilc.cycles | 30 |  |"):
        assert row in md, row


def test_report_tolerates_a_sparse_campaign(tmp_path):
    store = RunStore.create(tmp_path, "bare", {"ilc": {"eta": 0.5}}, {"fmu_sha256": {}})
    md, page = write_report(store)
    text = md.read_text()
    assert "| ilc.eta | 0.5 | 1 |" in text and "switch.sp" not in text
    assert "No cycle has completed yet." in text
    assert "<img" not in page.read_text()


def test_tolerance_not_reached(tmp_path, monkeypatch):
    from ilc.report import figures as plots

    monkeypatch.setattr(plots, "_png", lambda fig: PNG_MAGIC)     # the text is the question here
    store = synthetic_run(tmp_path, cycles=8, rate=0.95)
    assert first_within_tolerance(store.summary()) is None
    assert "e_p_max <= 1 bar: not reached." in write_report(store)[0].read_text()


def test_compare(tmp_path, run):
    slow = synthetic_run(tmp_path / "b", cycles=20, rate=0.9, name="slower")
    page = compare([run.path, slow.path], tmp_path / "cmp")
    assert page == tmp_path / "cmp" / "compare.html"
    text = page.read_text()
    assert not EXTERNAL.search(text)
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 1
    md = (tmp_path / "cmp" / "compare.md").read_text()
    final = slow.summary().iloc[-1]
    row = (f"| slower / {slow.path.name} | 20 | {final['J_ex']:.4g} | {final['J_ep']:.4g} | "
           f"{final['e_x_max']:.4g} | {final['e_p_max']:.4g} | 0.81 | 0.81 | not reached |")
    assert row in md
    assert f"| synthetic / {run.path.name} | 50 |" in md
    assert (tmp_path / "cmp" / "compare_sse.png").read_bytes()[:8] == PNG_MAGIC


def test_compare_figure_labels(tmp_path, run):
    from ilc.report.figures import figure_sse_overlay

    fig = figure_sse_overlay([run, run], ["a", "b"])
    labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
    assert labels == ["a (x0.640/cycle, cycles 2-49)", "b (x0.640/cycle, cycles 2-49)"]
    assert fig.axes[0].get_yscale() == "log" == fig.axes[1].get_yscale()


def test_compare_to_a_named_file_and_errors(tmp_path, run):
    page = compare([run.path], tmp_path / "out" / "mine.html")
    assert page.is_file() and (tmp_path / "out" / "mine.md").is_file()
    assert (tmp_path / "out" / "mine_sse.png").is_file()
    with pytest.raises(RunError, match="compare: no run directories given"):
        compare([], tmp_path)
    with pytest.raises(RunError, match="not a run directory"):
        compare([tmp_path / "out"], tmp_path / "x")


def test_other_settings_are_listed_once(report):
    md = report[0].read_text()
    assert "| switch.filter_s | 0.005 | SI |" in md     # not in this version's schema: as stored
    assert md.count("\n| switch.sp |") == 1


# ----------------------------------------------------------------- the report drawn by ilc run's child process

def _files(run_dir):
    return {p.relative_to(run_dir): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file() and (p.suffix == ".png" or p.name.startswith("report."))}


@pytest.mark.parametrize("fork", [True, False])
def test_the_child_process_writes_the_report_write_report_writes(tmp_path, fork):
    """ilc run's report child (its fork draws the tracking figure): the same figures and pages, byte for
    byte, as write_report in this process."""
    import shutil

    from ilc.report.child import ReportProcess

    run = synthetic_run(tmp_path / "a", cycles=12)
    other = tmp_path / "b" / run.path.name            # the figures' titles name the run's folder
    shutil.copytree(run.path, other)
    write_report(run)
    with ReportProcess(fork=fork) as child:
        child.begin()
        assert child.running
        child.start(other)
        md, html = child.wait()
    assert not child.running
    assert (md, html) == (other / "report.md", other / "report.html")
    expected, found = _files(run.path), _files(other)
    assert set(expected) == set(found) and len(expected) == 6
    for name, data in expected.items():          # the pages name where their run is; otherwise the same
        assert found[name].replace(str(other).encode(), str(run.path).encode()) == data, name


@pytest.mark.parametrize("fork", [True, False])
def test_the_child_process_says_what_went_wrong_in_one_line(tmp_path, fork):
    from ilc.report.child import ReportProcess
    from ilc.runs.store import StoreWriteError

    with ReportProcess(fork=fork) as child:          # not a run directory: the store's own refusal
        child.begin()
        child.start(tmp_path / "nothing")
        with pytest.raises(RunError, match=r"nothing: not a run directory: no such directory") as info:
            child.wait()
    assert "\n" not in str(info.value)
    run = synthetic_run(tmp_path / "runs", cycles=3)
    run.figures_dir.rmdir()
    run.figures_dir.write_text("")          # a figure cannot be written: the store's StoreWriteError, again
    with ReportProcess(fork=fork) as child:
        child.begin()
        child.start(run.path)
        with pytest.raises(StoreWriteError, match=r"figures/\w+\.png: cannot write: File exists") as info:
            child.wait()
    assert isinstance(info.value, OSError) and "\n" not in str(info.value)


@pytest.mark.parametrize("fork", [True, False])
def test_a_child_process_not_asked_ends_and_writes_nothing(tmp_path, fork):
    import os

    from ilc.report.child import ReportProcess

    run = synthetic_run(tmp_path, cycles=3)
    child = ReportProcess(fork=fork)
    child.begin()
    pid = child._pid if fork else child._proc.pid
    child.close()
    assert not child.running
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)                   # reaped: no zombie left
    assert not list(run.figures_dir.iterdir()) and not (run.path / "report.html").exists()


@pytest.mark.parametrize("load", [0.0, 99.0])
def test_the_figures_drawn_in_two_processes_are_those_drawn_in_one(tmp_path, monkeypatch, load):
    """With a core free the child draws the tracking figure in a fork of itself; without, all in itself:
    either way the bytes write_report draws."""
    import hashlib
    import os

    from ilc.report import child

    run = synthetic_run(tmp_path, cycles=12)
    write_report(run)
    expected = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in run.figures_dir.iterdir()}
    for p in run.figures_dir.iterdir():
        p.unlink()
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    paths = child._draw_in_two(run)
    assert [p.name for p in paths] == ["tracking.png", "transition.png", "sse.png", "feedforward.png"]
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths} == expected


def test_an_error_in_the_fork_comes_back_as_its_reply(tmp_path, monkeypatch):
    import os

    from ilc.report import child

    run = synthetic_run(tmp_path, cycles=3)
    run.figures_dir.rmdir()
    run.figures_dir.write_text("")            # the fork's tracking.png, like every figure, cannot be written
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    reply = child._answer({"run_dir": str(run.path)})
    assert reply["write"]["errno"] is not None and "cannot write" in reply["error"]
    assert reply["write"]["path"].endswith(".png") and "\n" not in reply["error"]
