"""A run result as a notebook shows it: a short summary table and the cost plot (Figure 7), as HTML."""

from __future__ import annotations

import base64
import html

from ilc.learning.metrics import E_P_TOL_BAR, E_X_TOL_MM, first_within_tolerance
from ilc.report.rates import exponential_rate
from ilc.runs.summary import largest_peak


def run_html(result) -> str:
    """``result`` (a :class:`~ilc.runs.runner.RunResult`) as a small HTML block: one table, one PNG."""
    from ilc.report import figures

    e = html.escape
    df = result.summary
    n, total = len(df), result.planned_cycles or result.campaign.ilc.cycles
    rows = [("campaign", result.campaign.name), ("cycles", f"{n} of {total}"),
            ("where", str(result.run_dir) if result.run_dir is not None else "in memory")]
    if result.stopped:
        rows.append(("stopped", result.stopped))
    if n:
        last = df.iloc[-1]
        rows += [("last J_ex, J_ep", f"{last['J_ex']:.4g} mm^2, {last['J_ep']:.4g} bar^2"),
                 ("last e_x_max, e_p_max", f"{last['e_x_max']:.4g} mm, {last['e_p_max']:.4g} bar")]
        hit = first_within_tolerance(df)
        rows.append((f"first within {E_X_TOL_MM:g} mm / {E_P_TOL_BAR:g} bar",
                     f"cycle {hit}" if hit is not None else "not reached"))
        for col in ("J_ex", "J_ep"):
            rows.append((f"rate of {col}", exponential_rate(df[col].to_numpy(dtype=float)).text()))
    if (peak := largest_peak(df)) is not None:
        rows.append(("largest pressure from cycle 2", f"{peak[0]:.2f} bar at cycle {peak[1]}"))
    outcomes = result.check() if result.campaign.expect is not None or result.campaign.ilc.constraints else []
    if outcomes:
        rows.append(("expectations", ", ".join(f"{o.key.removeprefix('expect.')} {o.status}" for o in outcomes)))
    table = "".join(f'<tr><th style="text-align:left">{e(k)}</th><td style="text-align:left">{e(v)}</td></tr>'
                    for k, v in rows)
    out = f"<table>{table}</table>"
    if n:
        png = figures._png(figures.figure_sse(result))
        out += (f'<img alt="sums of squared errors per cycle" style="max-width:640px" '
                f'src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">')
    return f"<div>{out}</div>"
