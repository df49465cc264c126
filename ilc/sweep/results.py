"""The results of a sweep: one record per variant, one table for the sweep.

A variant's record (:func:`variant_record`) is a plain dict, written as
``results/<key>.json`` when the variant completes (:func:`write_record`,
atomic and fsynced: it is the variant's commit marker).  It holds the
varied values, the outcome and the per-cycle costs, so the sweep's table and
figures never read a variant's run directory.

The table (:func:`results_table`) has a row per variant, in expansion order:

=====================  =====================================================================
``variant``, ``key``   label (``v0007``) and the hash of the resolved campaign
varied columns         each varied key in its column's unit (``plant.parameters.mould.K_melt [GPa]``)
``status``             ``ok`` | ``diverged`` (the divergence guard stopped it) | ``failed`` | ``lost``
                       (its worker process was killed from outside on every try: a rerun tries it again)
``reason``             why it diverged or failed ('' if ok)
``cycles``             completed cycles
``J_ex``, ``J_ep``     of the last completed cycle, mm^2 and bar^2 (eq. 19)
``e_x_max``,           of the last completed cycle, mm and bar
``e_p_max``
``p_peak_bar``         the largest measured pressure from cycle 2 on, bar (what ``ilc.constraints.p_max``
                       bounds; :func:`ilc.runs.summary.largest_peak`)
``cycle_within``       the first cycle with e_x_max <= 0.1 mm and e_p_max <= 1 bar; <NA> if none
``monotone``           J = J_ex + J_ep never rose during learning: from cycle 1 to the first cycle
                       within 2x its minimum (where a noisy run reaches its floor, see
                       :func:`ilc.learning.metrics.fit_rate`)
``rate``               fitted J_{j+1}/J_j per cycle over that range (:func:`ilc.learning.metrics.fit_rate`)
``wall_s``             the variant's wall time, in the worker
``fit <name> [x]``     with ``model.fit``: the factor fitted on each named parameter (NaN where the fit was
                       not used, :mod:`ilc.learning.fit`); ``fit_used`` whether it was; neither column without
=====================  =====================================================================
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ilc.runs.store import atomic_write, atomic_write_text

RESULTS_DIR = "results"
TABLE_PARQUET = "results.parquet"
TABLE_CSV = "results.csv"
STATUSES = ("ok", "diverged", "failed", "lost")
OUTCOME_COLUMNS = ("status", "reason", "cycles", "J_ex", "J_ep", "e_x_max", "e_p_max", "p_peak_bar",
                   "cycle_within", "monotone", "rate", "wall_s")
#: per-cycle columns kept in a record (for the spread figures)
CYCLE_COLUMNS = ("J_ex", "J_ep", "e_x_max", "e_p_max")


def monotone(J: np.ndarray) -> bool | None:
    """Whether ``J`` never rose from cycle 1 to the first cycle within 2x its minimum; None if empty."""
    J = np.asarray(J, dtype=float)
    good = np.isfinite(J)
    if not good.any():
        return None
    j_min = float(np.min(J[good]))
    end = int(np.flatnonzero(good & (J <= 2 * j_min))[0]) + 1
    seg = J[:end]
    return bool(np.all(np.diff(seg[np.isfinite(seg)]) <= 0))


def variant_record(variant, status: str, reason: str, summary: pd.DataFrame | None,
                   wall_s: float, model_fit: dict | None = None) -> dict:
    """The record of one variant: its values, its outcome, its per-cycle costs, and what ``model.fit`` found
    (``model_fit``: :meth:`ilc.learning.fit.ModelFit.to_dict`, None without a fit)."""
    from ilc.learning.metrics import first_within_tolerance, fit_rate
    from ilc.runs.summary import largest_peak

    if status not in STATUSES:
        raise ValueError(f"status must be one of {STATUSES}, not {status!r}")
    rec: dict[str, Any] = {"variant": variant.label, "index": variant.index, "key": variant.key,
                           "values": variant.shown, "status": status, "reason": reason,
                           "wall_s": float(wall_s), "cycles": 0, "per_cycle": {c: [] for c in CYCLE_COLUMNS}}
    if model_fit is not None:
        rec["fit_used"] = bool(model_fit["used"])
        rec["fit_factor"] = {k: float(v) for k, v in model_fit["factor"].items()} if model_fit["used"] else {}
        rec["fit_parameters"] = list(model_fit["nominal"])
    nan = float("nan")
    rec.update(J_ex=nan, J_ep=nan, e_x_max=nan, e_p_max=nan, p_peak_bar=nan, cycle_within=None, monotone=None,
               rate=nan)
    if summary is not None and len(summary):
        last = summary.iloc[-1]
        J = summary["J"].to_numpy(dtype=float)
        rec.update(cycles=int(len(summary)),
                   **{c: float(last[c]) for c in CYCLE_COLUMNS},
                   p_peak_bar=(largest_peak(summary) or (nan,))[0],
                   cycle_within=first_within_tolerance(summary), monotone=monotone(J),
                   rate=float(fit_rate(J)[0]),
                   per_cycle={c: [float(v) for v in summary[c].to_numpy(dtype=float)] for c in CYCLE_COLUMNS})
    return rec


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON: {type(o).__name__}")


def write_record(out: Path, rec: dict) -> Path:
    """``results/<key>.json``, atomic and fsynced: the variant is done once this exists."""
    # NaN is written as JSON's non-standard NaN: json.loads reads it back exactly
    return atomic_write_text(Path(out) / RESULTS_DIR / f"{rec['key']}.json",
                             json.dumps(rec, default=_json_default, allow_nan=True) + "\n")


def read_records(out: Path, keys: Sequence[str] | None = None) -> dict[str, dict]:
    """The records in ``out/results`` (only ``keys`` if given), by key."""
    d = Path(out) / RESULTS_DIR
    if not d.is_dir():
        return {}
    wanted = None if keys is None else set(keys)
    recs = {}
    for f in sorted(d.glob("*.json")):
        if wanted is not None and f.stem not in wanted:
            continue
        recs[f.stem] = json.loads(f.read_text(encoding="utf-8"))
    return recs


def results_table(records: Sequence[dict], columns: Sequence[str]) -> pd.DataFrame:
    """One row per record, in variant order; ``columns`` are the varied keys' columns."""
    rows = []
    for r in sorted(records, key=lambda r: r["index"]):
        rows.append({"variant": r["variant"], "key": r["key"],
                     **{c: r["values"].get(c) for c in columns},
                     **{c: r.get(c, np.nan) for c in OUTCOME_COLUMNS}})   # a record from before a column: NaN
    df = pd.DataFrame(rows, columns=["variant", "key", *columns, *OUTCOME_COLUMNS])
    fitted = [r for r in sorted(records, key=lambda r: r["index"]) if "fit_used" in r]
    if fitted:     # model.fit: the factor on each parameter, per variant
        names = list(dict.fromkeys(n for r in fitted for n in r["fit_parameters"]))
        by_key = {r["key"]: r for r in fitted}
        df["fit_used"] = pd.array([by_key[k]["fit_used"] if k in by_key else None for k in df["key"]],
                                  dtype="boolean")
        for n in names:
            df[f"fit {n} [x]"] = [float(by_key[k]["fit_factor"].get(n, np.nan)) if k in by_key else np.nan
                                  for k in df["key"]]
    df["cycle_within"] = df["cycle_within"].astype("Int64")
    df["monotone"] = df["monotone"].astype("boolean")
    df["cycles"] = df["cycles"].astype("int64")
    for c in ("J_ex", "J_ep", "e_x_max", "e_p_max", "p_peak_bar", "rate", "wall_s"):
        df[c] = df[c].astype(float)
    return df


def write_table(out: Path, df: pd.DataFrame) -> tuple[Path, Path]:
    """``results.parquet`` (zstd) and ``results.csv``, each atomically."""
    out = Path(out)
    table = pa.Table.from_pandas(df, preserve_index=False)
    pq_path = atomic_write(out / TABLE_PARQUET, lambda f: pq.write_table(table, f, compression="zstd"))
    buf = io.StringIO()
    df.to_csv(buf, index=False)
    csv_path = atomic_write_text(out / TABLE_CSV, buf.getvalue())
    return pq_path, csv_path


def read_table(out: Path) -> pd.DataFrame:
    return pd.read_parquet(Path(out) / TABLE_PARQUET)
