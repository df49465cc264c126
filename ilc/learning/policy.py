"""The learning policy between cycles: what the ILC does with a finished trial (paper, eq. 10).

:class:`Learner` holds everything the norm-optimal update needs besides the
trial: the learning model (an FMU), its linearisation along a trial, the cost
weights, and the history that outlier rejection and the divergence guard
judge by.  For each finished cycle ``j``, :meth:`Learner.observe`

1. measures the cycle in the paper's units (:mod:`ilc.learning.metrics`), with the
   weights of the current cost switch;
2. decides whether to learn from it: a cycle whose ``J`` exceeds
   ``ilc.reject`` × the median ``J`` of the last learned cycles is an
   outlier (a faulty shot), recorded but not learned from;
3. re-linearises the closed loop along it when due (after the first
   learned cycle, then every ``ilc.relinearise`` cycles); the cost's phase
   switch (eq. 8) follows that trial (:func:`cost_switch`; with ``eta: auto``
   only where that does not raise its J, :meth:`Learner._cost_switch_kept`);
4. asks for the learning step ``g_j`` (eq. 13) along the linearisation
   (:class:`~ilc.update.solve.LearningSolver`, which evaluates the cost in
   the paper's engineering scaling, where ``q_x``, ``q_p``, ``q_u`` are
   defined): unconstrained (Riccati or lifted), or, with
   ``ilc.constraints``, within the input, rate and pressure limits (a sparse
   QP, :mod:`ilc.update.constrained`);
5. chooses the step: the paper's fixed ``u_{j+1} = u_j + eta g_j``
   (eq. 10), projected onto the input limits so that learning does not wind
   up where the inverter saturates; or, with ``eta: auto``, by the step
   control (:mod:`ilc.learning.stepcontrol`): the last step judged against
   its prediction, the model corrected by what the machine did
   (:mod:`ilc.learning.predictor`), candidates proposed and one selected;
6. says whether the *learning* diverged: ``J > ilc.divergence`` × the best
   learned ``J`` since the machine last changed (a change is judged the same
   way with either method: the trial missed the prediction of its step by
   more than the step could explain), in ``ilc.divergence_cycles``
   consecutive learned cycles without falling over them; the message names
   the steps.

Every number it produces is checked before the runner stores or applies
it: a linearisation that is not finite or has no effect on the outputs
(a zero or singular model, e.g. ``ilc.linearisation.rel_step: 1e-300``) and
a feedforward with NaN or inf (e.g. ``q_x: 1e308`` overflows the cost) are
a :class:`~ilc.errors.LearningError` naming the learning step as the cause.

It returns a :class:`LearningStep`; the runner stores it.  The state is a
function of what a run directory holds (:meth:`Learner.resume`), so a
resumed run continues exactly as the uninterrupted one.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from ilc.campaign import Campaign
from ilc.update.constrained import Limits
from ilc.errors import CampaignError, LearningError, LinearisationError
from ilc.linear.lifted import TimeVaryingModel
from ilc.learning.fit import APART_FIT_WHY, ModelFit, apart_fit, default_fit, fit_model, nominal_values
from ilc.linear.linearise import lifted_reference, linearise
from ilc.plant.prerequisites import reference_with_constraints
from ilc.learning.metrics import CycleMetrics, cycle_metrics, errors_eng
from ilc.loop.reference import Reference
from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM
from ilc.learning.predictor import Bounds, Correction, ModelPredictor
from ilc.learning.stepcontrol import (Observation, StepContext, StepSettings, StepState, Judgement, judge,
                                      machine_change, propose, refine, repeats, select, step_share,
                                      unexplained)
from ilc.learning.correction import (GAIN_BOUNDS, POLISH_FROM, RISE, SWITCH_LEAD, gain_correction, noise_bias,
                                   noise_margin, noise_sigma, peak_rise, tolerance_excess, tolerance_weights)
from ilc.loop.trial import TrialResult, run_trial
from ilc.units import TO_ENG
from ilc.memory import lifted_memory_problem
from ilc.update.solve import LearningSolver
from ilc.update.norm_optimal import Weights

#: outlier rejection compares with the median of this many recent learned cycles
REJECT_WINDOW = 5
#: Pa: a measured peak this far (or half its predicted rise) above the peak its step was judged by departs from it:
#: the next step's peak is judged peak by peak too
PEAK_TRUST = 0.5e5
#: without a ceiling, eta auto's predicted peak may reach this factor times the reference's peak
PEAK_ROOM = 1.10
#: the model trials kept for the feedforwards asked for again (Learner._model_trial)
MODEL_TRIALS_KEPT = 32


def cost_switch(campaign: Campaign, ref: Reference, trial: TrialResult) -> int:
    """The sample at which the cost's weights switch phase (eq. 8), from the linearised ``trial``.

    ``switch.cost: auto``: where the reference ``w_x`` reaches the ram position
    at which ``trial`` switched to pressure control (the switch-over
    position).  The trial's own switch *time* would be wrong while the ram
    still lags the ramp: it would ask the ram to follow the ramp into a full
    cavity.  A time: ``round(t / T_a)``.
    """
    cost = campaign.switch.cost
    if cost != "auto":
        return int(round(cost / campaign.trajectories.T_a))
    if trial.k_switch is None:
        raise CampaignError(campaign.source, [
            f"switch.cost: expected the linearised trial to reach sp = {campaign.switch.sp / 1e5:g} bar "
            "(switch.cost is 'auto'), found that it never did; give switch.cost as a time, "
            "e.g. '1.45 s', or lower switch.sp"])
    x_sw = trial.x[trial.k_switch]
    k = int(np.searchsorted(ref.w_x, x_sw))
    return min(max(k, 1), ref.N - 1)


@dataclass(frozen=True)
class LearningStep:
    """What the learner did with one cycle."""

    metrics: CycleMetrics   #: the cycle's errors and costs (paper's units)
    learned: bool           #: False: an outlier, not learned from
    linearised: bool        #: the model was re-linearised along this cycle
    k_cost: int | None      #: the cost's phase-switch sample in force
    u_next: np.ndarray      #: (N,) 1/s, the feedforward of the next cycle
    diverged: str = ""      #: why learning diverged, "" if it did not
    eta: float = float("nan")   #: the step taken (eq. 10); NaN if not learned from; 0: eta auto kept u
    gain: tuple = (float("nan"), float("nan"))   #: eta auto: the model's gain correction on (x, p)
    control: dict = field(default_factory=dict)  #: the step control's summary columns (:data:`ilc.learning.stepcontrol.CONTROL_COLUMNS`)
    fit: ModelFit | None = None   #: the model fitted to this cycle (``model.fit``), on the cycle it was fitted
    #: what the learner found on this cycle worth telling the user (:class:`Notice`)
    notices: tuple = ()

    @property
    def notice(self) -> str:
        """The notices' messages, one per line ("" where there is none)."""
        return "\n".join(n.message for n in self.notices)


@dataclass(frozen=True)
class Notice:
    """Something the learner found that the user should read: the machine changed, learning is flat, ..."""

    cycle: int
    kind: str       #: changed, flat, graze, switch, ceiling
    message: str

    def to_dict(self) -> dict:
        return {"cycle": self.cycle, "kind": self.kind, "warning": self.message}


#: the run directory's record of a :attr:`LearningStep.notice` (``ilc run`` prints it as a warning)
NOTICE_FILE = "learning_notice.json"


def notice_record(store, new) -> dict:
    """``learning_notice.json`` with the :class:`Notice` s ``new`` added: ``cycle`` and ``warning`` of the first
    one, and ``notices``, every one in order (``[{cycle, kind, warning}]``; a resumed run keeps the ones before)."""
    path = getattr(store, "path", None)
    old = store.read_json(NOTICE_FILE) if path is not None and (path / NOTICE_FILE).is_file() else None
    notices = (old.get("notices") or [{"cycle": old["cycle"], "warning": old["warning"]}]) if old else []
    for n in new:
        d = n.to_dict()
        notices = [o for o in notices if (o["cycle"], o["warning"]) != (d["cycle"], d["warning"])] + [d]
    return {**notices[0], "notices": notices}






#: learning is flat (Learner._flat_notice): J down by less than this fraction over FLAT_CYCLES cycles, each with a
#: step, outside the tolerance (bench/bench_learning.py counts such points); at 1 % in 5 cycles J would take some
#: 350 cycles to halve (drive x1.5, melt -15 %: 0.48 % over cycles 15-20, e_x 0.27 mm)
FLAT_DECREASE, FLAT_CYCLES = 1e-2, 5
#: a trial whose pressure shows less sensor noise than this (bar, noise_sigma) is noise-free for _flat_notice
NOISE_FREE_BAR = 0.02
#: a measured pressure that came this close below sp before the switch-over and fell back grazes sp (switch_graze)
GRAZE_BAR = 0.5
#: ... if it fell back by at least this much (or four times the sensor noise), at least GRAZE_LEAD samples before;
#: warned of (Learner._graze_notice) where J then rose by more than RISE as the switch-over jumped by GRAZE_LEAD
#: samples or more, with the errors within GRAZE_NEAR x the tolerance (a graze passed on the way is not: switch 60
#: and 65 bar, melt +30 %, within the tolerance 1-3 cycles later with J falling)
GRAZE_DIP_BAR, GRAZE_LEAD, GRAZE_NEAR = 0.1, SWITCH_LEAD, 3.0


def switch_graze(trial: TrialResult, sp: float) -> tuple[int, float, float] | None:
    """``(k, p_k, dip)`` (Pa) when the measured pressure came to ``p_k`` within :data:`GRAZE_BAR` below ``sp`` at
    sample ``k``, fell back by ``dip`` and reached ``sp`` only later (``trial.k_switch``), else None.

    There the switch-over is not a smooth function of the feedforward: a
    change far below the tolerance lifts the local maximum over ``sp`` and
    the packing starts that much earlier (melt 25 % stiffer, drive x1.2, sp
    77 bar: a maximum of 76.92 bar at 1.364 s, the switch-over at 1.381 s
    or 1.363 s from one cycle to the next, J 3 or 11 with it).
    """
    k_s = trial.k_switch
    if k_s is None or k_s < GRAZE_LEAD + 2:
        return None
    p = np.asarray(trial.p[:k_s], dtype=float)
    k_r = len(p) - 1
    while k_r > 0 and p[k_r - 1] < p[k_r]:     # back along the last rise to sp: it starts at a local minimum
        k_r -= 1
    if k_r == 0:
        return None
    k = int(np.argmax(p[:k_r + 1]))
    dip = float(p[k] - np.min(p[k:]))
    noise = noise_sigma(p * TO_ENG["p"]) / TO_ENG["p"]
    if k_s - k < GRAZE_LEAD or sp - p[k] > GRAZE_BAR / TO_ENG["p"] \
            or dip < max(GRAZE_DIP_BAR / TO_ENG["p"], 4.0 * noise):
        return None
    return k, float(p[k]), dip


def switch_apart(trial: TrialResult, model_trial: TrialResult) -> tuple[int | None, int | None, int] | None:
    """``(k_machine, k_model, lead)`` when the model switches over further from the machine than the model's
    pressure overshoot lasts (``lead`` samples), or only one of the two switches over (its ``k`` the other's
    None), else None.

    The overshoot lasts from the model's switch-over to its pressure's first
    maximum after it (50-80 ms on the shipped unit).  Beyond that the model's
    change around its overshoot falls on samples where the machine has not
    switched over yet, and the machine's overshoot on samples where the
    model's pressure is settled: the sample-wise prediction cannot see the
    machine's peak (a cavity 10 % larger: 125 ms later, 102 bar where 96.6
    was predicted).
    """
    if trial.k_switch is None and model_trial.k_switch is None:
        return None
    if trial.k_switch is None or model_trial.k_switch is None:
        return trial.k_switch, model_trial.k_switch, 0
    k = model_trial.k_switch
    falls = np.flatnonzero(np.diff(model_trial.p[k:]) < 0)
    lead = int(falls[0]) if falls.size else len(model_trial.p) - k
    return (trial.k_switch, k, lead) if abs(trial.k_switch - k) > lead else None


class Learner:
    """The learning state between cycles (see the module docstring).

    ``model`` is the learning model's plant (the machine's own plant when the
    campaign gives no ``model:``), ``controller`` the switched feedback
    controller G_r that the linearisation closes the loop with.
    """

    def __init__(self, campaign: Campaign, ref: Reference, model, controller):
        self.c, self.ref, self.model, self.controller = campaign, ref, model, controller
        #: the model's parameters every model trial and linearisation uses (SI): the campaign's, fitted to the
        #: machine's first cycle with ``model.fit`` (:meth:`_fit`)
        self.model_parameters: dict[str, float] = dict(campaign.model.parameters)
        self.fit: ModelFit | None = None
        #: what is fitted to the machine's first cycle: model.fit, or by default (default_fit)
        self.fit_spec = default_fit(campaign)
        self.solver: LearningSolver | None = None     # the step along the last linearisation
        self._own = None    # eta auto, model != plant: the LearningSolver along the model's own trial
        self._own_due = None    # (trial, cycle, how) of a linearisation whose _own is not built yet
        #: the step control's settings and state (:mod:`ilc.learning.stepcontrol`)
        self.settings = StepSettings.from_campaign(campaign.ilc.line_search)
        self.state = StepState()
        self._base: TrialResult | None = None          # the trial the next step starts from
        self._base_model: TrialResult | None = None    # eta auto: the model's trial with its feedforward
        self._sent_model: TrialResult | None = None    # eta auto: the model's trial with the feedforward sent
        #: the errors predicted for the next cycle (mm, bar) and those predicted without the step: (e_x, e_p, e0_x, e0_p)
        self._expected: tuple | None = None
        self._trend: tuple[np.ndarray, np.ndarray] | None = None   # the machine's own change of the errors a cycle
        self._own_change: tuple[np.ndarray, np.ndarray] | None = None   # ... measured in the last judged cycle
        self._bias_trace = None     # (linearised cycle, b_x, b_p): the noise bias per unit variance
        self._last_miss = 0.0       # the miss of the prediction judged last (_judge)
        self._model_trials: OrderedDict = OrderedDict()     # (u, parameters) -> the model's trial, newest last
        self.gain: tuple[float, float] = (1.0, 1.0)   # eta auto: the model's gain correction (alpha_x, alpha_p)
        self.weights: Weights | None = None
        self.k_cost: int | None = None
        self.last_linearised: int | None = None
        self._J: list[float] = []
        self._learned: list[bool] = []
        #: the first cycle (index into _J) since the machine last changed: the divergence guard measures from it
        self._regime = 0
        cons = campaign.ilc.constraints
        if cons is not None and cons.p_max is not None and cons.p_max < float(np.max(ref.w_p)):
            raise CampaignError(campaign.source, [
                f"ilc.constraints.p_max: expected a ceiling at or above the pressure reference's peak, "
                f"{float(np.max(ref.w_p)) / 1e5:g} bar, found {cons.p_max / 1e5:g} bar"])
        self._lin_u: tuple | None = None    # (u_ff, x, p) of the trial last linearised along
        self._J_lin: float | None = None    # its J
        self._switch_checked = False        # the model's switch-over was compared with the machine's (cycle 1)
        self._graze_said = False            # the warning that the pressure grazes sp was given (_graze_notice)
        self._graze_last = None             # (cycle, k_switch, switch_graze) of the last cycle that grazed sp
        self._k_last = None                 # the last cycle's switch-over sample
        self._etas: list[float] = []        # the step sent after each cycle (NaN: the feedforward kept)
        self._flat_said = False             # the warning that learning is flat outside the tolerance was given
        self._excess: list[float] = []      # each cycle's largest error over the tolerance (_flat_notice)

    # -- state ---------------------------------------------------------------

    def resume(self, history, load_cycle, load_feedforward=None, kept=None, fit_record: dict | None = None) -> None:
        """Rebuild the state from a run's summary and its stored trials (``load_cycle(j)``).

        With ``eta: auto`` also the model's predicted change for the step sent
        after the last cycle (from ``load_feedforward(j + 1)``), which the
        next cycle's gain correction compares with what the machine does.
        ``kept``: the cycles whose trials are stored (None: all); where the
        first one is not (a lean store), ``model.fit`` takes the stored fit
        (``fit_record``, ``model_fit.json``) and the switch-over check is the
        one made when that cycle ran.
        """
        self._resume_history(history)
        lin = [int(c) for c, v in zip(history["cycle"], history["linearised"]) if v]
        if len(history):
            self._resume_fit(int(history["cycle"].iloc[0]), load_cycle, kept, fit_record)
        self._switch_checked = True
        if lin:
            # the cost's phase switch in force (eta auto may have kept the one before, _cost_switch_kept)
            k = history["k_cost"].iloc[-1] if "k_cost" in history and len(history) else None
            import pandas as pd     # here, not at the top: a run's cycles do not import pandas (test_cli)

            self._linearise(load_cycle(lin[-1]), lin[-1], k_cost=None if k is None or pd.isna(k) else int(k))
        if len(history) and load_feedforward is not None:
            self._resume_state(history, load_cycle, load_feedforward, kept)

    def _resume_history(self, history) -> None:
        """The per-cycle lists the guard, the outlier test and the notices judge by, from the summary; the cycle
        the divergence guard measures from: the last one where the machine changed or drifted (as :meth:`observe`
        set it: a ``changed`` verdict, or a trend in force from the cycle before)."""
        self._J = [float(a + b) for a, b in zip(history["J_ex"], history["J_ep"])]
        self._learned = [bool(v) for v in history["learned"]]
        self._etas = [float(v) for v in history["eta"]]
        tx, tp = self.tolerance()
        self._excess = [max(a / tx, b / tp) for a, b in zip(history["e_x_max"], history["e_p_max"])]
        if "verdict" not in history:
            return
        trend = [0.0] + [float(v) for v in history["trend_scale"]][:-1]
        moving = [i for i, (v, t, ok) in enumerate(zip(history["verdict"], trend, self._learned))
                  if ok and (v == "changed" or t > 0)]
        self._regime = max(moving, default=0)

    def _resume_fit(self, first: int, load_cycle, kept, fit_record: dict | None) -> None:
        """The fit and the switch-over check of the run's first cycle, made again from its trial where it is
        stored, else the fit the run recorded; neither has work when the model is the machine's."""
        needed = self.fit_spec is not None or self.c.model != self.c.plant
        trial1 = load_cycle(first) if needed and (kept is None or first in kept) else None
        if trial1 is not None:
            # fitted and checked again, as on the first cycle (a run branched from a fixed eta onto eta auto never
            # was): with the cavity, or an error; a fixed eta's warning was said then
            if self._fit_apart(trial1, first) is None and self.fit_spec is not None:
                self._fit(trial1, first)
            self._check_switch(trial1, first)
        elif fit_record is not None:     # the same values: JSON keeps a float's every bit
            self._use_fit(ModelFit.from_dict(fit_record))
        elif self.fit_spec is not None:
            raise LearningError(f"resuming: model.fit needs cycle {first}'s trial or the run's model_fit.json, "
                                "and the run kept neither")

    def _resume_state(self, history, load_cycle, load_feedforward, kept) -> None:
        """The step control's state exactly as the last row recorded it (:meth:`StepState.from_row`), and the
        prediction for the step sent after it, made again from the trials that row names."""
        last = history.iloc[-1]
        j = int(last["cycle"])
        try:
            st = StepState.from_row(last)
        except KeyError as exc:
            raise LearningError(f"resuming: the run was recorded by an earlier step control (its summary has no "
                                f"column {exc.args[0]}), and its state would have to be guessed: start a new run "
                                "from its campaign") from None
        except (TypeError, ValueError) as exc:
            raise LearningError(f"resuming: cycle {j}'s step-control columns hold a value that is not a number "
                                f"({exc}): the summary was edited or damaged") from None
        self.state, self.gain = st, (st.gain_x, st.gain_p)
        if not bool(last["learned"]) or not st.base_cycle or self.solver is None:
            return
        need = [st.base_cycle] + ([st.trend_cycle, st.trend_base] if st.trend_cycle else [])
        lost = sorted({c for c in need if kept is not None and c not in kept})
        if lost:
            raise LearningError(f"resuming: the step control starts from the trials of cycles "
                                f"{', '.join(map(str, lost))}, which the run did not keep (a lean run): it cannot "
                                "continue exactly; start a new run, or keep the trials (lean: false)")
        base, u_next = load_cycle(st.base_cycle), load_feedforward(j + 1)
        if self.c.ilc.eta != "auto":
            self._expect_fixed(j, base, u_next)
            return
        if st.trend_cycle:       # the machine's change in that cycle, predicted as then (without a trend)
            b0 = load_cycle(st.trend_base)
            self._trend = None
            p0 = self._predictor(b0, self._model_base(b0.u_ff), replace(st, gain_x=st.trend_gain_x,
                                                                         gain_p=st.trend_gain_p))
            c = load_cycle(st.trend_cycle)
            pr = p0.predict(c.u_ff, 0.0)
            w = self.weights
            self._own_change = machine_change(errors_eng(c), (pr.e_x, pr.e_p), (p0.e_x, p0.e_p), None, w.w_x, w.w_p)
            if st.trend_scale > 0:
                self._trend = (st.trend_scale * self._own_change[0], st.trend_scale * self._own_change[1])
        self._base, self._base_model = base, self._model_base(base.u_ff)
        predictor = self._predictor(base, self._base_model, st)
        pr = predictor.predict(u_next, st.eta)
        self._expected = (pr.e_x, pr.e_p, predictor.e_x, predictor.e_p)
        self._sent_model = pr.model_trial


    def weights_for(self, k_cost: int) -> Weights:
        il = self.c.ilc
        return Weights.phased(il.q_x, il.q_p, il.q_u, self.ref.N, k_cost,
                              il.transition / self.ref.T_a)

    # -- one cycle -----------------------------------------------------------

    def measure(self, trial: TrialResult) -> CycleMetrics | None:
        """The trial's errors and costs with the cost's weights in force (the trial's own before the first
        linearisation), without learning from it: the summary row of a cycle whose learning step failed; None
        where the trial gives the cost no phase switch (a pressure that never reaches sp)."""
        if self.weights is not None:
            return cycle_metrics(trial, self.weights)
        try:
            return cycle_metrics(trial, self.weights_for(cost_switch(self.c, self.ref, trial)))
        except CampaignError:
            return None

    def observe(self, j: int, trial: TrialResult) -> LearningStep:
        """Measure cycle ``j``, learn from it (or not) and return the next feedforward."""
        auto = self.c.ilc.eta == "auto"
        # outlier rejection judges the cycle before it may be linearised along
        m = cycle_metrics(trial, self.weights or self.weights_for(cost_switch(self.c, self.ref, trial)))
        learned = not self._outlier(m)
        jd = self._judge(trial, m) if learned else None
        relin = learned and self._due(j, trial, m, jd)
        if self._moving(jd):
            self._regime = len(self._J)     # the divergence guard measures from the machine as it is now
        first = learned and not self._switch_checked
        fitted = self._fit_first(j, trial, relin) if first else None
        notices = self._notices_before(j, trial, m, jd, first)
        if relin:
            m = self._relinearise(j, trial, jd)
        u_next, eta, control = self._next(j, trial, jd)
        self._J.append(m.J)
        self._learned.append(learned)
        self._etas.append(float(eta))
        notices.append(Notice(j, "flat", self._flat_notice(trial, j, m)))
        # a cycle the step control rejected is undone by the next step: no divergence by itself
        judged = learned and (not auto or jd.accepted)
        return LearningStep(metrics=m, learned=learned, linearised=relin, k_cost=self.k_cost,
                            u_next=u_next, diverged=self._divergence(j, m.J, judged), eta=eta,
                            gain=self.gain if auto else (float("nan"), float("nan")), control=control,
                            fit=fitted, notices=tuple(n for n in notices if n.message))

    def _fit_first(self, j: int, trial: TrialResult, relin: bool) -> ModelFit | None:
        """Cycle 1's fit: with the cavity where the model as given switches over apart from the machine, else
        model.fit's (or the default one); then the switch-overs are compared on the fitted model."""
        fitted = self._fit_apart(trial, j)
        if fitted is None and relin and self.fit is None and self.fit_spec is not None:
            fitted = self._fit(trial, j)
        return fitted

    def _relinearise(self, j: int, trial: TrialResult, jd: Judgement | None) -> CycleMetrics:
        """The model re-linearised along cycle ``j``; the cost's phase switch follows the trial unless that raises
        its J (eta auto, :meth:`_cost_switch_kept`), and follows a machine that changed or drifts in any case,
        The cycle's metrics on the weights now in force."""
        moving = self._moving(jd)
        self._linearise(trial, j, check_stiffness=self.solver is None,
                        J_ref=self._J[-1] if self._J and jd is not None and not moving else None)
        return cycle_metrics(trial, self.weights)

    def _moving(self, jd: Judgement | None) -> bool:
        """The machine changed in this cycle, or drifts (its change repeats, ``trend_scale`` > 0)."""
        return jd is not None and (jd.changed or self.state.trend_scale > 0)

    def _outlier(self, m: CycleMetrics) -> bool:
        """``ilc.reject``: the cycle's J is above that many times the median of the last learned cycles'."""
        il = self.c.ilc
        recent = [J for J, ok in zip(self._J, self._learned) if ok][-REJECT_WINDOW:]
        return il.reject is not None and bool(recent) and m.J > il.reject * float(np.median(recent))

    def _due(self, j: int, trial: TrialResult, m: CycleMetrics, jd: Judgement | None) -> bool:
        """Whether the model is re-linearised along this (learned) cycle: first, every ``ilc.relinearise``
        cycles, where the verdict asks (the machine changed, a step gained far less than predicted), and with
        eta auto while outside the tolerance and moving (J a ``relinearise_change`` away from the trial last
        linearised along: a floor outside the tolerance is not re-linearised every cycle for nothing); never
        along the same trial again, nor along a rejected one."""
        il = self.c.ilc
        if self.solver is None:
            return True
        due = il.relinearise > 0 and j - (self.last_linearised or 0) >= il.relinearise
        tx, tp = self.tolerance()
        outside = m.e_x_max > tx or m.e_p_max > tp
        moved = self._J_lin is None or abs(m.J - self._J_lin) > self.settings.relinearise_change * self._J_lin
        auto = il.eta == "auto"
        # (a fixed eta undoes no step: its periodic renewal stands whatever the verdict)
        due = (jd.accepted or not auto) and (due or jd.refresh or (auto and outside and moved))
        same = self._lin_u is not None and all(np.array_equal(a, b) for a, b in zip(
            self._lin_u, (trial.u_ff, trial.x, trial.p)))
        return due and not same

    def _notices_before(self, j: int, trial: TrialResult, m: CycleMetrics, jd: Judgement | None,
                        first: bool) -> list[Notice]:
        """The notices of cycle ``j`` found before its step: the first cycle's checks, a graze, a change."""
        out = [Notice(j, "graze", self._graze_notice(trial, j, m))]
        if first:
            out = [Notice(j, "switch", self._check_switch(trial, j)), Notice(j, "ceiling", self._ceiling_notice(j))] \
                + out
        if jd is not None and jd.changed and self.c.ilc.eta == "auto":
            # (a fixed eta's prediction is the linearisation's alone: it cannot tell a change of the machine from a
            # jump of the switch-over, so it keeps the guard from blaming the steps and says nothing)
            out.append(Notice(j, "changed", self._changed_notice(j, jd)))
        return out

    def _next(self, j: int, trial: TrialResult, jd: Judgement | None):
        """``(u_next, eta, control)``: the step after cycle ``j`` (``jd`` None: not learned from)."""
        if jd is None:
            self._expected = None      # the next cycle repeats this feedforward: nothing to compare
            return trial.u_ff.copy(), float("nan"), replace(self.state, verdict="", proposal="none").to_row()
        if self.c.ilc.eta == "auto":
            return self._update_auto(j, trial, jd)
        u_next, eta = self._update(j, trial)
        self.state = replace(self.state, verdict=jd.verdict, rejects=0, miss=self._last_miss,
                             changes=self.state.changes + 1 if jd.changed else 0)
        self._expect_fixed(j, trial, u_next)
        return u_next, eta, self.state.to_row()

    def _changed_notice(self, j: int, jd: Judgement) -> str:
        """The notice that the machine changed, on the first cycle of a run of changes and once a drift is seen."""
        st = self.state
        if st.changes == 1:
            what = "drifts: the change goes on cycle after cycle, and its last cycle's change is predicted for the next"
        elif st.changes == 0:
            what = ("changed: cycle {j}'s trial missed the prediction made for it by more than the step could "
                    "explain").format(j=j)
        else:
            return ""
        return (f"cycle {j}: the machine {what}; the model correction absorbs it (the trial is the new base, the "
                "model is re-linearised along it) and the trust radius is kept")

    def _fit(self, trial: TrialResult, j: int) -> ModelFit:
        """``model.fit``: the model's named parameters fitted to cycle ``j`` (:mod:`ilc.learning.fit`), once, before
        the first linearisation; every later model trial uses them."""
        spec = self.fit_spec
        nominal = nominal_values(self.c.model, spec.parameters)
        return self._use_fit(fit_model(self.model, self.controller, self.ref, trial, self.model_parameters, nominal,
                                       spec.range, cycle=j, default=spec.default))

    def _use_fit(self, fit: ModelFit) -> ModelFit:
        """The fit in force: its values for every later model trial, if it was used."""
        self.fit = fit
        if fit.used:
            self.model_parameters.update(fit.fitted)
        return fit

    def _model_trial(self, u_ff: np.ndarray) -> TrialResult:
        """The model's closed-loop trial with ``u_ff`` (its parameters in force); the model is deterministic, so
        the last :data:`MODEL_TRIALS_KEPT` trials are kept and a feedforward asked for again is not run again (a
        kept feedforward proposes the same candidates cycle after cycle)."""
        key = (u_ff.tobytes(), tuple(sorted(self.model_parameters.items())))
        hit = self._model_trials.pop(key, None)
        if hit is None:
            r = self.ref
            hit = run_trial(self.model, self.controller, r.t, r.w_x, r.w_p, u_ff, parameters=self.model_parameters)
        self._model_trials[key] = hit
        while len(self._model_trials) > MODEL_TRIALS_KEPT:
            self._model_trials.popitem(last=False)
        return hit

    def _fit_apart(self, trial: TrialResult, j: int) -> ModelFit | None:
        """eta auto without ``model.fit``, on the first cycle: where the model as given switches over apart from the
        machine (:func:`switch_apart`), the model fitted to it with the cavity (:func:`~ilc.learning.fit.apart_fit`,
        from the campaign's values; the default fit under a ceiling is then not made: these parameters include
        its own), else None.  Whether the fitted model is still apart is :meth:`_check_switch`'s to say."""
        spec = apart_fit(self.c)      # (None but for eta auto; called before any fit: the model is as given)
        if spec is None:
            return None
        mt = self._model_trial(trial.u_ff)
        if not mt.ok or switch_apart(trial, mt) is None:
            return None
        self.fit_spec = spec
        return self._fit(trial, j)

    def _check_switch(self, trial: TrialResult, j: int) -> str:
        """On the first cycle (after ``model.fit``): whether the model's trial with its feedforward switches over
        apart from the machine (:func:`switch_apart`).  With eta auto a :class:`LearningError` (no step could be
        checked); with a fixed eta the warning, "" if not apart."""
        self._switch_checked = True
        if self.c.model == self.c.plant:
            return ""
        r = self.ref
        mt = self._model_trial(trial.u_ff)
        apart = switch_apart(trial, mt) if mt.ok else None
        if apart is None:
            return ""
        k_mach, k_model, lead = apart
        ms, sp = 1e3 * r.T_a, f"{self.c.switch.sp * TO_ENG['p']:g} bar"
        if k_mach is None or k_model is None:
            one, other, k = ("the learning model", "the machine", k_model) if k_mach is None else \
                ("the machine", "the learning model", k_mach)
            what = (f"{one} switches over at {k * r.T_a:.3f} s, {other} does not (its pressure never reaches sp = "
                    f"{sp}): its predictions cannot see the machine's packing")
        else:
            what = (f"the learning model switches over at {k_model * r.T_a:.3f} s, the machine at {k_mach * r.T_a:.3f}"
                    f" s ({abs(k_mach - k_model) * ms:.0f} ms {'later' if k_mach > k_model else 'earlier'}), further "
                    f"apart than the model's pressure overshoot lasts ({lead * ms:.0f} ms): its predictions cannot "
                    f"see the machine's pressure peak")
        why = "(a cavity that is not the model's fills at another time). Give the model the machine's parameters " \
              "(model.parameters) or fit them to cycle 1 (model.fit, e.g. mould.V_cav)"
        if self.fit is not None and self.fit.default == APART_FIT_WHY:
            what = f"{what}, even after the fit with the cavity ({self.fit.text()})"
            why = "(the machine differs from the model in a part the fit does not name, or by more than its range). " \
                  "Give the model the machine's parameters (model.parameters) or name the parts in model.fit"
        if self.c.ilc.eta != "auto":
            return f"cycle {j}: {what}; the learning steps (and a ceiling's constraint) are computed on it {why}"
        raise LearningError(f"eta auto after cycle {j}: {what}, so no step can be checked against the pressure bound "
                            f"{why}, or set ilc.eta to a number (its steps are not checked on the model)")

    def _ceiling_notice(self, j: int) -> str:
        """eta auto under ``ilc.constraints.p_max`` with a model that is neither the machine's nor fitted to it: the
        warning that the ceiling is held on the model's predictions, "" otherwise.

        On such a model the peak of a large step is predicted to within a few bar only: on the benchmark 2 of 36
        mismatched operating points with a ceiling broke it by more than 0.5 bar (by up to 1.6 bar, before the
        back-off learned it); fitted to cycle 1 (``model.fit``) none did.  Every other prediction of the peak tried
        moved the breaks to other points or doubled the cycles to the tolerance (docs/learning.md).
        """
        cons = self.c.ilc.constraints
        if self.c.ilc.eta != "auto" or cons is None or cons.p_max is None or self._model_is_plant() \
                or (self.fit is not None and self.fit.used):
            return ""
        unfit = ("the model is not the machine's and was not fitted to it" if self.fit is None else
                 f"the model is not the machine's and its fit ({', '.join(self.fit.nominal)}) did not match cycle "
                 f"{self.fit.cycle}")
        return (f"cycle {j}: ilc.constraints.p_max = {cons.p_max * TO_ENG['p']:g} bar is held on the learning "
                f"model's predictions, corrected by what the machine shows; {unfit}, and a large step's peak can then "
                "exceed its prediction by a few bar before the back-off learns it. Where p_max is a safety limit, fit "
                "the parameters the machine may differ in to cycle 1 (model.fit, e.g. drive.T_1, mould.K_melt, "
                "pump.G_p, mould.V_cav)")


    def _graze_notice(self, trial: TrialResult, j: int, m: CycleMetrics) -> str:
        """The warning, once a run, that J rose by more than :data:`RISE` as the switch-over jumped, in a cycle or
        after one whose pressure grazed sp before it switched over (:func:`switch_graze`), within
        :data:`GRAZE_NEAR` x the tolerance; "" otherwise."""
        near = m.e_x_max <= GRAZE_NEAR * E_X_TOL_MM and m.e_p_max <= GRAZE_NEAR * E_P_TOL_BAR
        seen = None if self._graze_said or not near else switch_graze(trial, self.c.switch.sp)
        last, self._graze_last = self._graze_last, ((j, trial.k_switch, seen) if seen is not None else None)
        before, k_before = (self._J[-1], self._k_last) if self._J else (None, None)
        self._k_last = trial.k_switch
        g = seen if seen is not None else (last[2] if last is not None and last[0] == j - 1 else None)
        if g is None or not self._jumped(before, k_before, m.J, trial.k_switch):
            return ""
        self._graze_said = True
        k, p_k, dip = g
        at = j if seen is not None else j - 1
        k_s = trial.k_switch if seen is not None else last[1]
        T, bar, sp = self.ref.T_a, TO_ENG["p"], self.c.switch.sp * TO_ENG["p"]
        return (f"cycle {j}: J rose by {100.0 * (m.J / before - 1.0):.0f} % as the switch-over moved from "
                f"{k_before * T:.3f} s to {trial.k_switch * T:.3f} s: in cycle {at} the pressure came to "
                f"{p_k * bar:.2f} bar at {k * T:.3f} s, {sp - p_k * bar:.2f} bar below sp = {sp:g} bar, fell back by "
                f"{dip * bar:.2f} bar and switched over only at {k_s * T:.3f} s: where the pressure grazes sp, a "
                "change of the feedforward far below the tolerance moves the switch-over by tens of ms and J with it, "
                "however small the step. Move switch.sp clear of the graze (by a bar or more) or change the injection "
                "ramp")

    @staticmethod
    def _jumped(J_before: float | None, k_before: int | None, J: float, k: int | None) -> bool:
        """J rose by more than :data:`RISE` as the switch-over moved by :data:`GRAZE_LEAD` samples or more."""
        if J_before is None or k_before is None or k is None:
            return False
        return J > (1.0 + RISE) * J_before and abs(k - k_before) >= GRAZE_LEAD

    def _flat_notice(self, trial: TrialResult, j: int, m) -> str:
        """The warning, once a run, that learning is flat outside the tolerance: a step sent after each of the last
        :data:`FLAT_CYCLES` cycles and J down by less than :data:`FLAT_DECREASE` over them, on a trial without
        sensor noise; where the largest error lies and how much the cost weighs it.  "" otherwise.

        The cost's floor need not lie within the tolerance: on the benchmark, fitted, under a 97 bar ceiling with
        the melt 10 % softer and leakage x2, J stayed at 0.609 (+-4e-6) from cycle 7 with e_x at 0.161 mm, on the
        three samples before the cost's phase switch that J weighs by about half (docs/learning.md)."""
        n = FLAT_CYCLES
        tx, tp = self.tolerance()
        self._excess.append(max(m.e_x_max / tx, m.e_p_max / tp))
        if self._flat_said or not self._flat() or noise_sigma(errors_eng(trial)[1]) > NOISE_FREE_BAR:
            return ""      # (a noisy J at its floor: the noise alone is outside the tolerance somewhere)
        self._flat_said = True
        where = self._worst_sample(trial, m)
        cons = self.c.ilc.constraints
        ceiling = " under ilc.constraints.p_max" if cons is not None and cons.p_max is not None else ""
        drop = 100.0 * (1.0 - self._J[-1] / self._J[-n - 1])
        head = (f"cycle {j}: learning is flat outside the tolerance: a step after each of the last {n} cycles, and J "
                f"{self._J[-1]:.4g} ({-drop:+.2g} % over them), with {where}")
        limited = self._at_input_limit(trial)
        if limited:
            return (f"{head}: {limited}: the drive can give no more there, which may be what keeps the error above "
                    "the tolerance (every step is clipped to the limits). Give the drive more room (controller.u_min, "
                    "controller.u_max, if the inverter allows) or ask less of it there (a slower ramp before the "
                    "switch-over)")
        room = " or give the ceiling more room (ilc.constraints.p_max)" if ceiling else ""
        return (f"{head}: the cost's floor{ceiling} is not "
                f"within the tolerance. Narrow ilc.transition (the cost blends its phase weights over "
                f"{self.c.ilc.transition * 1e3:g} ms around the switch-over), weigh that error more (ilc.q_x, "
                f"ilc.q_p){room}")

    def _flat(self) -> bool:
        """Outside the tolerance, a step after each of the last :data:`FLAT_CYCLES` cycles, and neither J nor the
        largest error down by :data:`FLAT_DECREASE` over them (a largest error still falling is slow, not flat)."""
        n = FLAT_CYCLES
        if len(self._J) <= n or len(self._excess) <= n or self._excess[-1] <= 1.0:
            return False
        sent = all(np.isfinite(e) and e > 0 for e in self._etas[-n - 1:-1])
        keep = 1.0 - FLAT_DECREASE
        return sent and self._J[-1] > keep * self._J[-n - 1] and self._excess[-1] >= keep * self._excess[-n - 1]

    def _worst_sample(self, trial: TrialResult, m: CycleMetrics) -> str:
        """Where the largest error over the tolerance lies, and how much the cost weighs it there."""
        tx, tp = self.tolerance()
        e_x, e_p = errors_eng(trial)
        w, T = self.weights, self.ref.T_a
        if m.e_x_max > tx:
            k = int(np.argmax(np.where(w.r >= 0.5, np.abs(e_x), -1.0)))
            return (f"e_x_max = {m.e_x_max:.3g} mm (tolerance {tx:g} mm) at {(k + 1) * T:.3f} s, "
                    f"where the cost weighs it by {w.w_x[k] / max(float(np.max(w.w_x)), 1e-300):.2g} of q_x")
        k = int(np.argmax(np.where(w.s > 0.5, np.abs(e_p), -1.0)))
        return (f"e_p_max = {m.e_p_max:.3g} bar (tolerance {tp:g} bar) at {(k + 1) * T:.3f} "
                f"s, where the cost weighs it by {w.w_p[k] / max(float(np.max(w.w_p)), 1e-300):.2g} of q_p")

    def _at_input_limit(self, trial: TrialResult) -> str:
        """Where ``trial``'s feedforward sits at the controller's input limits (the line search clips every step
        to them): which limit, on how many samples, from when to when; "" where it never does.  Cavity +10 %:
        u_max on the 11 samples before the switch-over, and the tolerance out of reach for eta auto and 0.15."""
        clip, T = self._u_clip(), self.ref.T_a
        if clip is None:
            return ""
        lo, hi = clip
        tol = 1e-9 * max(abs(hi), abs(lo), 1.0)
        parts = []
        for name, value, at in (("u_max", hi, trial.u_ff >= hi - tol), ("u_min", lo, trial.u_ff <= lo + tol)):
            k = np.flatnonzero(at)
            if k.size:
                parts.append(f"controller.{name} = {value * TO_ENG['u']:.4g} 1/min on {k.size} samples from "
                             f"{k[0] * T:.3f} s to {k[-1] * T:.3f} s")
        return ("the feedforward is at " + " and ".join(parts)) if parts else ""

    def _model_is_plant(self) -> bool:
        """The model is the machine's own (the same FMU and parameters), or was fitted to it (``model.fit``) to within
        a tenth of the tolerance (RMS 0.01 mm and 0.1 bar; measured noise alone stays above that): the ceiling is
        then held on predictions as good as the machine's (:meth:`_ceiling_notice` has nothing to warn of)."""
        if self.c.model == self.c.plant:
            return True
        f = self.fit
        return (f is not None and f.used and f.rms_after[0] <= 0.1 * E_X_TOL_MM
                and f.rms_after[1] <= 0.1 * E_P_TOL_BAR)

    def _divergence(self, j: int, J: float, learned: bool) -> str:
        """Divergence of the learning: the last ``divergence_cycles`` learned cycles above ``ilc.divergence`` x the
        best J since the machine last changed, and not falling over them; the message names the steps."""
        il = self.c.ilc
        k, best = il.divergence_cycles, self._best_since_change(J)
        last = [v for v, ok in zip(self._J, self._learned) if ok][-k:]
        above = len(last) == k and all(v > il.divergence * best for v in last) and last[-1] >= last[0]
        if not (learned and j > 1 and above):
            return ""
        over = "" if k == 1 else f" in each of the last {k} learned cycles, without falling,"
        steps = ", ".join(f"cycle {c}: eta {e:.3g}" for c, e in zip(range(j - k, j), self._etas[-k - 1:-1])
                          if np.isfinite(e)) or "the last step"
        since = f" since cycle {self._regime + 1}, when the machine last changed" if self._regime else ""
        return (f"learning diverged at cycle {j}: J = {J:.4g} is more than ilc.divergence = "
                f"{il.divergence:g} times the best J = {best:.4g}{since}{over}, after the steps sent after "
                f"{steps}, each predicted to lower J: the model answers them otherwise than the machine (lower "
                "ilc.eta, raise ilc.q_u, re-linearise more often, or fit the model: model.fit)")

    def _best_since_change(self, J: float) -> float:
        """The best learned J since the machine last changed (``J`` where there is none)."""
        r = self._regime
        return min((v for v, ok in zip(self._J[r:], self._learned[r:]) if ok), default=J)

    def _linearise(self, trial: TrialResult, j: int, check_stiffness: bool = False, J_ref: float | None = None,
                   k_cost: int | None = None) -> None:
        """Linearise along ``trial`` (after cycle ``j``); the cost's phase switch follows it (:func:`cost_switch`).

        With eta auto and ``J_ref`` (the J recorded last), the switch moves only if that does not raise
        ``trial``'s J (:meth:`_cost_switch_kept`).  ``k_cost``: the switch in force (a resumed run).
        """
        il = self.c.ilc
        k_new = cost_switch(self.c, self.ref, trial) if k_cost is None else k_cost
        if J_ref is not None and self._cost_switch_kept(trial, k_new, J_ref):
            k_new = self.k_cost
        self.k_cost = k_new
        self.weights = self.weights_for(self.k_cost)
        how = dict(rel_step=il.linearisation.rel_step, parameters=self.model_parameters,
                   check_stiffness=check_stiffness)
        if il.linearisation.method == "reference":  # the column reference gives lifted matrices directly
            problem = reference_with_constraints(il.linearisation.method, il.constraints is not None)
            if problem is not None:    # ilc validate says so too (ilc.plant.prerequisites)
                raise CampaignError(self.c.source, [problem.message()])
            # M_x, M_p, their scaled copies and H (see ilc.update.norm_optimal.lifted_bytes)
            problem = lifted_memory_problem(self.ref.N, matrices=5)
            if problem:
                raise LearningError(f"ilc.linearisation.method: reference: {problem}")
            M = lifted_reference(self.model, self.controller, trial, switch=il.linearisation.switch, **how)
            self._check_model(j, (("M_x", M.M_x[np.diag_indices(self.ref.N)]),
                                  ("M_p", M.M_p[np.diag_indices(self.ref.N)])), (M.M_x, M.M_p))
            self.solver = LearningSolver.from_lifted(M.M_x, M.M_p, self.weights)
        else:
            self.solver = self._solver_along(trial, j, **how)
            # along the model's own trial: built when a search first needs it (not near the floor)
            self._own, self._own_due = None, (trial, j, how)
        self.last_linearised = j
        self._lin_u = (trial.u_ff.copy(), trial.x.copy(), trial.p.copy())
        self._J_lin = cycle_metrics(trial, self.weights).J

    def _cost_switch_kept(self, trial: TrialResult, k_new: int, J_ref: float) -> bool:
        """eta auto: the cost's phase switch stays where it is rather than move to ``k_new`` along ``trial``.

        Moved, the switch redefines J: at the floor, one sample at the transition's edge is 20-70 % of
        it (ramp 30 mm/s, cycle 8: the same trial at J 0.133 with the switch at sample 2508, 0.170 at
        2507), which no step control can tell from a rise.  So it moves only where ``trial``'s J on the
        new definition is at most the larger of its J on the old one and ``J_ref`` (the J recorded last:
        far from the floor learning gains more than that in a cycle, and the switch follows the trial).
        """
        if self.c.ilc.eta != "auto" or self.k_cost is None or k_new == self.k_cost or self.weights is None:
            return False
        J_old = cycle_metrics(trial, self.weights).J
        J_new = cycle_metrics(trial, self.weights_for(k_new)).J
        return J_new > max(J_old, J_ref)

    def _own_solver(self) -> LearningSolver | None:
        """The :class:`LearningSolver` along the model's own trial for the last linearisation (built on first
        use), or None."""
        if self._own_due is not None:
            trial, j, how = self._own_due
            self._own_due = None
            own = self._own_trial(trial)
            self._own = self._solver_along(own, j, **how) if own is not None else None
        return self._own

    def _own_trial(self, trial: TrialResult) -> TrialResult | None:
        """With ``eta: auto``, the model's own closed-loop trial with the trial's feedforward (else None).

        The line search predicts changes around the model's closed loop with
        ``u_ff`` (its own switch).  A step computed along the machine's
        trajectory (the machine's switch, the model's states) fits another
        trajectory when the two switch far apart; one computed along the
        model's own fits the prediction but not the machine.  Either can be
        the one that helps, so eta auto searches along both.
        """
        if self.c.ilc.eta != "auto" or self.c.model == self.c.plant:
            return None
        own = self._model_trial(trial.u_ff)
        return own if own.ok and own.k_switch is not None else None

    def _solver_along(self, trial: TrialResult, j: int, **how) -> LearningSolver:
        """The learning step along the linearisation along ``trial`` (after cycle ``j``)."""
        il = self.c.ilc
        try:
            lin: TimeVaryingModel = linearise(self.model, self.controller, trial, method=il.linearisation.method,
                                              central=il.linearisation.central, switch=il.linearisation.switch,
                                              **how)
        except LinearisationError as exc:   # the method cannot be applied here: its real cause
            raise LearningError(f"learning step after cycle {j}: {exc}") from exc
        except ValueError as exc:   # TimeVaryingModel refuses NaN/inf matrices
            raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} holds "
                                f"NaN or inf ({exc}), expected a finite model; ilc.linearisation.rel_step "
                                f"= {il.linearisation.rel_step:g} is outside what the FMU's differences "
                                "resolve; use the default 1e-6") from exc
        # the diagonal of each lifted matrix: C(k+1) B(k), the direct effect of u(k)
        first = np.einsum("kqn,kn->kq", lin.C[1:], lin.B)
        self._check_model(j, tuple((f"M_{o}", first[:, lin.output(o)]) for o in ("x", "p")),
                          (lin.A, lin.B, lin.C))
        return LearningSolver(lin, self.weights, il.solver)

    def _check_model(self, j: int, diagonals, arrays) -> None:
        """A linearisation must be finite and move the outputs, or learning silently does nothing."""
        step = self.c.ilc.linearisation.rel_step
        fix = (f"ilc.linearisation.rel_step = {step:g} is outside what the FMU's differences resolve; "
               "use the default 1e-6")
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} holds NaN or "
                                f"inf, expected a finite model; {fix}")
        if not any(np.any(d != 0) for _, d in diagonals):
            raise LearningError(f"learning step after cycle {j}: the linearisation along cycle {j} is zero "
                                f"(u has no effect on x or p: {', '.join(n for n, _ in diagonals)} vanish), "
                                f"expected a model the update can invert; {fix}")

    def _finite(self, u_next: np.ndarray) -> np.ndarray:
        """``u_next`` if every value is finite, else a :class:`LearningError` naming the learning step."""
        bad = ~np.isfinite(u_next)
        if bad.any():
            il = self.c.ilc
            k = int(np.argmax(bad))
            raise LearningError(
                f"learning step: the feedforward computed for the next cycle has {int(bad.sum())} of "
                f"{bad.size} values NaN or inf (first at sample {k}, t = {k * self.ref.T_a:g} s), expected "
                f"finite values; the update overflowed (q_x = {il.q_x:g}, q_p = {il.q_p:g}, q_u = {il.q_u:g}): "
                "use weights of moderate size (the errors are in mm and bar, the feedforward in 1/min)")
        return u_next

    # -- the step ------------------------------------------------------------

    def limits(self) -> Limits | None:
        """``ilc.constraints`` in SI (1/s, 1/s per sample, Pa), or None.

        With eta auto the ceiling is lowered by the back-off learned from the
        plant (its measured peak above the predicted one), so that it holds on
        the plant, not only on the model.
        """
        cons, ctl = self.c.ilc.constraints, self.c.controller
        if cons is None:
            return None
        return Limits(u_min=ctl.u_min if cons.u_limits else None,
                      u_max=ctl.u_max if cons.u_limits else None,
                      du_max=cons.du_max * self.ref.T_a if cons.du_max is not None else None,
                      p_max=(cons.p_max - self.state.p_backoff_bar / TO_ENG["p"]) if cons.p_max is not None else None)

    def _u_clip(self) -> tuple[float, float] | None:
        """The controller's input limits (1/s) every next feedforward is clipped to, unless
        ``ilc.constraints.u_limits`` is false."""
        cons, ctl = self.c.ilc.constraints, self.c.controller
        return (ctl.u_min, ctl.u_max) if (cons is None or cons.u_limits) else None

    def _update(self, j: int, trial: TrialResult) -> tuple[np.ndarray, float]:
        """``u_{j+1}`` (SI) from the errors of ``trial`` (eqs. 10, 13) and the step eta taken."""
        il = self.c.ilc
        e_x, e_p = errors_eng(trial)
        u_lim = self._u_clip()
        if il.eta != "auto":
            g = self.solver.step(e_x, e_p, trial.u_ff, trial.p[1:], self.limits())
            u_next = self._finite(trial.u_ff + il.eta * g)
            return (np.clip(u_next, *u_lim) if u_lim else u_next), il.eta
        raise AssertionError("eta auto steps through _update_auto")

    # -- eta auto: the step control (ilc.learning.correction) ------------------

    # -- eta auto: the step control (ilc.learning.stepcontrol) ----------------

    def _sigmas(self, e_x, e_p) -> tuple[float, float]:
        w = self.weights
        return noise_sigma(e_x[w.r >= 0.5]), noise_sigma(e_p[w.s > 0.5])

    def _norm(self, e_x: np.ndarray, e_p: np.ndarray) -> float:
        """The cost's weighted square norm of a pair of error signals (mm, bar)."""
        w = self.weights
        return float(w.w_x @ e_x ** 2 + w.w_p @ e_p ** 2)

    def _margin(self, base: TrialResult) -> float:
        """What sensor noise alone moves J, and the miss of a prediction, by: three standard deviations of the
        difference of two cycles' J (:func:`noise_margin`), or three times the miss two noise draws make."""
        e_x, e_p = errors_eng(base)
        sx, sp = self._sigmas(e_x, e_p)
        w = self.weights
        two_draws = 2.0 * (sx ** 2 * float(np.sum(w.w_x)) + sp ** 2 * float(np.sum(w.w_p)))
        return max(noise_margin(e_x, e_p, w, sx, sp), 3.0 * two_draws)

    def _judge(self, trial: TrialResult, m: CycleMetrics) -> Judgement:
        """The verdict on the step that produced ``trial`` (:func:`ilc.learning.stepcontrol.judge`): its measured
        errors against the prediction made for them, with eta auto or a fixed eta."""
        self._last_miss = 0.0
        if self._expected is None or self._base is None or self.weights is None:
            return judge(None, self.state, self.settings)
        e_x, e_p = errors_eng(trial)
        e_hat_x, e_hat_p, e0_x, e0_p = self._expected
        J_base = self._norm(e0_x, e0_p)     # what the machine would have shown without the step
        miss, change = (e_x - e_hat_x, e_p - e_hat_p), (e_hat_x - e0_x, e_hat_p - e0_p)
        w = self.weights
        self._last_miss = self._norm(*miss)
        obs = Observation(J_base=J_base, J_pred=self._norm(e_hat_x, e_hat_p), J_new=m.J, change=self._norm(*change),
                          miss=self._last_miss,
                          margin=max(self.settings.min_decrease * J_base, self._margin(self._base)),
                          unexplained=unexplained(miss, change, w.w_x, w.w_p),
                          step_share=step_share(trial.u_ff, self._base.u_ff))
        return judge(obs, self.state, self.settings)

    def tolerance(self) -> tuple[float, float]:
        """``(x mm, p bar)`` eta auto aims at: the campaign's ``expect.within``, else the paper's 0.1 mm, 1 bar."""
        w = self.c.expect.within if self.c.expect is not None else None
        return (w.x * TO_ENG["x"], w.p * TO_ENG["p"]) if w is not None else (E_X_TOL_MM, E_P_TOL_BAR)

    def _peak_bound(self, base: TrialResult) -> float:
        """Pa: the predicted peak the next cycle may reach: the ceiling lowered by what the plant showed above its
        predictions; without one, 110 % of the reference's peak; never below the base's own peak."""
        cons = self.c.ilc.constraints
        if cons is not None and cons.p_max is not None:
            bound = cons.p_max - self.state.p_backoff_bar / TO_ENG["p"]
        else:
            bound = PEAK_ROOM * float(np.max(self.ref.w_p))
        return max(bound, float(np.max(base.p[1:])))

    def _correct(self, j: int, trial: TrialResult, jd: Judgement) -> StepState:
        """The state after judging cycle ``j``: the model correction refreshed from what the machine did."""
        st, exp = self.state, self._expected
        cons, sp = self.c.ilc.constraints, TO_ENG["p"]
        gain, trend = (st.gain_x, st.gain_p), {}
        changes = st.changes + 1 if jd.changed else 0
        if exp is not None and jd.accepted and self._base is not None:
            e_x, e_p = errors_eng(trial)
            e_hat_x, e_hat_p, e0_x, e0_p = exp
            # the machine's own change in this cycle, and the part of it that repeated the last cycle's (a drift)
            w = self.weights
            own = machine_change((e_x, e_p), (e_hat_x, e_hat_p), (e0_x, e0_p), self._trend, w.w_x, w.w_p)
            trend = dict(trend_cycle=j, trend_base=st.base_cycle, trend_gain_x=st.gain_x, trend_gain_p=st.gain_p,
                         trend_scale=repeats(own, self._own_change, w.w_x, w.w_p, self._margin(trial)))
            self._own_change = own
            # what the model predicted for the step against what the machine did (first order), where the machine
            # itself stood still: a change of its own is not the model's gain, and one cycle cannot tell them apart
            if not jd.changed and not trend["trend_scale"] > 0:
                sig_x, sig_p = self._sigmas(e_x, e_p)
                # the model's change was (e0 - e_hat) / gain; the machine's, e0 - e
                gain = tuple(gain_correction((b - eh) / g, b - e, w, sig, g) for b, eh, e, w, sig, g in (
                    (e0_x, e_hat_x, e_x, self.weights.w_x, sig_x, st.gain_x),
                    (e0_p, e_hat_p, e_p, self.weights.w_p, sig_p, st.gain_p)))
        peak = float(np.max(trial.p[1:]))
        kappa, backoff, own = st.peak_rise, st.p_backoff_bar, st.peak_own
        if np.isfinite(st.p_pred_bar) and self._base is not None and jd.verdict != "first":
            P0 = float(np.max(self._base.p[1:]))
            kappa = peak_rise(P0, st.p_pred_bar / sp, peak, st.peak_rise)
            own = 1.0 if peak > st.p_pred_bar / sp + max(PEAK_TRUST, 0.5 * (st.p_pred_bar / sp - P0)) else 0.0
            if cons is not None and cons.p_max is not None:
                backoff = max(0.7 * st.p_backoff_bar, st.p_backoff_bar + (peak - cons.p_max) * sp)
        return replace(st, radius=jd.radius, gain_x=float(gain[0]), gain_p=float(gain[1]), peak_rise=float(kappa),
                       miss=self._last_miss,
                       peak_own=float(own), p_backoff_bar=float(backoff), changes=changes,
                       rejects=0 if jd.accepted else st.rejects + 1, verdict=jd.verdict, **trend)

    def _predictor(self, base: TrialResult, base_model: TrialResult, st: StepState) -> ModelPredictor:
        e_x, e_p = errors_eng(base)
        bias = self._bias(*self._sigmas(e_x, e_p)) if self.settings.noise else 0.0
        corr = Correction(gain=(st.gain_x, st.gain_p), kappa=st.peak_rise, peak_own=st.peak_own, trend=self._trend)
        lim = self.limits()
        bounds = Bounds(peak=self._peak_bound(base), u_clip=self._u_clip(), du_max=lim.du_max if lim else None,
                        k_cost=self.k_cost)
        return ModelPredictor(self._model_trial, base, base_model, self.weights, self.tolerance(), corr, bounds, bias)

    def _update_auto(self, j: int, trial: TrialResult, jd: Judgement):
        """eta auto: ``(u_next, eta, control)``: judge, correct, propose, select (:mod:`ilc.learning.stepcontrol`)."""
        st = self._rebase(j, trial, jd, self._correct(j, trial, jd))
        base, s = self._base, self.settings
        predictor = self._predictor(base, self._base_model, st)
        e0_x, e0_p = predictor.e_x, predictor.e_p    # where the machine goes without a step
        ctx = StepContext(J_base=self._norm(e0_x, e0_p),
                          excess_base=tolerance_excess(self.weights, e0_x, e0_p, *self.tolerance()),
                          radius=st.radius, J_far=self._J_far(base),
                          quiet=self._quiet(base), noise_cost=self._noise_cost(base))
        tol_dir = None
        if ctx.quiet and ctx.excess_base > POLISH_FROM and self.solver.cost_model is not None:
            tol_dir = lambda: self._tolerance_step(base, e0_x, e0_p)     # noqa: E731
        cands = propose(ctx, predictor, base.u_ff, self._directions(base, e0_x, e0_p), tol_dir, s)
        cands += refine(ctx, predictor, cands, lambda pr, within: self._model_step(
            pr.model_trial, pr.e_x, pr.e_p, pr.u, pr.p, within), s)
        best = select(ctx, cands, s)
        name = best.proposal if best is not None else "none"
        if best is None:
            best = next(c for c in cands if c.proposal == "keep")    # nothing is feasible: the feedforward kept
        pr = best.prediction
        eta = best.eta
        self._expected = (pr.e_x, pr.e_p, e0_x, e0_p)
        self._sent_model = pr.model_trial
        self.state = replace(st, proposal=name, eta=float(eta), J_pred=float(pr.J), p_pred_bar=pr.peak * TO_ENG["p"])
        self.gain = (self.state.gain_x, self.state.gain_p)
        return self._finite(pr.u.copy()), float(eta), self.state.to_row()

    def _rebase(self, j: int, trial: TrialResult, jd: Judgement, st: StepState) -> StepState:
        """An accepted trial is the base the next step starts from, with its model trial, and the trend in force;
        before the plant has shown how its peak answers a step, a model that is not the machine's predicts the
        peak with the gain correction's bound, and peak by peak too."""
        if st.verdict == "first" and self.c.model != self.c.plant:
            st = replace(st, peak_rise=GAIN_BOUNDS[1], peak_own=1.0)
        if not jd.accepted:
            return st
        sent = self._sent_model
        same = sent is not None and np.array_equal(sent.u_ff, trial.u_ff)
        self._base, self._base_model = trial, sent if same else self._model_base(trial.u_ff)
        if self._own_change is not None:
            self._trend = (st.trend_scale * self._own_change[0], st.trend_scale * self._own_change[1]) \
                if st.trend_scale > 0 else None
        return replace(st, base_cycle=j)

    def _model_base(self, u: np.ndarray) -> TrialResult:
        """The model's trial with the base feedforward ``u``; a :class:`LearningError` if it fails."""
        base = self._model_trial(u)
        if not base.ok:
            raise LearningError(f"eta auto: the learning model failed on the last feedforward ({base.message}); "
                                "the model cannot judge candidate steps: check model.parameters, or set ilc.eta "
                                "to a number")
        return base

    def _expect_fixed(self, j: int, trial: TrialResult, u_next: np.ndarray) -> None:
        """A fixed eta: the errors its step is predicted to leave, along the linearisation (judged next cycle)."""
        if self.solver is None:
            return
        e_x, e_p = errors_eng(trial)
        g = (u_next - trial.u_ff) * TO_ENG["u"]
        pe = self.solver.predicted_errors(e_x, e_p, g)
        self._base = trial
        self._expected = (pe.e_x, pe.e_p, e_x, e_p)
        self.state = replace(self.state, base_cycle=j, proposal="fixed", eta=float(self.c.ilc.eta),
                             J_pred=self._norm(pe.e_x, pe.e_p))

    def _tolerance_step(self, base: TrialResult, e_x: np.ndarray, e_p: np.ndarray) -> np.ndarray:
        """The update from errors ``e_x``, ``e_p`` (mm, bar) with the weights raised where the error nears the
        tolerance (:func:`tolerance_weights`): the tolerance proposal's direction (1/s)."""
        w = tolerance_weights(self.weights, e_x, e_p, *self.tolerance())
        return self.solver.weighted(w).step(e_x, e_p, base.u_ff)

    def _model_step(self, model_trial: TrialResult, e_x, e_p, u: np.ndarray, p: np.ndarray,
                    within: bool = False) -> np.ndarray:
        """A further step on the model: linearised along its own trial, from the predicted errors (1/s); within
        ``ilc.constraints`` where they hold a rate limit, or where asked (``within``) and they hold any."""
        il = self.c.ilc
        solver = self._solver_along(model_trial, self.last_linearised or 0, rel_step=il.linearisation.rel_step,
                                    parameters=self.model_parameters)
        lim = self.limits()
        if lim is None or not (within or self._constrained()):
            return solver.step(e_x, e_p, u)
        try:
            return solver.step(e_x, e_p, u, p, lim)
        except ValueError:      # the QP along a candidate's model trial has no solution: no further step there
            return None

    def _constrained(self) -> bool:
        """The steps are solved within ``ilc.constraints`` (a rate limit, or a ceiling the model cannot check)."""
        cons = self.c.ilc.constraints
        return cons is not None and cons.du_max is not None

    def _directions(self, base: TrialResult, e_x: np.ndarray, e_p: np.ndarray) -> list[np.ndarray]:
        """The norm-optimal steps (1/s) from errors ``e_x``, ``e_p``: along the machine's trajectory, and along the
        model's own where it is not the machine; within ``ilc.constraints`` where they hold a rate limit, with
        the unconstrained and the constrained step both where they hold a ceiling (the model checks its peak).

        With a ceiling and a model that is not the machine, the QP along the machine's trajectory (where the
        model's pressure is least right) was predicted best and was far worse on machine.yaml: only the model's
        own then."""
        mine = self._own_solver()
        lim = self.limits()
        if self._constrained():
            return [(mine or self.solver).step(e_x, e_p, base.u_ff, base.p[1:], lim)]
        out = [self.solver.step(e_x, e_p, base.u_ff)]
        if mine is not None:
            out.append(mine.step(e_x, e_p, base.u_ff))
        if lim is not None and lim.p_max is not None:
            try:
                out.append((mine or self.solver).step(e_x, e_p, base.u_ff, base.p[1:], lim))
            except ValueError:      # no solution within the ceiling from here: the free steps, checked on the model
                pass
        return out

    def _bias(self, sig_x: float, sig_p: float) -> float:
        """The noise bias per unit step (:func:`noise_bias`), its trace estimated once per linearisation."""
        if sig_x == 0 and sig_p == 0:
            return 0.0
        if self._bias_trace is None or self._bias_trace[0] != self.last_linearised:
            zero = np.zeros(self.ref.N)

            def change(g_eng):
                pe = self.solver.predicted_errors(zero, zero, g_eng)
                return -pe.e_x, -pe.e_p
            step = lambda n_x, n_p: self.solver.cost_step(n_x, n_p, zero)   # noqa: E731
            seed = int(self.last_linearised or 0)
            self._bias_trace = (self.last_linearised, noise_bias(step, change, self.weights, 1.0, 0.0, seed=seed),
                                noise_bias(step, change, self.weights, 0.0, 1.0, seed=seed + 1))
        return sig_x ** 2 * self._bias_trace[1] + sig_p ** 2 * self._bias_trace[2]

    def _quiet(self, base: TrialResult) -> bool:
        """The sensor noise is well below the tolerance: 4 sigma under half of it, on both outputs."""
        tx, tp = self.tolerance()
        sx, sp = self._sigmas(*errors_eng(base))
        return 4.0 * sx < 0.5 * tx and 4.0 * sp < 0.5 * tp

    def _noise_cost(self, base: TrialResult) -> float:
        """J of the sensor noise alone, sigma^2 sum w per output (noise_sigma of the base's errors)."""
        w = self.weights
        sx, sp = self._sigmas(*errors_eng(base))
        return sx ** 2 * float(np.sum(w.w_x)) + sp ** 2 * float(np.sum(w.w_p))

    def _J_far(self, base: TrialResult) -> float:
        """Above this predicted J the model is iterated on: 1 % of J with the whole tolerance's error on every
        sample, or 10 x the cost of the noise alone."""
        w = self.weights
        tx, tp = self.tolerance()
        return max(0.01 * float(np.sum(w.w_x) * tx ** 2 + np.sum(w.w_p) * tp ** 2), 10.0 * self._noise_cost(base))
