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
   (:class:`~ilc.learning.solve.LearningSolver`, which evaluates the cost in
   the paper's engineering scaling, where ``q_x``, ``q_p``, ``q_u`` are
   defined): unconstrained (Riccati or lifted), or, with
   ``ilc.constraints``, within the input, rate and pressure limits (a sparse
   QP, :mod:`ilc.learning.constrained`);
5. chooses the step: the paper's fixed ``u_{j+1} = u_j + eta g_j``
   (eq. 10), projected onto the input limits so that learning does not wind
   up where the inverter saturates; or, with ``eta: auto``, by trying
   candidate steps on the model FMU first (:mod:`ilc.learning.stepsize`), along the
   step linearised along the machine's trial and, when the model is not the
   machine, along the model's own trial with the same feedforward (only
   that one under a pressure ceiling), with the model's gain corrected by
   what the last step did;
6. says whether learning diverged: ``J > ilc.divergence`` × the best
   learned ``J`` so far, in ``ilc.divergence_cycles`` consecutive learned
   cycles without falling over them (more than one survives a faulty shot
   that learning recovers from).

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

from dataclasses import dataclass, field

import numpy as np

from ilc.campaign import Campaign
from ilc.learning.constrained import Limits
from ilc.errors import CampaignError, LearningError, LinearisationError
from ilc.learning.lifted import TimeVaryingModel
from ilc.learning.fit import APART_FIT_WHY, ModelFit, apart_fit, default_fit, fit_model, nominal_values
from ilc.learning.linearise import lifted_reference, linearise
from ilc.plant.prerequisites import reference_with_constraints
from ilc.learning.metrics import CycleMetrics, cycle_metrics, errors_eng
from ilc.loop.reference import Reference
from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM
from ilc.learning.stepsize import (GAIN_BOUNDS, MIN_RADIUS, POLISH_SLACK, RISE, RULES, SWITCH_LEAD, ModelLineSearch,
                                   Verdict, after_cost_switch, at_cost_switch,
                                   gain_correction, judge, noise_bias, noise_margin, noise_sigma, peak_rise,
                                   predicted, tolerance_excess, tolerance_weights)
from ilc.loop.trial import TrialResult, run_trial
from ilc.units import TO_ENG
from ilc.memory import lifted_memory_problem
from ilc.learning.solve import LearningSolver
from ilc.learning.update import Weights

#: outlier rejection compares with the median of this many recent learned cycles
REJECT_WINDOW = 5
#: eta auto: a cycle whose J is more than this times its predicted J is re-linearised along (Learner._mispredicted)
MISPREDICTED = 2.0
#: Pa: a measured peak this far above the peak its step was judged by (or 3 sigma of the noise) departs from it
PEAK_TRUST = 0.5e5
#: the largest trust radius after a shot whose peak departed from its prediction
DEPARTED_RADIUS = 0.5
#: J's step far from J's floor but predicted to leave the largest error within this many tolerances: the
#: tolerance-weighted step is tried too, and taken only if predicted within the tolerance (:meth:`Learner._polish`)
POLISH_REACH = 1.5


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
    control: dict = field(default_factory=dict)  #: the step control's summary columns (:data:`CONTROL_COLUMNS`)
    fit: ModelFit | None = None   #: the model fitted to this cycle (``model.fit``), on the cycle it was fitted
    #: a warning on the cycle it is found (a fixed eta on a model that switches over apart from the machine)
    notice: str = ""


#: the run directory's record of a :attr:`LearningStep.notice` (``ilc run`` prints it as a warning)
NOTICE_FILE = "learning_notice.json"


def notice_record(store, j: int, warning: str) -> dict:
    """``learning_notice.json`` with cycle ``j``'s warning added: ``cycle`` and ``warning`` of the first one, and
    ``notices``, every one in order (``[{cycle, warning}]``; a resumed run keeps the ones before)."""
    path = getattr(store, "path", None)
    old = store.read_json(NOTICE_FILE) if path is not None and (path / NOTICE_FILE).is_file() else None
    notices = (old.get("notices") or [{"cycle": old["cycle"], "warning": old["warning"]}]) if old else []
    notices = [n for n in notices if (n["cycle"], n["warning"]) != (j, warning)] + [{"cycle": j, "warning": warning}]
    return {**notices[0], "notices": notices}


#: the step control's columns in each summary row: which rule chose the step (:data:`ilc.learning.stepsize.RULES`,
#: "fixed" for a fixed eta), the trust radius it was chosen within, the J predicted for the next cycle, the
#: predicted peak pressure of the next cycle (the one the bound judged), the ceiling's back-off learned from the plant
#: (bar), the factor the plant's peak rose by against the predicted rise, and the factor on the rise of the model's
#: own peak (1: the peak was predicted peak by peak too, :meth:`ModelLineSearch.predicted_peak`)
CONTROL_COLUMNS = ("step_rule", "radius", "J_pred", "p_pred_bar", "p_backoff_bar", "peak_rise", "peak_own")


@dataclass
class _Trust:
    """eta auto's state between cycles (resumable from the summary's :data:`CONTROL_COLUMNS`)."""

    radius: float = 1.0
    base: TrialResult | None = None         # the last accepted cycle: the next step starts there
    base_cycle: int | None = None
    base_model: TrialResult | None = None   # the model's trial with base.u_ff
    sent_model: TrialResult | None = None   # the model's trial with the feedforward sent after the base
    J_pred: float | None = None             # its predicted J
    p_pred: float | None = None             # Pa, its predicted peak pressure
    eta: float = float("nan")               # the step sent
    backoff: float = 0.0                    # Pa, what the ceiling is lowered by (measured above predicted)
    rejects: int = 0                        # consecutive rejected cycles
    kappa: float = 1.0                      # the plant's peak rise over the predicted (stepsize.peak_rise)
    hold_u: np.ndarray | None = None        # within tolerance, the smallest step from this feedforward raised J
    rule: str = ""                          # the rule that chose the last step
    bias: tuple | None = None               # (linearised cycle, b_x, b_p): the noise bias per unit variance
    peak_own: float = 0.0                   # the factor on the rise of the model's own peak (ModelLineSearch.predicted_peak)
    alpha_p: float = 1.0                    # the gain correction on p the last prediction was made with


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
        # eta auto: the last cycle's outputs and the model's change for the step sent after it
        self._pred: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self.gain: tuple[float, float] = (1.0, 1.0)   # eta auto: the model's gain correction (alpha_x, alpha_p)
        self.weights: Weights | None = None
        self.k_cost: int | None = None
        self.last_linearised: int | None = None
        self._J: list[float] = []
        self._learned: list[bool] = []
        #: the first cycle (index into _J) of the switch-over in force: a moved one (rule "switch") starts anew
        self._regime = 0
        # before the plant has shown a step, a model that is not the plant predicts its peak peak by peak too
        self._trust = _Trust(peak_own=0.0 if campaign.model == campaign.plant else 1.0)
        cons = campaign.ilc.constraints
        if cons is not None and cons.p_max is not None and cons.p_max < float(np.max(ref.w_p)):
            raise CampaignError(campaign.source, [
                f"ilc.constraints.p_max: expected a ceiling at or above the pressure reference's peak, "
                f"{float(np.max(ref.w_p)) / 1e5:g} bar, found {cons.p_max / 1e5:g} bar"])
        self._lin_u: tuple | None = None    # (u_ff, x, p) of the trial last linearised along
        self._switch_checked = False        # the model's switch-over was compared with the machine's (cycle 1)
        self._graze_said = False            # the warning that the pressure grazes sp was given (_graze_notice)
        self._switch_said = False           # the warning that J jumped with a moved switch-over (_switch_notice)
        self._graze_last = None             # (cycle, k_switch, switch_graze) of the last cycle that grazed sp
        self._k_last = None                 # the last cycle's switch-over sample
        self._etas: list[float] = []        # the step sent after each cycle (NaN: the feedforward kept)
        self._flat_said = False             # the warning that learning is flat outside the tolerance was given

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
        self._J = [float(a + b) for a, b in zip(history["J_ex"], history["J_ep"])]
        self._learned = [bool(v) for v in history["learned"]]
        self._etas = [float(v) for v in history["eta"]] if "eta" in history else [float("nan")] * len(self._J)
        rules = list(history["step_rule"]) if "step_rule" in history else []
        self._regime = max((i for i, r in enumerate(rules) if r == "switch"), default=0)
        lin = [int(c) for c, v in zip(history["cycle"], history["linearised"]) if v]
        first = int(history["cycle"].iloc[0]) if len(history) else None
        # cycle 1's trial: for the fit and the switch-over check (neither has work when the model is the machine's)
        needed = self.fit_spec is not None or self.c.model != self.c.plant
        trial1 = load_cycle(first) if needed and first is not None and (kept is None or first in kept) else None
        if trial1 is not None:
            # fitted and checked again, as on the first cycle (a run branched from a fixed eta onto eta auto never
            # was): with the cavity, or an error; a fixed eta's warning was said then
            if self._fit_apart(trial1, first) is None and self.fit_spec is not None:
                self._fit(trial1, first)
            self._check_switch(trial1, first)
        elif fit_record is not None and first is not None:     # the same values: JSON keeps a float's every bit
            self._use_fit(ModelFit.from_dict(fit_record))
        elif self.fit_spec is not None and first is not None:
            raise LearningError(f"resuming: model.fit needs cycle {first}'s trial or the run's model_fit.json, "
                                "and the run kept neither")
        self._switch_checked = True
        if lin:
            # the cost's phase switch in force (eta auto may have kept the one before, _cost_switch_kept)
            k = history["k_cost"].iloc[-1] if "k_cost" in history and len(history) else None
            import pandas as pd     # here, not at the top: a run's cycles do not import pandas (test_cli)

            self._linearise(load_cycle(lin[-1]), lin[-1], k_cost=None if k is None or pd.isna(k) else int(k))
        if "gain_x" in history and len(history) and np.isfinite(float(history["gain_x"].iloc[-1])):
            self.gain = (float(history["gain_x"].iloc[-1]), float(history["gain_p"].iloc[-1]))
        if self.c.ilc.eta == "auto" and "step_rule" in history and load_feedforward is not None:
            self._resume_trust(history, load_cycle, load_feedforward)

    def _resume_trust(self, history, load_cycle, load_feedforward) -> None:
        """eta auto's state from the summary's :data:`CONTROL_COLUMNS` and the stored trials."""
        rows = list(zip(history["cycle"], history["learned"], history["step_rule"]))
        accepted = [int(c) for c, ok, r in rows if bool(ok) and r not in ("reject", "kept")]
        ruled = [r for _, _, r in rows if r != "kept"]
        if not accepted or ruled[-1] == "fixed":
            # none yet, or the last step a fixed eta's (a run branched onto eta auto): the step control starts
            # afresh from the next cycle, as on a first one
            return
        tr, search = self._trust, self._search()
        last = history.iloc[-1]
        j = int(last["cycle"])
        tr.base_cycle = accepted[-1]
        tr.base = load_cycle(tr.base_cycle)
        tr.base_model = search.base(tr.base.u_ff)
        tr.radius, tr.J_pred, tr.eta = float(last["radius"]), float(last["J_pred"]), float(last["eta"])
        sp = TO_ENG["p"]
        tr.p_pred, tr.backoff = float(last["p_pred_bar"]) / sp, float(last["p_backoff_bar"]) / sp
        tr.rule = str(last["step_rule"])
        tr.kappa = float(last["peak_rise"])
        # (a run stored before the column: 0, sample by sample, as it was run)
        import pandas as pd     # here, not at the top: a run's cycles do not import pandas (test_cli)

        tr.peak_own = float(last["peak_own"]) if "peak_own" in history and not pd.isna(last["peak_own"]) else 0.0
        if np.isfinite(float(last["gain_p"])):     # the gain the last prediction was made with (see _peak_bound)
            tr.alpha_p = float(last["gain_p"])
        # "hold" is chosen exactly while the base's feedforward is the one held (_judge, _update_auto)
        tr.hold_u = tr.base.u_ff.copy() if tr.rule == "hold" else None
        tr.rejects = 0
        for _, ok, r in reversed(rows):
            if r != "reject":
                break
            tr.rejects += 1
        tr.sent_model = search.base(load_feedforward(j + 1))
        if bool(last["learned"]):
            self._pred = (tr.base.x[1:], tr.base.p[1:], tr.sent_model.x[1:] - tr.base_model.x[1:],
                          tr.sent_model.p[1:] - tr.base_model.p[1:])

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
        il = self.c.ilc
        auto = il.eta == "auto"
        # outlier rejection judges the cycle before it may be linearised along
        weights = self.weights or self.weights_for(cost_switch(self.c, self.ref, trial))
        m = cycle_metrics(trial, weights)
        recent = [J for J, ok in zip(self._J, self._learned) if ok][-REJECT_WINDOW:]
        learned = not (il.reject is not None and recent and m.J > il.reject * float(np.median(recent)))
        verdict = self._judge(trial, m) if (auto and learned) else None
        came_back = self._switch_notice(trial, j, m, verdict)
        due = self.solver is None or (il.relinearise > 0 and self.last_linearised is not None
                                      and j - self.last_linearised >= il.relinearise)
        if verdict is not None and self._lin_u is not None and all(
                np.array_equal(a, b) for a, b in zip(self._lin_u, (trial.u_ff, trial.x, trial.p))):
            due = False    # the same trial again (the feedforward kept, no noise): the same linearisation
        if verdict is not None:
            # a rejected cycle is not linearised along (it may be a faulty shot); one the model
            # mispredicted is, at once: the model is re-linearised along the new trial
            due = verdict.accepted and (due or verdict.rule in ("shrink", "switch") or self._stale(trial, m))
        relin = learned and due
        # cycle 1's fit: with the cavity where the model as given switches over apart from the machine, else
        # model.fit's (or the default one under a ceiling); then the switch-overs are compared on the fitted model
        first = learned and not self._switch_checked
        fitted = self._fit_apart(trial, j) if first else None
        if fitted is None and relin and self.fit is None and self.fit_spec is not None:
            fitted = self._fit(trial, j)
        notice = (self._check_switch(trial, j) or self._ceiling_notice(j)) if first else ""
        grazed = self._graze_notice(trial, j, m)    # (each cycle: it compares the switch-over with the last one's)
        notice = notice or came_back or grazed
        if relin:
            # the cost's phase switch follows the trial unless that raises its J (_cost_switch_kept); after a moved
            # switch-over (rule switch) it follows it
            self._linearise(trial, j, check_stiffness=self.solver is None,
                            J_ref=self._J[-1] if self._J and verdict is not None and verdict.rule != "switch" else None)
            m = cycle_metrics(trial, self.weights)
        if not learned:
            self._pred = None      # the next cycle repeats this feedforward: nothing to compare
        control = {"step_rule": "kept" if not learned else "fixed"}
        if not learned:
            u_next, eta = trial.u_ff.copy(), float("nan")
        elif auto:
            self._relinearised = False
            u_next, eta, control = self._update_auto(j, trial, verdict, relin)
            relin = relin or self._relinearised    # the row says so: resume re-linearises along it
        else:
            u_next, eta = self._update(j, trial)
        if verdict is not None and verdict.accepted and verdict.rule == "switch":
            self._regime = len(self._J)
        self._J.append(m.J)
        self._learned.append(learned)
        self._etas.append(float(eta))
        notice = notice or self._flat_notice(trial, j, m)
        # a cycle the step control rejected is undone by the next step: no divergence by itself
        # and neither is the cycle a moved switch-over made worse (rule "switch": learning goes on from it)
        judged = learned and (verdict is None or (verdict.accepted and verdict.rule != "switch"))
        return LearningStep(metrics=m, learned=learned, linearised=relin, k_cost=self.k_cost,
                            u_next=u_next, diverged=self._divergence(j, m.J, judged), eta=eta,
                            gain=self.gain if auto else (float("nan"), float("nan")), control=control,
                            fit=fitted, notice=notice)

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
        """The model's closed-loop trial with ``u_ff`` (its parameters in force)."""
        r = self.ref
        return run_trial(self.model, self.controller, r.t, r.w_x, r.w_p, u_ff, parameters=self.model_parameters)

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

    def _switch_notice(self, trial: TrialResult, j: int, m: CycleMetrics, verdict: Verdict | None) -> str:
        """The warning, once a run, that J rose by more than :data:`RISE` and the step control took the cycle as
        its new base because the switch-over moved (rule ``switch``): a jump the user sees in J, why, and where
        learning goes on from; "" otherwise."""
        base = self._trust.base
        if self._switch_said or verdict is None or verdict.rule != "switch" or base is None \
                or base.k_switch is None or trial.k_switch is None:
            return ""
        J0 = cycle_metrics(base, self.weights).J
        if not m.J > (1.0 + RISE) * J0:
            return ""
        self._switch_said = True
        T = self.ref.T_a
        head = f"cycle {j}: J rose by {100.0 * (m.J / J0 - 1.0):.0f} % as the switch-over "
        tail = " Learning goes on from this cycle (rule switch), not from the lower J before it"
        if self._to_cost_switch(base, trial):
            return (head + f"came to the cost's phase switch ({trial.k_switch * T:.3f} s, the cost's "
                    f"{self.k_cost * T:.3f} s) from {base.k_switch * T:.3f} s in cycle {self._trust.base_cycle}: "
                    "there the stroke had ended and the pressure, below sp, reached it only later, on samples the "
                    "cost counts as packing; the feedforward learned for that switch-over does not fit this one yet."
                    + tail)
        return (head + f"moved from {base.k_switch * T:.3f} s (cycle {self._trust.base_cycle}) to "
                f"{trial.k_switch * T:.3f} s under a step no smaller one would improve on: J jumps with the "
                "switch-over's sample, not with the step's size." + tail)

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
        if g is None or before is None or trial.k_switch is None or k_before is None \
                or not m.J > (1.0 + RISE) * before or abs(trial.k_switch - k_before) < GRAZE_LEAD:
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

    def _flat_notice(self, trial: TrialResult, j: int, m) -> str:
        """The warning, once a run, that learning is flat outside the tolerance: a step sent after each of the last
        :data:`FLAT_CYCLES` cycles and J down by less than :data:`FLAT_DECREASE` over them, on a trial without
        sensor noise; where the largest error lies and how much the cost weighs it.  "" otherwise.

        The cost's floor need not lie within the tolerance: on the benchmark, fitted, under a 97 bar ceiling with
        the melt 10 % softer and leakage x2, J stayed at 0.609 (+-4e-6) from cycle 7 with e_x at 0.161 mm, on the
        three samples before the cost's phase switch that J weighs by about half (docs/learning.md)."""
        n = FLAT_CYCLES
        if self._flat_said or len(self._J) <= n or (m.e_x_max <= E_X_TOL_MM and m.e_p_max <= E_P_TOL_BAR):
            return ""
        sent = self._etas[-n - 1:-1]
        if not all(np.isfinite(e) and e > 0 for e in sent) or not self._J[-1] > (1.0 - FLAT_DECREASE) * self._J[-n - 1]:
            return ""
        e_x, e_p = errors_eng(trial)
        if noise_sigma(e_p) > NOISE_FREE_BAR:
            return ""      # a noisy J at its floor: the noise alone is outside the tolerance somewhere
        self._flat_said = True
        w = self.weights
        if m.e_x_max > E_X_TOL_MM:
            k = int(np.argmax(np.where(w.r >= 0.5, np.abs(e_x), -1.0)))
            where = (f"e_x_max = {m.e_x_max:.3g} mm (tolerance {E_X_TOL_MM:g} mm) at {(k + 1) * self.ref.T_a:.3f} s, "
                     f"where the cost weighs it by {w.w_x[k] / max(float(np.max(w.w_x)), 1e-300):.2g} of q_x")
        else:
            k = int(np.argmax(np.where(w.s > 0.5, np.abs(e_p), -1.0)))
            where = (f"e_p_max = {m.e_p_max:.3g} bar (tolerance {E_P_TOL_BAR:g} bar) at {(k + 1) * self.ref.T_a:.3f} "
                     f"s, where the cost weighs it by {w.w_p[k] / max(float(np.max(w.w_p)), 1e-300):.2g} of q_p")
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
        return (f"{head}: the cost's floor{ceiling} is not "
                f"within the tolerance. Narrow ilc.transition (the cost blends its phase weights over "
                f"{self.c.ilc.transition * 1e3:g} ms around the switch-over), weigh that error more (ilc.q_x, ilc.q_p)"
                " or give the ceiling more room")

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
        a tenth of the tolerance (RMS 0.01 mm and 0.1 bar; measured noise alone stays above that): the polish then
        judges its steps as on an exact model (:meth:`_polish`).  The other cautions of a model that is not the
        machine (the search along the model's own trial, the first step's peak bound) stay: treated as exact there
        too, a fitted melt +20 % model raised J by 85 % at its floor (a 0.5 step, cycle 6)."""
        if self.c.model == self.c.plant:
            return True
        f = self.fit
        return (f is not None and f.used and f.rms_after[0] <= 0.1 * E_X_TOL_MM
                and f.rms_after[1] <= 0.1 * E_P_TOL_BAR)

    def _divergence(self, j: int, J: float, learned: bool) -> str:
        """Divergence: the last ``divergence_cycles`` learned cycles above the factor and not falling over them."""
        il = self.c.ilc
        learned_J = [v for v, ok in zip(self._J, self._learned) if ok]
        best = min((v for v, ok in zip(self._J[self._regime:], self._learned[self._regime:]) if ok), default=J)
        k = il.divergence_cycles
        last = learned_J[-k:]
        if not (learned and j > 1 and len(last) == k and all(v > il.divergence * best for v in last)
                and last[-1] >= last[0]):
            return ""
        over = "" if k == 1 else f" in each of the last {k} learned cycles, without falling,"
        return (f"learning diverged at cycle {j}: J = {J:.4g} is more than ilc.divergence = "
                f"{il.divergence:g} times the best J = {best:.4g}{over} (lower ilc.eta, raise ilc.q_u, "
                "or re-linearise more often)")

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
            # M_x, M_p, their scaled copies and H (see ilc.learning.update.lifted_bytes)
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
                      p_max=(cons.p_max - self._trust.backoff) if cons.p_max is not None else None)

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

    # -- eta auto: the step control (ilc.learning.stepsize) ------------------

    def _sigmas(self, e_x, e_p) -> tuple[float, float]:
        w = self.weights
        return noise_sigma(e_x[w.r >= 0.5]), noise_sigma(e_p[w.s > 0.5])

    def _judge(self, trial: TrialResult, m: CycleMetrics) -> Verdict:
        """The trust-region test of the step that produced ``trial`` (:func:`ilc.learning.stepsize.judge`)."""
        tr = self._trust
        if tr.base is None:
            return judge(None, None, m.J, tr.eta, tr.radius)
        weights = self.weights
        bm = cycle_metrics(tr.base, weights)
        e_x, e_p = errors_eng(tr.base)
        margin = max(0.01 * bm.J, noise_margin(e_x, e_p, weights, *self._sigmas(e_x, e_p)))
        v = judge(bm.J, tr.J_pred, m.J, tr.eta, tr.radius, margin)
        # the smallest step, or one the model already predicted to raise J (the fallback, sent when no
        # candidate lowers J): a smaller one would not do better
        smallest = tr.eta <= MIN_RADIUS * (1 + 1e-9)
        foreseen = tr.J_pred is not None and np.isfinite(tr.J_pred) and tr.J_pred > bm.J
        within = bm.e_x_max <= E_X_TOL_MM and bm.e_p_max <= E_P_TOL_BAR
        if not v.accepted and not within and self._to_cost_switch(tr.base, trial):
            # the machine now switches over where the cost's phase switch is, from later: the base's pressure
            # dipped below sp after the stroke's end and reached it only tens of ms on, samples the cost counts
            # as packing.  The new trial is what the cost asks for; learning along it ends lower (docs/learning.md)
            return Verdict(True, 1.0, "switch", v.ratio)
        if not v.accepted and (smallest or foreseen) and not within and trial.k_switch is not None \
                and tr.base.k_switch is not None and trial.k_switch != tr.base.k_switch:
            # even the smallest step raised J, and it moved the switch-over: J jumps with the switch sample
            # (a pressure that grazes sp before it crosses it), not with the step's size, so no smaller step
            # helps and holding would stall above the tolerance.  The new trial is taken as the base and
            # the model re-linearised along it: the cost's phase switch and the mode schedule follow it
            return Verdict(True, 1.0, "switch", v.ratio)
        if not v.accepted and smallest and tr.rejects < 2 and within:
            # even the smallest step raised J within the tolerance (the floor): no smaller step helps; the
            # last accepted feedforward stays (rule "hold") rather than a worse trial being learned from.
            # Outside the tolerance it would stay for good, the same trial each cycle: rule rebase below
            tr.hold_u = tr.base.u_ff.copy()
            return v
        if not v.accepted and (tr.rejects >= 2 or smallest):
            # three cycles in a row above the base, or the smallest step raised J: the plant has changed
            # or its cost jumps (the switch moving by samples), not the step's size; start from here
            return Verdict(True, v.radius, "rebase", v.ratio)
        return v

    def _to_cost_switch(self, base: TrialResult, trial: TrialResult) -> bool:
        """Whether ``trial`` switched over at the cost's phase switch where ``base`` switched over after it."""
        return base.k_switch is not None and after_cost_switch(base.k_switch, self.k_cost) \
            and at_cost_switch(trial.k_switch, self.k_cost)

    def _within(self, trial: TrialResult) -> bool:
        m = cycle_metrics(trial, self.weights)
        return m.e_x_max <= E_X_TOL_MM and m.e_p_max <= E_P_TOL_BAR

    def _peak_bound(self, base: TrialResult, record: bool = True) -> float:
        """Pa: the predicted peak the next cycle may reach (module docstring of :mod:`ilc.learning.stepsize`).

        The ceiling lowered by what the plant showed above the prediction;
        without one, 110 % of the reference's peak.  A base already above
        it may not rise further.  ``record``: the search predicts the peak
        with the gain correction in force now (:meth:`_learn_backoff` judges it by it).
        """
        cons = self.c.ilc.constraints
        if record:
            self._trust.alpha_p = self.gain[1]
        if cons is not None and cons.p_max is not None:
            bound = cons.p_max - self._trust.backoff
        else:
            bound = 1.10 * float(np.max(self.ref.w_p))
        return max(bound, float(np.max(base.p[1:])))

    def _learn_backoff(self, trial: TrialResult) -> None:
        """What the plant's peak showed against its prediction (:meth:`ModelLineSearch.predicted_peak`).

        The sample-wise rise factor; a shot whose peak is more than the trust
        radius above the peak the bound judged (:data:`PEAK_TRUST`, three
        standard deviations of the noise, half the predicted rise, a quarter of
        the room it left under the bound) is a departure: the next step's
        peak is predicted peak by peak too (as the first step's is on a model
        that is not the plant) and the trust radius is at most
        :data:`DEPARTED_RADIUS` (no full step after it); and a back-off after a
        violation of the ceiling.
        """
        tr, cons = self._trust, self.c.ilc.constraints
        peak = float(np.max(trial.p[1:]))
        if tr.p_pred is not None and tr.base is not None and tr.sent_model is not None and tr.base_model is not None:
            P0 = float(np.max(tr.base.p[1:]))
            P_s = float(np.max(tr.base.p[1:] + tr.alpha_p * (tr.sent_model.p[1:] - tr.base_model.p[1:])))
            tr.kappa = peak_rise(P0, P_s, peak, tr.kappa)
            sig_p = self._sigmas(*errors_eng(trial))[1] / TO_ENG["p"]
            # the trust radius: what noise explains, half the predicted rise, a quarter of the room it left
            room = self._peak_bound(tr.base, record=False) - tr.p_pred
            departed = peak > tr.p_pred + max(PEAK_TRUST, 3.0 * sig_p, 0.5 * (tr.p_pred - P0), 0.25 * room)
            tr.peak_own = 1.0 if departed else 0.0
            if departed:
                tr.radius = min(tr.radius, DEPARTED_RADIUS)
        if cons is None or cons.p_max is None or tr.p_pred is None:
            return
        b = 0.7 * tr.backoff
        if peak > cons.p_max:     # an observed violation: back off by it at least
            b = max(b, tr.backoff + (peak - cons.p_max))
        tr.backoff = b

    def _free_first(self) -> bool:
        """With a ceiling but no rate limit, the unconstrained steps are tried first (the model checks the ceiling)."""
        cons = self.c.ilc.constraints
        return cons is not None and cons.du_max is None

    def _directions(self, base: TrialResult, constrained: bool = True, own: bool = True) -> list[np.ndarray]:
        """The steps to search along from ``base`` (1/s): along the machine's trajectory and the model's own.

        With a ceiling and a model that is not the machine, the QP along the
        machine's trajectory (where the model's pressure is least right) was
        predicted best and was far worse on machine.yaml (J 1.99e4 against
        1.91e4, then stuck at 1.4e3); along the model's own trajectory it
        converged: only that one, then.  ``own=False``: only the first direction is used (the
        paper's step near the floor), so the model's own linearisation is not built for it.
        """
        e_x, e_p = errors_eng(base)
        out = []
        mine = self._own_solver() if own or self.limits() is not None else None
        if not constrained:
            out.append(self.solver.step(e_x, e_p, base.u_ff))
            if mine is not None:
                out.append(mine.step(e_x, e_p, base.u_ff))
            return out
        if mine is None or self.limits() is None:
            out.append(self.solver.step(e_x, e_p, base.u_ff, base.p[1:], self.limits()))
        if mine is not None:
            out.append(mine.step(e_x, e_p, base.u_ff, base.p[1:], self.limits()))
        return out

    def _bias(self, sig_x: float, sig_p: float) -> float:
        """The noise bias per unit step (:func:`noise_bias`), its trace estimated once per linearisation."""
        if not self.c.ilc.line_search.noise or (sig_x == 0 and sig_p == 0):
            return 0.0
        tr = self._trust
        if tr.bias is None or tr.bias[0] != self.last_linearised:
            zero = np.zeros(self.ref.N)

            def change(g_eng):
                pe = self.solver.predicted_errors(zero, zero, g_eng)
                return -pe.e_x, -pe.e_p
            step = lambda n_x, n_p: self.solver.cost_step(n_x, n_p, zero)   # noqa: E731
            seed = int(self.last_linearised or 0)
            tr.bias = (self.last_linearised, noise_bias(step, change, self.weights, 1.0, 0.0, seed=seed),
                       noise_bias(step, change, self.weights, 0.0, 1.0, seed=seed + 1))
        return sig_x ** 2 * tr.bias[1] + sig_p ** 2 * tr.bias[2]

    def _linear_gain(self, base: TrialResult, bias: float = 0.0) -> float:
        """The largest decrease of J the linearisation predicts along its unconstrained step from ``base``.

        :math:`J(\\eta) = \\lVert e - \\eta M g \\rVert_W^2` is a parabola; its
        drop at the best :math:`\\eta \\in (0, 1]` is :math:`b^2 / a` (or
        :math:`2b - a` at 1), :math:`a = \\lVert M g \\rVert_W^2`, :math:`b =
        \\langle e, M g \\rangle_W`, less the noise ``bias`` per unit step (:func:`noise_bias`, as the
        model search adds :math:`2 \\eta\\, bias` to each prediction): the noise a step learns is no gain.
        """
        e_x, e_p = errors_eng(base)
        g = self.solver.cost_step(e_x, e_p, base.u_ff)
        zero = np.zeros(self.ref.N)
        pe = self.solver.predicted_errors(zero, zero, g)
        w = self.weights
        a = float(w.w_x @ pe.e_x ** 2 + w.w_p @ pe.e_p ** 2)
        b = -float(w.w_x @ (e_x * pe.e_x) + w.w_p @ (e_p * pe.e_p)) - bias
        if not (a > 0 and b > 0):
            return 0.0
        return b * b / a if b < a else 2 * b - a

    def _tolerance_cost(self) -> float:
        """J of an error at the paper's tolerance (0.1 mm, 1 bar) everywhere: far above it, iterate on the model."""
        w = self.weights
        return float(np.sum(w.w_x) * E_X_TOL_MM ** 2 + np.sum(w.w_p) * E_P_TOL_BAR ** 2)

    def _J_far(self, sig_x: float, sig_p: float) -> float:
        """Below this J the model is near its floor: 1 % of :meth:`_tolerance_cost`, or 10 x the cost of the noise alone."""
        w = self.weights
        return max(0.01 * self._tolerance_cost(),
                   10.0 * (sig_x ** 2 * float(np.sum(w.w_x)) + sig_p ** 2 * float(np.sum(w.w_p))))

    @staticmethod
    def _quiet(sig_x: float, sig_p: float) -> bool:
        """The noise is well below the tolerance: 4 sigma under half of it (the largest error is not the noise's)."""
        return 4.0 * sig_x < 0.5 * E_X_TOL_MM and 4.0 * sig_p < 0.5 * E_P_TOL_BAR

    def _stale(self, trial: TrialResult, m: CycleMetrics) -> bool:
        """eta auto: the linearisation is renewed along this (accepted) cycle, whatever ``ilc.relinearise`` says.

        While the cycle is outside the tolerance and its noise quiet (:meth:`_quiet`), or when it was
        :meth:`_mispredicted`.  Every cycle outside the tolerance moves the trajectory the model is
        linearised along (drive x0.5 with ``relinearise: 5``: 12 cycles to the tolerance, 8 along every
        cycle); within it, or at the noise floor, the periodic renewal is enough.
        """
        cons = self.c.ilc.constraints
        if cons is not None and cons.p_max is not None:
            # under a ceiling the periodic renewal stays: the peak the plant reaches against the predicted one
            # (stepsize.peak_rise) is learned along it; renewed along every cycle, the larger steps it finds
            # overshot (ceiling 99 bar, melt -15 %: 100.4 bar in cycle 3, predicted 96.2)
            return False
        if m.e_x_max > E_X_TOL_MM or m.e_p_max > E_P_TOL_BAR:
            # ... and J moved by near_floor since the cycle last linearised along (a floor outside the
            # tolerance, e.g. ramp 90 mm/s, is not re-linearised every cycle for nothing)
            ll = self.last_linearised
            J_ll = self._J[ll - 1] if ll is not None and 0 < ll <= len(self._J) else None
            moved = J_ll is None or abs(m.J - J_ll) > self.c.ilc.line_search.near_floor * J_ll
            if moved and self._quiet(*self._sigmas(*errors_eng(trial))):
                return True
        return self._mispredicted(trial, m)

    def _mispredicted(self, trial: TrialResult, m: CycleMetrics) -> bool:
        """eta auto: the cycle's J is more than :data:`MISPREDICTED` x the J predicted for it, far from the floor.

        The trust-region ratio judges the *decrease*: a step from J = 1554 predicted to reach 27 that
        reached 359 has a ratio of 0.78 and is trusted, although the model saw a thirteenth of what is
        left.  Such a model is stale for the next step: it is re-linearised along this cycle (drive x0.5:
        the predictions of the next cycles were 1.3 against 300 measured along the old linearisation).
        """
        J_pred = self._trust.J_pred
        if J_pred is None or not np.isfinite(J_pred) or not m.J > MISPREDICTED * J_pred:
            return False
        return m.J > self._J_far(*self._sigmas(*errors_eng(trial)))

    def _update_auto(self, j: int, trial: TrialResult, verdict: Verdict, linearised: bool):
        """eta auto: ``(u_next, eta, control)`` by the trust-region step control (:mod:`ilc.learning.stepsize`)."""
        il, tr = self.c.ilc, self._trust
        ls = il.line_search
        search = self._search()
        rule = verdict.rule
        m_trial, tr_J_pred = cycle_metrics(trial, self.weights), tr.J_pred    # this cycle, and what was predicted
        tr_rule = tr.rule      # the rule that chose this cycle's step
        from_cycle = tr.base_cycle     # the cycle this cycle's step was chosen from
        tr.radius = verdict.radius
        if tr.base is None and self.c.model != self.c.plant:
            # before the plant has shown how its peak answers a step: the gain correction's bound
            tr.kappa = GAIN_BOUNDS[1]
        if verdict.accepted:
            if self._pred is not None:   # what the model predicted for the last step, against what the machine did
                x0, p0, dx, dp = self._pred
                sx, sp = TO_ENG["x"], TO_ENG["p"]
                sig_x, sig_p = self._sigmas(*errors_eng(trial))
                self.gain = (gain_correction(dx * sx, (trial.x[1:] - x0) * sx, self.weights.w_x, sig_x, self.gain[0]),
                             gain_correction(dp * sp, (trial.p[1:] - p0) * sp, self.weights.w_p, sig_p,
                                             self.gain[1]))
            self._learn_backoff(trial)
            same = tr.sent_model is not None and np.array_equal(tr.sent_model.u_ff, trial.u_ff)
            tr.base, tr.base_cycle = trial, j
            tr.base_model = tr.sent_model if same else search.base(trial.u_ff)
            tr.rejects = 0
        else:
            tr.rejects += 1
        base = tr.base
        search.peak_rise, search.peak_own = tr.kappa, tr.peak_own
        e_x, e_p = errors_eng(base)
        sig_x, sig_p = self._sigmas(e_x, e_p)
        peak = self._peak_bound(base)
        # iterate on the model until the prediction is well within the tolerance, or near the noise floor
        # (the cost of the noise alone, sigma^2 sum w: further iterations learn noise, at 0.4 s each)
        J_far = self._J_far(sig_x, sig_p)
        def search_from(constrained: bool = True):
            free = self._free_first()
            dirs = self._directions(base, constrained=not free)
            self._free = free
            ch = search.choose(base, tr.base_model, dirs, self._model_step, radius=tr.radius,
                               peak_allowed=peak, J_far=J_far, bias=self._bias(sig_x, sig_p), gain=self.gain)
            if free and not ch.found:     # the unconstrained steps break the ceiling: the QP's, then
                self._free = False
                dirs = self._directions(base)
                ch = search.choose(base, tr.base_model, dirs, self._model_step, radius=tr.radius,
                                   peak_allowed=peak, J_far=J_far, bias=self._bias(sig_x, sig_p), gain=self.gain)
            return dirs, ch

        held = tr.hold_u is not None and np.array_equal(tr.hold_u, base.u_ff)
        J_base = cycle_metrics(base, self.weights).J
        gain_lin = 0.0 if held else self._linear_gain(base, self._bias(sig_x, sig_p))
        screened = held or gain_lin < il.line_search.min_decrease * J_base
        # near the floor: the linearisation, which overrates a step's gain, sees less than near_floor x J
        # from any step, so the search could only choose a step of at most floor_eta: the paper's step is
        # sent after one check on the model (rule averaging), not a search over the candidates
        averaging = not screened and verdict.rule in ("trust", "expand", "shrink", "first") \
            and gain_lin < ls.near_floor * J_base
        if held:      # the smallest step from here raised J (see _judge): the feedforward stays
            directions, choice = [np.zeros(self.ref.N)], None
        elif screened or averaging:     # no candidate search on the model: only the first direction is used
            directions, choice = self._directions(base, constrained=not self._free_first(), own=False), None
        else:
            directions, choice = search_from()
        fresh = self.last_linearised is not None and self.last_linearised >= (tr.base_cycle or 0)
        if (choice is None or not choice.found) and not linearised and not fresh and verdict.accepted \
                and not held and not averaging and J_base > J_far \
                and tr.rule not in ("relinearise", "fallback", "floor", "hold"):
            # nothing helps along the old linearisation: renew it along this cycle and search again (not
            # near the floor, below J_far: what is left there is noise and the model's error, not staleness)
            self._linearise(base, j, J_ref=m_trial.J)
            search.weights = self.weights     # predicted on the definition the next cycle is measured with
            self._relinearised = True
            rule = "relinearise"
            directions, choice = search_from()
        if choice is not None and choice.found:
            eta, u_next, mt, J_pred, p_pred = choice.eta, choice.u_next, choice.model_trial, choice.J_pred, \
                choice.p_peak
        else:
            bm = cycle_metrics(base, self.weights)
            within = bm.e_x_max <= E_X_TOL_MM and bm.e_p_max <= E_P_TOL_BAR
            rule = "floor" if within else "fallback"
            if held:
                eta, u_next, mt, J_pred, p_pred = 0.0, base.u_ff.copy(), tr.base_model, bm.J, \
                    float(np.max(base.p[1:]))
            else:
                eta, u_next, mt, J_pred, p_pred = search.bounded(base, tr.base_model, directions[0],
                                                                 min(ls.floor_eta, tr.radius), peak, self.gain,
                                                                 smallest=MIN_RADIUS)
            if held:
                rule = "hold"
            elif averaging and eta > 0 and J_pred <= bm.J:
                rule = "averaging"
            elif eta == 0:
                rule = "ceiling"
            elif within and J_pred > bm.J:    # within the tolerance, a step predicted to raise J is not sent
                eta, u_next, mt, J_pred, p_pred = 0.0, base.u_ff.copy(), tr.base_model, bm.J, \
                    float(np.max(base.p[1:]))
            elif J_pred > (1.0 + RISE) * bm.J:
                # the paper's step is foreseen to raise J (a graze of sp: the switch-over moves by samples):
                # one further step on the model along the step's own trial may come back below (ModelLineSearch.through)
                self._free = self._free_first()
                two = search.through(base, tr.base_model, u_next, mt, self._model_step, 1.0, peak,
                                     (1.0 - ls.min_decrease) * bm.J, self.gain)
                if two is not None:
                    rule, (u_next, mt, J_pred, p_pred) = "through", two
        # the last cycle's polish found nothing (its step was the fallback's or the averaging one), which moved
        # J by less than min_decrease since, along the same linearisation: the same search would find nothing
        retry = not (tr_rule in ("fallback", "averaging") and self._J and not self._relinearised and not linearised
                     and m_trial.J > (1.0 - ls.min_decrease) * self._J[-1])
        if not held and retry:
            weak = choice is None or not choice.found    # no candidate lowered J: the fallback's step
            # what the model missed of the last cycle's J: a polish step's predicted change of J must exceed it
            misfit = abs(m_trial.J - tr_J_pred) if tr_J_pred is not None and np.isfinite(tr_J_pred) else 0.0
            if misfit > 0 and from_cycle is not None:
                # ... per unit of the change the last step was predicted to make, times J (a polish step changes J
                # by a fraction of it): after a large step (J 848 -> 0.475, predicted 0.590, on an exact model) its
                # miss says little of a small one's, near the floor (a small step) it is the miss itself
                change = abs(self._J[from_cycle - 1] - tr_J_pred)
                misfit = min(misfit, misfit / change * J_base) if change > 0 else misfit
            polished = self._polish(base, tr.base_model, search, tr.radius, peak, mt, J_pred, J_base, sig_x, sig_p,
                                    weak, misfit)
            if polished is False and not linearised and not self._relinearised \
                    and (self.last_linearised or 0) < (tr.base_cycle or 0):
                # the tolerance-weighted step along a linearisation older than the base found nothing:
                # renewed along the base (below J_far J's own search does not re-linearise), once
                self._linearise(base, j, J_ref=m_trial.J)
                search.weights = self.weights     # predicted on the definition the next cycle is measured with
                J_base = cycle_metrics(base, self.weights).J
                self._relinearised = True
                polished = self._polish(base, tr.base_model, search, tr.radius, peak, mt, J_pred, J_base,
                                        sig_x, sig_p, weak, misfit)
            if polished:
                rule, (eta, u_next, mt, J_pred, p_pred) = "polish", polished
        if not held and eta > 0:
            kept = self._keep_within(base, tr.base_model, search, u_next, mt, eta, peak)
            if kept is not None:
                rule, (eta, u_next, mt, J_pred, p_pred) = "within", kept
        if verdict.rule in ("reject", "rebase", "switch") and not held and rule != "through":
            rule = verdict.rule       # the step was chosen from the last accepted cycle, within the cut radius
        tr.sent_model, tr.J_pred, tr.p_pred, tr.eta, tr.rule = mt, J_pred, p_pred, eta, rule
        self._pred = (base.x[1:], base.p[1:], mt.x[1:] - tr.base_model.x[1:], mt.p[1:] - tr.base_model.p[1:])
        sp = TO_ENG["p"]
        control = {"step_rule": rule, "radius": tr.radius, "J_pred": J_pred, "p_pred_bar": p_pred * sp,
                   "p_backoff_bar": tr.backoff * sp, "peak_rise": tr.kappa, "peak_own": tr.peak_own}
        assert rule in RULES
        return self._finite(u_next), eta, control

    def _keep_within(self, base: TrialResult, base_model: TrialResult, search: ModelLineSearch,
                     u_next: np.ndarray, mt: TrialResult, eta: float, peak: float | None):
        """Within the tolerance, the chosen step (``u_next``, its model trial ``mt``) cut where it is predicted to
        lift a sample over the tolerance: halved until it is predicted to stay within, twice at most (rule
        within); else the tolerance-weighted step (the polish's) with the lowest predicted largest error that
        lowers J, if it is predicted within; else the feedforward kept.  None where the base is outside the
        tolerance or the step is predicted to stay within.  J
        weighs the whole trajectory, the tolerance its worst sample: a step that lowers J may lift one sample
        over it (ceiling 97 bar, melt +25 %, drive x1.2: within at cycle 8, e_x 0.056 mm; the next step lowered
        J by 21 % and left e_x at 0.101 mm for six cycles).  At the tolerance's edge every step along J's update
        may be predicted over it (the same plant without a ceiling: e_x 0.099 mm): keeping the feedforward froze
        J at 1.06, twice what the full steps reach; the tolerance-weighted step takes it to 0.50, within."""
        tol = (E_X_TOL_MM, E_P_TOL_BAR)
        e_x, e_p = errors_eng(base)
        if tolerance_excess(self.weights, e_x, e_p, *tol) > 1.0:
            return None
        px, pp, _ = predicted(e_x, e_p, base.p[1:], mt, base_model, self.gain)
        if tolerance_excess(self.weights, px, pp, *tol) <= 1.0:
            return None
        cut = search.cut(base, base_model, u_next, eta, tol, peak, self.gain)
        if cut is not None:
            return cut
        J_base = cycle_metrics(base, self.weights).J
        if self.solver.cost_model is not None:
            # along the tolerance-weighted update (the polish's): the step with the lowest predicted largest
            # error that lowers J, if it is predicted within
            best = search.polish(base, base_model, self._tolerance_step(base, e_x, e_p),
                                 self.c.ilc.line_search.floor_eta, peak, (1.0 - RISE) * J_base, tol, self.gain)
            if best is not None and best[0] <= 1.0:
                E, eta_w, u_w, mt_w, J_w, p_w = best
                return eta_w, u_w, mt_w, J_w, p_w
        return 0.0, base.u_ff.copy(), base_model, J_base, float(np.max(base.p[1:]))

    def _tolerance_step(self, base: TrialResult, e_x: np.ndarray, e_p: np.ndarray) -> np.ndarray:
        """The update from ``base``'s errors (mm, bar) with the weights raised where the error nears the tolerance
        (:func:`tolerance_weights`): the polish's direction (1/s)."""
        w = tolerance_weights(self.weights, e_x, e_p, E_X_TOL_MM, E_P_TOL_BAR)
        return self.solver.weighted(w).step(e_x, e_p, base.u_ff)

    def _polish(self, base: TrialResult, base_model: TrialResult, search: ModelLineSearch, radius: float,
                peak: float, mt: TrialResult, J_pred: float, J_base: float, sig_x: float, sig_p: float,
                weak: bool = False, misfit: float = 0.0):
        """eta auto outside the tolerance: the tolerance-weighted step (rule polish), or None to keep J's.

        Tried when the step J chose (``mt``, predicted ``J_pred``) gains less than ``near_floor`` x J
        (J's floor: J no longer says where the error is) or is the fallback's (``weak``: no candidate
        lowered J, e.g. all above the pressure bound), and is predicted to leave the largest error above
        the tolerance, and the noise is well below it (:meth:`_quiet`: at the noise floor the largest error
        is the noise's, which no step lowers).  Along the update with :func:`tolerance_weights`, the
        step with the lowest predicted largest error wins if it is lower than J's step's, its J is
        predicted at most :data:`POLISH_SLACK` above the base's and it keeps half of J's step's
        predicted gain, both less ``misfit`` (what the model missed of the last cycle's J: on a mismatched
        model a step that moves J little may raise it by that much; 0 on an exact model).  Returns
        ``(eta, u_next, model_trial, J_pred, p_peak)``, None where no polish is
        tried, False where it was tried and no step did better.
        """
        tol = (E_X_TOL_MM, E_P_TOL_BAR)
        if self.solver.cost_model is None or not self._quiet(sig_x, sig_p):
            return None
        e_x, e_p = errors_eng(base)
        if tolerance_excess(self.weights, e_x, e_p, *tol) <= 1.0:
            return None
        px, pp, _ = predicted(e_x, e_p, base.p[1:], mt, base_model, self.gain)
        E_std = tolerance_excess(self.weights, px, pp, *tol)
        far = not weak and J_base - J_pred > self.c.ilc.line_search.near_floor * J_base
        if E_std <= 1.0 or (far and E_std > POLISH_REACH):
            return None     # J's step is predicted within the tolerance, or far from J's floor and from it
        d = self._tolerance_step(base, e_x, e_p)
        J_max = min(J_base * (1.0 + POLISH_SLACK), J_base - 0.5 * max(0.0, J_base - J_pred)) - misfit
        if not self._model_is_plant():
            # on a mismatched model J's change under a step that moves it little is mostly the model's error:
            # at most the paper's step (ceiling 99 bar, melt -15 %: 0.5 predicted 1.23, measured 1.42), and J
            # predicted to fall by RISE at least, not to rise by up to POLISH_SLACK (there: 0.15 predicted
            # 1.088 -> 1.0876, measured 1.102)
            radius = min(radius, self.c.ilc.line_search.floor_eta)
            J_max = min(J_max, (1.0 - RISE) * J_base - misfit)
        self._free = True     # the further step on the model: unconstrained, the candidates' peak is checked
        best = search.polish(base, base_model, d, radius, peak, J_max, tol, self.gain, step_along=self._model_step)
        if best is None or not best[0] < (1.0 if far else 0.97 * E_std):
            return False
        E, eta, u, mt_p, J, p_peak = best
        return eta, u, mt_p, J, p_peak

    def _search(self) -> ModelLineSearch:
        il = self.c.ilc
        return ModelLineSearch(self.model, self.controller, self.ref, self.model_parameters, self.weights,
                               il.line_search.candidates, il.line_search.model_iterations, u_limits=self._u_clip(),
                               min_decrease=il.line_search.min_decrease,
                               near_floor=il.line_search.near_floor, floor_eta=il.line_search.floor_eta,
                               k_cost=self.k_cost)

    def _model_step(self, model_trial: TrialResult, e_x, e_p, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """A further step on the model: linearised along its own trial, from the predicted errors (1/s)."""
        il = self.c.ilc
        solver = self._solver_along(model_trial, self.last_linearised or 0, rel_step=il.linearisation.rel_step,
                                    parameters=self.model_parameters)
        if getattr(self, "_free", False):    # the ceiling is the model's to check (see _free_first)
            return solver.step(e_x, e_p, u)
        return solver.step(e_x, e_p, u, p, self.limits())
