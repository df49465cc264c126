"""The paper's figures, drawn for any run directory.

* :func:`figure_tracking` -- Figure 5 left and centre: the ram position
  ``x`` and its reference ``w_x`` before the switch, the pressure ``p`` and
  ``w_p`` after it, and under each the error (``e_x = w_x - x`` in mm,
  ``e_p = w_p - p`` in bar).
* :func:`figure_transition` -- Figure 5 right: the pressure around the switch.
* :func:`figure_sse` -- Figure 7: the sums of squared errors ``J_ex`` and
  ``J_ep`` (eq. 19) per cycle, on a log axis, with the fitted learning rate.
* :func:`figure_feedforward` -- the learned feedforward ``u_ff`` and the
  applied input ``u``.

Each ``figure_*`` returns a :class:`matplotlib.figure.Figure` (no pyplot, no
global state, the Agg canvas); each ``plot_*`` saves that figure as PNG in
the run's ``figures/`` and returns the path.  Axes are in engineering units
(mm, bar, 1/min, s, see :mod:`ilc.units`); the switch sample ``k_switch`` is
marked with a circle, as in the paper.

"Before the switch" means samples ``k = 0..k_switch`` and "after" means
``k = k_switch..N`` (the switch sample belongs to both, so the curves meet
the circle); a cycle without a switch is all "before".
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .errors import RunError
from .metrics import fit_rate
from .store import RunStore
from .trial import TrialResult
from .units import ENG_UNIT, TO_ENG

#: cycles shown by default, as in the paper's Figure 5 (those that exist)
DEFAULT_CYCLES = (1, 10, 45)
DPI = 120


# --------------------------------------------------------------------------
# learning rate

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


def _save(fig: Figure, store: RunStore, name: str) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    return store.write_bytes(Path(store.figures_dir.name) / name, buf.getvalue())


def _title(store: RunStore) -> str:
    return f"{store.name} - run {store.path.name}"


def choose_cycles(store: RunStore, cycles: Sequence[int] | None = None) -> list[int]:
    """The cycles to draw: ``cycles`` (each must be completed), or by default
    1, 10, 45 and the last completed, whichever exist."""
    done = store.completed_cycles()
    if done == 0:
        raise RunError(f"{store.path}: no completed cycles; nothing to plot")
    if cycles is None:
        wanted = {c for c in DEFAULT_CYCLES if c <= done} | {done}
        if getattr(store, "options", None) is not None and store.options.lean:  # a lean run keeps some trajectories only (ilc.store, "Lean runs")
            stored = store.stored_cycles()
            wanted = (wanted & set(stored)) or set(stored[-1:])
            if not wanted:
                raise RunError(f"{store.path}: no trajectories kept (store.trajectories: none); "
                               "nothing to plot")
        return sorted(wanted)
    chosen = sorted({int(c) for c in cycles})
    bad = [c for c in chosen if not 1 <= c <= done]
    if bad or not chosen:
        raise RunError(f"{store.path}: cannot plot cycle(s) {bad or 'none given'}: "
                       f"completed cycles are 1..{done}")
    return chosen


def _colours(cycles: Sequence[int], last: int) -> dict[int, tuple]:
    """One colour per cycle, from dark (cycle 1) to bright (the last cycle)."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    span = max(last - 1, 1)
    return {c: cmap(0.9 * (c - 1) / span) for c in cycles}


def _split(trial: TrialResult) -> tuple[slice, slice | None]:
    """Sample ranges before (``0..k_switch``) and after (``k_switch..N``) the switch."""
    ks = trial.k_switch
    if ks is None:
        return slice(0, trial.N + 1), None
    return slice(0, ks + 1), slice(ks, trial.N + 1)


def _eng(role: str, values: np.ndarray) -> np.ndarray:
    return np.asarray(values) * TO_ENG[role]


def _sp(store: RunStore) -> float | None:
    """The switching pressure in Pa from the resolved campaign, if it says."""
    switch = store.resolved.get("switch")
    sp = switch.get("sp") if isinstance(switch, dict) else None
    if isinstance(sp, bool) or not isinstance(sp, (int, float)):
        return None
    return float(sp)


def _mark_switch(ax: Axes, trial: TrialResult, values: np.ndarray, colour) -> None:
    if trial.k_switch is not None:
        ax.plot(trial.t[trial.k_switch], values[trial.k_switch], "o", mfc="none",
                mec=colour, ms=8, mew=1.5)


# --------------------------------------------------------------------------
# Figure 5: tracking before and after the switch

def figure_tracking(store: RunStore, cycles: Sequence[int] | None = None) -> Figure:
    """Figure 5: ``x``, ``w_x`` before the switch (top left) and ``e_x`` in mm
    (bottom left); ``p``, ``w_p`` after the switch (top right) and ``e_p`` in
    bar (bottom right), for the chosen cycles (see :func:`choose_cycles`).

    Lines carry labels ``"cycle j"`` (measured), ``"w_x"`` / ``"w_p"``
    (reference) and ``"e_x cycle j"`` / ``"e_p cycle j"`` (errors), so tests
    and users can find the plotted data with ``ax.get_lines()``.
    """
    chosen = choose_cycles(store, cycles)
    colours = _colours(chosen, store.completed_cycles())
    fig = _new_figure(13, 8, top=0.95, hspace=0.18, wspace=0.16)
    (ax_x, ax_p), (ax_ex, ax_ep) = fig.subplots(2, 2, sharex="col")
    ref_x = ref_p = None          # reference over the widest before / after range
    for j in chosen:
        trial = store.load_cycle(j)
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
    fig.suptitle(f"Tracking per cycle (paper, Figure 5); o = switch\n{_title(store)}")
    return fig


def plot_tracking(store: RunStore, cycles: Sequence[int] | None = None) -> Path:
    """Save :func:`figure_tracking` as ``figures/tracking.png``."""
    return _save(figure_tracking(store, cycles), store, "tracking.png")


# --------------------------------------------------------------------------
# Figure 5 right: the transition in detail

def figure_transition(store: RunStore, cycles: Sequence[int] | None = None,
                      window: float = 0.3) -> Figure:
    """The pressure ``p`` and ``w_p`` within ``+-window`` s of each chosen
    cycle's switch time, with the switching level ``sp`` (paper, Figure 5 right)."""
    if not window > 0:
        raise RunError(f"transition window: expected > 0 s, got {window!r}")
    chosen = choose_cycles(store, cycles)
    colours = _colours(chosen, store.completed_cycles())
    fig = _new_figure(9, 5.5)
    ax = fig.subplots()
    lo, hi, ref = np.inf, -np.inf, None
    for j in chosen:
        trial = store.load_cycle(j)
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
    sp = _sp(store)
    if sp is not None:
        ax.axhline(_eng("p", sp), color="tab:red", ls=":", lw=1,
                   label=f"sp = {_eng('p', sp):.4g} {ENG_UNIT['p']}")
    ax.set(xlabel="t [s]", ylabel=f"p [{ENG_UNIT['p']}]",
           title=f"Hydraulic pressure at the switch (+-{window:g} s); o = switch\n{_title(store)}")
    ax.grid(True, alpha=0.3)
    if ax.get_lines():
        ax.legend(loc="best", fontsize="small")
    return fig


def plot_transition(store: RunStore, cycles: Sequence[int] | None = None,
                    window: float = 0.3) -> Path:
    """Save :func:`figure_transition` as ``figures/transition.png``."""
    return _save(figure_transition(store, cycles, window), store, "transition.png")


# --------------------------------------------------------------------------
# Figure 7: sums of squared errors

def _rate_label(name: str, J: np.ndarray) -> str:
    r, first, last = fit_rate(J)
    if not np.isfinite(r):
        return name
    return f"{name}: x{r:.3f} per cycle (fit over cycles {first}-{last})"


def figure_sse(store: RunStore) -> Figure:
    """Figure 7: ``J_ex`` and ``J_ep`` per cycle (eq. 19) on a log axis, the
    fitted rate (:func:`fit_rate`) in the legend, the fit drawn dotted, and
    cycles not learned from (``learned == False``) marked with a red x."""
    df = store.summary()
    if df.empty:
        raise RunError(f"{store.path}: no completed cycles; nothing to plot")
    fig = _new_figure(9, 5.5)
    ax = fig.subplots()
    cyc = df["cycle"].to_numpy()
    marked = False                # label the "not learned" marker once
    for name, colour in (("J_ex", "tab:blue"), ("J_ep", "tab:orange")):
        if name not in df:
            continue
        J = df[name].to_numpy(dtype=float)
        shown = np.where(np.isfinite(J) & (J > 0), J, np.nan)      # log axis
        ax.plot(cyc, shown, "-", marker=".", color=colour, label=_rate_label(name, J))
        r, first, last = fit_rate(J)
        if np.isfinite(r):
            use = (cyc >= first) & (cyc <= last) & np.isfinite(shown)
            a = np.mean(np.log(J[use]) - cyc[use] * np.log(r))
            span = np.arange(first, last + 1)
            ax.plot(span, np.exp(a) * r ** span, ":", color=colour, lw=1.5)
        if "learned" in df:
            off = ~df["learned"].fillna(True).to_numpy(dtype=bool)
            if off.any():
                ax.plot(cyc[off], shown[off], "x", color="tab:red", ms=9, mew=2,
                        label="_" if marked else "not learned from")
                marked = True
    ax.set_yscale("log")
    ax.set(xlabel="cycle j", ylabel="sum of squared errors",
           title=f"Sums of squared errors J_ex [mm^2], J_ep [bar^2] (paper, Figure 7)\n{_title(store)}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


def plot_sse(store: RunStore) -> Path:
    """Save :func:`figure_sse` as ``figures/sse.png``."""
    return _save(figure_sse(store), store, "sse.png")


# --------------------------------------------------------------------------
# the learned feedforward

def figure_feedforward(store: RunStore, cycles: Sequence[int] | None = None) -> Figure:
    """``u_ff(t)`` in 1/min for the chosen cycles, held over each sample, and
    the applied ``u`` (feedforward + feedback, after the limit) of the last one."""
    chosen = choose_cycles(store, cycles)
    colours = _colours(chosen, store.completed_cycles())
    fig = _new_figure(10, 5.5)
    ax = fig.subplots()
    for j in chosen:
        trial = store.load_cycle(j)
        u_ff = _eng("u", trial.u_ff)
        # u(k) holds over [t_k, t_k+1): repeat the last value to close the step
        ax.step(trial.t, np.append(u_ff, u_ff[-1]), where="post", color=colours[j],
                label=f"u_ff cycle {j}")
        _mark_switch(ax, trial, np.append(u_ff, u_ff[-1]), colours[j])
    last = store.load_cycle(chosen[-1])
    u = _eng("u", last.u)
    ax.step(last.t, np.append(u, u[-1]), where="post", color="k", lw=0.8, alpha=0.7,
            label=f"u applied, cycle {chosen[-1]}")
    ax.set(xlabel="t [s]", ylabel=f"u [{ENG_UNIT['u']}]",
           title=f"Feedforward u_ff and applied input u; o = switch\n{_title(store)}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


def plot_feedforward(store: RunStore, cycles: Sequence[int] | None = None) -> Path:
    """Save :func:`figure_feedforward` as ``figures/feedforward.png``."""
    return _save(figure_feedforward(store, cycles), store, "feedforward.png")


def plot_all(store: RunStore) -> list[Path]:
    """Every figure with its defaults: tracking, transition, SSE, feedforward.

    None if the run's store options say ``figures: false``."""
    if getattr(store, "options", None) is not None and not store.options.figures:
        return []
    store = _ReadOnce(store)   # three figures draw the same cycles: read each cycle file once
    return [plot_tracking(store), plot_transition(store), plot_sse(store),
            plot_feedforward(store)]


class _ReadOnce:
    """A store whose cycles are read from disk once (the rest is the store's own)."""

    def __init__(self, store):
        self._store, self._trials = store, {}

    def load_cycle(self, j: int) -> TrialResult:
        if j not in self._trials:
            self._trials[j] = self._store.load_cycle(j)
        return self._trials[j]

    def __getattr__(self, name):
        return getattr(self._store, name)


# --------------------------------------------------------------------------
# several runs

def figure_sse_overlay(stores: Sequence[RunStore], labels: Sequence[str]) -> Figure:
    """``J_ex`` (left) and ``J_ep`` (right) per cycle of several runs, log axes,
    one colour per run, labelled with ``labels``."""
    if len(stores) != len(labels):
        raise ValueError("figure_sse_overlay: one label per run")
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    fig = _new_figure(13, 5.5, top=0.85, wspace=0.18)
    axes = fig.subplots(1, 2, sharex=True)
    for i, (store, label) in enumerate(zip(stores, labels)):
        df = store.summary()
        for ax, name in zip(axes, ("J_ex", "J_ep")):
            if df.empty or name not in df:
                continue
            J = df[name].to_numpy(dtype=float)
            shown = np.where(np.isfinite(J) & (J > 0), J, np.nan)
            r = fit_rate(J)[0]
            rate = f" (x{r:.3f}/cycle)" if np.isfinite(r) else ""
            ax.plot(df["cycle"], shown, marker=".", color=cmap(i % 10), label=label + rate)
    for ax, name, unit in zip(axes, ("J_ex", "J_ep"), ("mm^2", "bar^2")):
        ax.set_yscale("log")
        ax.set(xlabel="cycle j", ylabel=f"{name} [{unit}]", title=f"{name} per cycle")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend(loc="best", fontsize="small")
    fig.suptitle("Sums of squared errors of several runs (paper, Figure 7)")
    return fig
