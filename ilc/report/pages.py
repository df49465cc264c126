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
from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM, first_within_tolerance
from ilc.report.rates import exponential_rate
from ilc.runs import summary as summary_schema
from ilc.runs.store import RunStore, atomic_write_bytes, atomic_write_text
from ilc.units import TO_ENG

#: cycles listed in the report's table (those that exist, and the last)
TABLE_CYCLES = (1, 10, 45)

_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { border-bottom: 2px solid #444; padding-bottom: .2em; }
h2 { margin-top: 1.6em; border-bottom: 1px solid #bbb; }
table { border-collapse: collapse; margin: .6em 0; }
th, td { border: 1px solid #bbb; padding: .25em .6em; text-align: left; }
th { background: #eee; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.passed { color: #1a7f37; font-weight: 600; }
td.failed { color: #cf222e; font-weight: 600; }
td.skipped, td.error { color: #9a6700; font-weight: 600; }
td.passed, td.failed, td.skipped, td.error { white-space: nowrap; }
td { vertical-align: top; overflow-wrap: anywhere; }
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
    numeric: set[int] = field(default_factory=set)   # columns whose numbers are right-aligned
    status: set[int] = field(default_factory=set)    # columns of PASSED / FAILED / SKIPPED, coloured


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


def _rate_text(J: np.ndarray) -> tuple[str, str, str]:
    """(rate per cycle, cycles fitted, cycles per decade) for the rates table: over the
    exponential part only (:func:`ilc.report.rates.exponential_rate`), or why there is none."""
    r = exponential_rate(J)
    if r.rate is None:
        return "none", r.why_none, "-"
    decade = f"{r.cycles_per_decade:.3g}" if r.cycles_per_decade is not None else "-"
    return f"{r.rate:.4g}", f"{r.first}-{r.last}", decade


def _run_sections(store: RunStore, df: pd.DataFrame,
                  figures: list[Path]) -> tuple[str, list[_Section]]:
    title = f"ILC run: {store.name}"
    sections = [_intro_section(store, len(df)), _expectations_section(store, df), _notices_section(store),
                _settings_section(store),
                _plant_section(store), _disturbances_section(store), _results_section(df)]
    if figures:
        sections.append(_figures_section(figures))
    return title, sections


def _intro_section(store: RunStore, done: int) -> _Section:
    resolved, meta = store.resolved, store.meta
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
    return intro


def expectation_outcomes(store: RunStore, df: pd.DataFrame | None = None) -> list:
    """The campaign's ``expect:`` judged on the run as stored (as ``ilc check`` judges it)."""
    from ilc.campaign.resolved import Expectations
    from ilc.runs.expect import evaluate

    raw = store.resolved.get("expect")
    ceiling = ((store.resolved.get("ilc") or {}).get("constraints") or {}).get("p_max")
    if not raw and ceiling is None:
        return []
    df = store.summary() if df is None else df
    # planned: the campaign's cycles before a --cycles override, else its own: an interrupted run skips
    planned = store.meta.get("planned_cycles") or (store.resolved.get("ilc") or {}).get("cycles")
    return evaluate(df, Expectations.model_validate(raw) if raw else None, planned=planned, ceiling=ceiling)


def _expectations_section(store: RunStore, df: pd.DataFrame) -> _Section:
    """Each check of ``expect:``, its bound and its result: what ``ilc run`` and the JUnit file judged."""
    from ilc.runs.expect import FAILED, PASSED

    sec = _Section("Expectations")
    outcomes = expectation_outcomes(store, df)
    if not outcomes:
        sec.blocks.append("The campaign states no expectations (expect:); nothing was judged.")
        return sec
    counts = {st: sum(o.status == st for o in outcomes) for st in (PASSED, FAILED)}
    sec.blocks.append(f"{counts[PASSED]} passed, {counts[FAILED]} failed, "
                      f"{len(outcomes) - counts[PASSED] - counts[FAILED]} skipped, of {len(outcomes)} "
                      "(a run shortened below its campaign's ilc.cycles skips what it did not reach).")
    sec.blocks.append(_Table(["result", "campaign key", "expected (the bound)", "found"],
                             [[o.status.upper(), o.key, o.name, o.message] for o in outcomes],
                             status={0}))
    return sec


def _notices_section(store: RunStore) -> _Section:
    """What the learner found that the reader should know (learning_notice.json): cycle, kind, message."""
    from ilc.runs.runner import _stored_notices

    sec = _Section("Learning notices")
    notices = _stored_notices(store)
    if not notices:
        sec.blocks.append("None: the learner found nothing to tell (no change of the machine, no flat learning).")
        return sec
    sec.blocks.append(_Table(["cycle", "kind", "notice"], [[str(n.cycle), n.kind or "-", n.message] for n in notices],
                             numeric={0}))
    return sec


def _settings_section(store: RunStore) -> _Section:
    """Every setting of switch, controller and ilc, with the unit the campaign files use."""
    from ilc.campaign.schema import RawController, RawIlc, RawSwitch

    from ilc.report.quantities import setting_rows

    resolved = store.resolved
    sec = _Section("Settings")
    rows = []
    for section, model in (("switch", RawSwitch), ("controller", RawController), ("ilc", RawIlc)):
        rows += [list(r) for r in setting_rows(section, model, resolved.get(section))]
    sec.blocks.append("The resolved campaign's settings, in the units campaign files use; a unit of 1 is "
                      "a bare number (the ILC weights q_x, q_p, q_u in the paper's scaling: errors in mm and "
                      "bar, feedforward in 1/min).")
    sec.blocks.append(_Table(["campaign key", "value", "unit"], rows, numeric={1}))
    return sec


def _plant_section(store: RunStore) -> _Section:
    """The mould and every parameter the campaign gives the plant (and the learning model, if it differs)."""
    from ilc.report.quantities import parameter_text

    resolved = store.resolved
    sec = _Section("Mould and plant")
    mould = resolved.get("mould") or {}
    plant = resolved.get("plant") or {}
    model = resolved.get("model") or {}
    sec.blocks.append(_Table(["item", "value"], [
        ["mould", f"{mould.get('name', '-')}: {mould.get('description') or 'no description'}"],
        ["mould file", str(mould.get("source") or "inline in the campaign")],
        ["plant FMU", str(plant.get("fmu", "-"))],
        ["learning model FMU", str(model.get("fmu", "-"))
         + (" (the plant's)" if model.get("fmu") == plant.get("fmu") else "")],
    ]))
    cache: dict = {}
    plant_params = plant.get("parameters") or {}
    model_params = model.get("parameters") or {}
    mould_params = mould.get("parameters") or {}
    names = list(dict.fromkeys([*plant_params, *model_params]))
    rows = []
    for name in names:
        p = plant_params.get(name)
        value, unit, about = parameter_text(p, plant.get("fmu"), name, cache) if p is not None else ("-", "", "")
        m = model_params.get(name)
        mv = parameter_text(m, model.get("fmu"), name, cache)[0] if m is not None else "-"
        origin = "mould" if name in mould_params and mould_params[name] == p else "campaign"
        rows.append([name, value, mv, unit, origin, about])
    if rows:
        sec.blocks.append("The parameters the campaign sets (the others keep the FMU's start values), in "
                          "the FMU's units; the learning model's where it differs from the plant.")
        sec.blocks.append(_Table(["parameter", "plant", "learning model", "unit", "from", "description"],
                                 rows, numeric={1, 2}))
    else:
        sec.blocks.append("The campaign sets no parameters: the FMU's start values hold.")
    _fit_blocks(store, sec, model.get("fmu"), cache)
    return sec


def _fit_blocks(store: RunStore, sec: _Section, fmu, cache: dict) -> None:
    """What ``model.fit`` found (model_fit.json), if the run fitted its model."""
    from ilc.learning.fit import ModelFit, stored_fit
    from ilc.report.quantities import parameter_text

    record = stored_fit(store)
    if record is None:
        return
    fit = ModelFit.from_dict(record)
    text = fit.text()
    sec.blocks.append(text[:1].upper() + text[1:] + "."
                      + (f" Fitted {fit.default}." if fit.default else ""))
    if fit.used:
        rows = []
        for name, nominal in fit.nominal.items():
            v0, unit, _ = parameter_text(nominal, fmu, name, cache)
            v1 = parameter_text(fit.fitted[name], fmu, name, cache)[0]
            rows.append([name, v0, v1, f"{fit.fitted[name] / nominal:.4g}", unit])
        sec.blocks.append(_Table(["fitted parameter", "nominal", "fitted", "factor", "unit"], rows, numeric={1, 2, 3}))


def _disturbances_section(store: RunStore) -> _Section:
    """The scheduled disturbances: parameter changes, sensor noise, drift."""
    from ilc.report.quantities import parameter_text, show

    resolved = store.resolved
    sec = _Section("Disturbances")
    items = resolved.get("disturbances") or []
    if not items:
        sec.blocks.append("None: every cycle runs the same plant.")
        return sec
    fmu = (resolved.get("plant") or {}).get("fmu")
    cache: dict = {}

    def cycles(c) -> str:
        return "all" if c is None else ", ".join(str(x) for x in c)

    rows = []
    for d in items:
        kind = d.get("kind")
        if kind == "parameters":
            what = "; ".join(f"{k} = " + " ".join(parameter_text(v, fmu, k, cache)[:2])
                             for k, v in (d.get("parameters") or {}).items())
            rows.append(["parameters", cycles(d.get("cycles")), what])
        elif kind == "noise":
            what = (f"sensor noise, standard deviation x: {' '.join(show(d.get('x'), 'length'))}, "
                    f"p: {' '.join(show(d.get('p'), 'pressure'))} (seed {d.get('seed')})")
            rows.append(["noise", cycles(d.get("cycles")), what])
        elif kind == "drift":
            rows.append(["drift", f"from {d.get('from_cycle')}",
                         f"{d.get('parameter')} changes by {100 * float(d.get('per_cycle', 0)):.4g} % per cycle"])
        else:
            rows.append([str(kind), "-", _fmt(d)])
    sec.blocks.append(_Table(["kind", "cycles", "what"], rows))
    return sec


def _results_section(df: pd.DataFrame) -> _Section:
    done = len(df)
    results = _Section("Results")
    if done == 0:
        results.blocks.append("No cycle has completed yet.")
        return results
    chosen = sorted({c for c in TABLE_CYCLES if c <= done} | {done})
    cols = [(k, summary_schema.label(k)) for k in ("cycle", "J_ex", "J_ep", "e_x_max", "e_p_max", "p_peak_bar",
                                                   "status")]
    rows = []
    for c in chosen:
        rec = df.loc[df["cycle"] == c].iloc[0]
        rows.append([_fmt(rec[k]) if k in rec.index else "-" for k, _ in cols])
    results.blocks.append(_Table([h for _, h in cols], rows, numeric={0, 1, 2, 3, 4, 5}))
    hit = first_within_tolerance(df)
    results.blocks.append(
        f"First cycle with e_x_max <= {E_X_TOL_MM:g} mm and e_p_max <= {E_P_TOL_BAR:g} bar: "
        + (f"cycle {hit}." if hit is not None else "not reached.")
        + " (The paper reaches this after the 45th cycle.)")
    if (peak := summary_schema.largest_peak(df)) is not None:
        results.blocks.append(f"Largest measured pressure from cycle 2: {peak[0]:.2f} bar, at cycle {peak[1]}.")
    rate_rows = []
    for name in ("J_ex", "J_ep"):
        if name in df:
            rate_rows.append([name, *_rate_text(df[name].to_numpy(dtype=float))])
    results.blocks.append("Rates are fitted over the exponential part of each curve only (at least five "
                          "cycles on a straight line of log J, before the floor), not over a plateau at the "
                          "start or the floor at the end.")
    results.blocks.append(_Table(["cost", "fitted rate J_{j+1}/J_j", "cycles fitted",
                                  "cycles per decade"], rate_rows, numeric={1, 3}))
    if "learned" in df:
        skipped = df.loc[~df["learned"].fillna(True).astype(bool), "cycle"].tolist()
        if skipped:
            results.blocks.append("Cycles not learned from: " + ", ".join(str(c) for c in skipped) + ".")
    return results


def _figures_section(figures: list[Path]) -> _Section:
    captions = {
        "tracking.png": "Ram position before and pressure after the switch, with the "
                        "errors (paper, Figure 5); the colour bar gives each drawn cycle's colour.",
        "transition.png": "The pressure at the switch in detail (paper, Figure 5 right).",
        "sse.png": "Sums of squared errors per cycle and the rate fitted over the exponential part, "
                   "dotted over its shaded range (paper, Figure 7).",
        "feedforward.png": "The learned feedforward and the applied input.",
    }
    return _Section("Figures", [_Figure(p, captions.get(p.name, p.stem)) for p in figures])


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
                out.append("|" + "|".join("---:" if i in b.numeric and all(_is_number(r[i]) for r in b.rows)
                                          else "---"
                                          for i in range(len(b.header))) + "|")
                out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
                out.append("")
            else:
                rel = b.png.relative_to(base) if b.png.is_relative_to(base) else b.png
                out += [f"![{b.caption}]({rel.as_posix()})", "", f"*{b.caption}*", ""]
    return "\n".join(out)


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return text == "-"


def _td(table: _Table, i: int, cell: str) -> str:
    """A cell: numbers right-aligned in a numeric column, text always left-aligned."""
    e = html.escape
    if i in table.status:
        return f'<td class="{e(cell.lower())}">{e(cell)}</td>'
    if i in table.numeric and _is_number(cell):
        return f'<td class="num">{e(cell)}</td>'
    return f"<td>{e(cell)}</td>"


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
                    out.append("<tr>" + "".join(_td(b, i, c) for i, c in enumerate(row)) + "</tr>")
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

def write_report(store: RunStore, figures: Sequence[Path] | None = None) -> tuple[Path, Path]:
    """Draw the figures (:func:`ilc.report.figures.plot_all`) and write ``report.md``
    and a self-contained ``report.html`` into the run directory.

    Returns ``(report.md, report.html)``.  A run without completed cycles
    gets a report without results or figures.  The summary is read once and
    each drawn cycle loaded once (:func:`ilc.report.figures.run_data`).
    ``figures``: the PNGs, drawn already (:mod:`ilc.report.child` draws them in two processes).
    """
    df = store.summary()
    if figures is not None:
        figures = list(figures) if len(df) else []
    elif len(df):
        figures = plots.plot_all(store)
    else:
        figures = []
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
    from ilc.runs.session import open_checked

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

    header = ["run", "cycles", *[f"final {summary_schema.label(k)}" for k in ("J_ex", "J_ep", "e_x_max", "e_p_max")],
              "rate J_ex", "rate J_ep",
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
