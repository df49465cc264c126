"""Sweep files: a base campaign and what varies, expanded into resolved variants.

A sweep file (``campaigns/sweeps/*.yaml``)::

    name: robustness
    description: plant mismatch against the nominal model
    base: ../machine.yaml              # a campaign file, relative to this file
    overrides: {ilc: {cycles: 30}}     # applied to every variant (campaign keys)
    grid:                              # the cartesian product of these lists
      plant.parameters.mould.K_melt: [1.05 GPa, 1.5 GPa, 1.95 GPa]
      ilc.eta: [0.1, 0.15]
    random:                            # one draw per sample, same draws for every grid point
      plant.parameters.mould.Q_ref: {uniform: [35 cm^3/s, 65 cm^3/s]}
    samples: 4                         # number of random draws (default 1)
    seed: 0                            # of the random draws
    seeds: [1, 2]                      # noise seeds: a grid over noise.seed
    store: {trajectories: none, figures: false}   # every variant's store: key (the default; fsync: false too)

Keys are campaign key paths written with dots.  Below ``parameters`` the
rest of the path is one FMU parameter name (``plant.parameters.mould.K_melt``
is the parameter ``mould.K_melt`` of the plant); ``mould.parameters.<name>``
changes the mould's own parameter (plant and model, unless they set it);
``noise.x``, ``noise.p``, ``noise.seed`` are the base campaign's noise
disturbance; an integer segment indexes a list (``disturbances.0.p``).
Values are written as in campaigns, with units.  Distributions:
``{uniform: [low, high]}``, ``{loguniform: [low, high]}``, ``{normal: [mean,
sd]}``, ``{lognormal: [median, sigma]}`` (``sigma`` bare: of the natural log),
the bounds with units (the first one's unit is the column's unit).

Every variant is resolved by the campaign loader (:mod:`ilc.campaign`) with
its values merged over the base and the overrides, and every problem, the
sweep file's and every variant's, is reported at once as ``FILE:LINE: key:
expected ..., found ...``: a varied value's problem points at the line of its
key in the sweep file.  Checked against the FMU as a campaign is: every
varied key (a misspelt FMU parameter gets the closest names), for a variant
with each value of each key; the memory and the pressure ceiling, for every
variant resolved.  A base campaign on a machine (``plant.kind: opcua`` or
``folder``) is refused at its ``plant.kind``: a machine runs one campaign at
a time, and a sweep's variants are simulations.

Size: a sweep of more than :data:`MAX_VARIANTS` variants is refused before
any is made (split it into several sweep files).  :func:`validate_sweep`
resolves every variant of a sweep of up to :data:`FULL_CHECK` variants;
above that, so that a large grid validates in seconds, it resolves one
variant per value of each key (with the other keys at a value of theirs)
and leaves the combinations to :func:`load_sweep`, which resolves every
variant before a sweep runs and reports every problem at once.  The variants of a sweep are deterministic: the same
file gives the same variants, each keyed by a hash of its resolved campaign
(:attr:`Variant.key`), which is what an interrupted sweep resumes by.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ilc.campaign import (UREG, Campaign, Loc, ProblemList, Resolver, check_resolved, format_path, load_chain,
                          merge_mappings, read_yaml, show_quantity)
from ilc.campaign import display_path as _display
from ilc.errors import CampaignError, RunError
from ilc.runs.store import StoreOptions, sha256_file

#: what a sweep variant keeps unless the sweep file says otherwise: the summary, not the
#: trajectories, no figures, and no fsync (the sweep's result file is the fsynced commit marker)
DEFAULT_STORE = {"trajectories": "none", "figures": False, "fsync": False}
DISTRIBUTIONS = ("uniform", "loguniform", "normal", "lognormal")
TOP_KEYS = ("name", "description", "base", "overrides", "grid", "random", "samples", "seed", "seeds", "store")
NOISE_KEYS = ("x", "p", "seed")
#: the most variants one sweep file may make
MAX_VARIANTS = 20_000
#: validate_sweep resolves every variant up to this many (a few ms each), above it a few per value
FULL_CHECK = 1000

KeyPath = tuple


@dataclass(frozen=True)
class Distribution:
    """A random draw: ``kind`` with its two parameters, as magnitudes in ``unit`` (None: bare)."""

    kind: str
    a: float
    b: float
    unit: str | None

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.a), math.log(self.b))))
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        return float(self.a * math.exp(rng.normal(0.0, self.b)))  # lognormal: median, sigma of log


@dataclass(frozen=True)
class Axis:
    """One varied key: a grid of values, or a distribution."""

    key: str                  #: as written in the sweep file
    path: KeyPath             #: the campaign key path it sets (aliases not yet expanded)
    unit: str | None          #: the unit of its column in the results table (None: bare or text)
    values: tuple = ()        #: the grid's values, as written
    dist: Distribution | None = None
    at: KeyPath = ()          #: where it is written in the sweep file

    @property
    def column(self) -> str:
        return f"{self.key} [{self.unit}]" if self.unit else self.key


@dataclass(frozen=True)
class Variant:
    """One campaign of a sweep, resolved."""

    index: int                          #: 0-based, in expansion order
    values: dict[str, Any]              #: key -> value as given to the campaign (with its unit)
    shown: dict[str, Any]               #: results-table column -> number in the column's unit (or text)
    campaign: Campaign
    key: str                            #: hash of the resolved campaign, the store options and the FMUs

    @property
    def label(self) -> str:
        return f"v{self.index:04d}"


@dataclass(frozen=True)
class Sweep:
    """A loaded sweep file: its settings and every variant, resolved."""

    name: str
    description: str
    source: str
    base: str
    axes: tuple[Axis, ...]
    store: StoreOptions
    variants: tuple[Variant, ...] = field(repr=False)

    def to_dict(self) -> dict:
        """What ``sweep.json`` records about the sweep (the variants are in the results)."""
        return {"name": self.name, "description": self.description, "source": self.source,
                "base": self.base, "store": self.store.to_dict(), "n_variants": len(self.variants),
                "axes": [{"key": a.key, "column": a.column, "unit": a.unit,
                          "grid": [_plain(v) for v in a.values] if a.dist is None else None,
                          "random": None if a.dist is None else
                          {"kind": a.dist.kind, "a": a.dist.a, "b": a.dist.b, "unit": a.dist.unit}}
                         for a in self.axes]}


def _plain(v: Any) -> Any:
    return v if isinstance(v, (str, int, float, bool)) or v is None else str(v)


# --------------------------------------------------------------------------
# key paths and values

def parse_key(key: str) -> KeyPath:
    """``plant.parameters.mould.K_melt`` -> ``('plant', 'parameters', 'mould.K_melt')``."""
    parts = key.split(".")
    out: list = []
    for i, part in enumerate(parts):
        if out and out[-1] == "parameters":
            out.append(".".join(parts[i:]))
            break
        out.append(int(part) if part.isdigit() else part)
    return tuple(out)


def _quantity(value: Any):
    """A pint quantity of a value as written (``'1.5 GPa'``, ``0.1``), or None if not a quantity."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return UREG.Quantity(float(value))
    if isinstance(value, str):
        try:
            q = UREG.Quantity(value)
        except Exception:  # pint raises several types; not a quantity is an answer here
            return None
        return q if hasattr(q, "magnitude") else UREG.Quantity(float(q))
    return None


_NUMBER = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*")


def _unit_text(value: Any) -> str | None:
    """The unit as written after the number (``'40 cm^3/s'`` -> ``'cm^3/s'``); None if bare."""
    if not isinstance(value, str):
        return None
    m = _NUMBER.match(value)
    unit = value[m.end():].strip() if m else ""
    return unit or None


def _in_unit(value: Any, unit: str | None) -> Any:
    """``value`` as a number in ``unit`` (its magnitude if bare), or the value itself if not a quantity."""
    q = _quantity(value)
    if q is None or (unit is None and isinstance(value, (int, float))):
        return value
    try:
        return float(q.to(unit).magnitude) if unit else float(q.to("dimensionless").magnitude)
    except Exception:  # pint: incompatible units; the campaign loader reports the value itself
        return value


# --------------------------------------------------------------------------
# loading

class _SweepFile:
    """The sweep file's own keys, checked; problems go to ``problems`` with the file's lines."""

    def __init__(self, path: Path, problems: ProblemList):
        self.path, self.p = path, problems
        read = read_yaml(path, problems)
        self.data, self.locs = read if read is not None else ({}, {(): Loc(_display(path), 1, path)})
        problems.locs = self.locs
        self.ok = read is not None

    def add(self, path: KeyPath, msg: str) -> None:
        self.p.add(path, msg, self.locs)

    def check(self) -> dict:
        d, out = self.data, {}
        for k in d:
            if k not in TOP_KEYS:
                self.add((k,), f"expected one of the keys {', '.join(TOP_KEYS)}, found unknown key {k!r}")
        name = d.get("name")
        if not (isinstance(name, str) and name and all(c.islower() or c.isdigit() or c in "_-" for c in name)):
            self.add(("name",) if "name" in d else (),
                     f"expected a name of lower-case letters, digits, '_' or '-', found {show_quantity(name)}"
                     if "name" in d else "name: expected a value (this key is required), found nothing")
        out["name"] = name
        out["description"] = d.get("description", "") or ""
        base = d.get("base")
        if not isinstance(base, str) or not base.strip():
            self.add(("base",) if "base" in d else (),
                     f"expected a path to a campaign file, found {show_quantity(base)}" if "base" in d
                     else "base: expected a campaign file (this key is required), found nothing")
        elif not (self.path.parent / base).is_file():
            self.add(("base",), f"expected a campaign file, found no file at "
                                f"{_display((self.path.parent / base).resolve())}")
        else:
            out["base"] = (self.path.parent / base).resolve()
        over = d.get("overrides", {}) or {}
        if not isinstance(over, dict):
            self.add(("overrides",), f"expected a mapping of campaign keys, found {show_quantity(over)}")
            over = {}
        out["overrides"] = over
        for k, kind in (("samples", 1), ("seed", 0)):
            v = d.get(k, kind)
            if isinstance(v, bool) or not isinstance(v, int) or v < kind:
                self.add((k,), f"expected an integer >= {kind}, found {show_quantity(v)}")
                v = kind
            out[k] = v
        out["axes"] = self.axes(d)
        if out["samples"] > 1 and not any(a.dist for a in out["axes"]):
            self.add(("samples",), f"expected a random: section to draw {out['samples']} samples from, "
                                   "found none (the samples would all be the same campaign)")
        raw_store = d.get("store") or {}
        out["store"] = StoreOptions.from_dict(DEFAULT_STORE)
        out["store_raw"] = {**DEFAULT_STORE, **raw_store} if isinstance(raw_store, dict) else dict(DEFAULT_STORE)
        if not isinstance(raw_store, dict):
            self.add(("store",), f"expected a mapping {{trajectories, figures, fsync}}, found {show_quantity(raw_store)}")
        elif set(raw_store) - {"trajectories", "figures", "fsync"}:
            self.add(("store",), "expected the keys trajectories, figures, fsync, found "
                                 f"{', '.join(sorted(set(raw_store) - {'trajectories', 'figures', 'fsync'}))}")
        else:
            try:
                out["store"] = StoreOptions.from_dict({**DEFAULT_STORE, **raw_store})
            except RunError:
                pass   # the store: key is every variant's: the campaign loader reports it at its line
        return out

    def axes(self, d: dict) -> list[Axis]:
        axes: list[Axis] = []
        grid = d.get("grid", {}) or {}
        if not isinstance(grid, dict):
            self.add(("grid",), f"expected a mapping of key: [values], found {show_quantity(grid)}")
            grid = {}
        for key, values in grid.items():
            at = ("grid", key)
            if not isinstance(values, list) or not values:
                self.add(at, f"expected a non-empty list of values, found {show_quantity(values)}")
                continue
            q0 = _quantity(values[0])
            unit = _unit_text(values[0]) if q0 is not None else None
            for i, v in enumerate(values[1:], start=1):
                q = _quantity(v)
                if (q is None) != (q0 is None) or (q is not None and q.dimensionality != q0.dimensionality):
                    self.add(at + (i,), f"expected a value like the first one ({show_quantity(values[0])}: "
                                        f"the column's unit), found {show_quantity(v)}")
            axes.append(Axis(str(key), parse_key(str(key)), unit, tuple(values), at=at))
        seeds = d.get("seeds")
        if seeds is not None:
            if (not isinstance(seeds, list) or not seeds
                    or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
                self.add(("seeds",), f"expected a non-empty list of integers >= 0, found {show_quantity(seeds)}")
            elif "noise.seed" in grid:
                self.add(("seeds",), "expected seeds or grid: noise.seed, found both")
            else:
                axes.append(Axis("noise.seed", ("noise", "seed"), None, tuple(seeds), at=("seeds",)))
        rnd = d.get("random", {}) or {}
        if not isinstance(rnd, dict):
            self.add(("random",), f"expected a mapping of key: {{distribution: [a, b]}}, found {show_quantity(rnd)}")
            rnd = {}
        for key, spec in rnd.items():
            at = ("random", key)
            if key in grid:
                self.add(at, "expected each key in grid or random, found it in both")
                continue
            dist = self.distribution(at, spec)
            if dist is not None:
                axes.append(Axis(str(key), parse_key(str(key)), dist.unit, dist=dist, at=at))
        return axes

    def distribution(self, at: KeyPath, spec: Any) -> Distribution | None:
        if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS):
            self.add(at, f"expected one of {{{': [a, b]}, {'.join(DISTRIBUTIONS)}: [a, b]}}, found {show_quantity(spec)}")
            return None
        kind, args = next(iter(spec.items()))
        if not isinstance(args, list) or len(args) != 2:
            self.add(at + (kind,), f"expected a list of two values [a, b], found {show_quantity(args)}")
            return None
        q0 = _quantity(args[0])
        if q0 is None:
            self.add(at + (kind,), f"expected a quantity such as 1.2 GPa, found {show_quantity(args[0])}")
            return None
        unit = _unit_text(args[0])
        second_bare = kind == "lognormal"    # sigma of the log is a bare number
        b = _quantity(args[1])
        if b is None or (not second_bare and b.dimensionality != q0.dimensionality):
            self.add(at + (kind,), f"expected {'a bare number (sigma of the log)' if second_bare else 'a quantity in the same dimension as ' + show_quantity(args[0])}, found {show_quantity(args[1])}")
            return None
        a = float(q0.magnitude)
        bv = float(b.magnitude) if second_bare else float(b.to(q0.units).magnitude)
        if kind in ("uniform", "loguniform") and not a < bv:
            self.add(at + (kind,), f"expected low < high, found {show_quantity(args[0])} >= {show_quantity(args[1])}")
            return None
        if kind == "loguniform" and not a > 0:
            self.add(at + (kind,), f"expected bounds > 0 for a log-uniform draw, found {show_quantity(args[0])}")
            return None
        if kind in ("normal", "lognormal") and not bv >= 0:
            self.add(at + (kind,), f"expected a spread >= 0, found {show_quantity(args[1])}")
            return None
        if kind == "lognormal" and not a > 0:
            self.add(at + (kind,), f"expected a median > 0, found {show_quantity(args[0])}")
            return None
        return Distribution(kind, a, bv, unit)


class _Base:
    """The base campaign, merged with its ``extends`` chain and the fixed overrides, read once."""

    def __init__(self, top: Path, overrides: dict, sweep: _SweepFile, problems: ProblemList):
        self.top, self.sweep = top, sweep
        self.chain: list[Path] = []
        before = len(problems.items)
        loaded = load_chain(top, problems, self.chain)
        self.ok = loaded is not None and len(problems.items) == before
        self.data, self.locs = loaded if loaded is not None else ({}, {})
        over_locs = {p[1:]: loc for p, loc in sweep.locs.items() if p[:1] == ("overrides",) and len(p) > 1}
        over_locs.update({p: loc for p, loc in sweep.locs.items() if p[:1] == ("store",)})
        over_locs.setdefault(("store",), sweep.locs[()])
        if overrides:
            self.data = merge_mappings(self.data, self.locs, overrides, over_locs)
        self.data.pop("extends", None)
        self.mould_cache: dict[str, tuple[dict, dict] | None] = {}

    def variant(self, values: dict[Axis, Any], problems: ProblemList, check_fmu: bool = False,
                before_fmu_check=None) -> Campaign | None:
        """The base with ``values`` set at their keys, resolved; problems at the sweep file's lines.

        The memory a lifted solver needs and the pressure ceiling are checked, as
        :func:`ilc.campaign.validate_campaign` does; ``check_fmu``: the names and units against the FMUs too;
        ``before_fmu_check(campaign)`` is called before any FMU is read."""
        data, locs = copy.deepcopy(self.data), dict(self.locs)
        problems.locs = locs
        for axis, value in values.items():
            at_line = self.sweep.locs[axis.at]
            path = self._expand(axis, data, locs, problems, at_line)
            if path is None:
                continue
            _set(data, path, value)
            n = len(path)
            for p in [p for p in locs if len(p) > n and p[:n] == path]:
                del locs[p]
            locs[path] = at_line
        resolver = Resolver(data, self.top, problems, list(self.chain))
        campaign = resolver.resolve()
        if campaign is not None and campaign.plant.kind != "fmu":
            return campaign   # a machine: refused by the caller, its FMU (the model's) not read
        # the memory and the pressure ceiling for every variant; the FMU's names where asked
        check_resolved(campaign, resolver, check_fmu=check_fmu, before_fmu_check=before_fmu_check)
        return campaign

    def _expand(self, axis: Axis, data: dict, locs: dict, problems: ProblemList, at: Loc) -> KeyPath | None:
        """The campaign path of ``axis`` in ``data``: aliases and named moulds made concrete."""
        path = axis.path

        def fail(msg):
            where = f"{at.file}:{at.line}"
            problems.raw(f"{where}: {axis.key}: {msg}", at.file, at.line or 0)

        if path[0] == "noise":
            if len(path) != 2 or path[1] not in NOISE_KEYS:
                fail(f"expected noise.x, noise.p or noise.seed, found {axis.key}")
                return None
            dist = data.get("disturbances") or []
            idx = [i for i, d in enumerate(dist) if isinstance(d, dict) and d.get("kind") == "noise"]
            if not idx:
                fail("expected the base campaign to have a {kind: noise} disturbance, found none "
                     "(add one to the base campaign or under overrides: disturbances)")
                return None
            return ("disturbances", idx[0], path[1])
        if path[0] == "mould" and isinstance(data.get("mould"), str):
            # a named mould: inline its file, so that one parameter can change
            name = data["mould"]
            if name not in self.mould_cache:
                r = Resolver(data, self.top, problems, [])
                f = r.mould_file(name)
                self.mould_cache[name] = read_yaml(f, problems) if f.is_file() else None
            read = self.mould_cache[name]
            if read is None:
                fail(f"expected the mould {name!r} to be a readable mould file, found none")
                return None
            mdata, mlocs = read
            data["mould"] = copy.deepcopy(mdata)
            locs.update({("mould",) + k: loc for k, loc in mlocs.items() if k})
        cur: Any = data
        for i, part in enumerate(path[:-1]):
            if isinstance(part, int):
                if not isinstance(cur, list) or part >= len(cur):
                    fail(f"expected {format_path(path[:i])} to be a list with an item {part}, "
                         f"found {show_quantity(cur)}")
                    return None
                cur = cur[part]
            else:
                if cur.get(part) is None and isinstance(cur, dict):
                    cur[part] = {}
                cur = cur[part]
                if not isinstance(cur, (dict, list)):
                    fail(f"expected {format_path(path[:i + 1])} to be a mapping, found {show_quantity(cur)}")
                    return None
        return path


def _set(data: Any, path: KeyPath, value: Any) -> None:
    cur = data
    for part in path[:-1]:
        cur = cur[part]
    cur[path[-1]] = value


def _fmu_hashes(campaign: Campaign, cache: dict) -> list[str]:
    out = []
    for f in sorted({campaign.plant.fmu, campaign.model.fmu}):
        if f not in cache:
            cache[f] = sha256_file(Path(f)) if Path(f).is_file() else "missing"
        out.append(cache[f])
    return out


def variant_key(campaign: Campaign, store: StoreOptions, fmu_hashes: list[str]) -> str:
    """A hash of what a variant's result depends on: its resolved campaign, what it stores, its FMUs."""
    doc = {"campaign": campaign.model_dump(mode="json"), "store": store.to_dict(), "fmus": fmu_hashes}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def _count(axes: list[Axis], samples: int) -> int:
    """How many variants the axes make, without making them."""
    n = math.prod(len(a.values) for a in axes if a.dist is None)
    return n * (samples if any(a.dist is not None for a in axes) else 1)


def _representatives(axes: list[Axis], samples: int) -> set[int]:
    """Indices of few variants that, together, hold every value of every grid key and every random
    sample: the t-th takes item t (modulo its length) of every grid key, so max(lengths) of them."""
    sizes = [len(a.values) for a in axes if a.dist is None]
    draws = samples if any(a.dist is not None for a in axes) else 1
    out = set()
    for t in range(max(sizes, default=1)):
        flat = 0
        for n in sizes:   # the cartesian product's order: the first key slowest
            flat = flat * n + t % n
        out.add(flat * draws + t % draws)
    out.update(range(draws))
    return out


def _same_values(axis: Axis) -> list[tuple[int, int]]:
    """Pairs of grid values of ``axis`` that are one value (``1.5 GPa``, ``1500 MPa``)."""
    seen, out = {}, []
    for i, v in enumerate(axis.values):
        q = _quantity(v)
        try:
            k = ("q", float(q.to_base_units().magnitude), str(q.to_base_units().units)) if q is not None \
                else ("v", json.dumps(v, sort_keys=True, default=str))
        except Exception:  # noqa: BLE001 - pint: not convertible; the loader reports the value
            continue
        if k in seen:
            out.append((seen[k], i))
        seen.setdefault(k, i)
    return out


def _expand_values(axes: list[Axis], samples: int, seed: int) -> list[dict[Axis, Any]]:
    """Grid points (cartesian product, first key slowest) x random samples (drawn per sample index)."""
    grid = [a for a in axes if a.dist is None]
    rnd = [a for a in axes if a.dist is not None]
    draws = []
    for i in range(samples if rnd else 1):
        rng = np.random.default_rng([seed, i])
        draws.append({a: (v if a.unit is None else f"{v!r} {a.unit}")
                      for a in rnd for v in [a.dist.draw(rng)]})
    out = []
    for point in itertools.product(*[a.values for a in grid]):
        for d in draws:
            out.append({**dict(zip(grid, point)), **d})
    return out


def _sweep_problems(path: Path, check_fmu: bool, every: bool = True,
                    before_fmu_check=None) -> tuple[Sweep | None, list[str]]:
    """The sweep, or its problems; ``every``: resolve every variant (else as :func:`validate_sweep`)."""
    top = Path(path).resolve()
    problems = ProblemList({(): Loc(_display(top), 1, top)})
    sf = _SweepFile(top, problems)
    if not sf.ok:
        return None, problems.sorted()
    s = sf.check()
    if "base" not in s:
        return None, problems.sorted()
    n = _count(s["axes"], s["samples"])
    if n > MAX_VARIANTS:
        sizes = " x ".join([str(len(a.values)) for a in s["axes"] if a.dist is None]
                           + ([f"{s['samples']} samples"] if any(a.dist for a in s["axes"]) else []))
        sf.add(("grid",) if "grid" in sf.data else (),
               f"expected at most {MAX_VARIANTS} variants in one sweep, found {n} ({sizes}); "
               "split it into several sweep files")
        return None, problems.sorted()
    for a in s["axes"]:
        for i, j in _same_values(a):
            sf.add(a.at + (j,), f"expected distinct values, found {show_quantity(a.values[j])}, the same as "
                                f"item {i} ({show_quantity(a.values[i])}): the two variants would be one campaign")
    if "store" in s["overrides"]:
        sf.add(("overrides", "store"), "expected store: at the top level of the sweep file (it sets every "
                                       "variant's store), found it under overrides")
    # the sweep's store (lean by default) is every variant's campaign key store:
    over = {**s["overrides"], "store": s["store_raw"]}
    base = _Base(s["base"], over, sf, problems)
    if not base.ok:
        return None, problems.sorted()
    variants, hashes = [], {}
    full = every or n <= FULL_CHECK
    reps = _representatives(s["axes"], s["samples"])
    for i, values in enumerate(_expand_values(s["axes"], s["samples"], s["seed"])):
        if not (full or i in reps):
            continue
        # the FMU's names: every key's, for a variant with each value of each key (a mould by name
        # brings its own parameters)
        # before_fmu_check: e.g. build the project's FMU, once, before it is checked, hashed and read
        c = base.variant(values, problems, check_fmu=check_fmu and i in reps, before_fmu_check=before_fmu_check)
        if c is None:
            continue
        if c.plant.kind != "fmu":
            problems.add(("plant", "kind"), f"expected a simulated plant (fmu) in a sweep's variants, found "
                                            f"{c.plant.kind}: a machine runs one campaign at a time "
                                            f"(ilc run {_display(Path(s['base']))})", locs=problems.locs)
            return None, problems.sorted()
        before_fmu_check = None
        shown = {a.column: _in_unit(v, a.unit) for a, v in values.items()}
        variants.append(Variant(i, {a.key: v for a, v in values.items()}, shown, c,
                                variant_key(c, s["store"], _fmu_hashes(c, hashes))))
    keys = {}
    for v in variants:
        if v.key in keys:
            problems.raw(f"{_display(top)}: variants {keys[v.key]} and {v.label} resolve to the same "
                         "campaign; expected distinct variants (remove a repeated grid value)")
        keys.setdefault(v.key, v.label)
    items = problems.sorted()
    if items or s["name"] is None:
        return None, items
    return Sweep(name=s["name"], description=s["description"], source=str(top), base=str(s["base"]),
                 axes=tuple(s["axes"]), store=s["store"], variants=tuple(variants)), []


def is_sweep_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` reads as a sweep file: a YAML mapping with a ``base:`` key (campaigns have none)."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False   # the campaign validator reports what is wrong with the file
    return isinstance(data, dict) and "base" in data


def validate_sweep(path: str | os.PathLike, check_fmu: bool = True) -> list[str]:
    """Every problem of a sweep file and of the variants it makes, as ``FILE:LINE: key: ...``.

    Up to :data:`FULL_CHECK` variants, every one is resolved; above, one per
    value of each key (see the module docstring)."""
    return _sweep_problems(Path(path), check_fmu, every=False)[1]


def load_sweep(path: str | os.PathLike, check_fmu: bool = True, before_fmu_check=None) -> Sweep:
    """Read a sweep file and resolve every variant; a :class:`CampaignError` lists every problem.

    ``before_fmu_check(campaign)`` is called with the first variant before any FMU is read
    (the CLI builds the project's FMU there), so the file is read once."""
    sweep, problems = _sweep_problems(Path(path), check_fmu, before_fmu_check=before_fmu_check)
    if sweep is None:
        raise CampaignError(_display(Path(path).resolve()), problems)
    return sweep
