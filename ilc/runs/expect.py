"""What a campaign expects of its run, judged on the run's summary; JUnit XML for CI.

A campaign may state what must hold (its ``expect:`` key, resolved to SI in
:class:`ilc.campaign.resolved.Expectations`)::

    expect:
      within: {x: 0.1 mm, p: 1 bar, by_cycle: 45}   # e_x_max <= x and e_p_max <= p at some cycle <= 45
      final: {J_ex: {below: 0.2}, e_p_max: {below: 0.5 bar}}   # the last cycle's summary values
      monotone_from: 15          # J = J_ex + J_ep never rises from cycle 15 on (learned cycles)
      monotone_slack: 0 %        # ... by more than this fraction of the previous J
      no_failed_trial: true      # every trial ended with status ok

:func:`evaluate` judges these on the summary table (one row per cycle, as
``summary.csv``: ``J_ex`` and ``J_ep`` of eq. 19 in the paper's scaling,
``e_x_max`` in mm, ``e_p_max`` in bar).  It is pure: no files, no FMU, so
it is tested on hand-made tables.  Each expectation gives one
:class:`Outcome`, ``passed``, ``failed`` or ``skipped``: skipped when the
run was shortened (``--cycles``) before the cycle the expectation needs,
so a short try-out of a campaign does not fail on what it never ran to;
a run that *stopped* early (divergence, a failed trial) fails instead.

:func:`junit_xml` and :func:`write_junit` turn outcomes into JUnit XML, one
test case per expectation (``testsuite/testcase/failure``; ``error`` for a
campaign that does not load), which Jenkins and GitLab show as test results.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Sequence


import numpy as np

if TYPE_CHECKING:
    import pandas as pd

from ilc.runs import summary as summary_schema
from ilc.runs.store import atomic_write_text
from ilc.units import TO_ENG

PASSED, FAILED, SKIPPED = "passed", "failed", "skipped"
#: a campaign that could not be loaded or run at all: JUnit ``<error>``, as pytest writes a broken test
ERROR = "error"

#: the summary columns ``final`` may bound: SI -> summary units, and the unit shown
FINAL_COLUMNS = {
    "J_ex": (1.0, summary_schema.unit("J_ex")),   # eq. 19 in the paper's scaling (bare in the campaign)
    "J_ep": (1.0, summary_schema.unit("J_ep")),
    "e_x_max": (TO_ENG["x"], summary_schema.unit("e_x_max")),
    "e_p_max": (TO_ENG["p"], summary_schema.unit("e_p_max")),
}


@dataclass(frozen=True)
class Outcome:
    """How one expectation fared.  ``key`` is its campaign key (``expect.within``)."""

    key: str
    name: str          #: what was expected, in words: the JUnit test-case name
    status: str        #: ``passed``, ``failed``, ``skipped`` or ``error``
    message: str       #: what was found
    time_s: float = 0.0  #: how long it took: the run's wall time for ``run``, the judging for the others

    @property
    def failed(self) -> bool:
        return self.status in (FAILED, ERROR)

    def failure_text(self) -> str:
        """What a CI report shows for a failed one: the bound, then what was found (as pytest's
        ``assert`` message states both sides)."""
        return f"expected {self.name}; found {self.message}"

    def line(self) -> str:
        """One line for a terminal: ``FAILED expect.within: ...: found ...``."""
        return f"{self.status.upper():7s} {self.key}: {self.name}: {self.message}"


def _num(v: float, unit: str = "") -> str:
    return f"{v:.4g}" + (f" {unit}" if unit else "")


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    if name not in df:
        return np.full(len(df), np.nan)
    import pandas as pd

    return pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)


def _learned(df: pd.DataFrame) -> np.ndarray:
    if "learned" not in df:
        return np.ones(len(df), dtype=bool)
    return df["learned"].astype("boolean").fillna(False).to_numpy(dtype=bool)


def _short(n: int, planned: int, stopped: str) -> str | None:
    """Why the run has fewer cycles than the expectations were written for, or None."""
    if n >= planned or stopped:
        return None
    return f"the run has {n} of the campaign's {planned} cycles (a shortened try-out)"


def _within(df, w, planned: int, stopped: str) -> Outcome:
    x_mm, p_bar = w.x * TO_ENG["x"], w.p * TO_ENG["p"]
    name = f"e_x_max <= {_num(x_mm, 'mm')} and e_p_max <= {_num(p_bar, 'bar')} by cycle {w.by_cycle}"
    e_x, e_p = _column(df, "e_x_max"), _column(df, "e_p_max")
    cycles = df["cycle"].to_numpy(dtype=int) if len(df) else np.zeros(0, dtype=int)
    ok = (e_x <= x_mm) & (e_p <= p_bar)            # NaN (a failed trial) is not within
    hits = cycles[ok]
    if hits.size and hits[0] <= w.by_cycle:
        return Outcome("expect.within", name, PASSED, f"first within at cycle {hits[0]}")
    n = len(df)
    if n < w.by_cycle and (why := _short(n, planned, stopped)):
        return Outcome("expect.within", name, SKIPPED, f"{why}; not within up to cycle {n}")
    upto = cycles <= w.by_cycle
    if not upto.any():
        return Outcome("expect.within", name, FAILED, "no cycle completed")
    # the cycle closest to the tolerance, relative to it, says how far off the run is
    closeness = np.fmax(e_x / x_mm if x_mm > 0 else np.inf, e_p / p_bar if p_bar > 0 else np.inf)
    closeness = np.where(np.isfinite(closeness), closeness, np.inf)[upto]
    best = int(np.argmin(closeness))
    found = (f"not within by cycle {min(w.by_cycle, n)}; the closest was cycle {cycles[upto][best]} "
             f"with e_x_max {_num(e_x[upto][best], 'mm')}, e_p_max {_num(e_p[upto][best], 'bar')}")
    if hits.size:
        found += f" (first within at cycle {hits[0]}, later)"
    elif n < w.by_cycle:
        found += f"; the run stopped at cycle {n}"
    return Outcome("expect.within", name, FAILED, found)


def _final(df, final, planned: int, stopped: str) -> list[Outcome]:
    out = []
    for col, (factor, unit) in FINAL_COLUMNS.items():
        bound = getattr(final, col, None)
        if bound is None:
            continue
        key = f"expect.final.{col}"
        parts = []
        if bound.above is not None:
            parts.append(f"above {_num(bound.above * factor, unit)}")
        if bound.below is not None:
            parts.append(f"below {_num(bound.below * factor, unit)}")
        name = f"{col} of the last cycle {' and '.join(parts)}"
        n = len(df)
        if n == 0:
            out.append(Outcome(key, name, FAILED, "no cycle completed"))
            continue
        if why := _short(n, planned, stopped):
            out.append(Outcome(key, name, SKIPPED, why))
            continue
        value = float(_column(df, col)[-1])
        found = f"cycle {int(df['cycle'].iloc[-1])}: {col} = {_num(value, unit)}"
        ok = (math.isfinite(value)
              and (bound.below is None or value < bound.below * factor)
              and (bound.above is None or value > bound.above * factor))
        out.append(Outcome(key, name, PASSED if ok else FAILED, found))
    return out


def _monotone(df, start: int, slack: float, planned: int, stopped: str) -> Outcome:
    key = "expect.monotone_from"
    name = (f"J = J_ex + J_ep does not rise from cycle {start} on"
            + (f" (by more than {_num(100 * slack)} %)" if slack > 0 else ""))
    cycles = df["cycle"].to_numpy(dtype=int) if len(df) else np.zeros(0, dtype=int)
    J = summary_schema.cost(_column(df, "J_ex"), _column(df, "J_ep"))
    # cycles not learned from (rejected outliers, failed trials) are not part of learning's record
    use = _learned(df) & (cycles >= start)
    c, J = cycles[use], J[use]
    rises = np.flatnonzero(~(J[1:] <= J[:-1] * (1 + slack)))     # a NaN J counts as a rise
    if rises.size:
        i = rises[0]
        return Outcome(key, name, FAILED,
                       f"J rose from {_num(J[i])} at cycle {c[i]} to {_num(J[i + 1])} at cycle {c[i + 1]}"
                       + (f" ({rises.size} rises in all)" if rises.size > 1 else ""))
    if c.size < 2:
        if why := _short(len(df), planned, stopped):
            return Outcome(key, name, SKIPPED, why)
        return Outcome(key, name, FAILED, f"fewer than two learned cycles from cycle {start} on "
                       f"(the run has {len(df)} cycles)")
    if why := _short(len(df), planned, stopped):
        return Outcome(key, name, SKIPPED, f"{why}; no rise in cycles {c[0]}-{c[-1]}")
    return Outcome(key, name, PASSED, f"no rise in cycles {c[0]}-{c[-1]} (J {_num(J[0])} -> {_num(J[-1])})")


def _no_failed_trial(df) -> Outcome:
    key, name = "expect.no_failed_trial", "every trial ended with status ok"
    status = df["status"].astype(str).to_numpy() if "status" in df else np.array(["ok"] * len(df))
    bad = np.flatnonzero(status != "ok")
    if bad.size:
        cyc = df["cycle"].to_numpy(dtype=int)
        return Outcome(key, name, FAILED, "; ".join(f"cycle {cyc[i]}: {status[i]}" for i in bad[:5])
                       + (f" ({bad.size} failed trials)" if bad.size > 5 else ""))
    return Outcome(key, name, PASSED, f"{len(df)} trials ok")


#: how far above ``ilc.constraints.p_max`` the plant's peak may go from cycle 2 on (issue 17: the
#: ceiling holds on the plant, within the resolution of one learned step)
CEILING_SLACK_BAR = 0.5


def _ceiling(df, p_max: float) -> Outcome:
    """The plant's measured peak pressure (``p_peak_bar``) against ``p_max`` (Pa) from cycle 2 on.

    Cycle 1 runs before any learned step (the feedback alone), so only its peak is said, not judged.
    """
    p_max_bar = p_max * TO_ENG["p"]
    allowed = p_max_bar + CEILING_SLACK_BAR
    key = "ilc.constraints.p_max"
    name = f"the plant's peak pressure <= {_num(p_max_bar, 'bar')} + {CEILING_SLACK_BAR:g} bar from cycle 2"
    first = summary_schema.largest_peak(df.iloc[:1], from_cycle=1) if len(df) else None
    first = (f"; cycle 1 (before any learned step) peaked at {_num(first[0], 'bar')}"
             if first is not None and first[0] > allowed else "")
    top = summary_schema.largest_peak(df)
    if top is None:
        why = "no cycle after the first" if len(df) < 2 else \
            "the summary has no p_peak_bar (a run begun before it was recorded)"
        return Outcome(key, name, SKIPPED, why + first)
    peak, worst = top
    if peak <= allowed:
        return Outcome(key, name, PASSED, f"largest peak from cycle 2: {_num(peak, 'bar')} "
                                          f"({peak - p_max_bar:+.2f} bar against p_max){first}")
    cycles = df["cycle"].to_numpy(dtype=int)
    over = cycles[(cycles >= 2) & (_column(df, "p_peak_bar") > allowed)]
    listed = ", ".join(str(c) for c in over[:8]) + (f" ... ({over.size} cycles)" if over.size > 8 else "")
    return Outcome(key, name, FAILED,
                   f"above it in cycle{'s' if over.size > 1 else ''} {listed}; the largest {_num(peak, 'bar')} at "
                   f"cycle {worst} ({peak - p_max_bar:+.2f} bar against p_max){first}")


def evaluate(summary: pd.DataFrame, expect: Any, planned: int | None = None,
             stopped: str | None = None, ceiling: float | None = None) -> list[Outcome]:
    """Judge ``expect`` (the resolved ``expect:`` section, SI; None = nothing
    expected) on ``summary`` (one row per completed cycle, as ``summary.csv``).

    ``planned`` is the number of cycles the campaign asks for (its own
    ``ilc.cycles``, before a ``--cycles`` override); a run shorter than that
    skips what it did not reach.  ``stopped`` is why the run stopped early
    ("" if it ran to the end; None if unknown): given, it adds the outcome
    ``run`` (completed), and a stopped run fails what it did not reach.
    ``ceiling`` is ``ilc.constraints.p_max`` (Pa, None = none): given, it adds
    the outcome ``ilc.constraints.p_max``, which fails when the plant's peak
    rose above it by more than :data:`CEILING_SLACK_BAR` from cycle 2 on,
    whether or not the campaign states ``expect:``.
    """
    n = len(summary)
    planned = n if planned is None else int(planned)
    why_stopped = stopped or ""
    out: list[Outcome] = []
    if stopped is not None:
        wall = float(_column(summary, "wall_s")[np.isfinite(_column(summary, "wall_s"))].sum())
        out.append(Outcome("run", "the run completes its cycles", FAILED if stopped else PASSED,
                           stopped or f"{n} cycles completed", wall))
    if ceiling is not None:
        out.append(_ceiling(summary, float(ceiling)))
    if expect is None:
        return out
    checks = []
    if getattr(expect, "within", None) is not None:
        checks.append(lambda: [_within(summary, expect.within, planned, why_stopped)])
    if getattr(expect, "final", None) is not None:
        checks.append(lambda: _final(summary, expect.final, planned, why_stopped))
    if getattr(expect, "monotone_from", None) is not None:
        checks.append(lambda: [_monotone(summary, int(expect.monotone_from),
                                         float(getattr(expect, "monotone_slack", 0.0) or 0.0), planned,
                                         why_stopped)])
    if getattr(expect, "no_failed_trial", False):
        checks.append(lambda: [_no_failed_trial(summary)])
    for check in checks:
        t0 = time.perf_counter()
        got = check()
        dt = (time.perf_counter() - t0) / len(got)
        out += [replace(o, time_s=dt) for o in got]
    return out


def strict(outcomes: Iterable[Outcome]) -> list[Outcome]:
    """``--strict``: what was skipped fails, so a CI job cannot pass on a shortened run."""
    return [replace(o, status=FAILED, message=f"skipped, and --strict fails what is skipped: {o.message}")
            if o.status == SKIPPED else o for o in outcomes]


def failures(outcomes: Iterable[Outcome]) -> list[Outcome]:
    """The outcomes that failed."""
    return [o for o in outcomes if o.failed]


# --------------------------------------------------------------------------
# JUnit XML

def junit_xml(suite: str, outcomes: Sequence[Outcome], time_s: float | None = None,
              properties: dict[str, str] | None = None) -> str:
    """JUnit XML of one test suite, as pytest writes it: one ``testcase`` per
    outcome, named ``"<key>: <what was expected>"`` with classname
    ``ilc.<suite>`` and its own ``time``; a failed one carries ``<failure
    message="expected <bound>; found <value>">``, one that could not run at
    all (the campaign does not load) ``<error>``, a skipped one ``<skipped>``.

    ``time_s`` is the suite's time (default: the sum of its cases').  This is
    the subset of the JUnit schema that Jenkins (junit plugin) and GitLab
    (``artifacts:reports:junit``) read.
    """
    counts = {s: sum(o.status == s for o in outcomes) for s in (FAILED, SKIPPED, ERROR)}
    total = sum(o.time_s for o in outcomes) if time_s is None else time_s
    attrs = dict(tests=str(len(outcomes)), failures=str(counts[FAILED]), errors=str(counts[ERROR]),
                 skipped=str(counts[SKIPPED]), time=f"{total:.3f}")
    root = ET.Element("testsuites", name="ilc", **attrs)
    ts = ET.SubElement(root, "testsuite", name=suite, **attrs)
    if properties:
        props = ET.SubElement(ts, "properties")
        for k, v in properties.items():
            ET.SubElement(props, "property", name=str(k), value=str(v))
    for o in outcomes:
        case = ET.SubElement(ts, "testcase", classname=f"ilc.{suite}", name=f"{o.key}: {o.name}",
                             time=f"{o.time_s:.3f}")
        if o.status == FAILED:
            ET.SubElement(case, "failure", message=o.failure_text(), type="ExpectationFailed").text = \
                o.failure_text()
        elif o.status == ERROR:
            ET.SubElement(case, "error", message=" ".join(o.message.split()), type="CampaignError").text = \
                o.message
        elif o.status == SKIPPED:
            ET.SubElement(case, "skipped", message=o.message)
        else:
            ET.SubElement(case, "system-out").text = o.message
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_junit(path: Path, suite: str, outcomes: Sequence[Outcome], time_s: float | None = None,
                properties: dict[str, str] | None = None) -> Path:
    """Write :func:`junit_xml` to ``path`` atomically; returns ``path``."""
    return atomic_write_text(Path(path), junit_xml(suite, outcomes, time_s, properties))
