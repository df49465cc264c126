"""Speed of trials with and without events, and the cost of the event machinery on smooth FMUs.

Ratios against baselines run in the same process, best of ``--repeat`` runs
(the machines here are shared and noisy):

* trial time / real time (the cycle's duration) of a closed-loop trial of
  N = 4000 samples at T_a = 1 ms, compiled and Python: the event-free
  injection unit (the fast path), the end stop fixture driven into its stop
  (state events: impact, then held; linearised too, as a multiple of its
  trial) and the bouncing ball (seven state events);
* the overhead of the event machinery on a smooth FMU: the injection unit
  forced through the event path against its fast path, compiled and Python
  (in-process ratio; the fast path is what smooth FMUs get);
* an FMI 2.0 FMU without ``completedIntegratorStepNotNeeded`` (the linear test
  fixture): FMI requires completedIntegratorStep after every step, which
  puts it on the event path; its ratio against the fast path it would take
  if it declared the call unneeded.

Writes bench/results/events.json.  Run: ``.venv/bin/python bench/bench_events.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ilc.campaign import load_campaign  # noqa: E402
from ilc.loop.controller import SwitchedController  # noqa: E402
from ilc.loop.reference import references  # noqa: E402
from ilc.linear.linearise import linearise  # noqa: E402
from ilc.plant.model_exchange import ModelExchangePlant
from ilc.plant.description import VarSpec  # noqa: E402
from ilc.loop.trial import run_trial  # noqa: E402

T_A, N = 1e-3, 4000


def best(f, repeat):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def force_event_path(plant, on: bool):
    """Switch the event machinery on or off after a reset (what reset decides from the FMU)."""
    plant.has_events = on
    if plant.compiled:
        plant._kernel.struct.events = int(on)


def trial_runner(plant, ctl, w_x, w_p, force=None, params=None):
    t = np.arange(N + 1) * T_A
    u_ff = np.zeros(N)

    def run():
        if force is None:
            return run_trial(plant, ctl, t, w_x, w_p, u_ff, params)
        # reset, then force the path, then the same loop as run_trial from the reset state
        orig = plant.reset
        try:
            def reset(parameters=None):
                s = orig(parameters)
                force_event_path(plant, force)
                return s
            plant.reset = reset
            return run_trial(plant, ctl, t, w_x, w_p, u_ff, params)
        finally:
            plant.reset = orig
    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from tests.fmus.build import build_linear_fmi2
    from tests.fmus.events_build import build_event_fmu

    cycle = N * T_A
    out: dict = {"N": N, "T_a": T_A, "cycle_s": cycle}
    t = np.arange(N + 1) * T_A
    with tempfile.TemporaryDirectory() as tmp:
        endstop = build_event_fmu(Path(tmp), "endstop", 3)
        ball = build_event_fmu(Path(tmp), "ball", 3)
        linear = build_linear_fmi2(Path(tmp), 2, 2)
        injection = ROOT / "fmus" / "InjectionUnit.fmu"
        # end stop: position control on a ramp past the stop, pressure control after p >= sp
        es_ctl = SwitchedController(K_px=200.0, K_pp=0.004, sp=1500.0, u_min=-20.0, u_max=20.0)
        es_ref = (np.minimum(0.1 * t, 0.08), np.full(N + 1, 2000.0))
        ball_ctl = SwitchedController(K_px=0.0, K_pp=0.0, sp=1e30, u_min=-1.0, u_max=1.0)
        ball_ref = (np.zeros(N + 1), np.zeros(N + 1))
        # the injection unit in the paper's campaign (section 5), N = 4000 at 1 ms
        c = load_campaign(ROOT / "campaigns" / "paper.yaml")
        ref = references(c)
        assert ref.N == N and ref.T_a == T_A
        inj_ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp,
                                     c.controller.u_min, c.controller.u_max)
        inj_ref, inj_params = (ref.w_x, ref.w_p), c.plant.parameters
        lin_ctl = SwitchedController(K_px=1.0, K_pp=1.0, sp=1e9, u_min=-10.0, u_max=10.0)
        lin_ref = (t, t)
        for label, compiled in (("compiled", None), ("python", False)):
            rep = args.repeat if compiled is None else 1
            res: dict = {}
            with ModelExchangePlant(injection, {"u": VarSpec("u"), "x": VarSpec("x"), "p": VarSpec("p")}, T_A,  # ours: SI
                       compiled=compiled) as p:
                s_fast, tr = best(trial_runner(p, inj_ctl, *inj_ref, params=inj_params), rep)
                assert tr.ok and not p.has_events, tr.message
                s_ev, tr_ev = best(trial_runner(p, inj_ctl, *inj_ref, force=True, params=inj_params), rep)
                assert tr_ev.ok and np.array_equal(tr_ev.x, tr.x)   # the same arithmetic, bit for bit
                res["event_free_injection_unit"] = {"trial_s": s_fast, "trial_over_real_time": s_fast / cycle}
                res["smooth_on_event_path_over_fast_path"] = s_ev / s_fast
            with ModelExchangePlant(endstop, {"u": VarSpec("u", 1.0), "x": VarSpec("x", 1.0), "p": VarSpec("p", 1.0)}, T_A,
                       compiled=compiled) as p:
                s, tr = best(trial_runner(p, es_ctl, *es_ref), rep)
                assert tr.ok and tr.k_switch is not None and np.nanmax(tr.x) <= 0.05 + 1e-12, tr.message
                n_events = int(p._calls.state.n_events)
                s_lin, _ = best(lambda: linearise(p, es_ctl, tr), 1)
                res["end_stop"] = {"trial_s": s, "trial_over_real_time": s / cycle, "events": n_events,
                                   "linearise_over_trial": s_lin / s, "states": p.n_states}
            with ModelExchangePlant(ball, {"u": VarSpec("u", 1.0), "x": VarSpec("h", 1.0), "p": VarSpec("v", 1.0)}, T_A,
                       compiled=compiled) as p:
                s, tr = best(trial_runner(p, ball_ctl, *ball_ref), rep)
                assert tr.ok and np.nanmin(tr.x) >= -1e-9, tr.message
                res["bouncing_ball"] = {"trial_s": s, "trial_over_real_time": s / cycle,
                                        "events": int(p._calls.state.n_events)}
            with ModelExchangePlant(linear, {"u": VarSpec("u", 1.0), "x": VarSpec("y1", 1.0), "p": VarSpec("y2", 1.0)}, T_A,
                       compiled=compiled) as p:
                s_cis, tr = best(trial_runner(p, lin_ctl, *lin_ref), rep)
                assert tr.ok and p.has_events and p.needs_completed_step
                s_fast, _ = best(trial_runner(p, lin_ctl, *lin_ref, force=False), rep)
                res["fmi2_needing_completed_step_over_fast_path"] = s_cis / s_fast
            out[label] = res
    out["python_over_compiled_end_stop_trial"] = out["python"]["end_stop"]["trial_s"] / out["compiled"]["end_stop"]["trial_s"]
    # the headline figures (bench/run.py)
    out["event_free_trial_realtime_ratio"] = out["compiled"]["event_free_injection_unit"]["trial_over_real_time"]
    out["event_fmu_trial_realtime_ratio"] = out["compiled"]["end_stop"]["trial_over_real_time"]
    out["event_machinery_on_smooth_over_fast_path"] = out["compiled"]["smooth_on_event_path_over_fast_path"]
    dest = ROOT / "bench" / "results" / "events.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(out, indent=2) + "\n")
    for label in ("compiled", "python"):
        r = out[label]
        print(f"{label:9s} trial / real time: event-free injection unit {r['event_free_injection_unit']['trial_over_real_time']:.2e}, "
              f"end stop {r['end_stop']['trial_over_real_time']:.2e} ({r['end_stop']['events']} events), "
              f"ball {r['bouncing_ball']['trial_over_real_time']:.2e} ({r['bouncing_ball']['events']} events)")
        print(f"{'':9s} event machinery on a smooth FMU: x{r['smooth_on_event_path_over_fast_path']:.2f} of the fast path; "
              f"FMI 2.0 needing completedIntegratorStep: x{r['fmi2_needing_completed_step_over_fast_path']:.2f}; "
              f"end stop linearisation = {r['end_stop']['linearise_over_trial']:.1f} trials")
    print(f"wrote {dest.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
