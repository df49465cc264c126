"""Learning in a handful of cycles (issue 10): the constrained QP's speed, and J per cycle.

Two parts, each writing its half of ``bench/results/learning.json``:

``qp``
    One update on the injection unit's real linearisation (paper campaign,
    along its first cycle) at N = 4000 (T_a = 1 ms) and N = 16 000 (T_a =
    0.25 ms): the Riccati solver (baseline, build + step), the sparse QP
    without constraints (its answer against Riccati's), and the QP with
    the input limits, a rate limit of 50 1/min/ms and a 99 bar ceiling.

``campaigns``
    J = J_ex + J_ep (J_ep carries q_p, eq. 19) per cycle for the paper's
    eta = 0.15, ``eta: auto`` and ``eta: auto`` with ``p_max`` 3 bar above
    the packing level (99 bar), on ``paper.yaml`` and ``machine.yaml``:
    the first cycle within 0.1 mm and 1 bar, whether J never rose by more
    than 1 % before reaching its floor, the floor (median of the last
    cycles), and the largest true pressure after the first learned update.

Usage::

    .venv/bin/python bench/bench_learning.py [qp] [campaigns] [--figure docs/learning_J.png]

Several minutes on the 2-core machine for ``campaigns`` (the constrained
runs solve three QPs per cycle); ``qp`` about half a minute.  Timings live
here, never in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ilc.api import run  # noqa: E402
from ilc.campaign import load_campaign  # noqa: E402
from ilc.update.constrained import ConstrainedSolver, Limits  # noqa: E402
from ilc.learning.fit import DEFAULT_FIT_PARAMETERS  # noqa: E402
from ilc.learning.policy import FLAT_CYCLES, FLAT_DECREASE  # noqa: E402  (a flat cycle, as the run warns of it)
from ilc.loop.controller import SwitchedController  # noqa: E402
from ilc.linear.linearise import linearise  # noqa: E402
from ilc.learning.metrics import errors_eng, first_within_tolerance  # noqa: E402
from ilc.loop.reference import references  # noqa: E402
from ilc.plant.factory import open_plant  # noqa: E402
from ilc.loop.trial import run_trial  # noqa: E402
from ilc.update.norm_optimal import RiccatiSolver, Weights  # noqa: E402

OUT = ROOT / "bench" / "results" / "learning.json"
CAMPAIGNS = ROOT / "campaigns"
P_MAX = "99 bar"          # 3 bar above the packing level of 96 bar
RUNS = {   # name: (campaign, overrides, cycles)
    "paper, eta 0.15": ("paper.yaml", {}, 50),
    "paper, eta auto": ("paper.yaml", {"ilc": {"eta": "auto", "relinearise": 1}}, 8),
    "paper, eta auto, p_max 99 bar": ("paper.yaml", {"ilc": {"eta": "auto", "relinearise": 1,
                                                             "constraints": {"p_max": P_MAX}}}, 8),
    "machine, eta 0.15": ("machine.yaml", {}, 80),
    "machine, eta auto": ("machine.yaml", {"ilc": {"eta": "auto", "relinearise": 1}}, 25),
    "machine, eta auto, p_max 99 bar": ("machine.yaml", {"ilc": {"eta": "auto", "relinearise": 1,
                                                                 "constraints": {"p_max": P_MAX}}}, 25),
}


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def bench_qp() -> list[dict]:
    rows = []
    for N, T_a in ((4000, "1 ms"), (16000, "0.25 ms")):
        c = load_campaign(CAMPAIGNS / "paper.yaml", overrides={"trajectories": {"T_a": T_a}})
        ref = references(c)
        ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                                 c.controller.u_max)
        with open_plant(c.plant, ref.T_a) as plant:
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, np.zeros(ref.N), c.plant.parameters)
            lin, t_lin = timed(lambda: linearise(plant, ctl, trial, parameters=c.plant.parameters))
        eng = lin.scaled(60.0, {"x": 1e3, "p": 1e-5})
        w = Weights.phased(1.0, 0.1, 1e-6, ref.N, trial.k_switch, 0.02 / ref.T_a)
        e_x, e_p = errors_eng(trial)
        u, p = trial.u_ff * 60, trial.p[1:] * 1e-5
        ric, t_rb = timed(lambda: RiccatiSolver(eng, w))
        g_r, t_rs = timed(lambda: ric.step(e_x, e_p, u))
        qp, t_qb = timed(lambda: ConstrainedSolver(eng, w))
        free, t_qf = timed(lambda: qp.step(e_x, e_p, u))
        lim = Limits(u_min=-2496.0, u_max=2496.0, du_max=50.0 * ref.T_a * 1e3, p_max=99.0)
        cons, t_qc = timed(lambda: qp.step(e_x, e_p, u, lim, p=p))
        row = {"N": ref.N, "n": eng.n, "linearise_s": t_lin, "riccati_build_s": t_rb, "riccati_step_s": t_rs,
               "qp_build_s": t_qb, "qp_unconstrained_step_s": t_qf,
               "qp_unconstrained_rel_diff": float(np.abs(free.g - g_r).max() / np.abs(g_r).max()),
               "qp_constrained_step_s": t_qc, "qp_constrained_iterations": cons.iterations,
               "qp_constrained_active": cons.active,
               "qp_constrained_peak_bar": float((p + cons.dz_p).max()),
               "unconstrained_peak_bar": float((p + free.dz_p).max()),
               "ratio_qp_constrained_over_riccati": (t_qb + t_qc) / (t_rb + t_rs)}
        rows.append(row)
        print(f"N = {row['N']:6d}: Riccati {t_rb + t_rs:.3f} s; QP unconstrained {t_qb + t_qf:.3f} s "
              f"(vs Riccati {row['qp_unconstrained_rel_diff']:.1e}); QP with limits {t_qb + t_qc:.3f} s "
              f"({cons.iterations} iterations, active {cons.active}, predicted peak "
              f"{row['qp_constrained_peak_bar']:.2f} bar, unconstrained {row['unconstrained_peak_bar']:.1f})",
              flush=True)
    return rows


def _monotone_until_floor(J: np.ndarray, floor: float) -> tuple[bool, int]:
    """J never rose by more than 1 % before first reaching 1.2 x its floor; and that cycle (1-based)."""
    reach = int(np.argmax(J <= 1.2 * floor)) if np.any(J <= 1.2 * floor) else len(J) - 1
    ok = all(b <= a * 1.01 for a, b in zip(J[:reach], J[1:reach + 1]))
    return ok, reach + 1


def bench_campaigns() -> dict:
    out = {}
    for name, (file, ov, cycles) in RUNS.items():
        res, t = timed(lambda: run(CAMPAIGNS / file, overrides=ov, cycles=cycles))
        df = res.summary
        J = (df.J_ex + df.J_ep).to_numpy(dtype=float)
        tail = 20 if cycles >= 50 else min(10, len(J) // 2)
        floor = float(np.median(J[-tail:]))
        mono, reach = _monotone_until_floor(J, floor)
        peaks = []
        for j in range(1, len(df) + 1):
            tr = res.trial(j)
            peaks.append(float(np.max(tr.extras.get("p_true", tr.p))) / 1e5)
        row = {"campaign": file, "overrides": ov, "cycles": len(df), "stopped": res.stopped,
               "J": J.tolist(), "eta": df["eta"].tolist(), "e_x_max": df.e_x_max.tolist(),
               "e_p_max": df.e_p_max.tolist(), "peak_p_bar": peaks,
               "first_within_tolerance": first_within_tolerance(df, e_x_tol=0.1, e_p_tol=1.0),
               "floor": floor, "floor_over_cycles": f"last {tail}",
               "monotone_until_floor": mono, "floor_reached_cycle": reach,
               "max_peak_after_first_update_bar": max(peaks[1:]), "wall_s": t}
        out[name] = row
        print(f"{name:34s} first within 0.1 mm / 1 bar: {row['first_within_tolerance']}; floor {floor:.4g} "
              f"({row['floor_over_cycles']}) reached at cycle {reach}, monotone before: {mono}; "
              f"largest p after cycle 1: {row['max_peak_after_first_update_bar']:.2f} bar; {t:.0f} s", flush=True)
    return out


# --------------------------------------------------------------------------- robustness (issue 17)

def _staircase(sp_bar: float, t1: float, scale: float = 1.0) -> dict:
    """The paper's packing staircase (96, 80, 64 bar after a start at sp), moved to start at ``t1`` and scaled."""
    return {"start": f"{sp_bar:g} bar",
            "steps": [{"t": f"{t1:.3f} s", "value": f"{96 * scale:.4g} bar"},
                      {"t": f"{t1 + 1.02:.3f} s", "value": f"{80 * scale:.4g} bar"},
                      {"t": f"{t1 + 1.82:.3f} s", "value": f"{64 * scale:.4g} bar"}],
            "rise": "80 ms"}


def _ramp(v: float) -> dict:
    """A ramp of ``v`` mm/s with the staircase moved to where the cavity is full (74.4 mm, 27 ms later)."""
    t1 = 74.4 / v + 0.027
    return {"trajectories": {"duration": f"{t1 + 2.62:.3f} s",
                             "x": {"start": "0 mm", "segments": [{"ramp": f"{v:g} mm/s", "until": f"{t1 + 2.62:.3f} s"}],
                                   "smooth": "50 ms"},
                             "p": _staircase(77, t1)}}


def _switch(sp: float) -> dict:
    """Switch-over at ``sp`` bar, the staircase scaled so that sp stays 80 % of the packing level."""
    return {"switch": {"sp": f"{sp:g} bar"}, "trajectories": {"p": _staircase(sp, 1.38, sp / 77)}}


def _plant(**params) -> dict:
    """The machine's parameters differ from the learning model's (the nominal ones)."""
    return {"plant": {"parameters": params}, "model": {"parameters": {}}}


def _merge(*parts: dict) -> dict:
    out: dict = {}
    for p in parts:
        for k, v in p.items():
            out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


_NOISE = lambda x_mm, p_bar: {"disturbances": [{"kind": "noise", "x": f"{x_mm:g} mm", "p": f"{p_bar:g} bar",  # noqa: E731
                                                 "seed": 1}]}
_BLOCK = lambda j: {"ilc": {"reject": None, "divergence": 10, "divergence_cycles": 3},  # noqa: E731
                    "disturbances": [{"kind": "parameters", "cycles": [j], "parameters": {"mould.open": 0}}]}
_CEIL = lambda bar: {"ilc": {"constraints": {"p_max": f"{bar:g} bar", "u_limits": True}}}  # noqa: E731
T0, T1 = 20.0, 30.0   # the drive's time constants in the FMU (drive.T_0, drive.T_1), ms


def _drive(factor: float) -> dict:
    return {"drive.T_0": f"{T0 * factor:g} ms", "drive.T_1": f"{T1 * factor:g} ms"}

#: name: (overrides of paper.yaml, the cycle of a blocked shot or None)
ROBUST_POINTS = {
    "paper": ({}, None),
    "ramp 30 mm/s": (_ramp(30), None),
    "ramp 40 mm/s": (_ramp(40), None),
    "ramp 70 mm/s": (_ramp(70), None),
    "ramp 90 mm/s": (_ramp(90), None),
    "switch 60 bar": (_switch(60), None),
    "switch 70 bar": (_switch(70), None),
    "switch 90 bar": (_switch(90), None),
    "drive x0.5": (_plant(**_drive(0.5)), None),
    "drive x2": (_plant(**_drive(2)), None),
    "melt -30 %": (_plant(**{"mould.K_melt": "1.05 GPa"}), None),
    "melt +30 %": (_plant(**{"mould.K_melt": "1.95 GPa"}), None),
    "pump -10 %": (_plant(**{"pump.V_g": "45.54 cm^3"}), None),
    "leakage x3": (_plant(**{"pump.G_p": "2.79e-11 m^5/(N*s)"}), None),
    "noise 0.1 bar": (_NOISE(0.005, 0.1), None),
    "noise 1 bar": (_NOISE(0.03, 1.0), None),
    "machine (melt +20 %, flow -20 %, noise)": (_merge(_plant(**{"mould.K_melt": "1.8 GPa", "mould.Q_ref": "40 cm^3/s"}),
                                                       _NOISE(0.02, 0.3)), None),
    "ceiling 97 bar": (_CEIL(97), None),
    "ceiling 97 bar, melt +20 %": (_merge(_CEIL(97), _plant(**{"mould.K_melt": "1.8 GPa"})), None),
    "ceiling 99 bar, melt -15 %": (_merge(_CEIL(99), _plant(**{"mould.K_melt": "1.275 GPa"})), None),
    "blocked shot, cycle 4": (_BLOCK(4), 4),
    "blocked shot, cycle 12": (_BLOCK(12), 12),
}
#: points never looked at while the step control was written: reported apart
HOLDOUT_POINTS = {
    "ramp 50 mm/s, switch 70 bar": (_merge(_ramp(50), {"switch": {"sp": "70 bar"}},
                                           {"trajectories": {"p": _staircase(70, 74.4 / 50 + 0.027, 70 / 77)}}), None),
    "drive x1.5, melt -15 %": (_plant(**_drive(1.5), **{"mould.K_melt": "1.275 GPa"}),
                               None),
    "noise 0.5 bar, leakage x2": (_merge(_plant(**{"pump.G_p": "1.86e-11 m^5/(N*s)"}), _NOISE(0.015, 0.5)), None),
    "ceiling 98 bar, drive x2": (_merge(_CEIL(98), _plant(**_drive(2))), None),
    # added with the tolerance-weighted step (polish) and the re-linearisation outside the tolerance
    "ramp 60 mm/s": (_ramp(60), None),
    "ramp 80 mm/s": (_ramp(80), None),
    "switch 65 bar": (_switch(65), None),
    "switch 85 bar": (_switch(85), None),
    "drive x0.7": (_plant(**_drive(0.7)), None),
    "melt +15 %": (_plant(**{"mould.K_melt": "1.725 GPa"}), None),
}
#: ceilings 1-3 bar above the reference's peak (96 bar) on a plant that is not the model, held out (issue 17
#: item 2): built after the ceiling's rule and never run while it was written; reported as their own table
_NOISE_02 = _NOISE(0.01, 0.2)
CEILING_HOLDOUT = {
    "ceiling 97 bar, drive x0.5": (_merge(_CEIL(97), _plant(**_drive(0.5))), None),
    "ceiling 99 bar, drive x0.7": (_merge(_CEIL(99), _plant(**_drive(0.7))), None),
    "ceiling 98 bar, drive x1.5": (_merge(_CEIL(98), _plant(**_drive(1.5))), None),
    "ceiling 97 bar, drive x2": (_merge(_CEIL(97), _plant(**_drive(2))), None),
    "ceiling 99 bar, melt +20 %": (_merge(_CEIL(99), _plant(**{"mould.K_melt": "1.8 GPa"})), None),
    "ceiling 98 bar, melt -20 %": (_merge(_CEIL(98), _plant(**{"mould.K_melt": "1.2 GPa"})), None),
    "ceiling 97 bar, pump -10 %": (_merge(_CEIL(97), _plant(**{"pump.V_g": "45.54 cm^3"})), None),
    "ceiling 98 bar, leakage x3": (_merge(_CEIL(98), _plant(**{"pump.G_p": "2.79e-11 m^5/(N*s)"})), None),
    "ceiling 97 bar, noise 0.2 bar": (_merge(_CEIL(97), _NOISE_02), None),
}
#: the third held-out set (the second of ceilings, issue 17 item 2): ceilings 1-3 bar above the reference's
#: peak on other operating points (ramps, a higher switch-over with its staircase) and other plants, defined and
#: run on the code before the ceiling's margin learned from the plant's record was written, never tuned on
_NOISE_03 = _NOISE(0.02, 0.3)
CEILING_HOLDOUT_2 = {
    "ceiling 98 bar, ramp 40 mm/s": (_merge(_CEIL(98), _ramp(40)), None),
    "ceiling 97 bar, ramp 70 mm/s": (_merge(_CEIL(97), _ramp(70)), None),
    "ceiling 97 bar, ramp 40 mm/s, drive x1.3": (_merge(_CEIL(97), _ramp(40), _plant(**_drive(1.3))), None),
    # the switch-over at 70 bar scales the staircase to a peak of 87.3 bar
    "ceiling 89 bar, switch 70 bar": (_merge(_CEIL(89), _switch(70)), None),
    "ceiling 99 bar, pump -10 %": (_merge(_CEIL(99), _plant(**{"pump.V_g": "45.54 cm^3"})), None),
    "ceiling 97 bar, leakage x2": (_merge(_CEIL(97), _plant(**{"pump.G_p": "1.86e-11 m^5/(N*s)"})), None),
    "ceiling 98 bar, drive x1.5, melt +15 %": (_merge(_CEIL(98), _plant(**_drive(1.5),
                                                                        **{"mould.K_melt": "1.725 GPa"})), None),
    "ceiling 98 bar, noise 0.3 bar": (_merge(_CEIL(98), _NOISE_03), None),
}
#: the fourth held-out set: ceilings 1-3 bar above the reference's peak on plants that differ from the model in
#: parts FIT_PARAMETERS does not name (friction, nozzle, motor gain, cavity, flow index, mass), alone and with a
#: part it names (the drive; the melt with leakage); defined before the fit was run on any of them
CEILING_HOLDOUT_3 = {
    "ceiling 97 bar, friction x2": (_merge(_CEIL(97), _plant(**{"ram.d": "4e4 N*s/m"})), None),
    "ceiling 98 bar, nozzle -20 %": (_merge(_CEIL(98), _plant(**{"mould.Q_ref": "40 cm^3/s"})), None),
    "ceiling 97 bar, motor gain -10 %": (_merge(_CEIL(97), _plant(**{"drive.K_sy": "3.744 1/(V*s)"})), None),
    "ceiling 98 bar, cavity +10 %": (_merge(_CEIL(98), _plant(**{"mould.V_cav": "72.6 cm^3"})), None),
    "ceiling 97 bar, flow index 0.3": (_merge(_CEIL(97), _plant(**{"mould.n_flow": "0.3"})), None),
    "ceiling 99 bar, mass x1.5": (_merge(_CEIL(99), _plant(**{"ram.m": "225 kg"})), None),
    "ceiling 97 bar, drive x2, friction x2": (_merge(_CEIL(97), _plant(**_drive(2), **{"ram.d": "4e4 N*s/m"})),
                                              None),
    "ceiling 98 bar, melt -20 %, leakage x2": (_merge(_CEIL(98), _plant(**{"mould.K_melt": "1.2 GPa",
                                                                             "pump.G_p": "1.86e-11 m^5/(N*s)"})),
                                               None),
}
#: the sixth held-out set: ceilings 1-3 bar above the reference's peak on mismatched plants not run before (other
#: drive factors, melts, pump, leakage, ramp), defined before the margin for a moving switch-over
#: (stepsize.SWITCH_MARGIN) was run on any of them
CEILING_HOLDOUT_4 = {
    "ceiling 97 bar, drive x1.7": (_merge(_CEIL(97), _plant(**_drive(1.7))), None),
    "ceiling 98 bar, melt -25 %": (_merge(_CEIL(98), _plant(**{"mould.K_melt": "1.125 GPa"})), None),
    "ceiling 97 bar, drive x0.6, melt +10 %": (_merge(_CEIL(97), _plant(**_drive(0.6), **{"mould.K_melt": "1.65 GPa"})),
                                               None),
    "ceiling 98 bar, drive x1.3, pump -15 %": (_merge(_CEIL(98), _plant(**_drive(1.3), **{"pump.V_g": "43.01 cm^3"})),
                                               None),
    "ceiling 97 bar, melt -10 %, leakage x2": (_merge(_CEIL(97), _plant(**{"mould.K_melt": "1.35 GPa",
                                                                             "pump.G_p": "1.86e-11 m^5/(N*s)"})),
                                               None),
    "ceiling 99 bar, drive x2.5": (_merge(_CEIL(99), _plant(**_drive(2.5))), None),
    "ceiling 98 bar, ramp 60 mm/s, drive x1.5": (_merge(_CEIL(98), _ramp(60), _plant(**_drive(1.5))), None),
    "ceiling 97 bar, melt +25 %, drive x1.2": (_merge(_CEIL(97), _plant(**_drive(1.2), **{"mould.K_melt": "1.875 GPa"})),
                                               None),
}
_CAV = lambda factor: {"mould.V_cav": f"{66.0 * factor:.4g} cm^3"}  # noqa: E731 (the FMU's cavity: 66 cm^3)
#: the seventh held-out set, defined after the switch-over rules (policy.Learner._to_cost_switch, the line search's
#: _leaves_cost_switch) and the fit with the cavity (fit.apart_fit): smaller cavities, alone and with a slower
#: drive, a stiffer melt or more leakage; stiffer melts on slower drives, with and without a ceiling
HOLDOUT_7 = {
    "cavity -5 %": (_plant(**_CAV(0.95)), None),
    "cavity -15 %": (_plant(**_CAV(0.85)), None),
    "ceiling 98 bar, cavity -10 %, drive x1.5": (_merge(_CEIL(98), _plant(**_CAV(0.9), **_drive(1.5))), None),
    "ceiling 97 bar, cavity -5 %, melt +15 %": (_merge(_CEIL(97), _plant(**_CAV(0.95),
                                                                       **{"mould.K_melt": "1.725 GPa"})), None),
    "cavity -10 %, leakage x2": (_plant(**_CAV(0.9), **{"pump.G_p": "1.86e-11 m^5/(N*s)"}), None),
    "ceiling 97 bar, melt +20 %, drive x1.3": (_merge(_CEIL(97), _plant(**_drive(1.3), **{"mould.K_melt": "1.8 GPa"})),
                                               None),
    "ceiling 98 bar, melt +30 %, drive x1.2": (_merge(_CEIL(98), _plant(**_drive(1.2), **{"mould.K_melt": "1.95 GPa"})),
                                               None),
    "melt +25 %, drive x1.2 (no ceiling)": (_plant(**_drive(1.2), **{"mould.K_melt": "1.875 GPa"}), None),
}
#: the fifth held-out set: a mould whose cavity is not the model's (the machine switches over tens of ms after or
#: before the model), with and without a ceiling, on other operating points and with other mismatch; defined
#: before the rule for a model that switches over apart from the machine (policy._switch_apart) was run on any
CAVITY_HOLDOUT = {
    "ceiling 98 bar, cavity +5 %": (_merge(_CEIL(98), _plant(**{"mould.V_cav": "69.3 cm^3"})), None),
    "ceiling 98 bar, cavity +15 %": (_merge(_CEIL(98), _plant(**{"mould.V_cav": "75.9 cm^3"})), None),
    "ceiling 97 bar, cavity -10 %": (_merge(_CEIL(97), _plant(**{"mould.V_cav": "59.4 cm^3"})), None),
    "ceiling 99 bar, cavity +10 %, drive x1.5": (_merge(_CEIL(99), _plant(**_drive(1.5),
                                                                          **{"mould.V_cav": "72.6 cm^3"})), None),
    "ceiling 97 bar, cavity +10 %, melt +15 %": (_merge(_CEIL(97), _plant(**{"mould.V_cav": "72.6 cm^3",
                                                                              "mould.K_melt": "1.725 GPa"})), None),
    "cavity +10 %": (_plant(**{"mould.V_cav": "72.6 cm^3"}), None),
    "cavity -10 %": (_plant(**{"mould.V_cav": "59.4 cm^3"}), None),
    "ceiling 98 bar, cavity +10 %, ramp 40 mm/s": (_merge(_CEIL(98), _ramp(40),
                                                          _plant(**{"mould.V_cav": "72.6 cm^3"})), None),
    "ceiling 98 bar, cavity +8 %, noise 0.3 bar": (_merge(_CEIL(98), _NOISE_03,
                                                          _plant(**{"mould.V_cav": "71.28 cm^3"})), None),
}
#: ``robustness --fit``: every run fits these of the model's parameters to the machine's cycle 1 (model.fit,
#: ilc.learning.fit): the ones eta auto fits by default under a ceiling (DEFAULT_FIT_PARAMETERS: the drive's
#: dynamics, the melt, the oil and the pump); friction, nozzle, motor gain, cavity, flow index and mass stay
#: nominal, so CEILING_HOLDOUT_3 shows the fit where the machine differs in a part it does not fit
FIT_PARAMETERS = list(DEFAULT_FIT_PARAMETERS)
#: the campaign overrides every run of ``robustness --fit`` takes
MODEL_FIT = {"model": {"fit": {"parameters": FIT_PARAMETERS}}}
FIXED_CYCLES, AUTO_MAX_CYCLES, AUTO_AFTER_TOLERANCE = 60, 20, 6


# -- a machine that changes (issue 30): drifts of several physical kinds, rates and starts, and new lots ---------

#: the FMU's values of the parameters the drifts move (plant and model start from the same)
_BASE = {"drive.K_sy": "4.16 1/(V*s)", "pump.V_g": "50.6 cm^3", "pump.G_p": "9.3e-12 m^5/(N*s)",
         "chamber.K_prime": "6000 bar", "ram.d": "20000 N*s/m"}


def _drifting(*drifts: tuple[str, float, int], noise: tuple[float, float] | None = None) -> dict:
    """Drifts ``(parameter, fraction per cycle, first cycle)`` of the machine; the model starts as the machine."""
    base = {k: v for k, v in _BASE.items() if any(k == d[0] for d in drifts)}
    ov = {"plant": {"parameters": base}, "model": {"parameters": base},
          "disturbances": [{"kind": "drift", "parameter": p, "per_cycle": f"{100 * r:g} %", "from_cycle": c}
                           for p, r, c in drifts]}
    if noise:
        ov["disturbances"].append(_NOISE(*noise)["disturbances"][0])
    return ov


def _new_lot(cycle: int, **factors: float) -> dict:
    """A new material lot from ``cycle`` on: mould parameters times ``factors`` (the technical part's values)."""
    mould = {"mould.K_melt": (1.5, "GPa"), "mould.Q_ref": (50.0, "cm^3/s"), "mould.dp_ref": (150.0, "bar"),
             "mould.n_flow": (0.35, ""), "mould.p_fill": (150.0, "bar")}
    params = {k: f"{mould[k][0] * f:.4g} {mould[k][1]}".strip() for k, f in
              ((k.replace("_", ".", 1) if not k.startswith("mould.") else k, f) for k, f in factors.items())}
    return {"disturbances": [{"kind": "parameters", "cycles": [f"{cycle}-{CHANGING_CYCLES}"], "parameters": params}]}


CHANGING_CYCLES = 40
#: name: (overrides, the cycle the machine starts to change, "drift" or "lot"); the first is the one the step
#: control's change handling was written on, the others were run only once it was done
CHANGING_POINTS = {
    "melt stiffens 1 %/cycle from 5": (_drifting(("mould.K_melt", 0.01, 5)), 5, "drift"),
    "melt stiffens 0.2 %/cycle from 2": (_drifting(("mould.K_melt", 0.002, 2)), 2, "drift"),
    "melt stiffens 2 %/cycle from 15": (_drifting(("mould.K_melt", 0.02, 15)), 15, "drift"),
    "melt softens 0.5 %/cycle from 8": (_drifting(("mould.K_melt", -0.005, 8)), 8, "drift"),
    "nozzle loses 0.7 %/cycle of flow from 5": (_drifting(("mould.Q_ref", -0.007, 5)), 5, "drift"),
    "nozzle loses 2 %/cycle of flow from 10": (_drifting(("mould.Q_ref", -0.02, 10)), 10, "drift"),
    "oil warms: bulk modulus -0.5 %/cycle from 3": (_drifting(("chamber.K_prime", -0.005, 3)), 3, "drift"),
    "oil warms: friction -1 %/cycle from 2": (_drifting(("ram.d", -0.01, 2)), 2, "drift"),
    "pump wears: displacement -0.3 %/cycle from 12": (_drifting(("pump.V_g", -0.003, 12)), 12, "drift"),
    "pump leaks 2 %/cycle more from 6": (_drifting(("pump.G_p", 0.02, 6)), 6, "drift"),
    "drive gain +1 %/cycle from 20": (_drifting(("drive.K_sy", 0.01, 20)), 20, "drift"),
    "melt +0.5 % and nozzle -0.5 %/cycle from 4, noise 0.1 bar": (
        _drifting(("mould.K_melt", 0.005, 4), ("mould.Q_ref", -0.005, 4), noise=(0.005, 0.1)), 4, "drift"),
    "new lot at 12: melt +20 %, flow -15 %, n +10 %": (_new_lot(12, mould_K_melt=1.2, mould_Q_ref=0.85,
                                                                mould_n_flow=1.1), 12, "lot"),
    "new lot at 12: melt -25 %, dp_ref +30 %": (_new_lot(12, mould_K_melt=0.75, mould_dp_ref=1.3), 12, "lot"),
    "new lot at 15: melt +10 %, flow +20 %, p_fill +15 %": (_new_lot(15, mould_K_melt=1.1, mould_Q_ref=1.2,
                                                                     mould_p_fill=1.15), 15, "lot"),
    "new lot at 10: melt, flow, dp_ref -15 %": (_new_lot(10, mould_K_melt=0.85, mould_Q_ref=0.85,
                                                         mould_dp_ref=0.85), 10, "lot"),
}


#: SI units of the parameters the changes move, to write their end values into a campaign
_SI = {"mould.K_melt": "Pa", "mould.Q_ref": "m^3/s", "mould.dp_ref": "Pa", "mould.n_flow": "", "mould.p_fill": "Pa",
       "chamber.K_prime": "Pa", "ram.d": "N*s/m", "pump.V_g": "m^3", "pump.G_p": "m^5/(N*s)", "drive.K_sy": "1/(V*s)"}


def _end_point(ov: dict) -> dict:
    """The machine as the change leaves it at the last cycle, as a fixed machine (the model as in the run)."""
    from ilc.runs.runner import plant_parameters
    from ilc.runs.session import prepare

    c = prepare(CAMPAIGNS / "paper.yaml", overrides=_merge(ov, {"ilc": {"cycles": CHANGING_CYCLES}}))
    end, start = plant_parameters(c, CHANGING_CYCLES), plant_parameters(c, 1)
    moved = {k: f"{v:.6g} {_SI[k]}".strip() for k, v in end.items() if k in _SI and v != start.get(k)}
    model = {k: v for k, v in ov.get("model", {}).get("parameters", {}).items()}
    return {"plant": {"parameters": {**ov.get("plant", {}).get("parameters", {}), **moved}},
            "model": {"parameters": model}}


def _changing_point(item) -> dict:
    name, (ov, start, kind) = item
    out = {"name": name, "kind": kind, "start": start}
    # can the machine the change leads to be learned within the tolerance at all? eta auto on it as a fixed machine
    end = _run_point(_end_point(ov), "auto", 15, None, None)
    out["end_point_within"] = next((x["cycle"] for x in end["rows"] if "J" in x and x["e_x_max"] <= 0.1
                                    and x["e_p_max"] <= 1.0), None)
    for label, eta in (("auto", "auto"), ("fixed", 0.15)):
        r = _run_point(ov, eta, CHANGING_CYCLES, None, None)
        rows = [x for x in r["rows"] if "J" in x]
        within = [bool(x["e_x_max_true"] <= 0.1 and x["e_p_max_true"] <= 1.0) for x in rows]
        first = next((k for k, w in enumerate(within) if w), None)
        after = [w for x, w in zip(rows, within) if first is not None and x["cycle"] > rows[first]["cycle"]
                 and x["cycle"] >= start]
        back = None
        if kind == "lot":
            back = next((x["cycle"] - start for x, w in zip(rows, within) if x["cycle"] >= start and w), None)
        out[label] = {"cycles": len(rows), "stopped": next((x.get("diverged") or x.get("failed") or x.get("refused")
                                                           for x in r["rows"] if x.get("diverged") or x.get("failed")
                                                           or x.get("refused")), ""),
                      "first_within": rows[first]["cycle"] if first is not None else None,
                      "inside_frac": float(np.mean(after)) if after else None,
                      "recovery_cycles": back,
                      "wall_per_cycle_s": float(np.mean([x["wall_s"] for x in rows])),
                      "e_x_max": [x["e_x_max"] for x in rows], "e_p_max": [x["e_p_max"] for x in rows],
                      "notices": [[x["cycle"], x["notice"]] for x in rows if x.get("notice")]}
    out["cost_ratio"] = out["auto"]["wall_per_cycle_s"] / out["fixed"]["wall_per_cycle_s"]
    return out


def bench_changing(workers: int = 2) -> list[dict]:
    from concurrent.futures import ProcessPoolExecutor

    out = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for s in pool.map(_changing_point, CHANGING_POINTS.items()):
            out.append(s)
            a, f = s["auto"], s["fixed"]
            print(f"{s['name']:58s} auto: within {a['first_within']}, inside {_f(a['inside_frac'], '.2f')}, back "
                  f"{a['recovery_cycles']}, {a['stopped'][:40] or 'ran'}; 0.15: within {f['first_within']}, inside "
                  f"{_f(f['inside_frac'], '.2f')}, back {f['recovery_cycles']}, {f['stopped'][:40] or 'ran'}; "
                  f"cost {s['cost_ratio']:.2f}", flush=True)
    return out


def changing_keys(rows: list[dict]) -> dict:
    """The issue's figures: runs stopped while the plant only changed, the share of cycles inside the tolerance
    after first reaching it while the plant drifts, the cycles back inside after a new lot, eta auto's cost."""
    reach = [r for r in rows if r["end_point_within"] is not None]
    drift = [r for r in reach if r["kind"] == "drift"]
    lots = [r for r in reach if r["kind"] == "lot"]
    inside = [r["auto"]["inside_frac"] for r in drift if r["auto"]["inside_frac"] is not None]
    back = [r["auto"]["recovery_cycles"] for r in lots]
    return {"learning_changing_points": len(rows),
            # the points whose end machine no method was seen to learn within the tolerance (eta auto, 15 cycles)
            "learning_changing_unreachable": [r["name"] for r in rows if r["end_point_within"] is None],
            "learning_changing_inside_frac_all": float(min(r["auto"]["inside_frac"] for r in rows
                                                           if r["kind"] == "drift" and r["auto"]["inside_frac"]
                                                           is not None)),
            "learning_changing_stops": sum(1 for r in rows if r["auto"]["stopped"]),
            "learning_changing_stops_fixed": sum(1 for r in rows if r["fixed"]["stopped"]),
            "learning_changing_inside_frac": float(min(inside)) if inside else float("nan"),
            "learning_changing_inside_frac_mean": float(np.mean(inside)) if inside else float("nan"),
            "learning_changing_inside_frac_fixed": float(min((r["fixed"]["inside_frac"] for r in drift
                                                              if r["fixed"]["inside_frac"] is not None), default=0.0)),
            "learning_step_change_recovery_cycles": max(back) if back and None not in back else None,
            "learning_step_change_recovery_cycles_fixed": max(((r["fixed"]["recovery_cycles"] or 10 ** 6)
                                                               for r in lots), default=None),
            "learning_changing_cost_ratio_max": float(max(r["cost_ratio"] for r in rows))}


def changing_table(rows: list[dict]) -> str:
    head = ("| point | end point within at | eta auto: within at, inside after, back in | 0.15: within at, inside "
            "after, back in | cost |\n|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        a, f = r["auto"], r["fixed"]
        cell = lambda x: (f"{x['first_within']}, {_f(x['inside_frac'], '.2f')}, {x['recovery_cycles'] if r['kind'] == 'lot' else '-'}"  # noqa: E731
                          + (f" (stopped: {x['stopped'][:30]})" if x["stopped"] else ""))
        lines.append(f"| {r['name']} | {r['end_point_within'] or 'never'} | {cell(a)} | {cell(f)} | "
                     f"{r['cost_ratio']:.2f} |")
    return "\n".join(lines)


def _true_errors(trial, weights, m) -> tuple[float, float]:
    """The largest errors (mm, bar) of the noise-free outputs where the tolerance is checked (the measured ones
    without sensor noise: ``x_true``, ``p_true`` of a noisy trial)."""
    if "p_true" not in trial.extras:
        return m.e_x_max, m.e_p_max
    x = trial.extras.get("x_true", trial.x)
    e_x, e_p = (trial.w_x[1:] - x[1:]) * 1e3, (trial.w_p[1:] - trial.extras["p_true"][1:]) * 1e-5
    bx, bp = weights.r >= 0.5, weights.s > 0.5
    return (float(np.max(np.abs(e_x[bx]))) if bx.any() else 0.0, float(np.max(np.abs(e_p[bp]))) if bp.any() else 0.0)


def _run_point(overrides: dict, eta, cycles: int, stop_after_tolerance: int | None, block: int | None) -> dict:
    """One run in memory, cycle by cycle (trial, then the learner), stopped early for eta auto."""
    from ilc.errors import LearningError
    from ilc.learning.policy import Learner
    from ilc.runs.runner import noise_for, plant_parameters
    from ilc.runs.session import prepare

    ov = _merge(overrides, {"ilc": {"eta": eta, "cycles": cycles}})
    c = prepare(CAMPAIGNS / "paper.yaml", overrides=ov)
    ref = references(c)
    ctl = SwitchedController(c.controller.K_px, c.controller.K_pp, c.switch.sp, c.controller.u_min,
                             c.controller.u_max)
    cons = c.ilc.constraints
    p_max = cons.p_max / 1e5 if cons is not None and cons.p_max is not None else None
    rows, u = [], np.zeros(ref.N)
    with open_plant(c.plant, ref.T_a) as plant:
        model = plant if c.model == c.plant else open_plant(c.model, ref.T_a)
        try:
            learner = Learner(c, ref, model, ctl)
            within_at = None
            for j in range(1, cycles + 1):
                t0 = time.perf_counter()
                trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u, parameters=plant_parameters(c, j),
                                  noise=noise_for(c, j), cycle=j)
                if not trial.ok:
                    rows.append({"cycle": j, "failed": trial.message})
                    break
                try:
                    step = learner.observe(j, trial)
                except LearningError as exc:    # the learner refuses to go on (a model it cannot check steps on)
                    m = learner.measure(trial)
                    rows.append({"cycle": j, "J": m.J, "e_x_max": m.e_x_max, "e_p_max": m.e_p_max, "eta": float("nan"),
                                 "e_x_max_true": m.e_x_max, "e_p_max_true": m.e_p_max, "rule": "refused",
                                 "peak_bar": float(np.max(trial.p)) / 1e5, "p_pred_bar": None, "backoff": None,
                                 "wall_s": time.perf_counter() - t0, "refused": str(exc)})
                    break
                dt = time.perf_counter() - t0
                m = step.metrics
                p_true = trial.extras.get("p_true", trial.p) if hasattr(trial, "extras") else trial.p
                ex_true, ep_true = _true_errors(trial, learner.weights, m)
                rows.append({"cycle": j, "J": m.J, "e_x_max": m.e_x_max, "e_p_max": m.e_p_max, "eta": step.eta,
                             "e_x_max_true": ex_true, "e_p_max_true": ep_true,
                             "rule": step.control.get("proposal", ""), "peak_bar": float(np.max(p_true)) / 1e5,
                             "p_pred_bar": step.control.get("p_pred_bar"), "J_pred": step.control.get("J_pred"), "backoff": step.control.get("p_backoff_bar"),
                             "wall_s": dt})
                if step.notice:      # a warning the run gives (policy.LearningStep.notice)
                    rows[-1]["notice"] = step.notice
                u = step.u_next
                if step.diverged:
                    rows[-1]["diverged"] = step.diverged
                    break
                if within_at is None and m.e_x_max <= 0.1 and m.e_p_max <= 1.0:
                    within_at = j
                if (stop_after_tolerance is not None and within_at is not None
                        and j >= within_at + stop_after_tolerance and (block is None or j >= block + 10)):
                    break
        finally:
            if model is not plant:
                model.close()
    return {"rows": rows, "p_max": p_max, "ref_peak_bar": float(np.max(ref.w_p)) / 1e5}


def _noisy(overrides: dict) -> bool:
    """The point's trials carry sensor noise (a ``noise`` disturbance)."""
    return any(d.get("kind") == "noise" for d in overrides.get("disturbances", []))


#: eta auto's J may be this fraction above the fixed step's at the same cycle before it counts as behind
BEHIND_TOLERANCE = 0.01


def flat_cycles(r: dict) -> list[int]:
    """The cycles of a stored point whose step was sent (eta > 0) and yet, outside the tolerance and without
    noise, J has fallen by less than FLAT_DECREASE over the FLAT_CYCLES cycles before, where the fixed step
    gets within the tolerance in 60: no feedforward is kept, so learning_stalls does not count it, but the
    learner has stopped improving far from the tolerance as surely."""
    if not r.get("noise_free") or r.get("fixed_first_within") is None:
        return []
    J, eta, ex, ep = r["auto_J"], r["auto_eta"], r["auto_e_x_max"], r["auto_e_p_max"]
    return [k + 1 for k in range(FLAT_CYCLES, len(J))
            if (ex[k] > 0.1 or ep[k] > 1.0) and (eta[k - 1] or 0) > 0
            and J[k] > (1 - FLAT_DECREASE) * J[k - FLAT_CYCLES]]


def flat_everywhere(rows: list[dict]) -> tuple[int, dict]:
    """learning_flat_points over every set run (the benchmark's and the held-out ones), and where."""
    at = {r["name"]: flat_cycles(r) for r in rows if flat_cycles(r)}
    return len(at), at


def left_tolerance(rows: list[dict]) -> tuple[int, dict]:
    """The noise-free points where eta auto was within the tolerance in some cycle and is outside it in its last
    (a first cycle within that was a pass-through, which learning_robust_within8 would count as met): the cycle
    first within and the last cycle's largest errors, each."""
    at = {}
    for r in rows:
        if not r.get("noise_free") or r["auto_first_within"] is None:
            continue
        ex, ep = r["auto_e_x_max"][-1], r["auto_e_p_max"][-1]
        if ex > 0.1 or ep > 1.0:
            at[r["name"]] = {"first_within": r["auto_first_within"], "e_x_max_last": ex, "e_p_max_last": ep}
    return len(at), at


def within8_everywhere(rows: list[dict]) -> dict:
    """learning_robust_within8 over every set run: the fraction of the points where 0.15 gets within in 60 on
    which eta auto does in <= 8, of how many points, and the names of the others.  A run refused after cycle 1
    (learning_refused: an error that says why, not a miss) is not counted."""
    reach = [r for r in rows if r["fixed_first_within"] is not None and not r.get("refused")]
    miss = [r["name"] for r in reach if r["auto_first_within"] is None or r["auto_first_within"] > 8]
    return {"within8_everywhere": (len(reach) - len(miss)) / len(reach) if reach else float("nan"),
            "within8_everywhere_of": len(reach), "within8_everywhere_misses": miss}


def unwarned(rows: list[dict]) -> tuple[int, dict]:
    """The points, noise-free and not refused, where eta auto's run ends outside the tolerance, raised J by more
    than 1 % or was flat, and said nothing (no warning, policy.LearningStep.notice): the silent misses; with
    what each missed."""
    at = {}
    for r in rows:
        if not r.get("noise_free") or r.get("refused") or r.get("auto_notices"):
            continue
        miss = (["never within"] if r["auto_first_within"] is None else []) \
            + ([f"rises {r['auto_rise_cycles']}"] if r["auto_rises"] else []) + (["flat"] if flat_cycles(r) else [])
        if miss:
            at[r["name"]] = miss
    return len(at), at


def _point_summary(name: str, auto: dict, fixed: dict, block: int | None) -> dict:
    def first(rows, true=False):
        kx, kp = ("e_x_max_true", "e_p_max_true") if true else ("e_x_max", "e_p_max")
        return next((r["cycle"] for r in rows if "J" in r and r[kx] <= 0.1 and r[kp] <= 1.0), None)

    ra, rf = [r for r in auto["rows"] if "J" in r], [r for r in fixed["rows"] if "J" in r]
    Ja, Jf = np.array([r["J"] for r in ra]), np.array([r["J"] for r in rf])
    skip = set() if block is None else {block, block + 1}    # the blocked shot and the one after it
    rise_at = [ra[k]["cycle"] for k in range(1, len(Ja)) if Ja[k] > 1.01 * Ja[k - 1] and ra[k]["cycle"] not in skip]
    rises = len(rise_at)
    # a stall: the feedforward kept while the errors are above the tolerance; not the blocked shot itself,
    # whose feedforward is the last accepted cycle's by design (it is not learned from, issue 17 item 3)
    stalls = sum(1 for r in ra if r["eta"] == 0 and (r["e_x_max"] > 0.1 or r["e_p_max"] > 1.0)
                 and r["cycle"] != block)
    behind = [r["cycle"] for r, J in zip(ra, Ja) if r["cycle"] >= 3 and r["cycle"] <= len(Jf)
              and J > Jf[r["cycle"] - 1] * (1.0 + BEHIND_TOLERANCE) and r["cycle"] not in skip]
    p_max = auto["p_max"]
    # (a run the learner refused after cycle 1 sent no learned step: no peak from cycle 2 to judge)
    excess = max((r["peak_bar"] - p_max for r in ra if r["cycle"] >= 2), default=None) if p_max else None
    out = {"name": name, "auto_first_within": first(ra), "fixed_first_within": first(rf),
           # the same for the noise-free outputs (differs only with sensor noise)
           "auto_first_within_true": first(ra, True), "fixed_first_within_true": first(rf, True),
           "auto_e_p_max": [r["e_p_max"] for r in ra], "auto_e_x_max": [r["e_x_max"] for r in ra],
           "auto_cycles": len(ra), "auto_stalls": stalls, "auto_rises": rises, "auto_rise_cycles": rise_at,
           "auto_behind_fixed_at": behind,
           "auto_peak_bar": max(r["peak_bar"] for r in ra[1:]) if len(ra) > 1 else None,
           "fixed_peak_bar": max(r["peak_bar"] for r in rf[1:]) if len(rf) > 1 else None,
           "ceiling_excess_bar": excess, "p_max_bar": p_max,
           "fixed_ceiling_excess_bar": max((r["peak_bar"] - p_max for r in rf if r["cycle"] >= 2), default=0.0)
           if p_max else None,
           "auto_floor": float(Ja[-3:].min()), "fixed_floor": float(Jf[-3:].min()),
           "fixed_J_at_auto_last": float(Jf[min(len(Ja), len(Jf)) - 1]),
           "auto_wall_per_cycle_s": float(np.mean([r["wall_s"] for r in ra])),
           "fixed_wall_per_cycle_s": float(np.mean([r["wall_s"] for r in rf])),
           "auto_wall_s": [r["wall_s"] for r in ra],
           # over a campaign of FIXED_CYCLES: the cycles run, then its last three (at the floor) for the rest
           "auto_campaign_over_fixed": (sum(r["wall_s"] for r in ra) + max(0, len(rf) - len(ra))
                                        * float(np.mean([r["wall_s"] for r in ra[-3:]])))
                                       / sum(r["wall_s"] for r in rf),
           "auto_rules": [r["rule"] for r in ra], "auto_J": Ja.tolist(), "auto_eta": [r["eta"] for r in ra],
           # per cycle: the plant's peak, and the peak the bound judged for the next cycle (bar)
           "auto_peaks_bar": [r["peak_bar"] for r in ra], "auto_p_pred_bar": [r["p_pred_bar"] for r in ra],
           "stopped": next((r.get("diverged") or r.get("failed") for r in auto["rows"]
                            if r.get("diverged") or r.get("failed")), ""),
           # the warnings eta auto's run gave, with their cycle (ilc run prints them; learning_notice.json)
           "auto_notices": [[r["cycle"], r["notice"]] for r in ra if r.get("notice")],
           # the learner stopped with an error after this cycle, saying why (policy.Learner._check_switch)
           "refused": next((r["refused"] for r in auto["rows"] if r.get("refused")), "")}
    if block is not None:
        before = float(Ja[block - 2]) if len(Ja) >= block - 1 else float("nan")
        after = [r for r in ra if r["cycle"] > block]
        rec = next((r["cycle"] - block for r in after if r["J"] <= 1.01 * before), None)
        out.update({"block_cycle": block, "recovery_cycles": rec,
                    "peak_after_block_bar": max((r["peak_bar"] for r in after), default=None)})
    return out


#: the points whose eta auto run goes the whole FIXED_CYCLES: the cost over a campaign, measured
COST_POINTS = ("paper", "machine (melt +20 %, flow -20 %, noise)", "ceiling 97 bar, melt +20 %")


def _point(item) -> dict:
    name, (ov, block) = item
    fixed = _run_point(ov, 0.15, FIXED_CYCLES, None, block)
    if name in COST_POINTS:
        auto = _run_point(ov, "auto", FIXED_CYCLES, None, block)
    else:
        auto = _run_point(ov, "auto", max(AUTO_MAX_CYCLES, (block or 0) + 11), AUTO_AFTER_TOLERANCE, block)
    return {**_point_summary(name, auto, fixed, block), "noise_free": not _noisy(ov)}


def bench_robustness(points: dict, workers: int = 2, fit: dict | None = None) -> list[dict]:
    """Each point's two runs in one worker process (so their wall times compare), ``workers`` points at a time;
    ``fit``: overrides every point takes first (``--fit``: model.fit)."""
    from concurrent.futures import ProcessPoolExecutor

    points = {k: (_merge(fit or {}, ov), block) for k, (ov, block) in points.items()}

    out = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for s in pool.map(_point, points.items()):   # in order, each as soon as it and those before are done
            out.append(s)
            _print_point(s)
    return out


def _f(v, spec: str) -> str:
    """``v`` formatted, or "-" where there is none (a run refused after cycle 1)."""
    return "-" if v is None else format(v, spec)


def _print_point(s: dict) -> None:
    if True:
        name = s["name"]
        print(f"{name:42s} within: auto {s['auto_first_within']}, 0.15 {s['fixed_first_within']}; stalls "
              f"{s['auto_stalls']}, rises {s['auto_rises']}, behind {s['auto_behind_fixed_at']}; peak "
              f"{_f(s['auto_peak_bar'], '.1f')} bar; floor {s['auto_floor']:.3g} (0.15: {s['fixed_J_at_auto_last']:.3g} at "
              f"the same cycle, {s['fixed_floor']:.3g} at {FIXED_CYCLES}); wall {s['auto_wall_per_cycle_s']:.3f} / "
              f"{s['fixed_wall_per_cycle_s']:.3f} s per cycle, over {FIXED_CYCLES} cycles "
              f"{s['auto_campaign_over_fixed']:.2f} x {s['stopped']}"
              + (f"; refused: {s['refused']}" if s.get("refused") else ""), flush=True)


def robust_keys(rows: list[dict]) -> dict:
    """The headline figures of the robustness benchmark (bench/run.py merges them)."""
    reach = [r for r in rows if r["fixed_first_within"] is not None]
    within8 = [r for r in reach if r["auto_first_within"] is not None and r["auto_first_within"] <= 8]
    # noise-aware variant: the tolerance judged on the noise-free outputs (with 0.3 bar of sensor noise the
    # noise alone exceeds 1 bar somewhere in the packing phase in most cycles: docs/learning.md)
    reach_t = [r for r in rows if r.get("fixed_first_within_true") is not None]
    within8_t = [r for r in reach_t if r["auto_first_within_true"] is not None and r["auto_first_within_true"] <= 8]
    ceil = [r["ceiling_excess_bar"] for r in rows if r["ceiling_excess_bar"] is not None]
    # the cost over a campaign: not of a run the learner refused after cycle 1 (it ran no campaign)
    free = [r for r in rows if r["p_max_bar"] is None and not r.get("refused")]
    capped = [r for r in rows if r["p_max_bar"] is not None and not r.get("refused")]

    def early(rs):   # per cycle over the cycles eta auto ran (to the tolerance + 3: its dearest ones)
        a = sum(r["auto_wall_per_cycle_s"] * r["auto_cycles"] for r in rs) / sum(r["auto_cycles"] for r in rs)
        return a / float(np.mean([r["fixed_wall_per_cycle_s"] for r in rs]))

    def campaign(rs):   # over a campaign of FIXED_CYCLES cycles, both run whole (COST_POINTS)
        rs = [r for r in rs if r["name"] in COST_POINTS] or rs
        return float(max(r["auto_campaign_over_fixed"] for r in rs))
    return {"learning_robust_points": len(rows),
            "learning_robust_within8": len(within8) / len(reach) if reach else float("nan"),
            "learning_robust_within8_misses": [r["name"] for r in reach if r not in within8],
            "learning_robust_within8_noise_free": len(within8_t) / len(reach_t) if reach_t else float("nan"),
            "learning_stalls": int(sum(r["auto_stalls"] for r in rows)),
            # J up by more than 1 % over the cycle before, on the points without sensor noise (issue 17)
            "learning_rises_noise_free": int(sum(r["auto_rises"] for r in rows if r.get("noise_free"))),
            "learning_rises_noise_free_at": {r["name"]: r.get("auto_rise_cycles", [])
                                             for r in rows if r.get("noise_free") and r["auto_rises"]},
            # from cycle 3, eta auto's J above (1 + BEHIND_TOLERANCE) x the fixed step's at the same cycle
            "learning_behind_fixed": int(sum(1 for r in rows if r["auto_behind_fixed_at"])),
            "learning_behind_fixed_at": {r["name"]: r["auto_behind_fixed_at"] for r in rows
                                         if r["auto_behind_fixed_at"]},
            "learning_ceiling_excess_bar": max(ceil) if ceil else float("nan"),
            # a step sent every cycle and yet no progress outside the tolerance (flat_cycles)
            "learning_flat_points": int(sum(1 for r in rows if flat_cycles(r))),
            "learning_flat_at": {r["name"]: flat_cycles(r) for r in rows if flat_cycles(r)},
            # eta auto stopped with an error after cycle 1: a model it cannot check a step on (_check_switch)
            "learning_refused": [r["name"] for r in rows if r.get("refused")],
            "eta_auto_cost_ratio": campaign(free) if free else float("nan"),
            "eta_auto_cost_ratio_ceiling": campaign(capped) if capped else float("nan"),
            "eta_auto_cost_ratio_first_cycles": early(free) if free else float("nan"),
            "eta_auto_cost_ratio_first_cycles_ceiling": early(capped) if capped else float("nan"),
            "eta_auto_cost_ratio_extrapolated_median": float(np.median([r["auto_campaign_over_fixed"] for r in free]))
            if free else float("nan")}


def robust_table(rows: list[dict]) -> str:
    """The robustness table as Markdown (docs/learning.md)."""
    head = ("| operating point | first within 0.1 mm / 1 bar: auto | 0.15 | stalls | rises > 1 % | "
            "peak from cycle 2 [bar] | J at auto's last cycle: auto | 0.15 | 0.15 at 60 | "
            "wall auto / 0.15: its cycles | a 60-cycle campaign |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        lines.append(f"| {r['name']} | {r['auto_first_within']} | {r['fixed_first_within']} | {r['auto_stalls']} | "
                     f"{r['auto_rises']} | {_f(r['auto_peak_bar'], '.1f')} | {r['auto_floor']:.3g} | "
                     f"{r['fixed_J_at_auto_last']:.3g} | {r['fixed_floor']:.3g} | "
                     f"{r['auto_wall_per_cycle_s'] / r['fixed_wall_per_cycle_s']:.1f} | "
                     f"{r['auto_campaign_over_fixed']:.1f} |")
    return head + "\n".join(lines) + "\n"


def ceiling_table(rows: list[dict]) -> str:
    """The held-out ceiling family as Markdown (docs/learning.md): the plant's peak from cycle 2, both steps."""
    head = ("| operating point | p_max [bar] | peak from cycle 2: auto [bar] | excess: auto [bar] | "
            "first within: auto | peak: 0.15 [bar] | excess: 0.15 [bar] | first within: 0.15 |\n"
            "|---|---|---|---|---|---|---|---|\n")
    rows = [r for r in rows if r.get("p_max_bar")]
    lines = [f"| {r['name']} | {r['p_max_bar']:g} | {_f(r['auto_peak_bar'], '.2f')} | "
             f"{_f(r['ceiling_excess_bar'], '+.2f') if not r.get('refused') else 'refused'} | "
             f"{r['auto_first_within']} | {r['fixed_peak_bar']:.2f} | {r['fixed_ceiling_excess_bar']:+.2f} | "
             f"{r['fixed_first_within']} |" for r in rows]
    return head + "\n".join(lines) + "\n"


def figure(data: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, which in zip(axes, ("paper", "machine")):
        for name, row in data.items():
            if not name.startswith(which):
                continue
            J = np.asarray(row["J"])
            ax.semilogy(np.arange(1, len(J) + 1), J, marker="o" if len(J) < 30 else None, ms=3,
                        label=name.split(", ", 1)[1])
        ax.set_title(f"{which}.yaml")
        ax.set_xlabel("cycle j")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("J = J_ex + J_ep (eq. 19, q_p in J_ep)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path.relative_to(ROOT)}")


def paper_eta_auto_cycles(data: dict) -> int | None:
    """paper.yaml with eta auto: its first cycle within 0.1 mm / 1 bar, from the ``campaigns`` part
    (re-linearised every cycle) if it ran, else from the robustness suite's ``paper`` point (the shipped
    ``relinearise``): ``make bench`` runs only the latter."""
    if "campaigns" in data:
        return data["campaigns"]["paper, eta auto"]["first_within_tolerance"]
    paper = next((r for r in data.get("robustness", []) if r["name"] == "paper"), None)
    return paper["auto_first_within"] if paper is not None else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("parts", nargs="*", default=["qp"], choices=["qp", "campaigns", "robustness", "changing"])
    ap.add_argument("--only", action="append",
                    help="robustness: only the points whose name contains this (repeatable: any of them)")
    ap.add_argument("--workers", type=int, default=2, help="robustness: points run at the same time")
    ap.add_argument("--fit", action="store_true",
                    help="robustness: every point with model.fit (FIT_PARAMETERS); its keys are learning_fit_*")
    ap.add_argument("--fit-also", action="append", default=[], metavar="PARAMETER",
                    help="robustness --fit: fit this parameter too (repeatable; with --only the tables are printed)")
    ap.add_argument("--figure", type=Path, help="draw J per cycle from the stored campaign results")
    args = ap.parse_args(argv)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data["machine"] = {"python": platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
                       "platform": platform.platform()}
    if "qp" in args.parts:
        data["qp"] = bench_qp()
    if "campaigns" in args.parts:
        data["campaigns"] = bench_campaigns()
    if "robustness" in args.parts:
        pick = lambda pts: {k: v for k, v in pts.items() if not args.only or any(o in k for o in args.only)}  # noqa: E731
        fit = {"model": {"fit": {"parameters": FIT_PARAMETERS + args.fit_also}}}
        both = bench_robustness({**pick(ROBUST_POINTS), **pick(HOLDOUT_POINTS), **pick(CEILING_HOLDOUT),
                                 **pick(CEILING_HOLDOUT_2), **pick(CEILING_HOLDOUT_3), **pick(CAVITY_HOLDOUT),
                                 **pick(CEILING_HOLDOUT_4), **pick(HOLDOUT_7)},
                                args.workers, fit if args.fit else None)
        rows = [r for r in both if r["name"] in ROBUST_POINTS]
        held = [r for r in both if r["name"] in HOLDOUT_POINTS]
        ceil = [r for r in both if r["name"] in CEILING_HOLDOUT]
        ceil2 = [r for r in both if r["name"] in CEILING_HOLDOUT_2]
        ceil3 = [r for r in both if r["name"] in CEILING_HOLDOUT_3]
        cav = [r for r in both if r["name"] in CAVITY_HOLDOUT]
        ceil4 = [r for r in both if r["name"] in CEILING_HOLDOUT_4]
        held7 = [r for r in both if r["name"] in HOLDOUT_7]
        if args.only or args.fit_also:
            print(robust_table(both) + "\n" + ceiling_table(both))
        elif args.fit:
            data["fit"] = {"parameters": FIT_PARAMETERS, "robustness": rows, "holdout": held,
                           "ceiling_holdout": ceil, "ceiling_holdout_2": ceil2, "ceiling_holdout_3": ceil3,
                           "cavity_holdout": cav, "ceiling_holdout_4": ceil4, "holdout_7": held7}
            keys = robust_keys(rows)
            data.update({k.replace("learning_", "learning_fit_", 1) if k.startswith("learning_") else f"fit_{k}": v
                         for k, v in keys.items()})
            data["learning_fit_ceiling_excess_bar"] = max(r["ceiling_excess_bar"] for r in both
                                                          if r["ceiling_excess_bar"] is not None)
            data["fit_cavity_holdout"] = robust_keys(cav)
            data["fit_ceiling_holdout_4"] = robust_keys(ceil4)
            data["fit_holdout_7"] = robust_keys(held7)
            data["learning_fit_flat_everywhere_points"], data["learning_fit_flat_everywhere_at"] = flat_everywhere(both)
            data["learning_fit_unwarned_points"], data["learning_fit_unwarned_at"] = unwarned(both)
            data["learning_fit_left_tolerance_points"], data["learning_fit_left_tolerance_at"] = left_tolerance(both)
            data.update({f"learning_fit_{k}": v for k, v in within8_everywhere(both).items()})
            data["learning_fit_refused"] = [r["name"] for r in both
                                            if r.get("refused")]
            print(robust_table(rows + held) + "\nceilings:\n" + ceiling_table(rows + held + ceil + ceil2 + ceil3)
                  + "\nanother cavity:\n" + robust_table(cav) + "\n" + ceiling_table(cav)
                  + "\nheld-out ceilings, the sixth set:\n" + robust_table(ceil4) + "\n" + ceiling_table(ceil4)
                  + "\nthe seventh held-out set:\n" + robust_table(held7) + "\n" + ceiling_table(held7))
            print({k: data[k] for k in data if k.startswith("learning_fit_")})
        else:
            data["robustness"], data["robustness_holdout"], data["robustness_ceiling_holdout"] = rows, held, ceil
            data["robustness_ceiling_holdout_2"] = ceil2
            data["robustness_ceiling_holdout_3"] = ceil3
            data.update(robust_keys(rows))
            data["holdout"] = robust_keys(held)
            data["ceiling_holdout"] = robust_keys(ceil)
            data["ceiling_holdout_2"] = robust_keys(ceil2)
            data["ceiling_holdout_3"] = robust_keys(ceil3)
            data["robustness_cavity_holdout"], data["cavity_holdout"] = cav, robust_keys(cav)
            data["robustness_ceiling_holdout_4"], data["ceiling_holdout_4"] = ceil4, robust_keys(ceil4)
            data["robustness_holdout_7"], data["holdout_7"] = held7, robust_keys(held7)
            # the ceiling's target holds on every point with a ceiling: the benchmark's and the held-out sets
            data["learning_ceiling_excess_bar"] = max(r["ceiling_excess_bar"] for r in both
                                                      if r["ceiling_excess_bar"] is not None)
            data["learning_ceiling_excess_bar_benchmark"] = robust_keys(rows)["learning_ceiling_excess_bar"]
            data["learning_refused"] = [r["name"] for r in both
                                        if r.get("refused")]
            data["learning_refused_points"] = len(data["learning_refused"])
            data["learning_flat_everywhere_points"], data["learning_flat_everywhere_at"] = flat_everywhere(both)
            data["learning_unwarned_points"], data["learning_unwarned_at"] = unwarned(both)
            data["learning_left_tolerance_points"], data["learning_left_tolerance_at"] = left_tolerance(both)
            data.update({f"learning_{k}": v for k, v in within8_everywhere(both).items()})
            print(robust_table(rows) + "\nheld out:\n" + robust_table(held) + "\nheld-out ceilings:\n"
                  + robust_table(ceil) + "\nheld-out ceilings, the third set:\n" + robust_table(ceil2)
                  + "\nheld-out ceilings, parts the fit does not fit:\n" + robust_table(ceil3)
                  + "\nceilings, the benchmark's and the first held-out set:\n"
                  + ceiling_table(rows + held) + "\nheld-out ceilings:\n" + ceiling_table(ceil)
                  + "\nheld-out ceilings, the third set:\n" + ceiling_table(ceil2)
                  + "\nheld-out ceilings, parts the fit does not fit:\n" + ceiling_table(ceil3)
                  + "\nanother cavity:\n" + robust_table(cav) + "\n" + ceiling_table(cav)
                  + "\nheld-out ceilings, the sixth set:\n" + robust_table(ceil4) + "\n" + ceiling_table(ceil4)
                  + "\nthe seventh held-out set:\n" + robust_table(held7) + "\n" + ceiling_table(held7))
            print({k: data[k] for k in robust_keys(rows)})
    if "changing" in args.parts:
        pick = {k: v for k, v in CHANGING_POINTS.items() if not args.only or any(o in k for o in args.only)}
        rows = bench_changing(args.workers) if pick == CHANGING_POINTS else [
            _changing_point(i) for i in pick.items()]
        print(changing_table(rows))
        if pick == CHANGING_POINTS:
            data["changing"] = rows
            data.update(changing_keys(rows))
            print({k: v for k, v in changing_keys(rows).items()})
    cost = [data.get("learning_changing_cost_ratio_max"), data.get("eta_auto_cost_ratio"),
            data.get("eta_auto_cost_ratio_ceiling")]
    cost = [c for c in cost if isinstance(c, (int, float)) and np.isfinite(c)]
    if cost:     # eta auto's learning time per cycle over the fixed step's, the largest over every point
        data["learning_cost_ratio_max"] = float(max(cost))
    for row in data.get("qp", []):   # the headline figures bench/run.py merges
        data[f"qp_constrained_update_s_N{row['N']}"] = row["qp_build_s"] + row["qp_constrained_step_s"]
    data["paper_eta_auto_cycles_to_tolerance"] = paper_eta_auto_cycles(data)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(data, indent=2) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")
    if args.figure:
        figure(data["campaigns"], args.figure if args.figure.is_absolute() else ROOT / args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
