"""The exceptions the workbench raises on purpose.

Every message names the object (file, key, variable), what was expected,
what was found and, where there is one, a fix.  The CLI prints the message
in one line and exits 1; the traceback only with ``--debug``.
"""


class IlcError(Exception):
    """Base class of every error the workbench raises deliberately."""


class ModelicaError(IlcError, ValueError):
    """The Modelica source cannot be turned into an FMU (syntax, structure, subset)."""


class FmuError(IlcError, RuntimeError):
    """An FMU cannot be loaded, mapped or stepped."""


class NonFiniteError(FmuError):
    """The FMU's state or outputs became NaN or infinite."""


class FmuTimeoutError(FmuError):
    """An FMU call did not return within its time limit."""


class CampaignError(IlcError, ValueError):
    """A campaign file is invalid.  ``problems`` lists every problem found."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = list(problems)
        n = len(self.problems)
        head = f"{source}: {n} problem{'s' if n != 1 else ''}"
        super().__init__("\n".join([head] + [f"  * {p}" for p in self.problems]))


class TrialError(IlcError, RuntimeError):
    """A trial could not be completed (integration failure, NaN)."""


class LearningError(IlcError, RuntimeError):
    """The learning step produced something that must not be applied (NaN, a singular model)."""


class LinearisationError(IlcError, ValueError):
    """The closed loop cannot be linearised along a trial as asked (no directional derivatives, CVODE, events)."""


class DivergenceError(IlcError, RuntimeError):
    """Learning diverged; everything computed so far is kept on disk."""


class RunError(IlcError, RuntimeError):
    """A run directory is missing, incomplete or inconsistent."""


class MachineError(TrialError):
    """A real machine (OPC UA or a folder exchange) could not be reached, refused us, or never
    sent its shot; the run stops with every completed cycle on disk (docs/machine.md)."""


class LearningWarning(UserWarning):
    """What the learner found during a run that the user should read (the machine changed, learning is flat, ...):
    :attr:`ilc.runs.runner.RunResult.notices` holds each as a value; the Python API also warns with this class."""
