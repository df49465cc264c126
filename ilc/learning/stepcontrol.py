r"""``eta: auto``: one trust-region step control with a corrected model (paper, eq. 10).

The paper's fixed :math:`\eta = 0.15` buys robustness with 45 cycles.  eta auto
checks each step on a model first and sends the best; the machine's next
cycle then says how far that model can be trusted.  Per cycle ``j``:

1. **Judge** (:func:`judge`, pure).  The measured trial is compared with the
   prediction made for it.  The *miss* :math:`D = \lVert y_j - \hat y_j\rVert_W^2`
   is set against the step's own predicted change :math:`P` and the miss of
   the cycle before.  A model whose gain is wrong misses along the step's
   change; what the step's direction cannot explain (:func:`unexplained`),
   when larger than :math:`c` (P + the last miss) and J came out above its
   prediction
   (``change_ratio``, beyond noise and ``min_decrease`` J), after a step that
   changed the feedforward by at most ``small_step`` of it, says
   **the machine changed**: the trial is accepted as the base whatever its J,
   the radius is kept and the model is re-linearised along it; so does a
   rise that misses its prediction right after such a change (a change goes
   on: a drift).  Otherwise the
   trust-region ratio :math:`\rho = (J_b - J_j) / (J_b - \hat J_j)` (Nocedal
   and Wright, Alg. 4.1) rejects a step that raised J beyond noise (undone:
   the base stays, radius a quarter of the step; after ``max_rejects`` or at
   ``min_radius`` the trial is taken as the base instead, *refresh*; a kept
   feedforward has no step to judge: the radius stays), halves
   the radius below ``shrink_below`` and doubles it above ``expand_above``.
2. **Correct the model** (modifier adaptation).  Predictions are the measured
   base plus the model's change (zeroth order), scaled by a gain per output
   learned from the steps the model explained (first order), plus the
   machine's own change per cycle: the part of the last cycle's change (measured
   less predicted without a trend) that repeated the change of the cycle before
   (a drift; a single jump, a new material lot, does not repeat: no trend).
3. **Propose**: the norm-optimal step (eq. 13) along each direction at the
   radius and the ``candidates`` below it, refined by Gauss-Newton steps on
   the model while far from the tolerance; the paper's fixed step
   ``fixed_eta`` (always a candidate: eta auto is never behind it); the step
   with the weights raised where the error nears the tolerance; and keeping
   the feedforward.
4. **Select** one by one lexicographic merit (:func:`select`):

   a. feasible (the model ran; its peak and rate within bounds);
   b. a base within the tolerance stays within, and J is not predicted above keeping the feedforward; outside
      it a step is sent: one not predicted to raise J (beyond a tie, d.), predicted within the tolerance if
      any is, else the paper's fixed step (at worst the fixed one);
   c. the switch-over kept at the cost's phase switch where the base has it, if any candidate keeps it;
   d. the lowest predicted J (plus the noise a step of its size learns), J within ``min_decrease`` of the
      base's, or within the J of the sensor noise alone, of the best counting as equal (at a noisy floor the
      smaller step then wins: the paper's averaging);
   e. among those, the lowest predicted largest error over the tolerance (where the noise is quiet: else the
      largest error is the noise's), then the smaller step.

Every number above is a field of :class:`StepSettings`; what a run records of
the state is :meth:`StepState.to_row`, and exactly that is what a resume loads.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Callable

import numpy as np

from ilc.learning.predictor import Prediction, Predictor

#: what the judge can say of the step that produced a cycle
VERDICTS = {
    "first": "no prediction to judge by (the first learned cycle): the trial is the base",
    "trust": "the step did about what was predicted: the radius stays",
    "expand": "the step did what was predicted and used the whole radius: the radius doubles",
    "shrink": "the step gained less than shrink_below of its prediction: the radius halves, re-linearised",
    "reject": "the step raised J beyond noise: undone (the base stays), the radius a quarter of the step",
    "refresh": "a rise that a smaller step cannot avoid (at min_radius or after max_rejects): the trial is the "
               "base, re-linearised along it",
    "changed": "the trial missed its prediction by more than the step could explain: the machine changed; the "
               "trial is the base, the radius stays, re-linearised along it",
}
#: what the selector can send
PROPOSALS = {
    "optimal": "the norm-optimal step (eq. 13) at or below the trust radius, refined on the model",
    "fixed": "the paper's fixed step (fixed_eta, halved where the pressure bound asks)",
    "tolerance": "the step with the weights raised where the error nears the tolerance",
    "keep": "the feedforward kept (a base within the tolerance that no step improves)",
    "none": "no step is feasible (every one above the pressure bound): the feedforward kept",
}


@dataclass(frozen=True)
class StepSettings:
    """The tunables of the step control, each with its unit (from ``ilc.line_search``)."""

    candidates: tuple = (1.0, 0.5, 0.25, 0.15, 0.08)
    """Step sizes eta (fraction of the norm-optimal step, 1) tried at or below the radius."""
    model_iterations: int = 3
    """Gauss-Newton steps on the model per cycle while its prediction is far from the tolerance (count)."""
    fixed_eta: float = 0.15
    """The paper's fixed step (fraction, 1): always a candidate."""
    min_decrease: float = 0.01
    """Predicted J within this fraction of the base's J counts as equal (1): what the prediction cannot see."""
    min_radius: float = 0.04
    """The smallest trust radius (fraction, 1); a rise at it is no reason to shrink further."""
    shrink_below: float = 0.25
    """Trust-region ratio rho below which the radius halves (1)."""
    expand_above: float = 0.75
    """Trust-region ratio rho above which a step at the radius doubles it (1)."""
    change_ratio: float = 1.0
    """A miss of the prediction larger than this times the step's predicted change: the machine changed (1)."""
    max_rejects: int = 2
    """Rejected cycles in a row before the next rise is taken as the base (count)."""
    small_step: float = 0.5
    """A step that changed the feedforward by at most this share of it (RMS, 1) is small: only after a small step
    can a miss be the machine's (a large one may have been answered otherwise than the model said)."""
    relinearise_change: float = 0.1
    """Outside the tolerance the model is re-linearised along a trial whose J differs from that of the trial last
    linearised along by more than this fraction (1)."""
    noise: bool = True
    """Correct the predicted J for the sensor noise a step learns."""

    def __post_init__(self):
        for f in ("fixed_eta", "min_radius"):
            v = getattr(self, f)
            if not 0 < v <= 1:
                raise ValueError(f"StepSettings.{f}: expected a fraction in (0, 1], found {v!r}")
        if not 0 < self.shrink_below < self.expand_above < 1:
            raise ValueError(f"StepSettings: expected 0 < shrink_below < expand_above < 1, found "
                             f"{self.shrink_below!r} and {self.expand_above!r}")
        if not 0 < self.small_step:
            raise ValueError(f"StepSettings.small_step: expected > 0, found {self.small_step!r}")
        if not self.change_ratio > 0:
            raise ValueError(f"StepSettings.change_ratio: expected > 0, found {self.change_ratio!r}")

    @classmethod
    def from_campaign(cls, line_search) -> StepSettings:
        """From a campaign's ``ilc.line_search`` (:class:`ilc.campaign.resolved.LineSearch`)."""
        ls = line_search
        return cls(candidates=tuple(sorted({float(c) for c in ls.candidates}, reverse=True)),
                   model_iterations=int(ls.model_iterations), fixed_eta=float(ls.fixed_eta),
                   min_decrease=float(ls.min_decrease), change_ratio=float(ls.change_ratio), noise=bool(ls.noise))


@dataclass(frozen=True)
class StepState:
    """What the step control carries from one cycle to the next; a run's summary row holds it whole."""

    radius: float = 1.0            #: trust radius (fraction of the norm-optimal step)
    base_cycle: int = 0            #: the cycle the next step starts from (0: none yet)
    gain_x: float = 1.0            #: first-order modifier on the model's change of x
    gain_p: float = 1.0            #: ... of p
    peak_rise: float = 1.0         #: the plant's peak rise over the predicted one (kappa)
    peak_own: float = 0.0          #: 1: the peak is judged peak by peak too
    p_backoff_bar: float = 0.0     #: bar, what the ceiling is lowered by (measured above predicted)
    rejects: int = 0               #: rejected cycles in a row
    changes: int = 0               #: cycles in a row the machine changed
    trend_cycle: int = 0           #: the last cycle whose own change of the machine was measured (0: none)
    trend_base: int = 0            #: the base that cycle's step started from
    trend_gain_x: float = 1.0      #: the gain its prediction was made with, x
    trend_gain_p: float = 1.0      #: ... and p
    trend_scale: float = 0.0       #: the share of that cycle's change predicted to repeat (0: no trend)
    miss: float = 0.0              #: the last judged cycle's miss of its prediction (weighted squares)
    verdict: str = ""              #: :data:`VERDICTS` of the cycle that produced this state
    proposal: str = ""             #: :data:`PROPOSALS` of the step sent
    eta: float = float("nan")      #: its size
    J_pred: float = float("nan")   #: its predicted J
    p_pred_bar: float = float("nan")   #: bar, its predicted peak pressure

    def to_row(self) -> dict:
        """The summary columns (:data:`STATE_COLUMNS`)."""
        return asdict(self)

    @classmethod
    def from_row(cls, row) -> StepState:
        """The state a run recorded (a summary row, a mapping or a pandas Series); a row without every column
        is a :class:`KeyError` naming the missing ones."""
        missing = [f.name for f in fields(cls) if f.name not in row]
        if missing:
            raise KeyError(", ".join(missing))
        out = {}
        for f in fields(cls):
            v = row[f.name]
            if f.type == "str":
                out[f.name] = "" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)
            else:
                out[f.name] = int(v) if f.type == "int" else float(v)
        return cls(**out)


#: the state's fields, in order
STATE_COLUMNS = tuple(f.name for f in fields(StepState))
#: the summary's step-control columns (the others, eta and the gains, are the summary's own)
CONTROL_COLUMNS = tuple(n for n in STATE_COLUMNS if n not in ("eta", "gain_x", "gain_p"))


@dataclass(frozen=True)
class StepContext:
    """What one cycle's choice is made from (built once per cycle)."""

    J_base: float                  #: the base's measured J
    excess_base: float             #: its largest error over the tolerance (<= 1: within)
    radius: float                  #: the trust radius in force
    J_far: float                   #: above this predicted J, the model is iterated on (Gauss-Newton)
    #: the sensor noise is well below the tolerance (4 sigma under half of it): the largest error is the signal's,
    #: not the noise's, and aiming at it means something
    quiet: bool = True
    #: J of the sensor noise alone (sigma^2 sum w): predictions closer than this are the noise's to tell apart
    noise_cost: float = 0.0

    @property
    def within(self) -> bool:
        return self.excess_base <= 1.0


@dataclass(frozen=True)
class Judgement:
    """What the measured cycle says of the step that produced it (:func:`judge`)."""

    verdict: str      #: :data:`VERDICTS`
    accepted: bool    #: the trial is the next base
    radius: float     #: the trust radius for the next step
    ratio: float      #: measured over predicted decrease of J (NaN where not computed)

    @property
    def changed(self) -> bool:
        return self.verdict == "changed"

    @property
    def refresh(self) -> bool:
        """The model is re-linearised along the trial."""
        return self.verdict in ("shrink", "refresh", "changed")


def unexplained(miss: tuple[np.ndarray, np.ndarray], change: tuple[np.ndarray, np.ndarray], w_x: np.ndarray,
                w_p: np.ndarray) -> float:
    r"""The part of a prediction's miss :math:`r` that its step's change :math:`\Delta` cannot explain: the weighted
    square norm of :math:`r - \beta \Delta`, :math:`\beta = \langle r, \Delta\rangle_W / \lVert\Delta\rVert_W^2`.

    A model whose gain is wrong misses along the step's own change (a model 50 times too weak misses by 49
    :math:`\Delta`, all of it explained); a machine that changed misses by what it did on its own."""
    dot = float(w_x @ (miss[0] * change[0]) + w_p @ (miss[1] * change[1]))
    nn = float(w_x @ change[0] ** 2 + w_p @ change[1] ** 2)
    beta = dot / nn if nn > 0 else 0.0
    r_x, r_p = miss[0] - beta * change[0], miss[1] - beta * change[1]
    return float(w_x @ r_x ** 2 + w_p @ r_p ** 2)


def machine_change(e, e_hat, e0, trend, w_x: np.ndarray, w_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The machine's own change of the errors in the cycle just measured (mm, bar): the measured errors ``e`` less
    the predicted ``e_hat`` made without the trend ``trend`` (None: none).  A model's gain error is in it too,
    but repeats only where the steps do; :func:`repeats` keeps what repeats.  Each argument is a pair ``(x, p)``;
    ``e0`` (the errors predicted without the step) and the weights are for the signature's symmetry with
    :func:`unexplained`."""
    t = trend if trend is not None else (0.0, 0.0)
    return e[0] - (e_hat[0] - t[0]), e[1] - (e_hat[1] - t[1])


def repeats(own, last, w_x: np.ndarray, w_p: np.ndarray, floor: float) -> float:
    """The share of the machine's change ``own`` that repeats the change before it, ``last`` (pairs ``(x, p)``):
    the weighted projection of ``last`` on ``own`` over its square norm, in [0, 1]; 0 where there was none before
    or the change's weighted square norm is within ``floor`` (what noise explains)."""
    n = float(w_x @ own[0] ** 2 + w_p @ own[1] ** 2)
    if last is None or not n > floor:
        return 0.0
    dot = float(w_x @ (own[0] * last[0]) + w_p @ (own[1] * last[1]))
    return float(np.clip(dot / n, 0.0, 1.0))


def step_share(u: np.ndarray, u_base: np.ndarray) -> float:
    """How much the feedforward ``u`` differs from ``u_base``, as a share of ``u_base`` (RMS; inf from zero)."""
    n = float(np.sqrt(np.mean(np.square(u_base))))
    d = float(np.sqrt(np.mean(np.square(np.asarray(u) - u_base))))
    return d / n if n > 0 else (0.0 if d == 0 else float("inf"))


@dataclass(frozen=True)
class Observation:
    r"""What a measured cycle shows against the prediction made for it (the cost's weighted squares).

    ``J_base``: the J predicted without the step (the base's, plus the trend); ``J_pred``: the step's
    prediction; ``J_new``: measured.  ``change``: the step's predicted change of the errors,
    :math:`\lVert \hat e - e_0 \rVert_W^2`; ``miss``: :math:`\lVert e - \hat e \rVert_W^2`; ``margin``: what
    noise alone moves J and the miss by (at least ``min_decrease`` of J, :func:`judge`); ``unexplained``: the part
    of the miss the step's direction cannot explain (:func:`unexplained`; None: all of it); ``step_share``: how
    much the step changed the feedforward, as a share of it (:func:`step_share`).
    """

    J_base: float
    J_pred: float
    J_new: float
    change: float
    miss: float
    margin: float = 0.0
    unexplained: float | None = None
    step_share: float = 0.0

    @property
    def rose(self) -> bool:
        """J rose beyond what noise explains, and beyond what was predicted (a step predicted to raise J, sent
        because nothing was predicted to lower it, is judged by the rise it was not predicted to make)."""
        return self.J_new > max(self.J_base, self.J_pred) + self.margin


def judge(obs: Observation | None, st: StepState, s: StepSettings) -> Judgement:
    """The verdict on the step that produced a cycle (module docstring, step 1); ``st`` is the state the step
    was sent with (its ``eta``, ``radius``, ``rejects``; ``changes`` > 0: the machine changed the cycle before)."""
    if obs is None or not np.isfinite(obs.J_pred):
        return Judgement("first", True, st.radius, float("nan"))
    floor = max(obs.margin, s.min_decrease * obs.J_base)
    if not st.eta > 0:      # the feedforward was kept: no step to judge, whatever moved is the machine's
        return Judgement("changed" if obs.miss > floor else "trust", True, st.radius, float("nan"))
    if _machine_changed(obs, st, s, floor):
        return Judgement("changed", True, st.radius, float("nan"))
    if obs.rose:
        if st.eta > s.min_radius * (1 + 1e-9) and st.rejects < s.max_rejects:
            return Judgement("reject", False, max(s.min_radius, 0.25 * st.eta), float("nan"))
        cut = 0.5 * min(st.radius, max(st.eta, s.min_radius))
        return Judgement("refresh", True, max(s.min_radius, cut), float("nan"))
    return _trust_region(obs, st, s, floor)


def _machine_changed(obs: Observation, st: StepState, s: StepSettings, floor: float) -> bool:
    """After a small step and above its prediction, a miss its direction cannot explain beyond ``change_ratio`` x
    (its change plus the
    miss of the cycle before: what the model gets wrong anyway), or a rise that misses its prediction right after
    the machine changed (a change goes on)."""
    if obs.step_share > s.small_step or not obs.J_new > obs.J_pred:
        return False        # (a miss below the prediction is good news: the trust region judges it)
    own = obs.miss if obs.unexplained is None else obs.unexplained
    return own > s.change_ratio * (obs.change + st.miss) + floor or (st.changes > 0 and obs.rose and obs.miss > floor)


def _trust_region(obs: Observation, st: StepState, s: StepSettings, floor: float) -> Judgement:
    """Nocedal and Wright, Alg. 4.1: the ratio of the measured to the predicted decrease sets the radius."""
    predicted, actual = obs.J_base - obs.J_pred, obs.J_base - obs.J_new
    ratio = actual / predicted if predicted > 0 else float("nan")
    whole = st.radius >= 1.0
    if predicted <= floor:      # a step predicted to gain (next to) nothing: judged by the rise alone
        grow = actual > floor and not whole
        return Judgement("expand" if grow else "trust", True, min(1.0, 2.0 * st.radius) if grow else st.radius,
                         ratio)
    if ratio < s.shrink_below:
        return Judgement("shrink", True, max(s.min_radius, 0.5 * min(st.radius, st.eta)), ratio)
    if ratio > s.expand_above and st.eta >= 0.99 * st.radius and not whole:
        return Judgement("expand", True, min(1.0, 2.0 * st.radius), ratio)
    return Judgement("trust", True, st.radius, ratio)


@dataclass(frozen=True)
class Candidate:
    """A proposal and its prediction."""

    proposal: str           #: :data:`PROPOSALS`
    eta: float              #: its size (0: keep)
    prediction: Prediction


def select(ctx: StepContext, cands: list[Candidate], s: StepSettings) -> Candidate | None:
    """The candidate of the lowest merit (module docstring, step 4); None where none is feasible."""
    pool = [c for c in cands if c.prediction.feasible]
    if not pool:
        return None
    keep = min((c.prediction.J for c in pool if c.eta == 0), default=np.inf)
    band = max(s.min_decrease * ctx.J_base, ctx.noise_cost)
    if ctx.within:
        pool = _prefer(pool, lambda p: p.excess <= 1.0 and p.J <= keep)
    else:       # a step not predicted to raise J (beyond a tie), within if any is; else at worst the fixed one
        calm = lambda c: c.eta > 0 and c.prediction.J <= keep + band   # noqa: E731
        pool = _first_of(pool, lambda c: ctx.quiet and calm(c) and c.prediction.excess <= 1.0, calm,
                         lambda c: c.proposal == "fixed", lambda c: c.eta > 0)
    pool = _prefer(pool, lambda p: p.keeps_switch)
    J_best = min(c.prediction.J for c in pool)
    pool = [c for c in pool if c.prediction.J <= J_best + band]
    # the excess compared to a hundredth of the tolerance: closer is a tie, which the smaller step breaks; where
    # the largest error is the noise's, the smaller step alone (the paper's averaging)
    return min(pool, key=lambda c: (round(c.prediction.excess, 2) if ctx.quiet else 0.0, c.eta))


def _prefer(pool: list[Candidate], good: Callable[[Prediction], bool]) -> list[Candidate]:
    """The candidates whose prediction is ``good``, if any; else all of them."""
    return _first_of(pool, lambda c: good(c.prediction))


def _first_of(pool: list[Candidate], *tests: Callable[[Candidate], bool]) -> list[Candidate]:
    """The candidates that pass the first of ``tests`` any candidate passes; else all of them."""
    for test in tests:
        chosen = [c for c in pool if test(c)]
        if chosen:
            return chosen
    return pool


def etas(radius: float, s: StepSettings) -> list[float]:
    """The norm-optimal step's sizes: the radius and the candidates below it, largest first."""
    return [min(radius, 1.0)] + [c for c in s.candidates if c < radius * (1 - 1e-9)]


def along(predictor: Predictor, u0: np.ndarray, d: np.ndarray, sizes, name: str, offset: float = 0.0) -> list:
    """Candidates ``u0 + eta d`` for ``eta`` in ``sizes`` (largest first), stopping once one is predicted worse
    than the one before it after a feasible one (J is unimodal along a direction to first order)."""
    out, prev = [], None
    for eta in sizes:
        c = Candidate(name, offset + eta, predictor.predict(u0 + eta * d, offset + eta))
        out.append(c)
        J = c.prediction.J
        if prev is not None and J > prev and any(o.prediction.feasible for o in out[:-1]):
            break
        prev = J
    return out


def propose(ctx: StepContext, predictor: Predictor, u_base: np.ndarray, directions: list[np.ndarray],
            tolerance_direction: Callable[[], np.ndarray] | None, s: StepSettings) -> list[Candidate]:
    """Every proposal of one cycle with its prediction (module docstring, step 3), before refinement.  The
    tolerance step is proposed where no other candidate is predicted within the tolerance without raising J
    beyond a tie (it aims at nothing else); a candidate the predictor has seen is not run on the model again."""
    cands = []
    for d in directions:
        cands += along(predictor, u_base, d, etas(ctx.radius, s), "optimal")
    f = s.fixed_eta
    for k in range(3):          # halved while the pressure bound refuses it
        cands.append(Candidate("fixed", f / 2 ** k, predictor.predict(u_base + f / 2 ** k * directions[0], f / 2 ** k)))
        if cands[-1].prediction.feasible:
            break
    keep = predictor.predict(u_base, 0.0).J       # (the base itself: no model trial)
    band = max(s.min_decrease * ctx.J_base, ctx.noise_cost)
    if tolerance_direction is not None and not any(c.prediction.feasible and c.prediction.excess <= 1.0
                                                   and c.prediction.J <= keep + band for c in cands):
        d_t = tolerance_direction()
        cands += along(predictor, u_base, d_t, sorted({*etas(ctx.radius, s), f, s.min_radius}, reverse=True),
                       "tolerance")
    cands.append(Candidate("keep", 0.0, predictor.predict(u_base, 0.0)))
    return cands


def refine(ctx: StepContext, predictor: Predictor, cands: list[Candidate],
           step_along: Callable[[Prediction, bool], np.ndarray] | None, s: StepSettings) -> list[Candidate]:
    """Gauss-Newton on the model, while the trust radius is whole: from a norm-optimal candidate, while its
    predicted J is above ``ctx.J_far``, a further step linearised along its model trial, kept while it lowers that J
    by ``min_decrease`` (``model_iterations`` steps at most).  Two chains: from the candidate of the lowest
    predicted J, whose iterates may pass above the pressure bound (only the model sees them: the first overshoot,
    the last converge), and, unless the first ended within it, from the lowest feasible one, through feasible
    iterates only, each step solved within the update's limits (``step_along(prediction, True)``: the ceiling's
    QP).  The new candidates, in order; the selector's feasibility test decides which may be sent."""
    if ctx.radius < 1.0 or step_along is None:
        return []       # the model is iterated on only where the machine has confirmed it to the full step
    runs = [c for c in cands if c.proposal == "optimal" and np.isfinite(c.prediction.J)]
    out = _chain(ctx, predictor, min(runs, key=lambda c: c.prediction.J, default=None), step_along, False, s)
    if not (out and out[-1].prediction.feasible):
        feasible = [c for c in runs if c.prediction.feasible]
        out += _chain(ctx, predictor, min(feasible, key=lambda c: c.prediction.J, default=None), step_along, True, s)
    return out


def _chain(ctx: StepContext, predictor: Predictor, best: Candidate | None, step_along, within: bool,
           s: StepSettings) -> list[Candidate]:
    """One chain of :func:`refine` from ``best``; ``within``: its iterates feasible and solved within the limits.
    A free chain goes on for up to ``model_iterations - 1`` more steps while its last iterate is above the bound."""
    out, n = [], s.model_iterations - 1
    for k in range(2 * n):      # up to as many again while no iterate is within the bound (they converge to it)
        if best is None or not best.prediction.J > ctx.J_far or (k >= n and (within or best.prediction.feasible)):
            break
        d = step_along(best.prediction, within)
        if d is None:       # no step from there (a QP without a solution)
            break
        nxt = [c for c in along(predictor, best.prediction.u, d, etas(ctx.radius, s), "optimal", best.eta)
               if np.isfinite(c.prediction.J) and (c.prediction.feasible or not within)]
        top = min(nxt, key=lambda c: c.prediction.J, default=None)
        if top is None or not top.prediction.J < (1.0 - s.min_decrease) * best.prediction.J:
            break
        best = replace(top, eta=best.eta)     # the size of the first step: the radius it was chosen within
        out.append(best)
    return out
