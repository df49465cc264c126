"""Reports of runs: one run (:func:`write_report`), several runs (:func:`compare`).

Both write Markdown and a self-contained HTML page: the figures are embedded
as base64 PNG data URIs and the CSS is inline, so the page opens offline and
can be mailed as one file.  Values in the tables are in the summary's units:
``J_ex`` in mm^2, ``J_ep`` in bar^2 (eq. 19), ``e_x_max`` in mm, ``e_p_max`` in
bar.  The paper's target (section 5) is ``e_x_max <= 0.1 mm`` and
``e_p_max <= 1 bar``, reached there after the 45th cycle.
"""

from __future__ import annotations

import base64
import html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ilc.report import figures as plots
from ilc.errors import RunError
from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM, first_within_tolerance, fit_rate
from ilc.runs.store import RunStore, atomic_write_bytes, atomic_write_text
from ilc.units import TO_ENG

#: cycles listed in the report's table (those that exist, and the last)
TABLE_CYCLES = (1, 10, 45)

#: the key settings: (symbol, unit shown, SI -> shown factor).  The resolved
#: campaign is SI; the ILC weights are already in the paper's scaling.
KEY_SETTINGS = (
    ("sp", "bar", TO_ENG["p"]),
    ("K_px", "1/min/mm", TO_ENG["u"] / TO_ENG["x"]),
    ("K_pp", "1/min/bar", TO_ENG["u"] / TO_ENG["p"]),
    ("q_x", "", 1.0), ("q_p", "", 1.0), ("q_u", "", 1.0),
    ("eta", "", 1.0), ("cycles", "", 1.0),
)
#: the campaign sections whose settings the report lists
SECTIONS = ("switch", "controller", "ilc")

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { border-bottom: 2px solid #444; padding-bottom: .2em; }
h2 { margin-top: 1.6em; border-bottom: 1px solid #bbb; }
table { border-collapse: collapse; margin: .6em 0; }
th, td { border: 1px solid #bbb; padding: .25em .6em; text-align: left; }
th { background: #eee; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
code { background: #f4f4f4; padding: 0 .2em; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #555; font-size: .9em; }
"""


# --------------------------------------------------------------------------
# content, independent of the output format

@dataclass
class _Table:
    header: list[str]
    rows: list[list[str]]
    numeric: set[int] = field(default_factory=set)   # right-aligned columns


@dataclass
class _Figure:
    png: Path
    caption: str


@dataclass
class _Section:
    """A heading and its blocks, in order: paragraphs (str), tables, figures."""
    title: str
    blocks: list[str | _Table | _Figure] = field(default_factory=list)


def _fmt(value: Any) -> str:
    """A value for a table: 4 significant digits, '-' when missing."""
    if value is None or value is pd.NA:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return "-" if math.isnan(value) else f"{float(value):.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _leaves(tree: Any, prefix: str) -> list[tuple[str, Any]]:
    """Flatten nested dicts to ``("a.b.c", value)``."""
    if isinstance(tree, dict):
        out = []
        for k, v in tree.items():
            out += _leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [(prefix, tree)]


def _find_setting(resolved: dict, key: str) -> tuple[str, Any] | None:
    """The first ``key`` under the campaign's sections (any depth), else at top level."""
    for section in SECTIONS:
        for path, value in _leaves(resolved.get(section), section):
            if path.rsplit(".", 1)[-1] == key:
                return path, value
    if key in resolved and not isinstance(resolved[key], dict):
        return key, resolved[key]
    return None


def _rate_text(J: np.ndarray) -> tuple[str, str, str]:
    """(rate per cycle, cycles fitted, cycles per decade) for the rates table."""
    r, first, last = fit_rate(J)
    if not np.isfinite(r):
        return "-", "-", "-"
    decade = f"{math.log(0.1) / math.log(r):.3g}" if 0 < r < 1 else "-"
    return f"{r:.4g}", f"{first}-{last}", decade


def _run_sections(store: RunStore, df: pd.DataFrame,
                  figures: list[Path]) -> tuple[str, list[_Section]]:
    resolved, meta = store.resolved, store.meta
    done = len(df)
    title = f"ILC run: {store.name}"
    sections = []

    intro = _Section("Run")
    if resolved.get("description"):
        intro.blocks.append(str(resolved["description"]).strip())
    fmus = meta.get("fmu_sha256") or {}
    fmu_text = ", ".join(f"{k}: {v}" for k, v in fmus.items()) if isinstance(fmus, dict) else _fmt(fmus)
    intro.blocks.append(_Table(["item", "value"], [
        ["campaign", store.name],
        ["run directory", str(store.path)],
        ["completed cycles", str(done)],
        ["ilc version", _fmt(meta.get("ilc_version"))],
        ["git commit", _fmt(meta.get("git_commit")) if meta.get("git_commit") else "none (not in git)"],
        ["FMU sha256", fmu_text or "-"],
        ["started", _fmt(meta.get("started"))],
        ["host", _fmt(meta.get("host"))],
        ["python / numpy / fmpy", " / ".join(_fmt(meta.get(k)) for k in ("python", "numpy", "fmpy"))],
    ]))
    sections.append(intro)

    settings = _Section("Settings")
    rows = []
    for key, unit, factor in KEY_SETTINGS:
        found = _find_setting(resolved, key)
        if found is None:
            rows.append([key, "not set", ""])
            continue
        path, value = found
        if factor != 1.0 and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = value * factor
        rows.append([key, _fmt(value) + (f" {unit}" if unit else ""), path])
    settings.blocks.append(_Table(["symbol", "value", "campaign key"], rows, numeric={1}))
    shown = {r[2] for r in rows}
    others = [(p, v) for s in SECTIONS if resolved.get(s) is not None
              for p, v in _leaves(resolved.get(s), s) if p not in shown]
    if others:
        settings.blocks.append(f"The other settings under {', '.join(SECTIONS)} in the "
                               "resolved campaign (SI units):")
        settings.blocks.append(_Table(["key", "value"], [[p, _fmt(v)] for p, v in others],
                                      numeric={1}))
    sections.append(settings)

    results = _Section("Results")
    if done == 0:
        results.blocks.append("No cycle has completed yet.")
    else:
        chosen = sorted({c for c in TABLE_CYCLES if c <= done} | {done})
        cols = [("cycle", "cycle"), ("J_ex", "J_ex [mm^2]"), ("J_ep", "J_ep [bar^2]"),
                ("e_x_max", "e_x_max [mm]"), ("e_p_max", "e_p_max [bar]"), ("status", "status")]
        rows = []
        for c in chosen:
            rec = df.loc[df["cycle"] == c].iloc[0]
            rows.append([_fmt(rec[k]) if k in rec.index else "-" for k, _ in cols])
        results.blocks.append(_Table([h for _, h in cols], rows, numeric={0, 1, 2, 3, 4}))
        hit = first_within_tolerance(df)
        results.blocks.append(
            f"First cycle with e_x_max <= {E_X_TOL_MM:g} mm and e_p_max <= {E_P_TOL_BAR:g} bar: "
            + (f"cycle {hit}." if hit is not None else "not reached.")
            + " (The paper reaches this after the 45th cycle.)")
        rate_rows = []
        for name in ("J_ex", "J_ep"):
            if name in df:
                rate_rows.append([name, *_rate_text(df[name].to_numpy(dtype=float))])
        results.blocks.append(_Table(["cost", "fitted rate J_{j+1}/J_j", "cycles fitted",
                                      "cycles per decade"], rate_rows, numeric={1, 3}))
        if "learned" in df:
            skipped = df.loc[~df["learned"].fillna(True).astype(bool), "cycle"].tolist()
            if skipped:
                results.blocks.append("Cycles not learned from: "
                                          + ", ".join(str(c) for c in skipped) + ".")
    sections.append(results)

    if figures:
        captions = {
            "tracking.png": "Ram position before and pressure after the switch, with the "
                            "errors (paper, Figure 5).",
            "transition.png": "The pressure at the switch in detail (paper, Figure 5 right).",
            "sse.png": "Sums of squared errors per cycle and the fitted rate (paper, Figure 7).",
            "feedforward.png": "The learned feedforward and the applied input.",
        }
        sections.append(_Section("Figures", [_Figure(p, captions.get(p.name, p.stem))
                                             for p in figures]))
    return title, sections


# --------------------------------------------------------------------------
# rendering

def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _markdown(title: str, sections: list[_Section], base: Path) -> str:
    out = [f"# {title}", ""]
    for s in sections:
        out += [f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, str):
                out += [b, ""]
            elif isinstance(b, _Table):
                out.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
                out.append("|" + "|".join("---:" if i in b.numeric else "---"
                                          for i in range(len(b.header))) + "|")
                out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
                out.append("")
            else:
                rel = b.png.relative_to(base) if b.png.is_relative_to(base) else b.png
                out += [f"![{b.caption}]({rel.as_posix()})", "", f"*{b.caption}*", ""]
    return "\n".join(out)


def _html(title: str, sections: list[_Section]) -> str:
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           f"<title>{e(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
           f"<h1>{e(title)}</h1>"]
    for s in sections:
        out.append(f"<h2>{e(s.title)}</h2>")
        for b in s.blocks:
            if isinstance(b, str):
                out.append(f"<p>{e(b)}</p>")
            elif isinstance(b, _Table):
                out.append("<table>")
                out.append("<tr>" + "".join(f"<th>{e(h)}</th>" for h in b.header) + "</tr>")
                for row in b.rows:
                    out.append("<tr>" + "".join(
                        f'<td class="num">{e(c)}</td>' if i in b.numeric else f"<td>{e(c)}</td>"
                        for i, c in enumerate(row)) + "</tr>")
                out.append("</table>")
            else:
                data = base64.b64encode(b.png.read_bytes()).decode("ascii")
                out.append(f'<figure><img alt="{e(b.caption)}" '
                           f'src="data:image/png;base64,{data}">'
                           f"<figcaption>{e(b.caption)}</figcaption></figure>")
    out += ["</body>", "</html>", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------
# public

def write_report(store: RunStore) -> tuple[Path, Path]:
    """Draw the figures (:func:`ilc.report.figures.plot_all`) and write ``report.md``
    and a self-contained ``report.html`` into the run directory.

    Returns ``(report.md, report.html)``.  A run without completed cycles
    gets a report without results or figures.  The summary is read once and
    each drawn cycle loaded once (:func:`ilc.report.figures.run_data`).
    """
    df = store.summary()
    figures: list[Path] = []
    if len(df):
        figures = plots.plot_all(store)
    title, sections = _run_sections(store, df, figures)
    md = store.write_text("report.md", _markdown(title, sections, store.path))
    page = store.write_text("report.html", _html(title, sections))
    return md, page


def _labels(stores: Sequence[RunStore]) -> list[str]:
    labels = [f"{s.name} / {s.path.name}" for s in stores]
    # two runs from different roots may share campaign and folder name
    return [lab if labels.count(lab) == 1 else f"{lab} (#{i + 1})" for i, lab in enumerate(labels)]


def compare(run_dirs: Sequence[Path], out: Path) -> Path:
    """Overlay the SSE curves of several runs and tabulate their final errors.

    ``out`` is either an ``.html`` file (the Markdown and the PNG are written
    beside it, as ``<stem>.md`` and ``<stem>_sse.png``) or a directory (then
    ``compare.html``, ``compare.md``, ``compare_sse.png`` in it).  Returns the
    HTML path.
    """
    if not run_dirs:
        raise RunError("compare: no run directories given; name at least one")
    from ilc.runs.runner import open_checked

    stores = [open_checked(Path(d), "ilc compare") for d in run_dirs]
    out = Path(out)
    page = out if out.suffix.lower() == ".html" else out / "compare.html"
    md_path = page.with_suffix(".md")
    png = page.with_name(page.stem + "_sse.png")

    labels = _labels(stores)
    fig = plots.figure_sse_overlay(stores, labels)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=plots.DPI)
    atomic_write_bytes(png, buf.getvalue())

    header = ["run", "cycles", "final J_ex [mm^2]", "final J_ep [bar^2]",
              "final e_x_max [mm]", "final e_p_max [bar]", "rate J_ex", "rate J_ep",
              f"first cycle within {E_X_TOL_MM:g} mm / {E_P_TOL_BAR:g} bar"]
    rows = []
    for store, label in zip(stores, labels):
        df = store.summary()
        if df.empty:
            rows.append([label, "0"] + ["-"] * (len(header) - 2))
            continue
        last = df.iloc[-1]
        hit = first_within_tolerance(df)
        rows.append([label, str(len(df))]
                    + [_fmt(last[k]) if k in last.index else "-"
                       for k in ("J_ex", "J_ep", "e_x_max", "e_p_max")]
                    + [_rate_text(df[k].to_numpy(dtype=float))[0] if k in df else "-"
                       for k in ("J_ex", "J_ep")]
                    + [str(hit) if hit is not None else "not reached"])
    section = _Section("Runs compared", [
        f"{len(stores)} runs: " + "; ".join(f"{lab} ({s.path})" for s, lab in zip(stores, labels)),
        _Table(header, rows, numeric={1, 2, 3, 4, 5, 6, 7}),
        _Figure(png, "Sums of squared errors per cycle (log scale)."),
    ])
    title = "ILC runs compared"
    atomic_write_text(md_path, _markdown(title, [section], page.parent))
    atomic_write_text(page, _html(title, [section]))
    return page
