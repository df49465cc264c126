"""A sweep's figures and report, and sweeps compared.

Figures (PNG in ``figures/``, embedded in ``report.html``):

* ``spread.png`` -- ``J_ex`` and ``J_ep`` (eq. 19) per cycle over the variants
  that ran: the median and the 10-90 % band, log axes;
* ``final_<i>.png`` -- the final ``e_x_max`` (mm) and ``e_p_max`` (bar) against
  each varied numeric key, one point per variant, the failed and diverged
  ones marked at the top of the axis, the paper's tolerances dashed;
* ``heatmap.png`` -- over the first two grid keys: the first cycle within
  0.1 mm and 1 bar, the final e_x_max and e_p_max (medians over the other
  keys' values).  A variant that never reached the tolerance (or failed)
  counts as "never", later than any cycle (:func:`median_cycle`): a cell
  reads "never" when half or more of its variants never got there, and says
  how many did not otherwise.

The report lists the settings, the outcome counts, the answer to "over what
range does the learning converge, and how fast" (the range of each varied
key over the variants that reached the tolerance, and the median cycle and
rate), the failures with their reasons, and the whole table.
"""

from __future__ import annotations

import io
import json
import math
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from ilc.report import figures as plots
from ilc.errors import RunError
from ilc.report.pages import E_P_TOL_BAR, E_X_TOL_MM, _Figure, _fmt, _html, _markdown, _Section, _Table
from ilc.runs import summary as summary_schema
from ilc.runs.store import atomic_write_bytes, atomic_write_text
from ilc.sweep.results import OUTCOME_COLUMNS, STATUSES, TABLE_PARQUET, read_records, read_table

SWEEP_JSON = "sweep.json"
FIGURES = "figures"


def is_sweep_dir(path: Path) -> bool:
    return (Path(path) / SWEEP_JSON).is_file()


def _open(out: Path, finished: bool = False) -> tuple[dict, pd.DataFrame, dict[str, dict]]:
    """The sweep's settings, table and records; ``finished``: refuse a sweep with variants still to run."""
    out = Path(out)
    if not is_sweep_dir(out):
        raise RunError(f"{out}: not a sweep directory (no {SWEEP_JSON}; made by `ilc sweep`)")
    info = json.loads((out / SWEEP_JSON).read_text(encoding="utf-8"))
    keys = [v["key"] for v in info.get("variants", [])]
    table = read_table(out) if (out / TABLE_PARQUET).is_file() else None
    if table is None or (finished and set(table["key"]) != set(keys)):
        n = len(read_records(out, keys))
        raise RunError(f"{out}: the sweep {info['name']} is unfinished ({n} of {info['n_variants']} variants "
                       f"have a result, {'no' if table is None else 'an older'} results table); rerun "
                       f"`ilc sweep {info['source']} --out {out}` to finish it")
    records = read_records(out, list(table["key"]))
    return info, table, records


def median_cycle(cycles) -> float:
    """The median first cycle within tolerance, a variant that never got there counting as later than
    any (+inf): NaN for no variants, +inf ("never") when half or more never reached it."""
    v = np.array([math.inf if c is None or pd.isna(c) else float(c) for c in cycles], dtype=float)
    return float(np.median(v)) if v.size else math.nan


def cycle_text(cycles) -> str:
    """:func:`median_cycle` as text, with how many never reached it: ``36``, ``36 (1 of 3 never)``, ``never``."""
    m = median_cycle(cycles)
    n = len(cycles)
    never = sum(1 for c in cycles if c is None or pd.isna(c))
    if not n:
        return "-"
    if math.isinf(m):
        return "never" if never == n else f"never ({never} of {n})"
    return f"{m:.0f}" + (f" ({never} of {n} never)" if never else "")


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plots.DPI)
    return atomic_write_bytes(path, buf.getvalue())


def _per_cycle(records: Sequence[dict], name: str) -> np.ndarray:
    """(variants, cycles) of ``name``, NaN-padded where a variant stopped early."""
    rows = [r["per_cycle"][name] for r in records if r["per_cycle"][name]]
    n = max((len(r) for r in rows), default=0)
    out = np.full((len(rows), n), np.nan)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


def figure_spread(records: Sequence[dict], title: str):
    fig = plots._new_figure(12, 5, top=0.75, wspace=0.22)
    axes = fig.subplots(1, 2, sharex=True)
    for ax, name, colour in zip(axes, ("J_ex", "J_ep"), ("tab:blue", "tab:orange")):
        J = _per_cycle(records, name)
        if J.size:
            J = np.where(J > 0, J, np.nan)
            cyc = np.arange(1, J.shape[1] + 1)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # a cycle no variant reached: NaN, not drawn
                lo, med, hi = (np.nanpercentile(J, q, axis=0) for q in (10, 50, 90))
            ax.fill_between(cyc, lo, hi, color=colour, alpha=0.25, label="10-90 % of the variants")
            ax.plot(cyc, med, color=colour, marker=".", label=f"median of {J.shape[0]} variants")
            ax.set_yscale("log")
            ax.legend(loc="best", fontsize="small")
        ax.set(xlabel="cycle j", ylabel=summary_schema.label(name), title=f"{name} per cycle")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"Spread of the sums of squared errors (eq. 19) - {title}")
    return fig


def _numeric(table: pd.DataFrame, col: str) -> np.ndarray | None:
    v = pd.to_numeric(table[col], errors="coerce").to_numpy(dtype=float)
    return v if np.isfinite(v).any() else None


def figure_final(table: pd.DataFrame, col: str, title: str):
    x = _numeric(table, col)
    fig = plots._new_figure(12, 4.5, top=0.5, wspace=0.25, left=1.05)
    axes = fig.subplots(1, 2, sharex=True)
    ok = (table["status"] == "ok").to_numpy()
    for ax, name, tol in zip(axes, ("e_x_max", "e_p_max"), (E_X_TOL_MM, E_P_TOL_BAR)):
        unit = summary_schema.unit(name)
        y = table[name].to_numpy(dtype=float)
        ax.plot(x[ok], y[ok], "o", color="tab:blue", alpha=0.7, label="completed")
        ax.axhline(tol, ls="--", color="k", lw=1, label=f"target {tol:g} {unit}")
        if (~ok).any():
            top = np.nanmax(y[np.isfinite(y)]) if np.isfinite(y).any() else tol
            ax.plot(x[~ok], np.full((~ok).sum(), top * 1.5), "x", color="tab:red", ms=9, mew=2,
                    label="diverged / failed")
        ax.set_yscale("log")
        ax.set(xlabel=col, ylabel=f"final {name} [{unit}]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"Final errors against {col} - {title}")
    return fig


def _cells(table: pd.DataFrame, a: str, b: str, col: str) -> tuple[list, list, np.ndarray, list]:
    """The median of ``col`` over the variants of each (a, b) grid cell, and each cell's text.

    ``cycle_within``: :func:`median_cycle` (never = later than any cycle; +inf
    where half or more never got there); the final errors: over the variants
    with a value (NaN where none has one)."""
    xa, xb = sorted(table[a].unique()), sorted(table[b].unique())
    Z = np.full((len(xb), len(xa)), np.nan)
    text = [["-"] * len(xa) for _ in xb]
    for i, vb in enumerate(xb):
        for k, va in enumerate(xa):
            cell = table.loc[(table[a] == va) & (table[b] == vb), col]
            if col == "cycle_within":
                Z[i, k] = median_cycle(list(cell))
                text[i][k] = cycle_text(list(cell)).replace(" (", "\n(")
                continue
            v = pd.to_numeric(cell, errors="coerce").to_numpy(dtype=float)
            if np.isfinite(v).any():
                Z[i, k] = float(np.median(v[np.isfinite(v)]))
                text[i][k] = f"{Z[i, k]:.3g}"
    return xa, xb, Z, text


def figure_heatmap(table: pd.DataFrame, cols: Sequence[str], title: str):
    """Over two grid keys: the first cycle within tolerance, the final e_x_max and e_p_max
    (each the median over the variants of a cell, i.e. over the other keys' values)."""
    a, b = cols
    fig = plots._new_figure(17, 5.6, top=0.75, bottom=1.1, wspace=0.45, left=1.0)
    axes = fig.subplots(1, 3)
    panels = (("cycle_within", f"first cycle within {E_X_TOL_MM:g} mm and {E_P_TOL_BAR:g} bar (median)",
               "viridis_r"),
              ("e_x_max", f"final e_x_max [mm] (target {E_X_TOL_MM:g})", "magma_r"),
              ("e_p_max", f"final e_p_max [bar] (target {E_P_TOL_BAR:g})", "magma_r"))
    for ax, (col, label, cmap) in zip(axes, panels):
        xa, xb, Z, text = _cells(table, a, b, col)
        Z = np.where(np.isinf(Z), np.nan, Z)   # "never": no colour, its text says so
        im = ax.imshow(Z, origin="lower", aspect="auto", cmap=cmap)
        ax.set_xticks(range(len(xa)), [_fmt(v) for v in xa], rotation=45)
        ax.set_yticks(range(len(xb)), [_fmt(v) for v in xb])
        for i in range(len(xb)):
            for k in range(len(xa)):
                ok = np.isfinite(Z[i, k])
                # both colour maps run from light (small) to dark (large)
                dark = ok and float(im.norm(Z[i, k])) > 0.5
                ax.text(k, i, text[i][k], ha="center", va="center",
                        color="w" if dark else "k", fontsize="small")
        ax.set(xlabel=a, ylabel=b, title=label)
        fig.colorbar(im, ax=ax)
    fig.suptitle(f"Over the grid (median over the other keys) - {title}")
    return fig


def _grid_columns(info: dict) -> list[str]:
    return [a["column"] for a in info["axes"] if a["grid"] is not None]


def plot_sweep(out: Path) -> list[Path]:
    """Every figure of the sweep in ``out`` (see the module docstring)."""
    out = Path(out)
    info, table, records = _open(out)
    title = f"sweep {info['name']}"
    recs = [records[k] for k in table["key"] if k in records]
    paths = []
    if any(r["per_cycle"]["J_ex"] for r in recs):   # not an empty figure when no variant completed a cycle
        paths.append(_save(figure_spread(recs, title), out / FIGURES / "spread.png"))
    for i, a in enumerate(info["axes"]):
        if (_numeric(table, a["column"]) is not None and table[a["column"]].nunique() > 1
                and np.isfinite(table[["e_x_max", "e_p_max"]].to_numpy(dtype=float)).any()):
            paths.append(_save(figure_final(table, a["column"], title), out / FIGURES / f"final_{i}.png"))
    grid = [c for c in _grid_columns(info) if table[c].nunique() > 1]
    if len(grid) >= 2:   # the first two grid keys; more are folded into the medians
        paths.append(_save(figure_heatmap(table, grid[:2], title), out / FIGURES / "heatmap.png"))
    return paths


def _range_text(v: pd.Series) -> str:
    n = pd.to_numeric(v, errors="coerce")
    if n.notna().all() and len(n):
        return f"{_fmt(float(n.min()))} to {_fmt(float(n.max()))}"
    return ", ".join(sorted({_fmt(x) for x in v}))


def convergence_answer(info: dict, table: pd.DataFrame) -> list[str | _Table]:
    """Over what range of each varied key did the learning reach the tolerance, and how fast."""
    cols = [a["column"] for a in info["axes"]]
    reached = table[table["cycle_within"].notna()]
    n, k = len(table), len(reached)
    out: list[str | _Table] = [
        f"{k} of {n} variants reached e_x_max <= {E_X_TOL_MM:g} mm and e_p_max <= {E_P_TOL_BAR:g} bar; "
        + ", ".join(f"{int((table['status'] == s).sum())} {s}" for s in STATUSES[1:]
                    if s != "lost" or (table["status"] == s).any()) + "."]
    if k:
        c = reached["cycle_within"].astype(float)
        out.append(f"Those that reached it did so by cycle {int(c.min())} (fastest), {c.median():.0f} (median), "
                   f"{int(c.max())} (slowest); their fitted rate J_(j+1)/J_j is "
                   f"{_fmt(float(reached['rate'].median()))} per cycle (median).  Over all {n} variants, "
                   f"a variant that never got there counting as later than any cycle, the median is "
                   f"{cycle_text(list(table['cycle_within']))}.")
    rows = []
    for col in cols:
        swept = _range_text(table[col])
        ok = _range_text(reached[col]) if k else "none"
        notreached = table[table["cycle_within"].isna()]
        rows.append([col, swept, ok, _range_text(notreached[col]) if len(notreached) else "none"])
    out.append(_Table(["varied key", "swept", "reached the tolerance", "did not"], rows))
    return out


def _sections(out: Path, figures: list[Path]) -> tuple[str, list[_Section]]:
    info, table, _ = _open(out)
    cols = [a["column"] for a in info["axes"]]
    title = f"ILC sweep: {info['name']}"
    intro = _Section("Sweep")
    if info.get("description"):
        intro.blocks.append(str(info["description"]).strip())
    counts = table["status"].value_counts()
    intro.blocks.append(_Table(["item", "value"], [
        ["sweep file", info["source"]], ["base campaign", info["base"]],
        ["variants", f"{len(table)} of {info['n_variants']} with a result"],
        [" / ".join(STATUSES), " / ".join(str(int(counts.get(s, 0))) for s in STATUSES)],
        ["store per variant", json.dumps(info["store"])],
        ["wall time of the variants", f"{table['wall_s'].sum():.1f} s in total, "
                                      f"{table['wall_s'].median():.2f} s median"],
    ]))
    axes_rows = []
    for a in info["axes"]:
        if a["grid"] is not None:
            axes_rows.append([a["key"], "grid", ", ".join(_fmt(v) for v in a["grid"])])
        else:
            r = a["random"]
            axes_rows.append([a["key"], r["kind"], f"{_fmt(r['a'])}, {_fmt(r['b'])} {r['unit'] or ''}"])
    intro.blocks.append(_Table(["varied key", "how", "values"], axes_rows))
    answer = _Section("Convergence", convergence_answer(info, table))
    bad = table[table["status"] != "ok"]
    fails = _Section("Diverged and failed variants")
    if len(bad):
        fails.blocks.append(_Table(["variant", *cols, "status", "reason"],
                                   [[r["variant"], *[_fmt(r[c]) for c in cols], r["status"],
                                     str(r["reason"]).splitlines()[0][:300] if r["reason"] else ""]
                                    for _, r in bad.iterrows()]))
    else:
        fails.blocks.append("None.")
    fit_cols = [c for c in table.columns if c == "fit_used" or (c.startswith("fit ") and c.endswith(" [x]"))]
    shown = ["variant", *cols, *[c for c in OUTCOME_COLUMNS if c != "reason"], *fit_cols]
    full = _Section("All variants", [
        ("model.fit: fit_used, and the factor fitted on each named parameter (fit NAME [x]) to the variant's "
         "cycle 1. " if fit_cols else "")
        + "Final values of the last completed cycle: "
        + ", ".join(summary_schema.label(k) for k in ("J_ex", "J_ep", "e_x_max", "e_p_max")) + "; "
        f"{summary_schema.label('p_peak_bar')}: the largest measured pressure from cycle 2; "
        f"cycle_within: the first cycle within {E_X_TOL_MM:g} mm and {E_P_TOL_BAR:g} bar (never: not reached). "
        "The same table is results.parquet and results.csv.",
        _Table(shown, [[("never" if c == "cycle_within" and pd.isna(r[c]) else _fmt(r[c])) for c in shown]
                       for _, r in table.iterrows()],
               numeric=set(range(1, len(shown))))])
    captions = {"spread.png": "J_ex and J_ep per cycle: median and 10-90 % band over the variants.",
                "heatmap.png": "Over the first two grid keys: first cycle within tolerance, final errors."}
    figs = _Section("Figures", [_Figure(p, captions.get(p.name, "Final errors against a varied key; "
                                                                "x = diverged or failed.")) for p in figures])
    return title, [intro, answer, fails, figs, full]


def write_sweep_report(out: Path) -> tuple[Path, Path]:
    """Draw the figures and write ``report.md`` and a self-contained ``report.html`` in ``out``."""
    out = Path(out)
    figures = plot_sweep(out)
    title, sections = _sections(out, figures)
    md = atomic_write_text(out / "report.md", _markdown(title, sections, out))
    page = atomic_write_text(out / "report.html", _html(title, sections))
    return md, page


def compare_sweeps(dirs: Sequence[Path], out: Path) -> Path:
    """Several sweeps side by side: median J per cycle, counts, the convergence of each."""
    if not dirs:
        raise RunError("compare: no sweep directories given")
    opened = [(Path(d), *_open(Path(d), finished=True)) for d in dirs]
    out = Path(out)
    page = out if out.suffix.lower() == ".html" else out / "compare.html"
    png = page.with_name(page.stem + "_spread.png")
    fig = plots._new_figure(12, 5, top=0.5, wspace=0.22)
    axes = fig.subplots(1, 2, sharex=True)
    from matplotlib import colormaps
    cmap = colormaps["tab10"]
    rows = []
    for i, (d, info, table, records) in enumerate(opened):
        recs = [records[k] for k in table["key"] if k in records]
        for ax, name in zip(axes, ("J_ex", "J_ep")):
            J = _per_cycle(recs, name)
            if J.size:
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)   # a cycle no variant reached: NaN
                    med = np.nanmedian(np.where(J > 0, J, np.nan), axis=0)
                ax.plot(np.arange(1, len(med) + 1), med, marker=".", color=cmap(i % 10), label=info["name"])
        reached = table["cycle_within"].notna()
        rows.append([info["name"], str(d), str(len(table)), str(int(reached.sum())),
                     str(int((table["status"] == "diverged").sum())),
                     str(int(table["status"].isin(["failed", "lost"]).sum())),
                     cycle_text(list(table["cycle_within"])), _fmt(float(table["rate"].median())),
                     _fmt(float(table["e_x_max"].median())), _fmt(float(table["e_p_max"].median()))])
    for ax, name in zip(axes, ("J_ex", "J_ep")):
        ax.set_yscale("log")
        ax.set(xlabel="cycle j", ylabel=f"median {summary_schema.label(name)}")
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend(fontsize="small")
    fig.suptitle("Sweeps compared: median sums of squared errors per cycle")
    _save(fig, png)
    section = _Section("Sweeps compared", [
        _Table(["sweep", "directory", "variants", "reached tolerance", "diverged", "failed",
                "median first cycle within (never: later than any)", "median rate", "median final e_x_max [mm]",
                "median final e_p_max [bar]"], rows, numeric={2, 3, 4, 5, 6, 7, 8, 9}),
        _Figure(png, "Median J_ex and J_ep per cycle of each sweep.")])
    atomic_write_text(page.with_suffix(".md"), _markdown("ILC sweeps compared", [section], page.parent))
    atomic_write_text(page, _html("ILC sweeps compared", [section]))
    return page
