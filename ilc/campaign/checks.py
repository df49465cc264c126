"""Campaign names checked against the FMU's ``modelDescription.xml`` (:func:`validate_campaign`).

The rules are those of :class:`ilc.plant.description.FmuDescription`, which the plant
binds with too, so ``ilc validate`` and ``ilc run`` agree.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ilc.errors import FmuError
from ilc.plant.description import PINT_DIMENSIONS, ROLE_DIMENSIONS, FmuDescription, conversion, dimension_text, from_pint, si_by_rule
from ilc.plant.prerequisites import FMU, Capabilities, reference_with_constraints, unmet

from .messages import _valid_fields
from .quantities import ROLE_KINDS, UREG, show_quantity
from .resolve import _resolve, Resolver, model_parameter_map
from .schema import RawDrift, RawModel, RawParameterDisturbance, RawPlant
from .sources import KeyPath, ProblemList, display_path


class Validation(list):
    """The problems of a campaign file (a list of ``FILE:LINE: key.path: expected ..., found ...``),
    with the resolved :attr:`campaign` they were found in (None if the file did not resolve)."""

    def __init__(self, problems=(), campaign=None):
        super().__init__(problems)
        self.campaign = campaign


def validate_campaign(path: str | os.PathLike, check_fmu: bool = True,
                      overrides: dict | None = None, before_fmu_check=None) -> Validation:
    """Every problem of a campaign file, each as ``FILE:LINE: key.path: expected ..., found ...``.

    With ``check_fmu`` the plant's (and the model's) ``modelDescription.xml``
    is read too: the FMU must exist and support model exchange, the role
    ``u`` must be an input, and every role, record and parameter name
    (the mould's and the disturbances' included) must be one of its
    variables.  An empty list means the campaign is good; either way the list
    carries the campaign resolved on the way (:attr:`Validation.campaign`), so a
    run resolves its file once.  ``before_fmu_check(campaign)`` is called
    between the resolve and the FMU checks (to build the project's FMU).
    """
    campaign, resolver = _resolve(path, overrides)
    check_resolved(campaign, resolver, check_fmu, before_fmu_check)
    return Validation(resolver.p.sorted(), campaign)


def check_resolved(campaign, resolver: Resolver, check_fmu: bool = True, before_fmu_check=None) -> None:
    """The checks after resolving, into ``resolver.p``: the memory a lifted solver needs, the
    pressure ceiling and, with ``check_fmu``, the names and units against the FMUs.

    ``campaign`` is what ``resolver`` resolved (None if it did not); a sweep
    (:mod:`ilc.sweep.spec`) checks its variants through this, as
    :func:`validate_campaign` checks a file."""
    probes: list = []
    if campaign is not None:
        _check_memory(campaign, resolver.p)
        if before_fmu_check is not None:
            before_fmu_check(campaign)
        if check_fmu:         # the binaries load in child processes while the names are checked here
            probes = _start_probes(campaign)
        _check_ceiling(campaign, resolver.p)
        problem = reference_with_constraints(campaign.ilc.linearisation.method, campaign.ilc.constraints is not None)
        if problem is not None:    # the run-time refusal's predicate (ilc.learning.policy)
            resolver.p.add(tuple(problem.where.split(".")), problem.text)
    try:
        if check_fmu:
            _check_fmus(resolver)
            if campaign is not None and not resolver.p.items:    # the binaries' problems, once the names are right
                _probe_results(campaign, probes, resolver.p)
    finally:
        for _, _, probe in probes:      # not asked for (another problem came first), or interrupted
            if probe is not None:
                probe.cancel()


_PROBED: dict[tuple, list[str]] = {}


def _start_probes(c) -> list:
    """``(section, key, Probe or None)`` of each FMU (:mod:`ilc.plant.probe`): the child processes started,
    once per FMU file and binding in this process (a sweep validates many variants of one FMU; None:
    probed before)."""
    from ilc.plant.probe import Probe

    started, keys = [], set()
    for section in ("plant", "model"):
        spec = getattr(c, section)
        if getattr(spec, "fmu", None) is None or getattr(spec, "roles", None) is None:
            continue                    # a machine in the loop (OPC UA, a folder): no binary to probe
        roles = spec.roles
        path = Path(spec.fmu)
        try:
            stat = path.stat()
        except OSError:
            continue
        key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size, roles.u.name, roles.x.name, roles.p.name,
               float(c.trajectories.T_a))
        fresh = key not in _PROBED and key not in keys
        keys.add(key)
        started.append((section, key, Probe(path, roles.u.name, [roles.x.name, roles.p.name],
                                            c.trajectories.T_a) if fresh else None))
    return started


def _probe_results(c, probes: list, problems: ProblemList) -> None:
    """What each probe of :func:`_start_probes` found, into ``problems``."""
    for i, (section, key, probe) in enumerate(probes):
        if probe is not None:
            _PROBED[key] = probe.result()
            probes[i] = (section, key, None)
        spec = getattr(c, section)
        for text in _PROBED[key]:
            problems.add((section, "fmu") if section == "plant" or spec.fmu != getattr(c.plant, "fmu", None)
                         else ("plant", "fmu"), text)


def reference_peak(ref) -> float:
    """The largest value of a resolved reference (a staircase, a piecewise profile or a table), SI."""
    if ref.kind == "table":
        return float(max(ref.values))
    if ref.kind == "staircase":
        return float(max([ref.start] + [s.value for s in ref.steps]))
    t, v, peak = 0.0, ref.start, ref.start
    for seg in ref.segments:
        v = v + seg.rate * (seg.until - t) if seg.kind == "ramp" else (seg.value if seg.kind == "to" else v)
        t, peak = seg.until, max(peak, v)
    return float(peak)


def _check_ceiling(c, problems: ProblemList) -> None:
    """A pressure ceiling below the reference's own peak cannot be met: tracking would have to break it."""
    cons = c.ilc.constraints
    if cons is None or cons.p_max is None:
        return
    peak = reference_peak(c.trajectories.p)
    if cons.p_max < peak:
        problems.add(("ilc", "constraints", "p_max"),
                     f"expected a ceiling at or above the pressure reference's peak, {peak / 1e5:g} bar "
                     f"(trajectories.p), found {cons.p_max / 1e5:g} bar: tracking the reference would break it; "
                     "raise ilc.constraints.p_max or lower the staircase")


def _check_memory(c, problems: ProblemList) -> None:
    """The lifted solver and the reference linearisation hold N x N matrices: refuse an N that cannot fit."""
    from ilc.memory import lifted_memory_problem, riccati_memory_problem

    N = int(round(c.trajectories.duration / c.trajectories.T_a))
    if c.ilc.linearisation.method == "reference":   # M_x, M_p, their scaled copies, H
        at, what, matrices = ("ilc", "linearisation", "method"), "linearisation.method: reference", 5
    elif c.ilc.solver == "lifted":                    # M_x, M_p, H
        at, what, matrices = ("ilc", "solver"), "solver: lifted", 3
    else:
        at, what, matrices = ("trajectories", "T_a"), "solver: riccati", 0
    problem = lifted_memory_problem(N, matrices=matrices) if matrices else None
    # every path holds the trajectories, the per-sample model and the O(N) recursion (the lifted one too)
    problem = problem or riccati_memory_problem(N, _n_states(c))
    if problem:
        problems.add(at, f"expected a size this machine can hold for {what}, found N = {N} samples: {problem}")


def _n_states(c) -> int:
    """The learning model's number of states (its description's), 6 if it cannot be read here."""
    try:
        return max(FmuDescription(c.model.fmu, require_model_exchange=False).n_states or 0, 1)
    except (FmuError, OSError, ValueError, AttributeError, TypeError):
        return 6




def _check_fmus(r: Resolver) -> None:
    """Check the names and units against each FMU, for the sections that validated."""
    s = r.sections
    plant = s.get("plant")
    if plant is None:  # check what validated of it
        part = _valid_fields(RawPlant, r.data.get("plant"))
        if "fmu" not in part:
            return
        plant = RawPlant.model_construct(**{k: part.get(k) for k in RawPlant.model_fields})
    machine = not isinstance(plant, RawPlant)   # a real machine: only the model is an FMU
    if machine:
        plant = RawPlant()
    mould_params = dict(r.raw_mould.parameters) if r.raw_mould is not None else {}
    disturbed: list[tuple[KeyPath, str, Any]] = []
    for i, d in enumerate(s.get("disturbances", [])):
        if isinstance(d, RawParameterDisturbance):
            disturbed += [(("disturbances", i, "parameters", k), k, v) for k, v in d.parameters.items()]
        elif isinstance(d, RawDrift):
            disturbed.append((("disturbances", i, "parameter"), d.parameter, None))

    def names(sec: dict[str, tuple[Any, KeyPath]]) -> list[tuple]:
        """(key path, name, what, campaign unit scale or raw value)."""
        roles, roles_at = sec["roles"]
        record, record_at = sec["record"]
        params, params_at = sec["parameters"]
        params = params or {}
        out = [(roles_at + (role,), getattr(roles, role).name, "role " + role, getattr(roles, role).unit)
               for role in ROLE_KINDS if roles is not None]
        out += [(record_at + (i,), v.name, "record", v.unit) for i, v in enumerate(record or [])]
        out += [(("mould", "parameters", k), k, "parameter", v) for k, v in mould_params.items() if k not in params]
        out += [(params_at + (k,), k, "parameter", v) for k, v in params.items()]
        return out

    keys = ("fmu", "roles", "record", "parameters")
    plant_sec = {k: (getattr(plant, k), ("plant", k)) for k in keys}
    plant_sec["parameter_map"] = (plant.parameter_map or {}, ("plant", "parameter_map"))
    todo = [] if machine else [("plant", plant_sec, names(plant_sec)
                                + [(at, n, "parameter", v) for at, n, v in disturbed])]
    raw_model: RawModel | None = s.get("model")
    if raw_model is not None:
        model_sec = {k: (getattr(raw_model, k), ("model", k)) if getattr(raw_model, k) is not None
                     else plant_sec[k] for k in keys}
        model_sec["parameter_map"] = model_parameter_map(raw_model, plant)
        fitted = [(("model", "fit", "parameters", i), n, "fit", None)
                  for i, n in enumerate(raw_model.fit.parameters if raw_model.fit else [])]
        todo.append(("model", model_sec, names(model_sec) + fitted))
    descriptions: dict[str, Any] = {}
    for section, sec, wanted in todo:
        fmu, fmu_at = sec["fmu"]
        path = r.fmu_path(fmu, fmu_at)
        if path not in descriptions:
            descriptions[path] = _read_description(fmu, Path(path), fmu_at, r.p)
        desc = descriptions[path]
        if desc is None:
            continue
        if section == ("model" if raw_model is not None else "plant"):   # the FMU the learning linearises
            _check_linearisation(r, desc, fmu_at, plant, raw_model)
        pmap, pmap_at = sec["parameter_map"]
        for key, target in (pmap or {}).items():
            problem = desc.problem(target.name, "parameter")
            if problem is not None:
                r.p.add(pmap_at + (key,), problem)
        for at, name, what, extra in wanted:
            kind = {"role u": "input", "parameter": "parameter", "fit": "parameter",
                    "record": "record"}.get(what, "output")
            if kind == "parameter" and name in (pmap or {}):
                target = pmap[name]  # a bad target is reported at the map's own key, above
                if desc.problem(target.name, "parameter") is None:
                    _check_parameter_unit(r, desc, at, target.name, extra, target.unit, pmap_at + (name,))
                continue
            problem = desc.fit_problem(name) if what == "fit" else desc.problem(name, kind)
            if problem is not None:
                r.p.add(at, problem)
            elif what == "fit":
                continue
            elif kind == "parameter":
                _check_parameter_unit(r, desc, at, name, extra, None, pmap_at + (name,))
            else:
                _check_unit(r, desc, at, name, what, extra)


def _check_linearisation(r: Resolver, desc: FmuDescription, fmu_at: KeyPath, plant, raw_model) -> None:
    """The prerequisites of ``ilc.linearisation.method`` on the FMU it linearises (:mod:`ilc.plant.prerequisites`,
    which the run-time linearisation checks too): one problem per unmet prerequisite."""
    ilc = r.sections.get("ilc")
    method = ilc.linearisation.method if ilc is not None else None
    switch = ilc.linearisation.switch if ilc is not None else "fixed"
    integrator, key = getattr(plant, "integrator", None), "plant.integrator.method"
    if raw_model is not None and raw_model.integrator is not None:
        integrator, key = raw_model.integrator, "model.integrator.method"
    method_of = getattr(integrator, "method", None) or "rk4"    # an invalid integrator reports itself
    for problem in unmet(method, Capabilities.of(desc), method_of, integrator_key=key, what=fmu_at[0],
                         switch=switch):
        if problem.where == FMU:
            r.p.add(fmu_at, problem.text)
        elif method is not None:      # the method's own problems, once the ilc section validated
            r.p.add(tuple(problem.where.split(".")), problem.text)


def _check_unit(r: Resolver, desc: FmuDescription, at: KeyPath, name: str, what: str, unit: str | None) -> None:
    """A role or recorded variable needs a unit: the campaign's, the FMU's, or the SI rule's."""
    if unit is not None:  # the campaign's; its dimension was checked when it was read
        return
    role = what.removeprefix("role ") if what.startswith("role ") else None
    key = ".".join(str(k) for k in at)
    example = {"u": "1/min", "x": "mm", "p": "bar"}.get(role, "<unit>")
    try:
        desc.unit_of(key, name, None, ROLE_DIMENSIONS.get(role) if role else None,
                     how=f"{key}: {{name: {name}, unit: {example}}}")
    except FmuError as exc:
        r.p.add(at, str(exc).removeprefix(f"{key}: "))


def _check_parameter_unit(r: Resolver, desc: FmuDescription, at: KeyPath, fmu_name: str, value: Any,
                          map_unit: str | None, map_at: KeyPath) -> None:
    """The campaign's quantity and the FMU parameter's unit must have the same dimension.

    A dimensionless value (bare, or ``%``) suits a parameter without a unit;
    a value with a dimension needs the FMU's unit (or the parameter map's)
    to convert it: without one it would be passed on in SI, unchecked.
    """
    if value is None:  # a drift: relative, unit-free
        return
    try:
        q = UREG.Quantity(value) if isinstance(value, str) else UREG.Quantity(float(value))
        dims = {PINT_DIMENSIONS[d]: int(e) for d, e in q.dimensionality.items()}
    except Exception:  # its own key reports an unreadable quantity
        return
    v = desc.variables[fmu_name]
    try:
        conv = from_pint(map_unit, map_unit) if map_unit else conversion(desc.md, v)
    except (FmuError, ValueError) as exc:
        r.p.add(at, str(exc))
        return
    if conv is None:
        if dims and not si_by_rule(desc.md):
            section = ".".join(str(k) for k in map_at[:-1])
            r.p.add(at, f"expected a parameter with a unit to convert {show_quantity(value)} into, found {fmu_name!r} "
                        f"of {desc.name}, which declares none; give its unit: {section}: "
                        f"{{{map_at[-1]}: {{name: {fmu_name}, unit: <unit>}}}}")
        return
    if not conv.matches(dims):
        r.p.add(at, f"expected a quantity of {dimension_text(conv.dimensions)} (the unit {conv.unit!r} of "
                    f"{fmu_name!r} in {desc.name}), found {show_quantity(value)} ({dimension_text(dims)})")


def _read_description(fmu: str, path: Path, at: KeyPath, problems: ProblemList) -> FmuDescription | None:
    if not path.is_file():
        fix = "; run `ilc build-fmu` (or make fmu) first" if fmu == "default" else ""
        what = "the project's FMU" if fmu == "default" else "an FMU"
        problems.add(at, f"expected {what} at {display_path(path)}, found no file{fix}")
        return None
    try:
        desc = FmuDescription(path, require_model_exchange=False)
    except FmuError as exc:
        from ilc.plant.archive import ArchiveError

        reason = str(exc).removeprefix(f"{path}: ")
        what = "a safe FMU archive" if isinstance(exc, ArchiveError) else "an FMU with a readable modelDescription.xml"
        problems.add(at, f"expected {what}, found {display_path(path)}: {reason}")
        return None
    if desc.md.modelExchange is None and desc.md.coSimulation is None:
        problems.add(at, f"expected an FMU with model exchange or co-simulation, found {display_path(path)}, "
                         "which offers neither")
        return None
    binary = _binary_problem(path, desc)
    if binary:      # the names are still checked: every problem at once
        fix = "run `ilc build-fmu --force`" if fmu == "default" else "get the FMU built for this platform"
        problems.add(at, f"{binary}; {fix}")
    return desc


#: what a shared library starts with, per platform
_LIBRARY_MAGIC = {"linux": b"\x7fELF", "darwin": (b"\xcf\xfa\xed\xfe", b"\xca\xfe\xba\xbe"), "win32": b"MZ"}


def _binary_problem(path: Path, desc: FmuDescription) -> str | None:
    """Why the FMU's binary for this platform is missing or not a library (None if it looks loadable)."""
    import sys
    import zipfile

    import fmpy

    md = desc.md
    interface = md.modelExchange or md.coSimulation
    folder = fmpy.platform_tuple if md.fmiVersion.startswith("3") else fmpy.platform
    member = f"binaries/{folder}/{interface.modelIdentifier}{fmpy.sharedLibraryExtension}"
    try:
        with zipfile.ZipFile(path) as z:
            try:
                with z.open(member) as f:
                    head = f.read(4)
            except KeyError:
                return (f"expected the binary {member} in {display_path(path)}, found "
                        f"{', '.join(n for n in z.namelist() if n.startswith('binaries/')) or 'no binaries'}")
    except (OSError, zipfile.BadZipFile, RuntimeError) as exc:  # RuntimeError: encrypted member
        return f"expected a readable binary {member} in {display_path(path)}, found: {exc}"
    magic = _LIBRARY_MAGIC.get(sys.platform)
    if magic is not None and not head.startswith(magic):
        return (f"expected {member} in {display_path(path)} to be a shared library, found "
                f"{len(head)} bytes starting {head!r}: it is damaged")
    return None
