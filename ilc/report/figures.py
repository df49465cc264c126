"""The paper's figures, drawn for a run on disk or in memory.

* :func:`figure_tracking` -- Figure 5 left and centre: the ram position
  ``x`` and its reference ``w_x`` before the switch, the pressure ``p`` and
  ``w_p`` after it, and under each the error (``e_x = w_x - x`` in mm,
  ``e_p = w_p - p`` in bar).
* :func:`figure_transition` -- Figure 5 right: the pressure around the switch.
* :func:`figure_sse` -- Figure 7: the sums of squared errors ``J_ex`` and
  ``J_ep`` (eq. 19) per cycle, on a log axis, with the fitted learning rate.
* :func:`figure_feedforward` -- the learned feedforward ``u_ff`` and the
  applied input ``u``.

Each ``figure_*`` draws from plain data: a run directory
(:class:`~ilc.runs.store.RunStore`), an in-memory run result (anything with a
``summary`` DataFrame and ``trial(j)``, :class:`Run`), or a
:class:`RunData` built by hand; it returns a
:class:`matplotlib.figure.Figure` (no pyplot, no global state, the Agg
canvas), which a notebook shows as it is.  :func:`figures` draws them all.
Each ``plot_*`` saves its figure as PNG in a run's ``figures/`` and returns
the path; :func:`plot_all` saves them all, reading the summary and each
drawn cycle once.  Axes are in engineering units
(mm, bar, 1/min, s, see :mod:`ilc.units`); the switch sample ``k_switch`` is
marked with a circle, as in the paper.

"Before the switch" means samples ``k = 0..k_switch`` and "after" means
``k = k_switch..N`` (the switch sample belongs to both, so the curves meet
the circle); a cycle without a switch is all "before".
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence, Union

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ilc.errors import RunError
from ilc.report.rates import MIN_POINTS, Rate, exponential_rate
from ilc.runs import summary as summary_schema
from ilc.runs.store import RunStore
from ilc.loop.trial import TrialResult
from ilc.units import ENG_UNIT, TO_ENG

#: cycles shown by default, as in the paper's Figure 5 (those that exist)
DEFAULT_CYCLES = (1, 10, 45)
DPI = 120


# --------------------------------------------------------------------------
# what the figures draw: plain data, from a run directory or from memory

@dataclass(frozen=True, eq=False)
class RunData:
    """What the figures draw, as plain data (no files).

    ``summary`` has one row per completed cycle, with the columns of
    ``summary.csv`` (``cycle``, ``J_ex``, ``J_ep`` in the paper's units,
    ``learned``, ...; see :mod:`ilc.runs.store`).  ``trials`` maps a cycle ``j``
    to its :class:`~ilc.loop.trial.TrialResult` (SI): only the cycles to draw need
    be there, and a figure given a ``RunData`` without ``cycles`` draws every
    trial it holds.  ``title`` goes under each figure's title; ``sp`` is the
    switching pressure in Pa (the transition figure's dotted line, None: not
    drawn); ``source`` names where the data came from, for error messages.

    Build one with :func:`run_data` from a :class:`~ilc.runs.store.RunStore` or
    an in-memory run result, or by hand from a DataFrame and trials.
    """

    summary: pd.DataFrame
    trials: Mapping[int, TrialResult] = field(default_factory=dict)
    title: str = ""
    sp: float | None = None
    source: str = "in memory"

    @property
    def completed(self) -> int:
        """The number of completed cycles: the rows of ``summary``."""
        return len(self.summary)

    def trial(self, j: int) -> TrialResult:
        if j not in self.trials:
            raise RunError(f"{self.source}: no trial of cycle {j} in this run data (it holds "
                           f"cycles {sorted(self.trials) or 'none'}); build it with "
                           f"run_data(run, cycles=[..., {j}])")
        return self.trials[j]


class Run(Protocol):
    """An in-memory run the figures can draw: a summary and the trial of cycle ``j``.

    :class:`ilc.RunResult` satisfies it (its ``campaign`` gives the title and
    ``sp``); so does anything with these two members (``summary`` may also
    be a method returning the DataFrame, ``trial`` be called ``load_cycle``).
    """

    @property
    def summary(self) -> pd.DataFrame: ...

    def trial(self, j: int) -> TrialResult: ...


#: what a figure function accepts
RunSource = Union[RunStore, RunData, Run]


def _sp_of(resolved: Any) -> float | None:
    """The switching pressure in Pa from a resolved campaign (a dict or a model), if it says."""
    switch = resolved.get("switch") if isinstance(resolved, dict) else getattr(resolved, "switch", None)
    sp = switch.get("sp") if isinstance(switch, dict) else getattr(switch, "sp", None)
    if isinstance(sp, bool) or not isinstance(sp, (int, float)):
        return None
    return float(sp)


def _bare(source: RunSource) -> tuple[RunData, Callable[[int], TrialResult]]:
    """``source`` as :class:`RunData` without trials, and how to get the trial of cycle ``j``."""
    if isinstance(source, RunData):
        return source, source.trial
    if isinstance(source, RunStore):
        return RunData(source.summary(), {}, f"{source.name} - run {source.path.name}",
                       _sp_of(source.resolved), str(source.path)), source.load_cycle
    if isinstance(getattr(source, "store", None), RunStore):     # a run result of a run on disk
        return _bare(source.store)
    summary = getattr(source, "summary", None)
    summary = summary() if callable(summary) else summary
    load = getattr(source, "trial", None) or getattr(source, "load_cycle", None)
    if not isinstance(summary, pd.DataFrame) or not callable(load):
        raise TypeError(f"cannot draw {type(source).__name__!r}: the figures need a RunStore, "
                        "a RunData, or a run result with `summary` (a DataFrame) and `trial(j)`")
    campaign = getattr(source, "campaign", None)
    name = getattr(source, "name", None) or getattr(campaign, "name", None) or "run"
    return RunData(summary, {}, f"{name} (in memory)", _sp_of(campaign)), load


def run_data(source: RunSource, cycles: Sequence[int] | None = None) -> RunData:
    """The plain data the figures of ``source`` need: its summary, read once, and
    the trials of ``cycles`` (default: :func:`choose_cycles`), each loaded once.

    A :class:`RunData` given without ``cycles`` is returned as it is.
    """
    if isinstance(source, RunData) and cycles is None:
        return source
    bare, load = _bare(source)
    store = source if isinstance(source, RunStore) else getattr(source, "store", None)
    # a run directory knows which trajectories it kept (a lean run); else the summary suffices
    chosen = choose_cycles(store if isinstance(store, RunStore) else bare, cycles)
    return replace(bare, trials={j: load(j) for j in chosen})


def choose_cycles(source: RunSource, cycles: Sequence[int] | None = None) -> list[int]:
    """The cycles to draw: ``cycles`` (each must be completed), or by default
    1, 10, 45 and the last completed, whichever exist (a :class:`RunData`
    holding trials: those; a lean run directory: those of them it kept, else
    the last it kept)."""
    held = None
    if isinstance(source, RunStore):
        done, where = source.completed_cycles(), str(source.path)
        options = getattr(source, "options", None)
        if options is not None and options.lean:  # some trajectories only (ilc.runs.store, "Lean runs")
            held = source.stored_cycles()
            if done and not held:
                raise RunError(f"{where}: no trajectories kept (store.trajectories: none); nothing to plot")
    else:
        data = _bare(source)[0]
        done, where = data.completed, data.source
        held = sorted(j for j in data.trials if 1 <= j <= done) or None
    if done == 0:
        raise RunError(f"{where}: no completed cycles; nothing to plot")
    if cycles is None:
        wanted = {c for c in DEFAULT_CYCLES if c <= done} | {done}
        if isinstance(source, RunStore):
            return sorted((wanted & set(held)) or set(held[-1:])) if held is not None else sorted(wanted)
        return held or sorted(wanted)
    chosen = sorted({int(c) for c in cycles})
    bad = [c for c in chosen if not 1 <= c <= done]
    if bad or not chosen:
        raise RunError(f"{where}: cannot plot cycle(s) {bad or 'none given'}: "
                       f"completed cycles are 1..{done}")
    return chosen


# --------------------------------------------------------------------------
# shared pieces

def _new_figure(width: float, height: float, top: float = 0.9, **margins) -> Figure:
    """A figure with fixed margins (in inches from each edge, so any size gets the same room for
    labels) instead of the constrained layout, which draws every figure twice: the report's
    four figures render in about half the time."""
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    m = {"left": 0.85, "right": 0.25, "bottom": 0.6, **margins}
    fig.subplots_adjust(left=m["left"] / width, right=1 - m["right"] / width, bottom=m["bottom"] / height,
                        top=1 - top / height, hspace=m.get("hspace", 0.25), wspace=m.get("wspace", 0.2))
    return fig


def _subplots(fig: Figure, *args, **kwargs):
    """``fig.subplots`` with each axes' title at a fixed height, just above the axes (``axes.titlepad``).

    Left to itself, matplotlib measures every tick label of every axes at each draw to
    lift a title clear of labels on top; these axes have none there, so the titles land
    where it would put them, in a fifth less drawing time.
    """
    import matplotlib

    with matplotlib.rc_context({"axes.titley": 1.0}):
        return fig.subplots(*args, **kwargs)


#: zlib level of the PNGs: 1 writes them three times faster than PIL's default 6, a few per cent larger
PNG_COMPRESS_LEVEL = 1


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return buf.getvalue()


def _save(fig: Figure, store: RunStore, name: str) -> Path:
    return store.write_bytes(Path(store.figures_dir.name) / name, _png(fig))


#: the cycle colours: a perceptual map without its palest end (pale lines vanish on white)
CYCLE_CMAP, CYCLE_CMAP_RANGE = "plasma", (0.0, 0.85)


def _cycle_norm(last: int):
    """Cycle -> [0, 1] on a log scale: learning changes most in the first cycles, so cycles 1, 10
    and 45 of a 100-cycle run sit at 0, 0.5 and 0.83 of the map, not 0, 0.09 and 0.44."""
    from matplotlib.colors import LogNorm

    return LogNorm(vmin=1, vmax=max(last, 2))


def _colours(cycles: Sequence[int], last: int) -> dict[int, tuple]:
    """One colour per cycle, by :func:`_cycle_norm` on :data:`CYCLE_CMAP`."""
    from matplotlib import colormaps

    cmap, (lo, hi), norm = colormaps[CYCLE_CMAP], CYCLE_CMAP_RANGE, _cycle_norm(last)
    return {c: cmap(lo + (hi - lo) * float(np.clip(norm(c), 0, 1))) for c in cycles}


def _cycle_colourbar(fig: Figure, axes, chosen: Sequence[int], last: int) -> None:
    """A colour bar of the cycle colours beside ``axes``, its ticks at the drawn cycles."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap
    from matplotlib.ticker import FixedLocator, NullLocator

    lo, hi = CYCLE_CMAP_RANGE
    cmap = ListedColormap(colormaps[CYCLE_CMAP](np.linspace(lo, hi, 256)))
    bar = fig.colorbar(ScalarMappable(norm=_cycle_norm(last), cmap=cmap), ax=axes, pad=0.015,
                       fraction=0.03, aspect=35)
    bar.set_label("cycle j (drawn cycles ticked)")
    bar.ax.yaxis.set_major_locator(FixedLocator(sorted(set(chosen) | {1, max(last, 2)})))
    bar.ax.yaxis.set_minor_locator(NullLocator())
    bar.ax.set_yticklabels([str(c) for c in sorted(set(chosen) | {1, max(last, 2)})])


def _split(trial: TrialResult) -> tuple[slice, slice | None]:
    """Sample ranges before (``0..k_switch``) and after (``k_switch..N``) the switch."""
    ks = trial.k_switch
    if ks is None:
        return slice(0, trial.N + 1), None
    return slice(0, ks + 1), slice(ks, trial.N + 1)


def _eng(role: str, values: np.ndarray) -> np.ndarray:
    return np.asarray(values) * TO_ENG[role]


def _mark_switch(ax: Axes, trial: TrialResult, values: np.ndarray, colour) -> None:
    if trial.k_switch is not None:
        ax.plot(trial.t[trial.k_switch], values[trial.k_switch], "o", mfc="none",
                mec=colour, ms=8, mew=1.5)


def _drawn(source: RunSource, cycles: Sequence[int] | None) -> tuple[RunData, list[int], dict]:
    """The data, the chosen cycles and their colours of a per-cycle figure."""
    data = run_data(source, cycles)
    chosen = choose_cycles(data, cycles)
    return data, chosen, _colours(chosen, data.completed)


# --------------------------------------------------------------------------
# Figure 5: tracking before and after the switch

def figure_tracking(source: RunSource, cycles: Sequence[int] | None = None) -> Figure:
    """Figure 5: ``x``, ``w_x`` before the switch (top left) and ``e_x`` in mm
    (bottom left); ``p``, ``w_p`` after the switch (top right) and ``e_p`` in
    bar (bottom right), for the chosen cycles (see :func:`choose_cycles`).

    Lines carry labels ``"cycle j"`` (measured), ``"w_x"`` / ``"w_p"``
    (reference) and ``"e_x cycle j"`` / ``"e_p cycle j"`` (errors), so tests
    and users can find the plotted data with ``ax.get_lines()``.
    """
    data, chosen, colours = _drawn(source, cycles)
    fig = _new_figure(13, 8, top=0.95, hspace=0.18, wspace=0.16)
    (ax_x, ax_p), (ax_ex, ax_ep) = _subplots(fig, 2, 2, sharex="col")
    ref_x = ref_p = None          # reference over the widest before / after range
    for j in chosen:
        trial = data.trial(j)
        before, after = _split(trial)
        c = colours[j]
        x, w_x = _eng("x", trial.x), _eng("x", trial.w_x)
        ax_x.plot(trial.t[before], x[before], color=c, label=f"cycle {j}")
        _mark_switch(ax_x, trial, x, c)
        e_x = w_x - x
        ax_ex.plot(trial.t[before], e_x[before], color=c, label=f"e_x cycle {j}")
        _mark_switch(ax_ex, trial, e_x, c)
        if ref_x is None or before.stop > ref_x[1].stop:
            ref_x = (trial, before)
        if after is None:
            continue
        p, w_p = _eng("p", trial.p), _eng("p", trial.w_p)
        ax_p.plot(trial.t[after], p[after], color=c, label=f"cycle {j}")
        _mark_switch(ax_p, trial, p, c)
        e_p = w_p - p
        ax_ep.plot(trial.t[after], e_p[after], color=c, label=f"e_p cycle {j}")
        _mark_switch(ax_ep, trial, e_p, c)
        if ref_p is None or after.start < ref_p[1].start:
            ref_p = (trial, after)
    if ref_x is not None:
        trial, rng = ref_x
        ax_x.plot(trial.t[rng], _eng("x", trial.w_x)[rng], "k--", lw=1, label="w_x")
    if ref_p is not None:
        trial, rng = ref_p
        ax_p.plot(trial.t[rng], _eng("p", trial.w_p)[rng], "k--", lw=1, label="w_p")
    else:
        ax_p.text(0.5, 0.5, "no chosen cycle reached the switching point",
                  transform=ax_p.transAxes, ha="center", va="center")

    ax_x.set(title="Ram position before the switch", ylabel=f"x [{ENG_UNIT['x']}]")
    ax_ex.set(title="Position error e_x = w_x - x", ylabel=f"e_x [{ENG_UNIT['x']}]",
              xlabel="t [s]")
    ax_p.set(title="Hydraulic pressure after the switch", ylabel=f"p [{ENG_UNIT['p']}]")
    ax_ep.set(title="Pressure error e_p = w_p - p", ylabel=f"e_p [{ENG_UNIT['p']}]",
              xlabel="t [s]")
    for ax in (ax_x, ax_ex, ax_p, ax_ep):
        ax.grid(True, alpha=0.3)
    for ax in (ax_ex, ax_ep):
        ax.axhline(0.0, color="0.5", lw=0.8)
    ax_x.legend(loc="upper left", fontsize="small")
    if ax_p.get_lines():
        ax_p.legend(loc="best", fontsize="small")
    _cycle_colourbar(fig, [ax_x, ax_ex, ax_p, ax_ep], chosen, data.completed)
    fig.suptitle(f"Tracking per cycle (paper, Figure 5); o = switch\n{data.title}")
    return fig




# --------------------------------------------------------------------------
# Figure 5 right: the transition in detail

def figure_transition(source: RunSource, cycles: Sequence[int] | None = None,
                      window: float = 0.3) -> Figure:
    """The pressure ``p`` and ``w_p`` within ``+-window`` s of each chosen
    cycle's switch time, with the switching level ``sp`` (paper, Figure 5 right)."""
    if not window > 0:
        raise RunError(f"transition window: expected > 0 s, got {window!r}")
    data, chosen, colours = _drawn(source, cycles)
    fig = _new_figure(9, 5.5)
    ax = _subplots(fig)
    lo, hi, ref = np.inf, -np.inf, None
    for j in chosen:
        trial = data.trial(j)
        if trial.k_switch is None:
            continue
        t_s = trial.t[trial.k_switch]
        near = (trial.t >= t_s - window) & (trial.t <= t_s + window)
        p = _eng("p", trial.p)
        ax.plot(trial.t[near], p[near], color=colours[j], label=f"cycle {j}")
        _mark_switch(ax, trial, p, colours[j])
        lo, hi = min(lo, t_s - window), max(hi, t_s + window)
        ref = trial
    if ref is None:
        ax.text(0.5, 0.5, "no chosen cycle reached the switching point",
                transform=ax.transAxes, ha="center", va="center")
    else:
        near = (ref.t >= lo) & (ref.t <= hi)
        ax.plot(ref.t[near], _eng("p", ref.w_p)[near], "k--", lw=1, label="w_p")
        ax.set_xlim(max(lo, ref.t[0]), min(hi, ref.t[-1]))
    if data.sp is not None:
        ax.axhline(_eng("p", data.sp), color="tab:red", ls=":", lw=1,
                   label=f"sp = {_eng('p', data.sp):.4g} {ENG_UNIT['p']}")
    ax.set(xlabel="t [s]", ylabel=f"p [{ENG_UNIT['p']}]",
           title=f"Hydraulic pressure at the switch (+-{window:g} s); o = switch\n{data.title}")
    ax.grid(True, alpha=0.3)
    if ax.get_lines():
        ax.legend(loc="best", fontsize="small")
    _cycle_colourbar(fig, ax, chosen, data.completed)
    return fig




# --------------------------------------------------------------------------
# Figure 7: sums of squared errors

def _rate_label(name: str, rate: Rate) -> str:
    if rate.rate is None:
        return f"{name} (no fitted rate: fewer than {MIN_POINTS} cycles on an exponential)"
    return f"{name}: x{rate.rate:.3f} per cycle, fitted over cycles {rate.first}-{rate.last}"


def figure_sse(source: RunSource) -> Figure:
    """Figure 7: ``J_ex`` and ``J_ep`` per cycle (eq. 19) on a log axis, the
    rate fitted over the exponential part (:func:`ilc.report.rates.exponential_rate`)
    in the legend, the fit drawn dotted over its range (shaded), and
    cycles not learned from (``learned == False``) marked with a red x."""
    data = _bare(source)[0]
    df = data.summary
    if df.empty:
        raise RunError(f"{data.source}: no completed cycles; nothing to plot")
    fig = _new_figure(9, 5.5)
    ax = _subplots(fig)
    cyc = df["cycle"].to_numpy()
    marked = False                # label the "not learned" marker once
    for name, colour in (("J_ex", "tab:blue"), ("J_ep", "tab:orange")):
        if name not in df:
            continue
        J = df[name].to_numpy(dtype=float)
        shown = np.where(np.isfinite(J) & (J > 0), J, np.nan)      # log axis
        rate = exponential_rate(J)
        ax.plot(cyc, shown, "-", marker=".", color=colour, label=_rate_label(name, rate))
        if rate.rate is not None:     # the fit over its range only, and the range marked
            span = np.arange(rate.first, rate.last + 1)
            ax.plot(span, rate.line(span), ":", color="k", lw=1.5)
            ax.axvspan(rate.first, rate.last, color=colour, alpha=0.06, lw=0)
        if "learned" in df:
            off = ~df["learned"].fillna(True).to_numpy(dtype=bool)
            if off.any():
                ax.plot(cyc[off], shown[off], "x", color="tab:red", ms=9, mew=2,
                        label="_" if marked else "not learned from")
                marked = True
    ax.set_yscale("log")
    ax.set(xlabel="cycle j", ylabel="sum of squared errors",
           title=f"Sums of squared errors {summary_schema.label('J_ex')}, {summary_schema.label('J_ep')} "
                 f"(paper, Figure 7)\n{data.title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig




# --------------------------------------------------------------------------
# the learned feedforward

def figure_feedforward(source: RunSource, cycles: Sequence[int] | None = None) -> Figure:
    """``u_ff(t)`` in 1/min for the chosen cycles, held over each sample, and
    the applied ``u`` (feedforward + feedback, after the limit) of the last one."""
    data, chosen, colours = _drawn(source, cycles)
    fig = _new_figure(10, 5.5)
    ax = _subplots(fig)
    for j in chosen:
        trial = data.trial(j)
        u_ff = _eng("u", trial.u_ff)
        # u(k) holds over [t_k, t_k+1): repeat the last value to close the step
        ax.step(trial.t, np.append(u_ff, u_ff[-1]), where="post", color=colours[j],
                label=f"u_ff cycle {j}")
        _mark_switch(ax, trial, np.append(u_ff, u_ff[-1]), colours[j])
    last = data.trial(chosen[-1])
    u = _eng("u", last.u)
    ax.step(last.t, np.append(u, u[-1]), where="post", color="k", lw=0.8, alpha=0.7,
            label=f"u applied, cycle {chosen[-1]}")
    ax.set(xlabel="t [s]", ylabel=f"u [{ENG_UNIT['u']}]",
           title=f"Feedforward u_ff and applied input u; o = switch\n{data.title}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    _cycle_colourbar(fig, ax, chosen, data.completed)
    return fig




# --------------------------------------------------------------------------
# all of them

#: the figures of one run, in the report's order: name -> function of the run
FIGURES = {
    "tracking": figure_tracking,
    "transition": figure_transition,
    "sse": figure_sse,
    "feedforward": figure_feedforward,
}


def figures(source: RunSource) -> dict[str, Figure]:
    """Every figure of ``source`` with its defaults (``"tracking"``, ``"transition"``,
    ``"sse"``, ``"feedforward"``), its summary read and its cycles loaded once."""
    data = run_data(source)
    return {name: draw(data) for name, draw in FIGURES.items()}


def plot_all(store: RunStore, data: RunData | None = None, names: Sequence[str] | None = None) -> list[Path]:
    """Save every figure with its defaults as ``figures/<name>.png``: tracking,
    transition, SSE, feedforward; none if the run's store options say
    ``figures: false``.  ``data``: the run's :func:`run_data`, if the caller
    has it already (the report does); ``names``: only these of :data:`FIGURES`."""
    if getattr(store, "options", None) is not None and not store.options.figures:
        return []
    data = run_data(store) if data is None else data
    return [_save(draw(data), store, f"{name}.png") for name, draw in FIGURES.items()
            if names is None or name in names]


# --------------------------------------------------------------------------
# several runs

def figure_sse_overlay(sources: Sequence[RunSource], labels: Sequence[str]) -> Figure:
    """``J_ex`` (left) and ``J_ep`` (right) per cycle of several runs, log axes,
    one colour per run, labelled with ``labels``."""
    if len(sources) != len(labels):
        raise ValueError("figure_sse_overlay: one label per run")
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    fig = _new_figure(13, 5.5, top=0.85, wspace=0.18)
    axes = _subplots(fig, 1, 2, sharex=True)
    for i, (source, label) in enumerate(zip(sources, labels)):
        df = _bare(source)[0].summary
        for ax, name in zip(axes, ("J_ex", "J_ep")):
            if df.empty or name not in df:
                continue
            J = df[name].to_numpy(dtype=float)
            shown = np.where(np.isfinite(J) & (J > 0), J, np.nan)
            r = exponential_rate(J)
            rate = f" (x{r.rate:.3f}/cycle, cycles {r.first}-{r.last})" if r.rate is not None else ""
            ax.plot(df["cycle"], shown, marker=".", color=cmap(i % 10), label=label + rate)
    for ax, name in zip(axes, ("J_ex", "J_ep")):
        ax.set_yscale("log")
        ax.set(xlabel="cycle j", ylabel=summary_schema.label(name), title=f"{name} per cycle")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend(loc="best", fontsize="small")
    fig.suptitle("Sums of squared errors of several runs (paper, Figure 7)")
    return fig
