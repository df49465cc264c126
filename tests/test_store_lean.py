"""ilc.runs.store lean runs: what each store.trajectories mode keeps, figures off, resume from a lean run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ilc.errors import RunError
from ilc.runs.store import RunStore, StoreOptions
from tests.test_store import RESOLVED, assert_trials_identical, summary_row, synthetic_trial


def lean_run(root: Path, options: StoreOptions, cycles: int = 12, linearised=(1, 6, 11)) -> RunStore:
    store = RunStore.create(root, "lean", dict(RESOLVED), {}, run_dir=root / "run", options=options)
    for j in range(1, cycles + 1):
        row = summary_row(j, synthetic_trial(j))
        row["linearised"] = j in linearised
        store.write_cycle(j, synthetic_trial(j), row, synthetic_trial(j + 1).u_ff)
    return store


def files(store: RunStore, sub: str) -> list[str]:
    return sorted(p.name for p in (store.path / sub).glob("*"))


@pytest.mark.parametrize("mode, kept", [
    ("all", list(range(1, 13))),
    ("first_last", [1, 11, 12]),          # 11: the last linearised cycle, what a resume needs
    ({"every": 5}, [1, 5, 10, 11, 12]),
    ("none", [11]),
])
def test_each_mode_keeps_what_it_says_and_what_a_resume_needs(tmp_path, mode, kept):
    store = lean_run(tmp_path, StoreOptions.from_dict({"trajectories": mode}))
    assert store.stored_cycles() == kept
    assert files(store, "cycles") == [f"cycle_{j:04d}.parquet" for j in kept]
    lean = mode != "all"
    assert files(store, "feedforward") == (["u_ff_0013.npy"] if lean else
                                           [f"u_ff_{j:04d}.npy" for j in range(2, 14)])
    reopened = RunStore.open(store.path)          # the options come back from meta.json
    assert reopened.options == store.options
    for j in kept:   # what is kept is exact
        assert_trials_identical(reopened.load_cycle(j), synthetic_trial(j))
    assert np.array_equal(reopened.load_feedforward(13), synthetic_trial(13).u_ff)
    if lean:
        with pytest.raises(RunError, match="were not kept"):
            reopened.load_cycle(2)
    assert len(reopened.summary()) == 12          # the summary always has every cycle


def test_discarding_the_resume_state_leaves_only_the_kept_cycles(tmp_path):
    store = lean_run(tmp_path, StoreOptions.from_dict({"trajectories": "first_last"}))
    store.discard_resume_state()
    assert files(store, "cycles") == ["cycle_0001.parquet"] and files(store, "feedforward") == []
    assert RunStore.open(store.path).completed_cycles() == 12
    full = RunStore.create(tmp_path, "full", dict(RESOLVED), {}, run_dir=tmp_path / "full")
    with pytest.raises(RunError, match="only a lean run"):
        full.discard_resume_state()


def test_bad_options_are_named():
    with pytest.raises(RunError, match="store.trajectories: expected one of all, first_last, none"):
        StoreOptions(trajectories="some")
    with pytest.raises(RunError, match="every: k with an integer k >= 1"):
        StoreOptions.from_dict({"trajectories": {"every": 0}})
    assert StoreOptions.from_dict({"trajectories": {"every": 10}}).to_dict()["trajectories"] == {"every": 10}


def test_no_figures_means_no_png_and_a_report_without_them(tmp_path):
    from ilc.report.pages import write_report

    store = lean_run(tmp_path, StoreOptions(trajectories="none", figures=False, fsync=False))
    md, html = write_report(store)
    assert not list(store.figures_dir.glob("*.png"))
    assert "<img" not in html.read_text() and "J_ex" in md.read_text()


#: the paper's machine cut to N = 400 samples (4 ms, 1.6 s: the switch at about 1.4 s is inside)
SHORT = {"trajectories": {"T_a": "4 ms", "duration": "1.6 s",
                          "x": {"segments": [{"ramp": "55 mm/s", "until": "1.6 s"}]},
                          "p": {"steps": [{"t": "1.38 s", "value": "96 bar"}]}}}


@pytest.mark.slow
def test_a_lean_run_resumes_to_the_uninterrupted_result(tmp_path, injection_fmu):
    """Run 2 cycles keeping no trajectories, resume to 4: the summary equals a 4-cycle run keeping all.

    Exact equality: the resume re-linearises along the kept trajectory and
    continues from the kept feedforward, the same numbers as without a stop.
    """
    from ilc.campaign import load_campaign
    from ilc.runs.runner import run_campaign
    from ilc.runs.session import resume

    over = {"ilc": {"cycles": 4, "relinearise": 1}, "plant": {"integrator": {"substeps": 16}}, **SHORT}
    root = Path(__file__).resolve().parents[1]
    full_c = load_campaign(root / "campaigns" / "machine.yaml", overrides=over)
    full = RunStore.create(tmp_path, "m", full_c.model_dump(mode="json"), {}, run_dir=tmp_path / "full")
    ref = run_campaign(full_c, full).summary
    short = load_campaign(root / "campaigns" / "machine.yaml", overrides={**over, "ilc": {"cycles": 2, "relinearise": 1}})
    lean = RunStore.create(tmp_path, "m", short.model_dump(mode="json"), {}, run_dir=tmp_path / "lean",
                           options=StoreOptions(trajectories="none", figures=False, fsync=False))
    run_campaign(short, lean)
    got = resume(tmp_path / "lean", cycles=4).summary
    cols = ["J_ex", "J_ep", "e_x_max", "e_p_max", "k_switch", "learned", "linearised"]
    assert got[cols].equals(ref[cols])


def test_a_lean_run_with_model_fit_resumes_with_its_stored_fit(tmp_path, injection_fmu):
    """A lean store keeps no cycle 1: the resume takes the fit from model_fit.json, and ends as the run that
    was not stopped (exactly)."""
    import json

    from ilc.campaign import load_campaign
    from ilc.learning.fit import FIT_FILE
    from ilc.runs.runner import run_campaign
    from ilc.runs.session import resume

    over = {"ilc": {"cycles": 4, "relinearise": 1}, "plant": {"integrator": {"substeps": 16}},
            "model": {"parameters": {}, "fit": {"parameters": ["mould.K_melt", "mould.Q_ref"]}},
            "disturbances": [], **SHORT}
    root = Path(__file__).resolve().parents[1]
    full_c = load_campaign(root / "campaigns" / "machine.yaml", overrides=over)
    full = RunStore.create(tmp_path, "m", full_c.model_dump(mode="json"), {}, run_dir=tmp_path / "full")
    ref = run_campaign(full_c, full)
    assert ref.model_fit["used"] and ref.model_fit["factor"]["mould.K_melt"] == pytest.approx(1.2, rel=0.02)
    short = load_campaign(root / "campaigns" / "machine.yaml", overrides={**over, "ilc": {"cycles": 2, "relinearise": 1}})
    lean = RunStore.create(tmp_path, "m", short.model_dump(mode="json"), {}, run_dir=tmp_path / "lean",
                           options=StoreOptions(trajectories="none", figures=False, fsync=False))
    run_campaign(short, lean)
    assert 1 not in lean.stored_cycles() and (tmp_path / "lean" / FIT_FILE).is_file()
    got = resume(tmp_path / "lean", cycles=4).summary
    cols = ["J_ex", "J_ep", "e_x_max", "e_p_max", "k_switch", "learned", "linearised"]
    assert got[cols].equals(ref.summary[cols])
    assert json.loads((tmp_path / "lean" / FIT_FILE).read_text()) == json.loads(json.dumps(ref.model_fit))
