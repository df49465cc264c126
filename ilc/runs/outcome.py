"""Why a run stopped: one status with its message, decided by the runner and read by everyone else.

The runner (:func:`ilc.runs.runner.run_campaign`) decides it once, where it
happens, and writes it twice into the store: on the row of the cycle the run
stopped at (the summary's ``outcome`` column) and into ``meta.json``
(``outcome``, with the message).  A resume, a branch, ``ilc check``, a sweep's
variant record and the CLI read it back (:func:`recorded`), never re-derive it
from the numbers: a ``divergence_cycles: 3`` run whose last cycle ended above
the factor but that finished its cycles is ``completed``, and resumes.

=================  ===========================================================
``completed``      every cycle asked for ran
``diverged``       the divergence guard stopped learning (``ilc.divergence``)
``trial_failed``   a trial failed (integration, non-finite outputs, the FMU)
``learning_failed``  a learning step failed (the linearisation, the solver)
``interrupted``    the run did not finish (Ctrl-C, a kill, a crash of the
                   process, or it is still running)
=================  ===========================================================
"""

from __future__ import annotations

from dataclasses import dataclass

COMPLETED = "completed"
DIVERGED = "diverged"
TRIAL_FAILED = "trial_failed"
LEARNING_FAILED = "learning_failed"
INTERRUPTED = "interrupted"
STATUSES = (COMPLETED, DIVERGED, TRIAL_FAILED, LEARNING_FAILED, INTERRUPTED)
#: the key in meta.json
META_KEY = "outcome"
#: written into meta.json when a run starts, so a process killed with SIGKILL reads as interrupted
_RUNNING = "running"


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended: :attr:`status` (one of :data:`STATUSES`), the message, and the cycle it stopped at."""

    status: str
    message: str = ""
    cycle: int | None = None    #: the last cycle stored (None: none)

    def __post_init__(self):
        if self.status not in STATUSES:
            raise ValueError(f"run outcome: expected one of {', '.join(STATUSES)}, found {self.status!r}")

    @property
    def completed(self) -> bool:
        return self.status == COMPLETED

    @property
    def continuable(self) -> bool:
        """Whether a resume or a branch may carry on from it: completed (to more cycles) or interrupted."""
        return self.status in (COMPLETED, INTERRUPTED)

    def to_dict(self) -> dict:
        return {"status": self.status, "message": self.message, "cycle": self.cycle}

    @classmethod
    def from_dict(cls, d: dict) -> "RunOutcome":
        status = d.get("status")
        if status == _RUNNING:
            return cls(INTERRUPTED, "the run did not finish: it was killed, or it is still running",
                       d.get("cycle"))
        return cls(str(status), str(d.get("message") or ""), d.get("cycle"))


def running() -> dict:
    """What meta.json says while the run runs."""
    return {"status": _RUNNING, "message": "", "cycle": None}


def recorded(meta: dict, summary) -> RunOutcome:
    """The outcome a store recorded: ``meta.json``'s, or for a run from before outcomes were
    recorded, what its last row says (a failed trial or learning step; else interrupted)."""
    if isinstance(meta.get(META_KEY), dict):
        return RunOutcome.from_dict(meta[META_KEY])
    n = len(summary)
    if not n:
        return RunOutcome(INTERRUPTED, "no cycle was stored", None)
    status = str(summary["status"].iloc[-1])
    if status == LEARNING_FAILED:
        return RunOutcome(LEARNING_FAILED, f"cycle {n}: its learning step failed", n)
    if status != "ok":
        return RunOutcome(TRIAL_FAILED, f"cycle {n} ended with status {status}", n)
    return RunOutcome(INTERRUPTED, "the run recorded no outcome (it was made by an older version)", n)
