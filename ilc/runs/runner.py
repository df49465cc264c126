"""A campaign run: cycles of trial, learning and storage (paper, Figure 3 and eq. 10).

:func:`run_campaign` is a pure function of the resolved
:class:`~ilc.campaign.Campaign` (and of where it writes): no global state,
the noise of cycle ``j`` drawn from its own seeded stream, the linearisation
recomputed from a stored trial.  So a run can be shipped to a worker as its
resolved campaign, and a killed run resumed from its directory
(:func:`resume`) gives what the uninterrupted run would have given.

One cycle ``j``:

1. the plant's parameters for this cycle (mould, disturbances, drift);
2. a trial with feedforward ``u_j`` and the feedback controller in the loop
   (:func:`ilc.loop.trial.run_trial`);
3. the learning step (:class:`ilc.learning.policy.Learner`): metrics, outlier
   rejection, re-linearisation, the update ``u_{j+1}``, the divergence guard;
4. the cycle, its summary row and ``u_{j+1}`` stored (:mod:`ilc.runs.store`: a run
   directory, written atomically, or a :class:`~ilc.runs.store.MemoryStore`).

A failed trial or divergence stops the run with everything so far kept; the
:class:`RunResult` says why.  Figures and reports are drawn by the caller
(:mod:`ilc.report.pages`), not here.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from ilc.campaign import (Campaign, DriftDisturbance, NoiseDisturbance, ParameterDisturbance, PlantSpec,
                          load_campaign, validate_campaign)
from ilc.loop.controller import SwitchedController
from ilc.errors import CampaignError, DivergenceError, LearningError, RunError, TrialError
from ilc.runs.expect import Outcome, evaluate
from ilc.learning.policy import Learner, LearningStep
from ilc.plant.model_exchange import Integrator, VarSpec
from ilc.loop.reference import references
from ilc.runs.store import MemoryStore, RunStore, sha256_file
from ilc.loop.trial import Noise, TrialResult, run_trial

#: the status of a cycle whose trial completed but whose learning step failed (LearningError)
LEARNING_FAILED = "learning_failed"


@dataclass(frozen=True)
class RunResult:
    """A finished (or stopped) run: its campaign and every stored cycle, on disk or in memory."""

    campaign: Campaign
    store: RunStore | MemoryStore
    stopped: str = ""  #: why the run stopped early, "" if it completed
    #: the cycles the campaign asks for before a ``cycles`` override (None: as run)
    planned_cycles: int | None = None

    def __repr__(self) -> str:
        """One line: the campaign, the cycles, the last costs, where it is (not the whole campaign)."""
        df = self.summary
        n, total = len(df), self.planned_cycles or self.campaign.ilc.cycles
        last = (f", last J_ex {df['J_ex'].iloc[-1]:.4g} mm^2, J_ep {df['J_ep'].iloc[-1]:.4g} bar^2"
                if n else "")
        where = str(self.run_dir) if self.run_dir is not None else "in memory"
        stopped = f", stopped: {self.stopped.splitlines()[0][:80]}" if self.stopped else ""
        return f"<RunResult {self.campaign.name}: {n} of {total} cycles{last}{stopped}; {where}>"

    @property
    def run_dir(self) -> Path | None:
        """The run directory, None for a run in memory."""
        return self.store.path

    @property
    def summary(self) -> pd.DataFrame:
        """One row per completed cycle (see the README's run-directory section for the columns)."""
        return self.store.summary()

    def trial(self, j: int) -> TrialResult:
        """The trial of completed cycle ``j`` (1-based)."""
        return self.store.load_cycle(j)

    def trajectories(self, cycles=None) -> pd.DataFrame:
        """Long table of the cycles' trajectories (SI): ``cycle, k, t, w_x, w_p, x, p, u_ff, u_r, u, ...``."""
        done = self.store.completed_cycles()
        chosen = range(1, done + 1) if cycles is None else cycles
        frames = [self.trial(j).to_frame().assign(cycle=j) for j in chosen]
        if not frames:
            return pd.DataFrame()
        df = pd.concat(frames, ignore_index=True)
        return df[["cycle"] + [c for c in df.columns if c != "cycle"]]

    def check(self) -> list[Outcome]:
        """The campaign's expectations (``expect:``) judged on this run, one
        :class:`~ilc.runs.expect.Outcome` each, after ``run`` (did it complete).

        A run shortened below ``planned_cycles`` skips what it did not reach
        (:func:`ilc.runs.expect.evaluate`).
        """
        return evaluate(self.summary, self.campaign.expect, planned=self.planned_cycles,
                        stopped=self.stopped)

    @property
    def feedforward(self) -> np.ndarray:
        """The feedforward the next cycle would apply (1/s, SI), learned after the last one."""
        done = self.store.completed_cycles()
        if done == 0:
            raise RunError("the run has no completed cycle, so no learned feedforward")
        return self.store.load_feedforward(done + 1) if self.store.has_feedforward(done + 1) \
            else self.store.load_feedforward(done)


def open_plant(spec: PlantSpec, T_a: float):
    """The plant of ``spec``: in this process, or in a worker process if ``spec.isolate``."""
    from ilc.plant.co_simulation import plant_for
    from ilc.plant.isolated import IsolatedPlant

    roles = {r: VarSpec(getattr(spec.roles, r).name, getattr(spec.roles, r).scale) for r in ("u", "x", "p")}
    record = {v.name: VarSpec(v.name, v.scale) for v in spec.record}
    pmap = {k: VarSpec(v.name, v.scale) for k, v in spec.parameter_map.items()}
    integ = Integrator(spec.integrator.method, spec.integrator.substeps, spec.integrator.rtol)
    if spec.isolate:
        return IsolatedPlant(spec.fmu, roles, T_a, record=record, integrator=integ, parameter_map=pmap,
                             timeout=spec.timeout)
    # plant_for: Plant, or CoSimPlant for co-simulation only
    return plant_for(spec.fmu, roles, T_a, record=record, integrator=integ, parameter_map=pmap)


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


def _row(j: int, step: LearningStep | None, trial: TrialResult, dt: float, T_a: float) -> dict:
    nan = float("nan")
    m = step.metrics if step else None
    return {
        "cycle": j,
        "J_ex": m.J_ex if m else nan, "J_ep": m.J_ep if m else nan,
        "e_x_max": m.e_x_max if m else nan, "e_p_max": m.e_p_max if m else nan,
        "k_switch": trial.k_switch,
        "t_switch": trial.k_switch * T_a if trial.k_switch is not None else nan,
        "k_cost": step.k_cost if step else None,
        "learned": bool(step and step.learned), "linearised": bool(step and step.linearised),
        "eta": step.eta if step else nan,
        "gain_x": step.gain[0] if step else nan, "gain_p": step.gain[1] if step else nan,
        "wall_s": dt, "status": trial.status,
    }


def progress_line(row: dict, cycles: int) -> str:
    """One line of progress for a stored summary row."""
    flags = ("" if row["learned"] else "  not learned from") + ("  linearised" if row["linearised"] else "")
    return (f"cycle {row['cycle']:4d}/{cycles}  J_ex {row['J_ex']:10.4g}  J_ep {row['J_ep']:10.4g}  "
            f"e_x_max {row['e_x_max']:8.4f} mm  e_p_max {row['e_p_max']:8.4f} bar  "
            f"{row['wall_s']:6.2f} s{flags}")


def run_campaign(campaign: Campaign, store: RunStore | MemoryStore | None = None,
                 on_cycle: Callable[[dict], None] | None = None) -> RunResult:
    """Run (or continue) ``campaign`` into ``store`` until ``ilc.cycles`` cycles are complete.

    ``store=None`` runs in memory.  ``on_cycle(row)`` is called with each
    cycle's summary row once it is stored.
    """
    store = MemoryStore(campaign.name) if store is None else store
    ref = references(campaign)
    il = campaign.ilc
    ctl = SwitchedController(campaign.controller.K_px, campaign.controller.K_pp, campaign.switch.sp,
                             campaign.controller.u_min, campaign.controller.u_max)
    plant = open_plant(campaign.plant, ref.T_a)
    # a learning model that differs from the machine only in parameters shares its FMU instance
    same = (campaign.model.fmu == campaign.plant.fmu and campaign.model.integrator == campaign.plant.integrator
            and campaign.model.roles == campaign.plant.roles and campaign.model.isolate == campaign.plant.isolate
            and campaign.model.timeout == campaign.plant.timeout)
    model = plant if same else open_plant(campaign.model, ref.T_a)
    learner = Learner(campaign, ref, model, ctl)
    stopped = ""
    try:
        done = store.completed_cycles()
        if done:
            learner.resume(store.summary(), store.load_cycle, store.load_feedforward)
            u_ff = store.load_feedforward(done + 1)
        else:
            u_ff = np.zeros(ref.N)
        for j in range(done + 1, il.cycles + 1):
            t0 = time.perf_counter()
            trial = run_trial(plant, ctl, ref.t, ref.w_x, ref.w_p, u_ff,
                              parameters=plant_parameters(campaign, j), noise=noise_for(campaign, j), cycle=j)
            if not trial.ok:
                store.write_cycle(j, trial, _row(j, None, trial, time.perf_counter() - t0, ref.T_a), None)
                raise TrialError(f"cycle {j}: {trial.message}; the campaign stops here"
                                 + (f" (completed cycles are kept in {store.path})" if store.path else ""))
            try:
                step = learner.observe(j, trial)
            except LearningError as exc:  # the trial is kept; nothing the learner made is stored or applied
                row = _row(j, None, trial, time.perf_counter() - t0, ref.T_a) | {"status": LEARNING_FAILED}
                store.write_cycle(j, trial, row, None)
                raise LearningError(f"cycle {j}: {exc}; the campaign stops here"
                                    + (f" (completed cycles are kept in {store.path})" if store.path else "")
                                    ) from exc
            row = _row(j, step, trial, time.perf_counter() - t0, ref.T_a)
            store.write_cycle(j, trial, row, step.u_next)
            if on_cycle is not None:
                on_cycle(row)
            if step.diverged:
                raise DivergenceError(step.diverged + "; the run stops here"
                                      + (f", every completed cycle is kept in {store.path}" if store.path else ""))
            u_ff = step.u_next
    except (DivergenceError, TrialError, LearningError) as exc:
        stopped = str(exc)
    finally:
        if model is not plant:
            model.close()
        plant.close()
    return RunResult(campaign=campaign, store=store, stopped=stopped)


def fmu_paths(campaign: Campaign) -> list[Path]:
    """The FMUs a campaign runs: the plant's, and the model's if it is another."""
    paths = [Path(campaign.plant.fmu)]
    if campaign.model.fmu != campaign.plant.fmu:
        paths.append(Path(campaign.model.fmu))
    return paths


def ensure_default_fmu(campaign: Campaign) -> None:
    """Build the project's FMU if the campaign uses it (a no-op when it is up to date)."""
    from ilc import paths
    from ilc.export import build_fmu

    if any(Path(p).resolve() == paths.DEFAULT_FMU.resolve() for p in fmu_paths(campaign)):
        build_fmu(paths.DEFAULT_PACKAGE, paths.DEFAULT_MODEL, paths.DEFAULT_FMU)


def prepare(path: Path | str, overrides: dict | None = None) -> Campaign:
    """Load a campaign file, build the project's FMU if it needs it, and check it as ``ilc validate`` does."""
    try:
        campaign = load_campaign(path, overrides=overrides)
    except CampaignError as exc:
        # the same list as `ilc validate` (the FMU's names too), not only what stopped the resolve
        problems = validate_campaign(path, check_fmu=True, overrides=overrides)
        raise CampaignError(exc.source, problems or exc.problems) from None
    ensure_default_fmu(campaign)
    problems = validate_campaign(path, check_fmu=True, overrides=overrides)
    if problems:
        raise CampaignError(str(path), problems)
    return campaign


def with_cycles(campaign: Campaign, cycles: int) -> Campaign:
    """``campaign`` with ``ilc.cycles`` replaced (``--cycles``, ``ilc.run(cycles=...)``)."""
    if not (isinstance(cycles, int) and cycles >= 1):
        raise RunError(f"cycles: expected a whole number >= 1, found {cycles!r}")
    return campaign.model_copy(update={"ilc": campaign.ilc.model_copy(update={"cycles": cycles})})


def run_new(campaign: Campaign, out: Path | None = None, on_cycle=None,
            planned_cycles: int | None = None) -> RunResult:
    """Run ``campaign`` into a new run directory; if it fails before its first cycle is stored (the
    FMU does not load, ...), the directory is removed again: no run folder without a cycle."""
    import shutil

    existed = out is not None and Path(out).is_dir()       # an empty folder the user gave: keep it
    store = create_store(campaign, out, planned_cycles=planned_cycles)
    try:
        return run_campaign(campaign, store, on_cycle=on_cycle)
    except BaseException:
        if store.completed_cycles() == 0:
            for f in ([*store.path.iterdir()] if existed else [store.path]):
                shutil.rmtree(f, ignore_errors=True) if f.is_dir() else f.unlink(missing_ok=True)
        raise


def create_store(campaign: Campaign, out: Path | None = None, planned_cycles: int | None = None,
                 meta: dict | None = None) -> RunStore:
    """A new run directory for ``campaign`` (``out``, or ``./runs/<name>/<time>``); ``meta`` adds to meta.json.

    ``planned_cycles``: the cycles the campaign file asks for, when ``campaign``
    runs fewer (``--cycles``); kept in ``meta.json`` so that a resumed or
    reopened run judges its expectations as the first one did.
    """
    from ilc.paths import runs_dir

    from ilc.runs.store import StoreOptions

    meta = {"fmu_sha256": {str(p): sha256_file(p) for p in fmu_paths(campaign)},
            "campaign_sha256": campaign_digest(campaign), "resolved": _comparable(campaign), **(meta or {})}
    if planned_cycles is not None:
        meta["planned_cycles"] = int(planned_cycles)
    return RunStore.create(runs_dir(), campaign.name, campaign.model_dump(mode="json"), meta, run_dir=out,
                           options=StoreOptions.of(campaign))


def _comparable(campaign: Campaign) -> dict:
    """The resolved campaign as plain JSON values, without ``ilc.cycles`` (a resume may extend a run)."""
    d = campaign.model_dump(mode="json")
    d["ilc"] = {k: v for k, v in d["ilc"].items() if k != "cycles"}
    return d


def campaign_digest(campaign: Campaign) -> str:
    """sha256 of everything a run's results depend on in its campaign (all but ``ilc.cycles``)."""
    text = json.dumps(_comparable(campaign), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _changes(old: object, new: object, at: str = "") -> list[str]:
    """``key: old -> new`` for each leaf that differs (at most a few)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            key = f"{at}.{k}" if at else str(k)
            if k not in old or k not in new:
                out.append(f"{key}: {'added' if k not in old else 'removed'}")
            else:
                out += _changes(old[k], new[k], key)
        return out
    return [] if old == new else [f"{at}: {old!r} -> {new!r}"[:120]]


#: the member tags pydantic puts into an error's location inside a union
_TYPE_TAGS = ("float", "int", "str", "bool", "none", "dict", "list", "tuple")


def _checked_campaign(store: RunStore) -> Campaign:
    """The run's campaign, refused if campaign.yaml is no longer what the run started with."""
    import pydantic

    path = store.path / "campaign.yaml"
    try:
        campaign = Campaign.model_validate(dict(store.resolved))
    except (pydantic.ValidationError, ValueError, TypeError) as exc:
        first = exc.errors()[0] if isinstance(exc, pydantic.ValidationError) else None
        # the key path without pydantic's union-member tags (ilc.eta.float -> ilc.eta)
        loc = [str(x) for x in first["loc"] if not (isinstance(x, str) and (x in _TYPE_TAGS or "[" in x))] \
            if first else []
        what = (f"{'.'.join(loc)}: {first['msg']}" if first else str(exc))
        raise RunError(f"{path}: expected the resolved campaign the run was started with, found an edited "
                       f"file that no longer reads ({what}); restore it, or start a new run with "
                       "`ilc run CAMPAIGN`") from None
    recorded = store.meta.get("campaign_sha256")
    if recorded is not None and campaign_digest(campaign) != recorded:
        changed = _changes(store.meta.get("resolved") or {}, _comparable(campaign))
        raise RunError(f"{path}: edited after the run started ({'; '.join(changed[:3]) or 'content differs'}"
                       f"{'; ...' if len(changed) > 3 else ''}); a resume continues the same campaign, so the "
                       "results would silently mix two campaigns. Restore the file, continue the edited "
                       "campaign as a new run from these cycles (`--resume DIR --branch`), or start a new "
                       "run with it (`ilc run FILE`)")
    return campaign


def branch(run_dir: Path, out: Path | None = None, cycles: int | None = None, on_cycle=None) -> RunResult:
    """Continue a run with its *edited* ``campaign.yaml`` as a new run directory.

    The new directory (``out``, or ``runs/<name>/<time>``) starts with copies
    of the old run's completed cycles, their summary rows and feedforwards,
    and continues with the edited settings; its ``meta.json`` says where it
    branched from (``branched_from``).  The old directory is not written to.
    What a resume refuses for other reasons (a failed or diverged last cycle,
    too few ``--cycles``) is refused here too.
    """
    import pydantic

    old = RunStore.open(run_dir)
    try:
        campaign = Campaign.model_validate(dict(old.resolved))
    except (pydantic.ValidationError, ValueError, TypeError):
        _checked_campaign(old)            # words the same refusal
        raise
    if old.options.lean:
        raise RunError(f"{old.path}: a lean run (store.trajectories: {old.options.to_dict()['trajectories']}) "
                       "does not keep every cycle, so it cannot be branched; run the edited campaign anew")
    done = old.completed_cycles()
    if cycles:
        campaign = with_cycles(campaign, cycles)
    if campaign.ilc.cycles <= done:
        raise RunError(f"{old.path}: {campaign.ilc.cycles} cycles asked for, {done} are complete; give "
                       f"--cycles N with N > {done} to branch")
    _refuse_stopped(old, campaign)
    ensure_default_fmu(campaign)
    new = create_store(campaign, out, meta={"branched_from": {"run": str(old.path), "after_cycle": done,
                                                              "campaign_sha256": old.meta.get("campaign_sha256")}})
    _, rows = old._rows()
    for j, row in enumerate(rows, start=1):       # the old cycles, as they were (text cells kept exactly)
        nxt = old.load_feedforward(j + 1) if old.has_feedforward(j + 1) else None
        new.write_cycle(j, old.load_cycle(j), {k: v for k, v in row.items()
                                               if k not in ("cycle", "cycle_sha256", "u_ff_sha256")}, nxt)
    return run_campaign(campaign, new, on_cycle=on_cycle)


def _refuse_stopped(store: RunStore, campaign: Campaign) -> None:
    """A run whose last cycle failed or diverged is not continued (see :func:`resume`)."""
    done = store.completed_cycles()
    if not done:
        return
    df = store.summary()
    status = str(df["status"].iloc[-1])
    if status != "ok":
        raise RunError(f"{store.path}: cycle {done} ended with status {status}, and the run stopped there; "
                       "a resume would carry on from a cycle that has no learned feedforward. Start a new "
                       "run (`ilc run CAMPAIGN`)")
    learned = df[df["learned"].fillna(False).astype(bool)]
    J = (df["J_ex"] + df["J_ep"]).astype(float)
    best = float((learned["J_ex"] + learned["J_ep"]).min()) if len(learned) else float("nan")
    if done > 1 and bool(df["learned"].iloc[-1]) and J.iloc[-1] > campaign.ilc.divergence * best:
        raise RunError(f"{store.path}: the run stopped at cycle {done} because learning diverged "
                       f"(J = {J.iloc[-1]:.4g} > ilc.divergence = {campaign.ilc.divergence:g} x the best "
                       f"J = {best:.4g}); a resume would carry on past the divergence. Start a new run "
                       "with a lower ilc.eta or a higher ilc.q_u")


def resume(run_dir: Path, cycles: int | None = None, on_cycle=None) -> RunResult:
    """Continue an interrupted run from its directory (its resolved campaign and completed cycles).

    Refused, with what changed, when ``campaign.yaml`` or an FMU differs from
    what the run started with (``meta.json`` records their sha256), when
    ``cycles`` would not extend the run, and when the run stopped because
    learning diverged.
    """
    store = RunStore.open(run_dir)
    campaign = _checked_campaign(store)
    done = store.completed_cycles()
    total = cycles or campaign.ilc.cycles
    if total <= done:
        ask = f"--cycles {cycles}" if cycles else f"ilc.cycles = {campaign.ilc.cycles}"
        raise RunError(f"{store.path}: {ask} asks for {total} cycles, but {done} are complete; nothing to "
                       f"resume: give --cycles N with N > {done} to extend the run")
    if cycles:
        campaign = with_cycles(campaign, cycles)
    ensure_default_fmu(campaign)
    for fmu, sha in (store.meta.get("fmu_sha256") or {}).items():
        now = sha256_file(Path(fmu)) if Path(fmu).is_file() else None
        if now != sha:
            found = f"sha256 {now[:12]}..." if now else "no file"
            raise RunError(f"{fmu}: expected the FMU the run started with (sha256 {sha[:12]}...), found {found}; "
                           "a resume with another FMU would mix two machines in one run. Restore it, or "
                           "start a new run (`ilc run CAMPAIGN`)")
    _refuse_stopped(store, campaign)
    return replace(run_campaign(campaign, store, on_cycle=on_cycle),
                   planned_cycles=store.meta.get("planned_cycles"))
