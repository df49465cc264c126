"""A campaign run: cycles of trial, learning update and storage (paper, Figure 3 and eq. 10).

:func:`run_campaign` is a pure function of the resolved
:class:`~ilc.campaign.Campaign` (and of where it writes): no global state,
the noise of cycle ``j`` drawn from its own seeded stream, the linearisation
recomputed from a stored trial.  So a run can be shipped to a worker as its
resolved campaign, and a killed run resumed from its directory
(:func:`resume`) gives what the uninterrupted run would have given.

One cycle ``j``:

1. the plant's parameters for this cycle (mould, disturbances, drift);
2. a trial with feedforward ``u_j`` and the feedback controller in the loop;
3. its metrics in the paper's units: ``J_ex``, ``J_ep`` (eq. 19) and the
   largest errors before and after the cost's phase switch;
4. re-linearisation of the learning model along this trial when due
   (after cycle 1, then every ``ilc.relinearise`` cycles); the cost switch
   follows that trial;
5. the update ``u_{j+1} = u_j + eta g_j`` (eqs. 10, 13), unless the cycle is
   rejected as an outlier (``ilc.reject``), projected onto the input limits
   so that learning does not wind up where the inverter is saturated;
6. the cycle, its row and ``u_{j+1}`` written atomically (:mod:`ilc.store`);
7. a stop if learning diverges (``J > ilc.divergence * best J``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ilc.campaign import (Campaign, DriftDisturbance, NoiseDisturbance, ParameterDisturbance, PlantSpec,
                          load_campaign)
from ilc.controller import SwitchedController
from ilc.errors import DivergenceError, RunError, TrialError
from ilc.linearise import linearise
from ilc.lifted import TimeVaryingModel
from ilc.plant import Integrator, Plant, VarSpec
from ilc.reference import Reference, cost_switch_sample, references
from ilc.store import RunStore
from ilc.trial import Noise, TrialResult, run_trial
from ilc.units import TO_ENG
from ilc.update import LiftedSolver, RiccatiSolver, Weights

ROOT = Path(__file__).resolve().parents[1]
#: the model's learning history needs this many learned cycles for the outlier median
REJECT_WINDOW = 5


@dataclass(frozen=True)
class CycleMetrics:
    """How well cycle ``j`` tracked, in the paper's units (mm, bar)."""

    J_ex: float      #: e_x^T Q_x e_x (eq. 19), e_x in mm
    J_ep: float      #: e_p^T Q_p e_p (eq. 19), e_p in bar
    e_x_max: float   #: mm, largest |e_x| before the cost's switch
    e_p_max: float   #: bar, largest |e_p| from the cost's switch on

    @property
    def J(self) -> float:
        return self.J_ex + self.J_ep


@dataclass(frozen=True)
class CampaignResult:
    """What a finished (or stopped) run left on disk."""

    run_dir: Path
    summary: pd.DataFrame
    report_html: Path
    report_md: Path
    stopped: str = ""  #: why the run stopped early, "" if it completed


def errors_eng(trial: TrialResult) -> tuple[np.ndarray, np.ndarray]:
    """``(e_x, e_p)`` over the shifted outputs ``k = 1..N``, in mm and bar."""
    e_x = (trial.w_x[1:] - trial.x[1:]) * TO_ENG["x"]
    e_p = (trial.w_p[1:] - trial.p[1:]) * TO_ENG["p"]
    return e_x, e_p


def cycle_metrics(trial: TrialResult, weights: Weights) -> CycleMetrics:
    e_x, e_p = errors_eng(trial)
    before, after = weights.r >= 0.5, weights.s > 0.5
    return CycleMetrics(
        J_ex=float(np.sum(weights.w_x * e_x ** 2)),
        J_ep=float(np.sum(weights.w_p * e_p ** 2)),
        e_x_max=float(np.max(np.abs(e_x[before]))) if before.any() else 0.0,
        e_p_max=float(np.max(np.abs(e_p[after]))) if after.any() else 0.0,
    )


def open_plant(spec: PlantSpec, T_a: float):
    """The plant of ``spec``: in this process, or in a worker process if ``spec.isolate``."""
    from ilc.worker import IsolatedPlant

    roles = {r: VarSpec(getattr(spec.roles, r).name, getattr(spec.roles, r).scale) for r in ("u", "x", "p")}
    record = {v.name: VarSpec(v.name, v.scale) for v in spec.record}
    integ = Integrator(spec.integrator.method, spec.integrator.substeps, spec.integrator.rtol)
    cls = IsolatedPlant if spec.isolate else Plant
    return cls(spec.fmu, roles, T_a, record=record, integrator=integ)


def plant_parameters(campaign: Campaign, cycle: int) -> dict[str, float]:
    """The machine's parameters in ``cycle``: base, then drift, then scheduled changes."""
    params = dict(campaign.plant.parameters)
    for d in campaign.disturbances:
        if isinstance(d, DriftDisturbance) and cycle >= d.from_cycle:
            if d.parameter not in params:
                raise RunError(f"disturbance drift: parameter {d.parameter!r} has no base value in the "
                               "campaign (set it under plant.parameters or the mould)")
            params[d.parameter] *= 1.0 + d.per_cycle * (cycle - d.from_cycle + 1)
    for d in campaign.disturbances:
        if isinstance(d, ParameterDisturbance) and cycle in d.cycles:
            params.update(d.parameters)
    return params


def noise_for(campaign: Campaign, cycle: int) -> Noise | None:
    for d in campaign.disturbances:
        if isinstance(d, NoiseDisturbance) and (d.cycles is None or cycle in d.cycles):
            return Noise(sigma_x=d.x, sigma_p=d.p, seed=d.seed)
    return None


def cost_switch(campaign: Campaign, ref: Reference, trial: TrialResult) -> int:
    """The sample where the cost switches phase, from the linearised ``trial``.

    ``auto``: where the reference ``w_x`` reaches the ram position at which
    ``trial`` switched to pressure control (the switch-over position).  The
    trial's own switch *time* would be wrong while the ram still lags the
    ramp: it would ask the ram to follow the ramp into a full cavity.
    """
    if campaign.switch.cost != "auto" or trial.k_switch is None:
        return cost_switch_sample(campaign, trial.k_switch)
    x_sw = trial.x[trial.k_switch]
    k = int(np.searchsorted(ref.w_x, x_sw))
    return min(max(k, 1), ref.N - 1)


class _Learner:
    """The learning state between cycles: the linearised model, its solver and weights."""

    def __init__(self, campaign: Campaign, ref: Reference, model_plant: Plant, controller):
        self.c, self.ref, self.model, self.controller = campaign, ref, model_plant, controller
        self.solver = None
        self.weights: Weights | None = None
        self.k_cost: int | None = None

    def weights_for(self, k_cost: int) -> Weights:
        il = self.c.ilc
        return Weights.phased(il.q_x, il.q_p, il.q_u, il.eta, self.ref.N, k_cost,
                              il.transition / self.ref.T_a)

    def linearise(self, trial: TrialResult, check_stiffness: bool = False) -> None:
        il = self.c.ilc
        self.k_cost = cost_switch(self.c, self.ref, trial)
        self.weights = self.weights_for(self.k_cost)
        lin = linearise(self.model, self.controller, trial, method=il.linearisation.method,
                        central=il.linearisation.central, rel_step=il.linearisation.rel_step,
                        parameters=self.c.model.parameters, check_stiffness=check_stiffness)
        su, sx, sp = TO_ENG["u"], TO_ENG["x"], TO_ENG["p"]
        if isinstance(lin, TimeVaryingModel):
            eng = lin.scaled(su, {"x": sx, "p": sp})
            self.solver = (RiccatiSolver(eng, self.weights) if il.solver == "riccati"
                           else LiftedSolver.from_model(eng, self.weights))
        else:  # the reference method gives lifted matrices directly
            self.solver = LiftedSolver(lin["x"] * sx / su, lin["p"] * sp / su, self.weights)

    def update(self, trial: TrialResult) -> np.ndarray:
        """``u_{j+1}`` (SI) from the errors of ``trial`` (eqs. 10, 13), within the input limits."""
        e_x, e_p = errors_eng(trial)
        su = TO_ENG["u"]
        u_next = self.solver.update(e_x, e_p, trial.u_ff * su) / su
        return np.clip(u_next, self.c.controller.u_min, self.c.controller.u_max)


def _progress_line(j, n, m: CycleMetrics, dt, learned, lin):
    flags = ("" if learned else "  not learned from") + ("  linearised" if lin else "")
    return (f"cycle {j:4d}/{n}  J_ex {m.J_ex:10.4g}  J_ep {m.J_ep:10.4g}  "
            f"e_x_max {m.e_x_max:8.4f} mm  e_p_max {m.e_p_max:8.4f} bar  {dt:6.2f} s{flags}")


def run_campaign(campaign: Campaign, store: RunStore, progress: bool = True) -> CampaignResult:
    """Run (or continue) ``campaign`` into ``store`` until ``ilc.cycles`` cycles are complete."""
    from rich.console import Console

    console = Console(stderr=True, highlight=False, quiet=not progress, soft_wrap=True)
    ref = references(campaign)
    il = campaign.ilc
    ctl = SwitchedController(campaign.controller.K_px, campaign.controller.K_pp, campaign.switch.sp,
                             campaign.controller.u_min, campaign.controller.u_max)
    plant = open_plant(campaign.plant, ref.T_a)
    # a learning model that differs from the machine only in parameters shares its FMU instance
    model = plant if (campaign.model.fmu == campaign.plant.fmu and
                      campaign.model.integrator == campaign.plant.integrator and
                      campaign.model.roles == campaign.plant.roles and
                      campaign.model.isolate == campaign.plant.isolate) else open_plant(campaign.model, ref.T_a)
    learner = _Learner(campaign, ref, model, ctl)
    stopped = ""
    try:
        done = store.completed_cycles()
        history = store.summary() if done else None
        J_hist = [] if history is None else list(history["J_ex"] + history["J_ep"])
        learned_hist = [] if history is None else [bool(v) for v in history["learned"]]
        linearised = [] if history is None else [int(c) for c, v in zip(history["cycle"], history["linearised"]) if v]
        last_lin = linearised[-1] if linearised else None
        if done:
            # the learning state is a function of what is on disk: re-linearise along the same trial
            u_ff = store.load_feedforward(done + 1)
            if last_lin is not None:
                learner.linearise(store.load_cycle(last_lin))
            console.print(f"resuming {store.path} after cycle {done}")
        else:
            u_ff = np.zeros(ref.N)
        for j in range(done + 1, il.cycles + 1):
            t0 = time.perf_counter()
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u_ff,
                              parameters=plant_parameters(campaign, j), noise=noise_for(campaign, j), cycle=j)
            if not trial.ok:
                row = _row(j, None, trial, False, False, time.perf_counter() - t0, ref)
                store.write_cycle(j, trial, row, None)
                raise TrialError(f"cycle {j}: {trial.message}; the campaign stops here "
                                 f"(completed cycles are kept in {store.path})")
            # outlier rejection judges the cycle before it may be linearised along
            weights = learner.weights or learner.weights_for(cost_switch(campaign, ref, trial))
            m = cycle_metrics(trial, weights)
            recent = [J for J, ok in zip(J_hist, learned_hist) if ok][-REJECT_WINDOW:]
            learned = not (il.reject is not None and recent and m.J > il.reject * float(np.median(recent)))
            due = learner.solver is None or (il.relinearise > 0 and last_lin is not None
                                             and j - last_lin >= il.relinearise)
            relin = learned and due
            if relin:
                learner.linearise(trial, check_stiffness=learner.solver is None)
                last_lin = j
                m = cycle_metrics(trial, learner.weights)
            u_next = learner.update(trial) if learned else u_ff.copy()
            dt = time.perf_counter() - t0
            row = _row(j, m, trial, learned, relin, dt, ref, learner.k_cost)
            store.write_cycle(j, trial, row, u_next)
            console.print(_progress_line(j, il.cycles, m, dt, learned, relin))
            J_hist.append(m.J); learned_hist.append(learned)
            best = min(J for J, ok in zip(J_hist, learned_hist) if ok) if any(learned_hist) else m.J
            if learned and j > 1 and m.J > il.divergence * best:
                raise DivergenceError(
                    f"learning diverged at cycle {j}: J = {m.J:.4g} is more than ilc.divergence = "
                    f"{il.divergence:g} times the best J = {best:.4g}; the run stops here, every completed "
                    f"cycle is kept in {store.path} (lower ilc.eta, raise ilc.q_u, or re-linearise more often)")
            u_ff = u_next
    except (DivergenceError, TrialError) as exc:
        stopped = str(exc)
        console.print(f"[red]{exc}[/red]")
    finally:
        if model is not plant:
            model.close()
        plant.close()
    return _finish(store, console, stopped)


def _row(j, m: CycleMetrics | None, trial: TrialResult, learned, linearised, dt, ref, k_cost=None) -> dict:
    nan = float("nan")
    return {
        "cycle": j,
        "J_ex": m.J_ex if m else nan, "J_ep": m.J_ep if m else nan,
        "e_x_max": m.e_x_max if m else nan, "e_p_max": m.e_p_max if m else nan,
        "k_switch": trial.k_switch,
        "t_switch": trial.k_switch * ref.T_a if trial.k_switch is not None else nan,
        "k_cost": k_cost,
        "learned": bool(learned), "linearised": bool(linearised),
        "wall_s": dt, "status": trial.status,
    }


def _finish(store: RunStore, console, stopped: str) -> CampaignResult:
    from ilc.plots import fit_rate
    from ilc.report import first_within_tolerance, write_report

    md, html = write_report(store)
    df = store.summary()
    if len(df):
        last = df.iloc[-1]
        console.print(f"\n{store.name}: {len(df)} cycles; last: J_ex {last.J_ex:.4g}, J_ep {last.J_ep:.4g}, "
                      f"e_x_max {last.e_x_max:.4f} mm, e_p_max {last.e_p_max:.4f} bar")
        reached = first_within_tolerance(df)
        console.print(f"within 0.1 mm and 1 bar from cycle: {reached if reached else 'not reached'}")
        for col in ("J_ex", "J_ep"):
            J = df[col].to_numpy(dtype=float)
            if np.isfinite(J).sum() >= 3:
                rate, a, b = fit_rate(J)
                console.print(f"{col}: x{rate:.3f} per cycle (fitted over cycles {a}-{b})")
    return CampaignResult(run_dir=store.path, summary=df, report_html=html, report_md=md, stopped=stopped)


def _fmu_paths(campaign: Campaign) -> list[Path]:
    paths = [Path(campaign.plant.fmu)]
    if campaign.model.fmu != campaign.plant.fmu:
        paths.append(Path(campaign.model.fmu))
    return paths


def _ensure_default_fmu(campaign: Campaign) -> None:
    """Build the project's FMU if the campaign uses it (a no-op when it is up to date)."""
    from ilc.campaign import DEFAULT_FMU, DEFAULT_MODEL, DEFAULT_PACKAGE
    from ilc.export import build_fmu

    if any(Path(p).resolve() == DEFAULT_FMU.resolve() for p in _fmu_paths(campaign)):
        build_fmu(DEFAULT_PACKAGE, DEFAULT_MODEL, DEFAULT_FMU)


def run_campaign_file(path: Path, out: Path | None = None, cycles: int | None = None,
                      progress: bool = True) -> CampaignResult:
    """Load, validate (FMU names included), create the run directory and run."""
    from ilc.campaign import validate_campaign
    from ilc.errors import CampaignError

    overrides = {"ilc": {"cycles": cycles}} if cycles else None
    campaign = load_campaign(path, overrides=overrides)
    _ensure_default_fmu(campaign)
    problems = validate_campaign(path, check_fmu=True, overrides=overrides)
    if problems:
        raise CampaignError(str(path), problems)
    from ilc.store import sha256_file

    meta = {"fmu_sha256": {str(p): sha256_file(p) for p in _fmu_paths(campaign)}}
    store = RunStore.create(ROOT / "runs", campaign.name, campaign.model_dump(mode="json"),
                            meta, run_dir=out)
    return run_campaign(campaign, store, progress=progress)


def resume(run_dir: Path, cycles: int | None = None, progress: bool = True) -> CampaignResult:
    """Continue an interrupted run from its directory (its resolved campaign and completed cycles)."""
    store = RunStore.open(run_dir)
    resolved = dict(store.resolved)
    if cycles:
        resolved["ilc"] = {**resolved["ilc"], "cycles": cycles}
    campaign = Campaign.model_validate(resolved)
    _ensure_default_fmu(campaign)
    return run_campaign(campaign, store, progress=progress)
