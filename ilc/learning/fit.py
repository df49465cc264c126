"""The learning model fitted to the machine (``model.fit``): grey-box identification from cycle 1.

The step control predicts the machine by the model's change (measured
errors less the model's predicted change, :mod:`ilc.learning.correction`).
Where the machine answers a change of the feedforward differently from the
model (a drive twice as slow, a softer melt) no rule built on that
prediction can hold a ceiling 1 bar above the reference: the overshoot after
the switch-over rises 2-5 times what the model predicts for it, with no
sign of it in the steps before (docs/learning.md).  The remedy is a better
model, and cycle 1 is the data to build it from: the machine's closed loop
with the feedforward it was given.

:func:`fit_model` chooses the named parameters ``theta`` (each a factor
on its nominal value, searched in log space within ``1/range .. range``)
that make the model's closed-loop trial with cycle 1's feedforward show the
machine's measured outputs:

.. math::

    \\min_\\theta \\; \\sum_k \\Big(\\frac{x_{model,k}(\\theta) - x_k}{0.1\\,mm}\\Big)^2
                    + \\Big(\\frac{p_{model,k}(\\theta) - p_k}{1\\,bar}\\Big)^2

(the residuals in units of the paper's tolerance), by
:func:`scipy.optimize.least_squares` (trust-region reflective, finite
differences): 30-60 model trials, under a second.  Every linearisation and
every candidate step after that runs on the fitted parameters.

A fit that does not lower the misfit, or still misses cycle 1 by more than
the tolerance (RMS; or twice the sensor noise where that is more), is not
used: the machine differs in a part the fit does not name, and a model
fitted in the wrong parts predicts a step worse than the nominal one (a
cavity 10 % larger: 0.46 mm and 2.3 bar left after the fit, the drive's
time constant at its range, and the 98 bar ceiling broken by 7.6 bar
against 4.0 on the model as given).  One whose parameter ends at its range
is used but says so.  The fit
is deterministic in the stored cycle 1, so a resumed run fits again and
gets the same bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ilc.errors import LearningError
from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM
from ilc.learning.correction import noise_sigma
from ilc.loop.trial import TrialResult, run_trial
from ilc.units import TO_ENG

__all__ = ["ModelFit", "apart_fit", "default_fit", "fit_model", "fits_planned", "nominal_values", "stored_fit",
           "APART_FIT_PARAMETERS", "DEFAULT_FIT_PARAMETERS", "FIT_FILE"]

#: the run directory's record of the fit (written by the runner)
FIT_FILE = "model_fit.json"
#: relative step of the finite differences, in log space (the trial is smooth in its parameters to ~1e-9)
DIFF_STEP = 1e-3
#: a parameter this close (in log space) to the end of its range is reported as at its bound
AT_BOUND = 1e-3
#: what eta auto fits under ilc.constraints.p_max when model.fit is absent (:func:`default_fit`), of those the
#: model's FMU has: the drive's dynamics, the melt, the oil and the pump (displacement and leakage), the parts a
#: machine builder knows least on a new machine; friction, nozzle, motor gain, cavity, flow index and mass stay
#: nominal
DEFAULT_FIT_PARAMETERS = ("drive.T_0", "drive.T_1", "mould.K_melt", "chamber.K_prime", "pump.V_g", "pump.G_p")
#: why a fit was made without model.fit (:func:`default_fit`), as the log line and the report say it
DEFAULT_FIT_WHY = ("by default: eta auto under ilc.constraints.p_max on a model that is not the machine's; "
                   "model.fit: false learns on the model as given")
#: why a fit was made without model.fit and without a ceiling (:func:`default_fit`)
FREE_FIT_WHY = DEFAULT_FIT_WHY.replace(" under ilc.constraints.p_max", "")
#: what eta auto fits when the model switches over apart from the machine and model.fit is absent
#: (:func:`apart_fit`): the default fit's parameters and the cavity, which fills at another time on another mould
APART_FIT_PARAMETERS = DEFAULT_FIT_PARAMETERS + ("mould.V_cav",)
#: why that fit was made
APART_FIT_WHY = ("by default: eta auto on a model that switches over apart from the machine; "
                 "model.fit: false refuses to learn on it")


@dataclass(frozen=True)
class ModelFit:
    """What the fit found: SI values by campaign name, and the misfit (RMS, mm and bar) before and after."""

    cycle: int
    nominal: dict[str, float]
    fitted: dict[str, float]
    rms_before: tuple[float, float]
    rms_after: tuple[float, float]
    trials: int
    used: bool
    at_bound: tuple[str, ...] = field(default=())
    message: str = ""
    default: str = ""    #: why the fit was made without model.fit (:func:`default_fit`, :func:`apart_fit`), or ""

    def factors(self) -> dict[str, float]:
        return {k: self.fitted[k] / self.nominal[k] for k in self.nominal}

    def to_dict(self) -> dict:
        return {"cycle": self.cycle, "used": self.used, "nominal": self.nominal, "fitted": self.fitted,
                "factor": self.factors(), "rms_before_mm_bar": list(self.rms_before),
                "rms_after_mm_bar": list(self.rms_after), "trials": self.trials, "at_bound": list(self.at_bound),
                "message": self.message, "default": self.default}

    @classmethod
    def from_dict(cls, d: dict) -> "ModelFit":
        """The inverse of :meth:`to_dict` (a run's ``model_fit.json``)."""
        why = d.get("default", "")      # a run stored before the reason was kept: a bool, true under a ceiling
        why = DEFAULT_FIT_WHY if why is True else why or ""
        return cls(d["cycle"], d["nominal"], d["fitted"], tuple(d["rms_before_mm_bar"]), tuple(d["rms_after_mm_bar"]),
                   d["trials"], d["used"], tuple(d["at_bound"]), d["message"], why)

    def line(self) -> str:
        """One line for the run's log: ``model.fit`` (and why, for the default fit), then :meth:`text`."""
        key = f"model.fit ({self.default})" if self.default else "model.fit"
        return f"{key}: {self.text()}"

    def text(self) -> str:
        """What the fit found, or why it is not used."""
        if not self.used:
            return self.message
        parts = ", ".join(f"{k} x{v:.3g}" for k, v in self.factors().items())
        (bx, bp), (ax, ap) = self.rms_before, self.rms_after
        return (f"the model fitted to cycle {self.cycle}: {parts}; misfit (RMS) {bx:.3g} mm, "
                f"{bp:.3g} bar -> {ax:.3g} mm, {ap:.3g} bar ({self.trials} model trials)" + self.message)


def stored_fit(store) -> dict | None:
    """A run directory's ``model_fit.json`` (:meth:`ModelFit.to_dict`), or None (no fit, or a run in memory)."""
    path = getattr(store, "path", None)
    return store.read_json(FIT_FILE) if path is not None and (path / FIT_FILE).is_file() else None


def default_fit(campaign):
    """The :class:`~ilc.campaign.resolved.FitSpec` the learner fits with: ``model.fit`` as written (None for
    ``model.fit: false``); absent, with eta auto on a model that is not the machine's, those of
    :data:`DEFAULT_FIT_PARAMETERS` the model has (a real parameter with a finite, non-zero value: its own, the
    mould's or the FMU's start), and None otherwise or if it has none of them.

    Why by default: on such a model the peak of a large step is predicted to within a few bar only, and the
    ceiling is a safety limit; fitted to cycle 1 no held-out point of the benchmark broke its ceiling by more than
    0.5 bar, as given two did, by up to 1.6 bar.  Without a ceiling the model's errors cost cycles and rises:
    fitted, the benchmark's drives x0.5-x2 and melts +15-30 % are within the tolerance 2-4 cycles sooner, and
    the rise of J on a melt 30 % softer (+6.4 %, the model's error in the packing phase) is gone
    (docs/learning.md).  A fit that does not match cycle 1 is not used (:func:`fit_model`), and the run says so."""
    spec = campaign.model_fit
    if spec is not None:
        return spec if spec.parameters else None
    cons = campaign.ilc.constraints
    ceiling = cons is not None and cons.p_max is not None
    return _default_spec(campaign, DEFAULT_FIT_PARAMETERS, DEFAULT_FIT_WHY if ceiling else FREE_FIT_WHY)


def apart_fit(campaign):
    """The :class:`~ilc.campaign.resolved.FitSpec` eta auto fits with when the model switches over apart from the
    machine on cycle 1 (``ilc.learning.policy.switch_apart``): absent ``model.fit``, those of
    :data:`APART_FIT_PARAMETERS` the model has, if the cavity is one of them; else None (the run is refused).

    A model apart from the machine cannot predict the machine's peak at all (a cavity 10 % smaller: 108.8 bar
    under a 97 bar ceiling); fitted with the cavity every ceiling of the benchmark's cavity set held
    (docs/learning.md).  ``model.fit`` as written is the user's: it is not widened."""
    if campaign.model_fit is not None:
        return None
    spec = _default_spec(campaign, APART_FIT_PARAMETERS, APART_FIT_WHY)
    return spec if spec is not None and "mould.V_cav" in spec.parameters else None


def fits_planned(campaign) -> list[str]:
    """What a run of ``campaign`` fits to its first cycle without being told, one sentence each (for ``ilc
    validate``): the default fit (:func:`default_fit`), and the fit with the cavity should the
    model switch over apart from the machine (:func:`apart_fit`, known only once cycle 1 has run)."""
    out = []
    spec = default_fit(campaign)
    if spec is not None and spec.default:
        out.append(f"eta auto fits {', '.join(spec.parameters)} to cycle 1 ({spec.default})")
    spec = apart_fit(campaign)
    if spec is not None:
        out.append(f"should the learning model switch over apart from the machine on cycle 1, eta auto fits "
                   f"{', '.join(spec.parameters)} to it ({spec.default})")
    return out


def _default_spec(campaign, candidates, why):
    """A default fit (eta auto, a model that is not the machine's) of those ``candidates`` the model has."""
    from ilc.campaign.resolved import FitSpec
    from ilc.campaign.schema import DEFAULT_FIT_RANGE
    from ilc.plant.description import FmuDescription, VarSpec

    model = campaign.model
    if campaign.ilc.eta != "auto" or model == campaign.plant:
        return None
    desc, names = None, []
    for name in candidates:
        if name in model.parameters:
            value = float(model.parameters[name])
            ok = math.isfinite(value) and value != 0
        else:
            desc = desc or FmuDescription(model.fmu, require_model_exchange=False)
            ok = desc.fit_problem((model.parameter_map or {}).get(name, VarSpec(name)).name) is None
        if ok:
            names.append(name)
    return FitSpec(parameters=tuple(names), range=DEFAULT_FIT_RANGE, default=why) if names else None


def nominal_values(model_spec, names) -> dict[str, float]:
    """SI nominal value of each fitted parameter: the model's own (``model.parameters``, the mould's), else
    the FMU's start value; a :class:`LearningError` for one that is zero or not finite (it cannot be scaled)."""
    from ilc.plant.description import FmuDescription

    out, desc = {}, None
    for name in names:
        if name in model_spec.parameters:
            value = float(model_spec.parameters[name])
        else:
            desc = desc or FmuDescription(model_spec.fmu, require_model_exchange=False)
            value = desc.start_si(name, model_spec.parameter_map)
        if not (math.isfinite(value) and value != 0):
            raise LearningError(f"model.fit.parameters: expected {name} to have a finite, non-zero nominal value "
                                f"(the fit scales it), found {value:g}; set it under model.parameters")
        out[name] = value
    return out


def _rms(r: np.ndarray, n: int) -> tuple[float, float]:
    """RMS of the stacked residual's halves, back in mm and bar."""
    return (float(np.sqrt(np.mean(r[:n] ** 2))) * E_X_TOL_MM, float(np.sqrt(np.mean(r[n:] ** 2))) * E_P_TOL_BAR)


def fit_model(model, controller, ref, trial: TrialResult, parameters: dict[str, float],
              nominal: dict[str, float], span: float, cycle: int = 1, default: str = "") -> ModelFit:
    """Fit ``nominal``'s parameters of ``model`` (the others as in ``parameters``, SI) to the measured ``trial``
    (``default``: why the fit was made without model.fit, which its record and log line say)."""
    from scipy.optimize import least_squares

    names = list(nominal)
    N = len(trial.u_ff)
    x_meas, p_meas = trial.x[1:], trial.p[1:]
    trials = [0]
    failed = np.full(2 * N, 1e6)     # a trial the model fails is far from the machine: the step is refused

    def values(theta: np.ndarray) -> dict[str, float]:
        return {**parameters, **{k: nominal[k] * math.exp(v) for k, v in zip(names, theta)}}

    def residual(theta: np.ndarray) -> np.ndarray:
        trials[0] += 1
        m = run_trial(model, controller, ref.t, ref.w_x, ref.w_p, trial.u_ff, parameters=values(theta))
        if not m.ok or not (np.all(np.isfinite(m.x)) and np.all(np.isfinite(m.p))):
            return failed
        return np.concatenate([(m.x[1:] - x_meas) * TO_ENG["x"] / E_X_TOL_MM,
                               (m.p[1:] - p_meas) * TO_ENG["p"] / E_P_TOL_BAR])

    r0 = residual(np.zeros(len(names)))
    before = _rms(r0, N)
    lim = math.log(span)
    sol = least_squares(residual, np.zeros(len(names)), bounds=(-lim, lim), diff_step=DIFF_STEP, method="trf",
                        x_scale=1.0)
    after = _rms(sol.fun, N)
    fitted = values(sol.x)
    fitted = {k: fitted[k] for k in names}
    at_bound = tuple(k for k, v in zip(names, sol.x) if abs(abs(v) - lim) < AT_BOUND)
    if not float(sol.fun @ sol.fun) < float(r0 @ r0):
        return ModelFit(cycle, nominal, dict(nominal), before, before, trials[0], False, default=default,
                        message=f"no values of {', '.join(names)} within x1/{span:g}..x{span:g} fit cycle {cycle} "
                                "better than the model's own: the model is used as given")
    note = ("; at the end of its range (model.fit.range): " + ", ".join(at_bound)
            + ": the machine differs from the model by more, or in another part") if at_bound else ""
    # what a model of the machine should miss it by: the tolerance, or twice the sensor noise where that is more
    allowed = (max(E_X_TOL_MM, 2.0 * noise_sigma(x_meas * TO_ENG["x"])),
               max(E_P_TOL_BAR, 2.0 * noise_sigma(p_meas * TO_ENG["p"])))
    if after[0] > allowed[0] or after[1] > allowed[1]:
        bound = f" (at the end of model.fit.range: {', '.join(at_bound)})" if at_bound else ""
        return ModelFit(cycle, nominal, fitted, before, after, trials[0], False, at_bound, default=default,
                        message=f"the model fitted to cycle {cycle} ("
                                + ", ".join(f"{k} x{fitted[k] / nominal[k]:.3g}" for k in names)
                                + f") still misses it by {after[0]:.3g} mm, {after[1]:.3g} bar (RMS; more than "
                                f"{allowed[0]:.3g} mm, {allowed[1]:.3g} bar): the machine differs in a part "
                                f"model.fit.parameters does not name{bound}; the model is used as given")
    return ModelFit(cycle, nominal, fitted, before, after, trials[0], True, at_bound, note, default)
