"""What the checks of issue 15 cost a run of the paper campaign, as ratios measured in this process.

* ``probe_over_validate``: the vendor probe of ``ilc validate`` (the FMU's binary loaded, instantiated
  and stepped in a child process, :mod:`ilc.plant.probe`) / the rest of validate (the same call with
  the probe's result cached);
* ``accuracy_over_trial``: the integrator's accuracy check (cycle 1 integrated again with half the rk4
  step, :mod:`ilc.runs.accuracy`) / one trial of the paper campaign as it runs;
* ``archive_check_over_validate``: the zip check of an FMU (:mod:`ilc.plant.archive`) / validate;
* ``accuracy_over_paper_run``: ``accuracy_over_trial`` over the 100 trials of the campaign (the share of a
  100-cycle run, counting its trials only, so an upper bound).

Wall time (the probe is a child process), median of ``--repeat``.  Usage::

    .venv/bin/python bench/bench_hardening.py [--repeat 3]

Writes bench/results/hardening.json.  Timings live here, never in tests.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from measure import RESULTS, median_time  # noqa: E402

from ilc.campaign import checks, load_campaign, validate_campaign  # noqa: E402
from ilc.loop.controller import SwitchedController  # noqa: E402
from ilc.loop.reference import references  # noqa: E402
from ilc.loop.trial import run_trial  # noqa: E402
from ilc.plant.archive import check_archive  # noqa: E402
from ilc.runs.runner import noise_for, open_plant, plant_parameters  # noqa: E402

PAPER = ROOT / "campaigns" / "paper.yaml"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)

    def validate_fresh():
        checks._PROBED.clear()
        assert validate_campaign(PAPER) == []

    def validate_cached():
        assert validate_campaign(PAPER) == []

    validate_fresh()
    t_fresh, _, _ = median_time(validate_fresh, a.repeat)
    t_cached, _, _ = median_time(validate_cached, a.repeat)
    c = load_campaign(PAPER)
    t_zip, _, _ = median_time(lambda: check_archive(c.plant.fmu), a.repeat)

    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)

    def trial(spec):
        plant = open_plant(spec, ref.T_a)
        try:
            return run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N),
                             parameters=plant_parameters(c, 1), noise=noise_for(c, 1), cycle=1)
        finally:
            plant.close()

    from ilc.runs.accuracy import tighter

    fine = c.plant.model_copy(update={"integrator": c.plant.integrator.model_copy(update=tighter(c.plant.integrator))})
    t_trial, _, _ = median_time(lambda: trial(c.plant), a.repeat)
    t_fine, _, _ = median_time(lambda: trial(fine), a.repeat)
    out = {
        "validate_s": t_fresh, "validate_cached_probe_s": t_cached,
        "probe_over_validate": (t_fresh - t_cached) / t_cached,
        "archive_check_s": t_zip, "archive_check_over_validate": t_zip / t_cached,
        "trial_s": t_trial, "accuracy_trial_s": t_fine,
        "accuracy_over_trial": t_fine / t_trial,
        "accuracy_over_paper_run": t_fine / (c.ilc.cycles * t_trial),
        "repeat": a.repeat,
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "hardening.json").write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
