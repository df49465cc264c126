"""The summary of a run: one row per completed cycle, its columns declared once.

:data:`COLUMNS` says, for every column, its pandas dtype, its unit and what
it means; the runner fills a row with :func:`row`, the store writes and
reads it (``summary.csv`` in this order, the checksums of the cycle's files
after it), and the expectations, reports, figures and sweep results read
their units and words from here.  A run in memory and a run on disk give
the same frame (:func:`frame`): these columns, in this order, these dtypes.

Units are those of the paper (section 5): the errors in mm and bar, the
sums of squared errors ``J_ex`` in mm^2 and ``J_ep`` in bar^2, weighted by
``q_x``, ``q_p`` (eq. 19); ``J = J_ex + J_ep`` is the cost whose rise the
divergence guard and the monotonicity expectations watch, computed here
once.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable, Mapping

import numpy as np

from ilc.units import TO_ENG
from ilc.learning.stepcontrol import CONTROL_COLUMNS

if TYPE_CHECKING:      # pandas is imported where a frame is built: a run's cycles do not need it
    import pandas as pd


@dataclass(frozen=True)
class Column:
    """One summary column."""

    name: str
    dtype: str       #: pandas dtype of the frame's column: int64, float64, Int64 (nullable), boolean, string
    unit: str        #: "" for a count, a flag or a word
    meaning: str

    @property
    def label(self) -> str:
        """``name [unit]``, for table headers and axes."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


#: every column of the summary, in file and frame order
COLUMNS: tuple[Column, ...] = (
    Column("cycle", "int64", "", "the cycle j, 1-based"),
    Column("status", "string", "", "how the cycle's trial ended: ok, integration_failed, not_finite, ..., "
                                   "or learning_failed when its learning step failed"),
    Column("J_ex", "float64", "mm^2", "sum of squared position errors before the cost's switch, weighted by "
                                      "q_x (eq. 19)"),
    Column("J_ep", "float64", "bar^2", "sum of squared pressure errors from the cost's switch on, weighted by "
                                       "q_p (eq. 19)"),
    Column("J", "float64", "", "J_ex + J_ep (weighted, the paper's scaling): the cost the divergence guard "
                               "and the expectations watch"),
    Column("e_x_max", "float64", "mm", "largest |e_x| before the cost's switch"),
    Column("e_p_max", "float64", "bar", "largest |e_p| from the cost's switch on"),
    Column("p_peak_bar", "float64", "bar", "the largest hydraulic pressure the cycle's trial measured (the plant's, "
                                           "noise included): what ilc.constraints.p_max bounds"),
    Column("k_switch", "Int64", "", "the sample at which the controller switched to pressure control "
                                    "(empty: no switch)"),
    Column("t_switch", "float64", "s", "the time of that switch"),
    Column("k_cost", "Int64", "", "the sample at which the cost's weights switch phase (eq. 8)"),
    Column("learned", "boolean", "", "the cycle was learned from (False: an outlier, or no learning step)"),
    Column("linearised", "boolean", "", "the model was re-linearised along this cycle"),
    Column("eta", "float64", "", "the step taken (eq. 10); empty if not learned from"),
    Column("gain_x", "float64", "", "eta auto: the model's gain correction on x"),
    Column("gain_p", "float64", "", "eta auto: the model's gain correction on p"),
    Column("verdict", "string", "", "the verdict on the step that produced this cycle "
                                    "(ilc.learning.stepcontrol.VERDICTS); empty if not learned from"),
    Column("proposal", "string", "", "the step sent after this cycle (ilc.learning.stepcontrol.PROPOSALS): "
                                     "fixed for a fixed eta"),
    Column("radius", "float64", "", "eta auto: the trust radius the step was chosen within"),
    Column("base_cycle", "Int64", "", "the cycle the step sent after this one starts from"),
    Column("peak_rise", "float64", "", "eta auto: the factor the plant's peak rose by against the predicted rise"),
    Column("peak_own", "float64", "", "eta auto: 1 where the peak is also predicted peak by peak (before the plant "
                                      "has shown a step, after a shot whose peak departed from its prediction)"),
    Column("p_backoff_bar", "float64", "bar", "eta auto: the ceiling's back-off learned from the plant"),
    Column("rejects", "Int64", "", "rejected cycles in a row"),
    Column("changes", "Int64", "", "cycles in a row the machine changed"),
    Column("trend_cycle", "Int64", "", "eta auto: the cycle whose change of the machine is predicted for the next "
                                       "(a drift; 0: none)"),
    Column("trend_base", "Int64", "", "eta auto: the base that cycle's step started from"),
    Column("trend_gain_x", "float64", "", "eta auto: the gain correction on x that cycle was predicted with"),
    Column("trend_gain_p", "float64", "", "eta auto: the gain correction on p that cycle was predicted with"),
    Column("trend_scale", "float64", "", "eta auto: the share of that cycle's change predicted to repeat (0: none)"),
    Column("miss", "float64", "", "how far the cycle missed the prediction made for it (weighted squares, the "
                                  "cost's units): the judge's measure of what the model gets wrong anyway"),
    Column("J_pred", "float64", "", "the J predicted for the next cycle"),
    Column("p_pred_bar", "float64", "bar", "eta auto: the peak pressure predicted for the next cycle, as the bound "
                                           "judged it (scaled by peak_rise; peak by peak too where peak_own is 1)"),
    Column("wall_s", "float64", "s", "wall time of the cycle: trial and learning (storing it overlaps the next)"),
    Column("outcome", "string", "", "on the row the run stopped at: why (completed, diverged, trial_failed, "
                                    "learning_failed); empty on the others"),
)
BY_NAME: dict[str, Column] = {c.name: c for c in COLUMNS}
#: the step control's columns, filled from LearningStep.control: its state, written down once
CONTROL = CONTROL_COLUMNS
NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)


def unit(name: str) -> str:
    """The unit of summary column ``name`` ("" if it has none)."""
    return BY_NAME[name].unit


def label(name: str) -> str:
    """``name [unit]`` of summary column ``name``."""
    return BY_NAME[name].label


def cost(J_ex, J_ep):
    """``J = J_ex + J_ep``: the one place the two are added (floats, arrays or Series)."""
    return J_ex + J_ep


def row(cycle: int, status: str, metrics=None, step=None, k_switch: int | None = None, T_a: float = float("nan"),
        wall_s: float = float("nan"), outcome: str = "", p_peak: float = float("nan")) -> dict:
    """A summary row: ``metrics`` a :class:`~ilc.learning.metrics.CycleMetrics` (None: no learning step),
    ``step`` the :class:`~ilc.learning.policy.LearningStep` (None: none), ``p_peak`` the trial's largest
    measured pressure (Pa; NaN: none measured)."""
    nan = float("nan")
    m = metrics
    return {
        "cycle": cycle, "status": status,
        "J_ex": m.J_ex if m else nan, "J_ep": m.J_ep if m else nan, "J": cost(m.J_ex, m.J_ep) if m else nan,
        "e_x_max": m.e_x_max if m else nan, "e_p_max": m.e_p_max if m else nan,
        "p_peak_bar": p_peak * TO_ENG["p"],
        "k_switch": k_switch, "t_switch": k_switch * T_a if k_switch is not None else nan,
        "k_cost": step.k_cost if step else None,
        "learned": bool(step and step.learned), "linearised": bool(step and step.linearised),
        "eta": step.eta if step else nan,
        "gain_x": step.gain[0] if step else nan, "gain_p": step.gain[1] if step else nan,
        **{k: (step.control.get(k) if step else None) for k in CONTROL},   # which rule chose the step, ...
        "wall_s": wall_s, "outcome": outcome,
    }


def largest_peak(df: pd.DataFrame, from_cycle: int = 2) -> tuple[float, int] | None:
    """``(p_peak_bar, cycle)`` of the cycle from ``from_cycle`` on with the largest measured pressure, or None
    (no such cycle, or a run begun before ``p_peak_bar`` was recorded).  Cycle 1 runs before any learned step."""
    if "p_peak_bar" not in df or not len(df):
        return None
    peak = df["p_peak_bar"].to_numpy(dtype=float, na_value=np.nan)
    cycles = df["cycle"].to_numpy(dtype=int)
    peak = np.where(cycles >= from_cycle, peak, np.nan)
    if not np.isfinite(peak).any():
        return None
    k = int(np.nanargmax(peak))
    return float(peak[k]), int(cycles[k])


# --------------------------------------------------------------------------
# summary.csv cells

_FLOAT = re.compile(r"-?(inf|nan|(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)")
#: how a cell of each dtype must read (an empty cell is a missing value, except for REQUIRED)
CELL_FORMS = {
    "int64": ("an integer", re.compile(r"\d+")),
    "Int64": ("an integer", re.compile(r"\d+")),
    "float64": ("a number", _FLOAT),
    "boolean": ("True or False", re.compile(r"True|False")),
    "string": ("a status word such as ok", re.compile(r"[a-z][a-z_]*")),
}
#: the cells that may not be empty
REQUIRED = ("cycle", "status")


def cell_form(name: str) -> tuple[str, re.Pattern] | None:
    """What a cell of column ``name`` must look like, or None for a column the schema does not know."""
    c = BY_NAME.get(name)
    return CELL_FORMS[c.dtype] if c is not None else None


def cell(value: Any) -> str:
    """One summary value as CSV text; floats in shortest round-trip form, missing values empty."""
    # a pd.NA exists only once pandas is imported (ilc run imports it in a thread during the cycles:
    # a module still being imported may have no NA yet)
    na = getattr(sys.modules.get("pandas"), "NA", None)
    if value is None or (na is not None and value is na):
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return "" if math.isnan(v) else repr(v)
    return str(value)


def _parse(text: str, dtype: str):
    if text == "":
        return None
    if dtype in ("int64", "Int64"):
        return int(text)
    if dtype == "float64":
        return float(text)
    if dtype == "boolean":
        return text == "True"
    return text


# --------------------------------------------------------------------------
# frames

def frame(rows: Iterable[Mapping[str, Any]], text: bool = False) -> pd.DataFrame:
    """The summary frame of ``rows`` (values, or ``text`` cells as read from summary.csv).

    Exactly :data:`COLUMNS` in their order and dtypes, whatever the rows carry
    (a row may lack columns: an older run's; ``J`` is then ``J_ex + J_ep``).
    """
    import pandas as pd

    rows = list(rows)
    data = {}
    for c in COLUMNS:
        values = [r.get(c.name) for r in rows]
        if text:
            values = [_parse(v, c.dtype) if v is not None else None for v in values]
        if c.dtype in ("float64",):
            data[c.name] = pd.Series([np.nan if v is None else float(v) for v in values], dtype="float64")
        elif c.dtype == "int64":
            data[c.name] = pd.Series(values, dtype="int64")
        else:
            data[c.name] = pd.Series([pd.NA if v is None or (isinstance(v, float) and math.isnan(v)) or
                                      (c.dtype == "string" and v == "") else v for v in values],
                                     dtype=c.dtype)
    df = pd.DataFrame(data)
    if rows and "J" not in rows[0]:
        df["J"] = cost(df["J_ex"], df["J_ep"])
    df.attrs["units"] = {c.name: c.unit for c in COLUMNS if c.unit}
    return df


# --------------------------------------------------------------------------
# a look at it

@dataclass(frozen=True)
class SummaryPlot:
    """What :func:`plot` drew: the figure, its axes and the lines by column name."""

    figure: object
    axes: tuple
    lines: dict


def plot(df: pd.DataFrame, ax=None, title: str = "") -> SummaryPlot:
    """``J_ex`` and ``J_ep`` per cycle on log axes (``ax``: two axes to draw into, else a new figure)."""
    import matplotlib

    if ax is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    else:
        axes = tuple(ax)
        fig = axes[0].figure
    lines = {}
    for a, name in zip(axes, ("J_ex", "J_ep")):
        (lines[name],) = a.semilogy(df["cycle"], df[name], marker=".", label=name)
        a.set_ylabel(label(name))
        a.grid(True, which="both", alpha=0.3)
    axes[-1].set_xlabel("cycle")
    if title:
        axes[0].set_title(title)
    return SummaryPlot(fig, tuple(axes), lines)
