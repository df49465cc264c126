"""What each linearisation method needs of the model FMU: one predicate per prerequisite.

The run-time refusals (:func:`ilc.linear.linearise.linearise`,
:func:`~ilc.linear.linearise.lifted_reference`, :mod:`ilc.learning.policy`)
and ``ilc validate`` (:mod:`ilc.campaign.checks`) call the same predicates, so a
campaign that validates is not refused after its first cycle.  Each predicate
returns None when met, else an :class:`Unmet`: where to fix it (the FMU's key,
``ilc.linearisation.method``, ``ilc.linearisation.switch`` or ``ilc.constraints``) and the one-line text
(expected, found, the fix).

The FMU's side is read from its description (:class:`Capabilities`); the only
fact known later is an FMU's time events (``nextEventTime`` after its
initialisation), which the plant passes in at run time.
"""

from __future__ import annotations

from dataclasses import dataclass

#: where an unmet prerequisite is fixed: the linearised FMU's key (plant.fmu or model.fmu), or these
FMU, METHOD, SWITCH, CONSTRAINTS = "fmu", "ilc.linearisation.method", "ilc.linearisation.switch", "ilc.constraints"


@dataclass(frozen=True)
class Capabilities:
    """What the linearised FMU's description says it can do, as the linearisation needs it."""

    name: str                  #: the FMU as messages show it
    cosimulation: bool         #: co-simulation only: no state vector, linearised column by column
    directional: bool          #: model exchange with providesDirectionalDerivative(s)
    save_state: bool           #: canGetAndSetFMUstate of the interface in use
    event_indicators: int      #: numberOfEventIndicators (model exchange)
    step_events: bool          #: needsCompletedIntegratorStep (model exchange)

    @classmethod
    def of(cls, desc) -> "Capabilities":
        """From an :class:`ilc.plant.description.FmuDescription`."""
        me = desc.md.modelExchange
        return cls(name=desc.name, cosimulation=desc.cosimulation_only, directional=desc.provides_directional,
                   save_state=desc.can_save_state,
                   event_indicators=int(desc.md.numberOfEventIndicators or 0) if me is not None else 0,
                   step_events=bool(me.needsCompletedIntegratorStep) if me is not None else False)

    @property
    def events(self) -> bool:
        """Events the description declares (state or step events; time events show at run time)."""
        return not self.cosimulation and (self.event_indicators > 0 or self.step_events)

    def event_text(self, time_events: bool = False) -> str:
        parts = [f"{self.event_indicators} event indicators"] if self.event_indicators else []
        parts += ["time events"] if time_events else []
        parts += ["step events"] if self.step_events else []
        return ", ".join(parts) or "events"


@dataclass(frozen=True)
class Unmet:
    """An unmet prerequisite: ``where`` to fix it (:data:`FMU`, :data:`METHOD`, :data:`CONSTRAINTS`) and why."""

    where: str
    text: str

    def message(self) -> str:
        """The run-time one-line message (validate puts ``text`` at the campaign key instead)."""
        return self.text if self.where == FMU else f"{self.where}: {self.text}"


def cosimulation_without_state(caps: Capabilities, what: str = "plant") -> Unmet | None:
    """Every method: a co-simulation-only FMU is perturbed only through its saved FMU states."""
    if caps.cosimulation and not caps.save_state:
        return Unmet(FMU, f"expected a {what} the learning can linearise, found {caps.name}, a co-simulation-only "
                          "FMU that cannot get and set its state (canGetAndSetFMUstate is false), so it cannot be "
                          "perturbed along a trial; give a model-exchange FMU of the same machine for the "
                          "linearisation: model: {fmu: <model-exchange FMU>}")
    return None


def cosimulation_needs_reference(method: str, caps: Capabilities) -> Unmet | None:
    """``fast`` and ``directional`` perturb a state vector, which a co-simulation-only FMU has not."""
    if caps.cosimulation and caps.save_state and method != "reference":
        return Unmet(METHOD, f"expected reference for {caps.name}, a co-simulation-only FMU (no state vector to "
                             "perturb: it is linearised column by column from its saved state), found "
                             f"{method}; or give a model-exchange FMU for the linearisation under model.fmu")
    return None


def events_without_state(caps: Capabilities, time_events: bool = False) -> bool:
    """Every method: along a trial with state or time events the perturbed samples restore the FMU's
    discrete state, which needs canGetAndSetFMUstate (step events alone are watched instead)."""
    return not caps.cosimulation and (caps.event_indicators > 0 or time_events) and not caps.save_state


def events_need_state(caps: Capabilities, time_events: bool = False) -> Unmet | None:
    """:func:`events_without_state` as a problem."""
    if events_without_state(caps, time_events):
        return Unmet(FMU, f"expected a model the learning can linearise, found {caps.name}, which has events "
                          f"({caps.event_text(time_events)}) but cannot get and set its state "
                          "(canGetAndSetFMUstate is not true), so the perturbed samples cannot restore its "
                          "discrete state; re-export the FMU with FMU-state support, or give a smooth FMU for "
                          "the linearisation: model: {fmu: <smooth FMU>}")
    return None


def directional_derivatives(method: str, caps: Capabilities) -> Unmet | None:
    """``directional`` asks the FMU for its directional derivatives."""
    if method == "directional" and not caps.cosimulation and not caps.directional:
        return Unmet(METHOD, f"expected an FMU that provides directional derivatives for directional, found "
                             f"{caps.name}, which does not (providesDirectionalDerivative is not true); "
                             "use ilc.linearisation.method: fast")
    return None


def directional_integrator(method: str, integrator: str, integrator_key: str = "plant.integrator.method"
                           ) -> Unmet | None:
    """``directional`` differentiates the RK4 sample map: the model must be integrated by rk4."""
    if method == "directional" and integrator != "rk4":
        return Unmet(METHOD, f"expected {integrator_key}: rk4 for directional (it differentiates the RK4 sample "
                             f"map), found {integrator}; set {integrator_key}: rk4, or use "
                             "ilc.linearisation.method: fast")
    return None


def directional_events(method: str, caps: Capabilities, events: bool | None = None,
                       time_events: bool = False) -> Unmet | None:
    """``directional`` differentiates the smooth RK4 map: an FMU with events would have them missed.

    ``events``: the plant's own (time events included) at run time; None: the description's."""
    if method == "directional" and not caps.cosimulation and (caps.events if events is None else events):
        return Unmet(METHOD, f"expected a smooth FMU for directional, found {caps.name}, which has events "
                             f"({caps.event_text(time_events)}): directional linearisation differentiates the "
                             "smooth RK4 map and would miss them; use ilc.linearisation.method: fast")
    return None


def cosimulation_switch_aware(switch: str, caps: Capabilities) -> Unmet | None:
    """``switch: aware`` moves the switching instant with the perturbed state, which a co-simulation FMU's
    saved-state columns cannot: they keep the trial's schedule."""
    if switch == "aware" and caps.cosimulation:
        return Unmet(SWITCH, f"expected fixed for {caps.name}, a co-simulation-only FMU (its columns are "
                             "simulated from saved FMU states with the trial's mode schedule, so the switch "
                             "cannot move with the perturbation), found aware; set ilc.linearisation.switch: "
                             "fixed, or give a model-exchange FMU for the linearisation under model.fmu")
    return None


def reference_with_constraints(method: str, constrained: bool) -> Unmet | None:
    """The constrained QP is sparse in the states: it needs a state-space linearisation."""
    if method == "reference" and constrained:
        return Unmet(CONSTRAINTS, "expected a state-space linearisation (the QP is sparse in the states), found "
                                  "ilc.linearisation.method 'reference'; use 'fast' or 'directional'")
    return None


def unmet(method: str, caps: Capabilities, integrator: str, integrator_key: str = "plant.integrator.method",
          what: str = "plant", events: bool | None = None, time_events: bool = False,
          switch: str = "fixed") -> list[Unmet]:
    """Every prerequisite of ``method`` (and of the ``switch`` mode) on the FMU ``caps`` integrated by
    ``integrator`` that is not met."""
    if caps.cosimulation:   # no state vector: only its saved state matters, and then the method
        found = [cosimulation_without_state(caps, what)]
        found += [cosimulation_needs_reference(method, caps), cosimulation_switch_aware(switch, caps)] \
            if found[0] is None else []
    else:
        found = [events_need_state(caps, time_events), directional_derivatives(method, caps),
                 directional_integrator(method, integrator, integrator_key),
                 directional_events(method, caps, events, time_events)]
    return [u for u in found if u is not None]
