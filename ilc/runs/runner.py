"""A campaign run: cycles of trial, learning and storage (paper, Figure 3 and eq. 10).

:func:`run_campaign` is a pure function of the resolved
:class:`~ilc.campaign.Campaign` (and of where it writes): no global state,
the noise of cycle ``j`` drawn from its own seeded stream, the linearisation
recomputed from a stored trial.  So a run can be shipped to a worker as its
resolved campaign, and a killed run resumed from its directory
(:func:`ilc.runs.session.resume`) gives what the uninterrupted run would have given.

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

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

if TYPE_CHECKING:      # pandas is imported for a frame: the cycles do not need it
    import pandas as pd

from ilc.campaign import Campaign, DriftDisturbance, NoiseDisturbance, ParameterDisturbance
from ilc.loop.controller import SwitchedController
from ilc.errors import CampaignError, LearningError, RunError, TrialError
from ilc.runs import outcome as outcomes
from ilc.runs import summary as summary_schema
from ilc.runs.expect import Outcome, evaluate
from ilc.runs.outcome import RunOutcome
from ilc.learning.policy import Learner, LearningStep
from ilc.plant.factory import open_plant
from ilc.loop.reference import references
from ilc.runs.store import MemoryStore, RunStore, StoreWriteError
from ilc.loop.trial import Noise, TrialResult, run_trial

#: the status of a cycle whose trial completed but whose learning step failed (LearningError)
LEARNING_FAILED = outcomes.LEARNING_FAILED


@dataclass(frozen=True)
class RunResult:
    """A finished (or stopped) run: its campaign, how it ended and every stored cycle, on disk or in memory.

    As python-control's response objects: :attr:`outcome` says whether it
    succeeded and why not, :meth:`to_pandas` gives the summary and
    :meth:`plot` draws it.
    """

    campaign: Campaign
    store: RunStore | MemoryStore
    outcome: RunOutcome = RunOutcome(outcomes.COMPLETED)
    #: the cycles the campaign asks for before a ``cycles`` override (None: as run)
    planned_cycles: int | None = None
    #: what ``model.fit`` found (:meth:`ilc.learning.fit.ModelFit.to_dict`), or None
    model_fit: dict | None = None
    #: what the learner found that the user should read (:class:`ilc.learning.policy.Notice`: cycle, kind, message),
    #: in order; a resumed run's from its learning_notice.json too
    notices: tuple = ()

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
    def stopped(self) -> str:
        """Why the run stopped early (the outcome's message), "" if it completed."""
        return "" if self.outcome.completed else self.outcome.message

    def to_pandas(self) -> pd.DataFrame:
        """The summary, one row per completed cycle (:mod:`ilc.runs.summary`: units in ``attrs``)."""
        return self.summary

    def plot(self, ax=None):
        """``J_ex`` and ``J_ep`` per cycle (:func:`ilc.runs.summary.plot`); returns the lines drawn."""
        return summary_schema.plot(self.summary, ax=ax, title=self.campaign.name)

    @property
    def run_dir(self) -> Path | None:
        """The run directory, None for a run in memory."""
        return self.store.path

    @property
    def summary(self) -> pd.DataFrame:
        """One row per completed cycle (:mod:`ilc.runs.summary`: the columns, their dtypes and units; docs/run-directory.md)."""
        return self.store.summary()

    def trial(self, j: int) -> TrialResult:
        """The trial of completed cycle ``j`` (1-based)."""
        return self.store.load_cycle(j)

    def trajectories(self, cycles=None) -> pd.DataFrame:
        """Long table of the cycles' trajectories (SI): ``cycle, k, t, w_x, w_p, x, p, u_ff, u_r, u, ...``;
        ``df.attrs["units"]`` gives each column's unit."""
        import pandas as pd

        done = self.store.completed_cycles()
        chosen = range(1, done + 1) if cycles is None else cycles
        frames = [self.trial(j).to_frame() for j in chosen]
        if not frames:
            return pd.DataFrame()
        units = frames[0].attrs["units"]
        df = pd.concat([f.assign(cycle=j) for f, j in zip(frames, chosen)], ignore_index=True)
        df = df[["cycle"] + [c for c in df.columns if c != "cycle"]]
        df.attrs["units"] = dict(units)
        return df

    def check(self) -> list[Outcome]:
        """The campaign's expectations (``expect:``) judged on this run, one
        :class:`~ilc.runs.expect.Outcome` each, after ``run`` (did it complete).

        A run shortened below ``planned_cycles`` skips what it did not reach
        (:func:`ilc.runs.expect.evaluate`).
        """
        # an interrupted run may be resumed: what it did not reach is skipped, as for a shortened run
        cons = self.campaign.ilc.constraints
        return evaluate(self.summary, self.campaign.expect, planned=self.planned_cycles,
                        stopped="" if self.outcome.status == outcomes.INTERRUPTED else self.stopped,
                        ceiling=cons.p_max if cons is not None else None)

    @property
    def feedforward(self) -> np.ndarray:
        """The feedforward the next cycle would apply (1/s, SI), learned after the last one."""
        done = self.store.completed_cycles()
        if done == 0:
            raise RunError("the run has no completed cycle, so no learned feedforward")
        return self.store.load_feedforward(done + 1) if self.store.has_feedforward(done + 1) \
            else self.store.load_feedforward(done)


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


def _row(j: int, step: LearningStep | None, trial: TrialResult, dt: float, T_a: float, status: str | None = None,
         outcome: str = "", metrics=None) -> dict:
    """``metrics``: the cycle's errors where no step was made (a learning step that failed), else the step's."""
    return summary_schema.row(j, status or trial.status, step.metrics if step else metrics, step, trial.k_switch,
                              T_a, dt, outcome, p_peak=peak_pressure(trial))


def peak_pressure(trial: TrialResult) -> float:
    """The trial's largest measured pressure (Pa), NaN if it measured none (a trial that failed at once)."""
    p = trial.p[np.isfinite(trial.p)]
    return float(p.max()) if p.size else float("nan")


def progress_line(row: dict, cycles: int) -> str:
    """One line of progress for a stored summary row."""
    flags = ("" if row["learned"] else "  not learned from") + ("  linearised" if row["linearised"] else "")
    return (f"cycle {row['cycle']:4d}/{cycles}  J_ex {row['J_ex']:10.4g}  J_ep {row['J_ep']:10.4g}  "
            f"e_x_max {row['e_x_max']:8.4f} mm  e_p_max {row['e_p_max']:8.4f} bar  "
            f"peak {row.get('p_peak_bar', float('nan')):6.2f} bar  {row['wall_s']:6.2f} s{flags}")


class _Committer:
    """Stores cycle ``j`` (its files fsynced, then its summary row) while cycle ``j+1`` runs.

    One cycle in flight at most: :meth:`submit` first waits for the previous
    one, so the order of the commits, and what a crash leaves, are those of
    storing synchronously; the fsyncs merely overlap the next trial (which runs
    in the compiled kernel, outside the GIL).  A failure of the store is raised
    in the runner at the next :meth:`submit` or :meth:`wait`.  A store in
    memory is written at once.
    """

    def __init__(self, store, on_cycle):
        self.store, self.on_cycle = store, on_cycle
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._error: BaseException | None = None

    def _write(self, j, trial, row, u_next, notify) -> None:
        try:
            self.store.write_cycle(j, trial, row, u_next)
            if notify and self.on_cycle is not None:
                self.on_cycle(row)
        except BaseException as exc:  # noqa: BLE001 - handed to the runner's thread by wait()
            self._error = exc
        finally:
            self._done.set()

    def submit(self, j, trial, row, u_next, notify: bool = True) -> None:
        self.wait()
        if self.store.path is None:
            self._write(j, trial, row, u_next, notify)
            self.wait()
            return
        self._done.clear()
        self._thread = threading.Thread(target=self._write, args=(j, trial, row, u_next, notify),
                                        name=f"ilc-store-cycle-{j}", daemon=False)
        self._thread.start()

    def wait(self) -> None:
        """Until the cycle in flight is stored; raises what storing it raised.

        It waits on an event, not on ``Thread.join`` alone: a Ctrl-C that
        interrupts ``join`` can leave the thread marked as finished while it
        still writes (CPython before 3.13), and the runner's second wait, in
        its interrupt handler, would then read the completed cycles too early.
        An interrupted ``Event.wait`` waits again correctly.
        """
        if self._thread is not None:
            self._done.wait()
            self._thread.join()
            self._thread = None
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc


def run_campaign(campaign: Campaign, store: RunStore | MemoryStore | None = None,
                 on_cycle: Callable[[dict], None] | None = None) -> RunResult:
    """Run (or continue) ``campaign`` into ``store`` until ``ilc.cycles`` cycles are complete.

    ``store=None`` runs in memory.  ``on_cycle(row)`` is called with each
    cycle's summary row once it is stored (a run directory's cycle is stored
    while the next one runs: :class:`_Committer`).  How the run ended
    (:class:`~ilc.runs.outcome.RunOutcome`) is decided here, once: written on
    the row of the cycle it stopped at (``outcome``) and into the store's
    meta (``meta.json``), and returned in :attr:`RunResult.outcome`.  A
    ``KeyboardInterrupt`` (or any error that is not the run's own) is recorded
    as ``interrupted`` and goes on.
    """
    store = MemoryStore(campaign.name) if store is None else store
    ref = references(campaign)
    il = campaign.ilc
    ctl = SwitchedController(campaign.controller.K_px, campaign.controller.K_pp, campaign.switch.sp,
                             campaign.controller.u_min, campaign.controller.u_max)
    kept = f" (completed cycles are kept in {store.path})" if store.path else ""
    # >>> machine in the loop (ilc.machine): a real machine runs whole shots, the model FMU learns
    machine = campaign.plant.kind != "fmu"
    plant = None if machine else open_plant(campaign.plant, ref.T_a)
    # <<< machine in the loop
    try:
        # a learning model that differs from the machine only in parameters shares its FMU instance
        same = not machine and (
            campaign.model.fmu == campaign.plant.fmu and campaign.model.integrator == campaign.plant.integrator
            and campaign.model.roles == campaign.plant.roles and campaign.model.isolate == campaign.plant.isolate
            and campaign.model.timeout == campaign.plant.timeout)
        model = plant if same else open_plant(campaign.model, ref.T_a)
    except BaseException:
        if plant is not None:
            plant.close()
        raise
    if machine:  # >>> machine in the loop: connected here (a one-line error if it is not there)
        from ilc.machine.plant import open_machine

        try:
            plant = open_machine(campaign, ref, ctl, model, store)
        except BaseException:
            model.close()
            raise
    learner = Learner(campaign, ref, model, ctl)
    if machine:    # its safety check predicts with the learner's model (fitted to cycle 1 with model.fit, in place)
        plant.model_parameters = learner.model_parameters
    outcome: RunOutcome | None = None
    raising: BaseException | None = None     # the run's own exception, which a failed outcome write must not mask
    j = store.completed_cycles()
    store.write_outcome(outcomes.running())
    committer = _Committer(store, on_cycle)
    notices: list = _stored_notices(store)
    try:
        done, last = j, il.cycles
        if done:
            from ilc.learning.fit import stored_fit

            try:
                fit_record = stored_fit(store)
                learner.resume(store.summary(), store.load_cycle, store.load_feedforward,
                               kept=set(store.stored_cycles()), fit_record=fit_record)
                if fit_record is None and learner.fit is not None and getattr(store, "path", None) is not None:
                    # fitted on resuming (a fixed-eta run branched onto eta auto): recorded as on cycle 1
                    from ilc.learning.fit import FIT_FILE

                    _write_record(store, committer, FIT_FILE, learner.fit.to_dict())
            except LearningError as exc:   # e.g. eta auto branched onto a model it cannot check a step on
                outcome = RunOutcome(outcomes.LEARNING_FAILED, f"resuming after cycle {done}: {exc}; no cycle "
                                                               f"was run{kept}", done)
                last = done
            u_ff = store.load_feedforward(done + 1) if outcome is None else None
        else:
            u_ff = np.zeros(ref.N)
        for j in range(done + 1, last + 1):
            t0 = time.perf_counter()
            trial = plant.shot(j, u_ff) if machine else run_trial(  # machine in the loop: a whole shot
                plant, ctl, ref.t, ref.w_x, ref.w_p, u_ff,
                parameters=plant_parameters(campaign, j), noise=noise_for(campaign, j), cycle=j)
            if not trial.ok:
                outcome = RunOutcome(outcomes.TRIAL_FAILED, f"cycle {j}: {trial.message}; the campaign stops "
                                                            f"here{kept}", j)
                committer.submit(j, trial, _row(j, None, trial, time.perf_counter() - t0, ref.T_a,
                                                outcome=outcome.status), None, notify=False)
                break
            try:
                step = learner.observe(j, trial)
            except (LearningError, CampaignError) as exc:
                # the trial is kept; nothing the learner made is stored or applied (a CampaignError: the campaign
                # does not fit what the machine did, e.g. a pressure that never reaches sp leaves switch.cost unplaced)
                outcome = RunOutcome(outcomes.LEARNING_FAILED, f"cycle {j}: {exc}; the campaign stops here{kept}", j)
                committer.submit(j, trial, _row(j, None, trial, time.perf_counter() - t0, ref.T_a,
                                                status=LEARNING_FAILED, outcome=outcome.status,
                                                metrics=learner.measure(trial)), None, notify=False)
                break
            if step.diverged:
                outcome = RunOutcome(outcomes.DIVERGED, step.diverged + "; the run stops here"
                                     + (f", every completed cycle is kept in {store.path}" if store.path else ""), j)
            elif j == il.cycles:
                outcome = RunOutcome(outcomes.COMPLETED, f"{j} cycles completed", j)
            row = _row(j, step, trial, time.perf_counter() - t0, ref.T_a, outcome=outcome.status if outcome else "")
            committer.submit(j, trial, row, step.u_next)
            if j == 1 and _measures_accuracy(store):   # what the integrator's accuracy is (ilc.runs.accuracy)
                from ilc.runs.accuracy import ACCURACY_FILE, measure

                # measured while cycle 1 is stored, written once it is
                record = measure(campaign, ref, ctl, trial, step.metrics, learner.weights,
                                 cosimulation=getattr(plant, "cosimulation", None))
                _write_record(store, committer, ACCURACY_FILE, record)
            if step.fit is not None and getattr(store, "path", None) is not None:   # the model fitted to this cycle
                from ilc.learning.fit import FIT_FILE

                _write_record(store, committer, FIT_FILE, step.fit.to_dict())
            notices.extend(step.notices)
            if step.notices and getattr(store, "path", None) is not None:   # what the learner found here
                from ilc.learning.policy import NOTICE_FILE, notice_record

                _write_record(store, committer, NOTICE_FILE, notice_record(store, step.notices))
            if outcome is not None:
                break
            u_ff = step.u_next
        committer.wait()
        if outcome is None:        # nothing left to run: a resume of a run that has all its cycles
            outcome = RunOutcome(outcomes.COMPLETED, f"{j} cycles completed", j or None)
    except TrialError as exc:        # a machine that gives no shot (ilc.machine): stopped, every cycle kept, resumable
        committer.wait()
        done = store.completed_cycles()
        outcome = RunOutcome(outcomes.INTERRUPTED, str(exc), done or None)
    except BaseException as exc:
        try:
            committer.wait()         # the cycle in flight is stored before the outcome is written
        except BaseException:        # noqa: BLE001 - it was not; the run's own exception goes on
            pass
        done = store.completed_cycles()
        outcome = RunOutcome(outcomes.INTERRUPTED, f"interrupted after cycle {done} ({type(exc).__name__}"
                             + (f": {exc}" if str(exc) else "") + ")", done or None)
        raising = exc
        raise
    finally:
        try:
            store.write_outcome(outcome.to_dict() if outcome else outcomes.running())
        except StoreWriteError:
            if raising is None:
                raise
            # e.g. the disk that refused the cycle refuses meta.json too: the run's own error says what is
            # safe; meta.json keeps "running", which reads as interrupted (resumable)
        finally:
            if model is not plant:
                model.close()
            plant.close()
    return RunResult(campaign=campaign, store=store, outcome=outcome,
                     model_fit=learner.fit.to_dict() if learner.fit is not None else None, notices=tuple(notices))


def _stored_notices(store) -> list:
    """The notices a run directory recorded before (a resumed run), as :class:`~ilc.learning.policy.Notice` s."""
    from ilc.learning.policy import NOTICE_FILE, Notice

    path = getattr(store, "path", None)
    if path is None or not (path / NOTICE_FILE).is_file():
        return []
    rec = store.read_json(NOTICE_FILE)
    return [Notice(int(n["cycle"]), str(n.get("kind", "")), str(n["warning"])) for n in rec.get("notices") or [rec]]


def _write_record(store, committer: "_Committer", name: str, record: dict) -> None:
    """A JSON record beside the cycles (integrator.json, model_fit.json), once the cycle in flight is stored; a
    refused write says what is safe."""
    committer.wait()
    try:
        store.write_json(name, record)
    except StoreWriteError as exc:
        raise StoreWriteError(exc.path, exc.error, store.what_is_safe()) from None


def _measures_accuracy(store) -> bool:
    """Whether the run measures its integrator's accuracy (:mod:`ilc.runs.accuracy`): a run on disk that
    keeps its trajectories; not a run in memory, nor a lean one (a sweep's variants: one extra trial each)."""
    return getattr(store, "path", None) is not None and not store.options.lean
