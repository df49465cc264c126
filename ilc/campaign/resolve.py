"""Resolution: merged raw data → :class:`~.resolved.Campaign`, every problem collected on the way."""

from __future__ import annotations

import difflib
import math
import os
import types
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, TypeAdapter, ValidationError

from ilc import paths
from ilc.errors import CampaignError

from .messages import _report, _valid_fields
from .quantities import _Q, KINDS, ROLE_KINDS, QuantityProblem, show_quantity, expand_cycles, quantity_to_si, unit_scale
from ilc.plant.description import VarSpec

from .resolved import (Campaign, Controller, Credentials, FitSpec, FolderPlantSpec, NodeMap, NodeSpec, OpcuaPlantSpec,
                       SafetySpec, SecuritySpec, ShotChecks, Timeouts, DriftDisturbance, Expectations, IlcSettings,
                       IntegratorSpec, Mould, NoiseDisturbance, ParameterDisturbance, Piecewise, PlantSpec, Roles,
                       Segment, Staircase, Step, StoreSpec, Switch, Table, Trajectories)
from .schema import (_MOULD_ADAPTER, _SECTION_ADAPTERS, DEFAULT_FIT_RANGE, RawCampaign, RawController, RawCsv, RawExpect,
                     RawIlc, RawIntegrator, RawModel, RawMould, RawNoise, RawParameterDisturbance, RawPiecewise,
                     RawFolderPlant, RawNode, RawNodeMap, RawOpcuaPlant, RawPlant, RawRoles, RawSecurity,
                     RawStaircase, RawStore, RawSwitch, RawTrajectories, RawVariable)
from .sources import (KeyPath, load_chain, Loc, merge_mappings, _override_locs, ProblemList, read_yaml, display_path,
                      format_path as format_key)


def _quantity_kind(annotation: Any) -> _Q | None:
    """The quantity marker of a raw field's annotation, looking through ``X | None``."""
    if get_origin(annotation) is Annotated:
        return next((m for m in get_args(annotation)[1:] if isinstance(m, _Q)), None)
    if get_origin(annotation) in (Union, types.UnionType):
        return next((q for a in get_args(annotation) if (q := _quantity_kind(a)) is not None), None)
    return None


def si_fields(raw: BaseModel) -> dict[str, Any]:
    """A raw section's fields as the resolved section takes them: each quantity in SI by its kind.

    This is what lets a plain section (controller, ilc, a noise) declare its
    keys twice only, in :mod:`.schema` and :mod:`.resolved`: the conversion
    is read from the raw field's quantity marker, not written per key.
    """
    out: dict[str, Any] = {}
    for name, field in type(raw).model_fields.items():
        value = getattr(raw, name)
        q = _quantity_kind(Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation)
        if q is not None and value is not None:
            value = quantity_to_si(value, q.kind)
        elif isinstance(value, BaseModel):
            value = si_fields(value)
        out[name] = value
    return out


class Resolver:
    """Turns merged raw data into a :class:`Campaign`, collecting every problem on the way.

    Each top-level section is validated and resolved on its own, so that a
    problem in one does not hide the problems of the others.
    """

    def __init__(self, data: dict, top: Path, problems: ProblemList, chain: list[Path]):
        self.data, self.top, self.p, self.chain = data, top, problems, chain
        self.sections: dict[str, Any] = {}
        self.raw_mould: RawMould | None = None
        self.mould_source: Path | None = None

    def base_dir(self, path: KeyPath) -> Path:
        """The directory a relative path written at ``path`` is relative to: its file's."""
        loc = self.p.loc(path)
        if loc.path is None:  # an override: relative to the working directory
            return Path.cwd()
        return loc.path.parent

    def fmu_path(self, fmu: str, at: KeyPath) -> str:
        return str(paths.DEFAULT_FMU) if fmu == "default" else str((self.base_dir(at) / fmu).resolve())

    def mould_file(self, name: str) -> Path:
        """``moulds/<name>.yaml`` beside the file that named it, else the project's ``campaigns/moulds/``."""
        here = (self.base_dir(("mould",)) / "moulds" / f"{name}.yaml").resolve()
        project = paths.PROJECT_MOULDS / f"{name}.yaml"
        return here if here.is_file() or not project.is_file() else project

    # -- sections ---------------------------------------------------------
    def validate_sections(self) -> None:
        bad: set = set()
        try:
            RawCampaign.model_validate(self.data)
        except ValidationError as exc:
            _report(exc, self.p)
            bad = {e["loc"][0] for e in exc.errors() if e["loc"]}
        for key, adapter in _SECTION_ADAPTERS.items():
            if key in bad:
                continue
            if key in self.data:
                self.sections[key] = adapter.validate_python(self.data[key])
            elif not RawCampaign.model_fields[key].is_required():
                self.sections[key] = RawCampaign.model_fields[key].get_default(call_default_factory=True)

    def resolve(self) -> Campaign | None:
        self.validate_sections()
        s = self.sections
        mould = self.mould(s["mould"]) if "mould" in s else None
        plant = model = None
        if "plant" in s and mould is not None and not isinstance(s["plant"], RawPlant):
            # a real machine (docs/machine.md): the model is an FMU of its own, required
            plant = self.machine(s["plant"], traj_raw=s.get("trajectories"))
            if self.data.get("model") is None:
                self.p.add(("plant", "kind"), f"{s['plant'].kind} needs a model: section, the FMU the learning "
                           "linearises; found none: add e.g. model: {fmu: default}")
            elif "model" in s:
                model = self.model(s["model"], RawPlant(), mould)
        elif "plant" in s and mould is not None:
            plant = self.plant(s["plant"], mould)
            if "model" in s:
                model = self.model(s["model"], s["plant"], mould)
        written = self.data.get("plant")
        if "plant" not in s and not (isinstance(written, dict) and written.get("kind", "fmu") != "fmu"):
            # still check the units of the roles and records that validated
            part = _valid_fields(RawPlant, self.data.get("plant"))
            if "roles" in part:
                for role in ROLE_KINDS:
                    self.variable(getattr(part["roles"], role), ROLE_KINDS[role], ("plant", "roles", role))
            for i, v in enumerate(part.get("record", [])):
                self.variable(v, None, ("plant", "record", i))
        if "trajectories" in s:
            traj = self.trajectories(s["trajectories"])
        else:  # still check the references that validated, against what is known of the cycle
            traj = None
            part = _valid_fields(RawTrajectories, self.data.get("trajectories"))
            duration = quantity_to_si(part["duration"], "time") if "duration" in part else math.inf
            if isinstance(part.get("x"), RawPiecewise):
                self.piecewise(part["x"], duration, 0.0)
            elif isinstance(part.get("x"), RawCsv):
                self.table(part["x"], ("trajectories", "x"), "length", duration, 0.0)
            if isinstance(part.get("p"), RawStaircase):
                self.staircase(part["p"], duration)
            elif isinstance(part.get("p"), RawCsv):
                self.table(part["p"], ("trajectories", "p"), "pressure", duration, 0.0)
        parts = dict(
            plant=plant, model=model, mould=mould, trajectories=traj,
            switch=self.switch(s["switch"], traj) if "switch" in s else None,
            controller=self.controller(s["controller"]) if "controller" in s else None,
            ilc=self.ilc(s["ilc"]) if "ilc" in s else None,
            disturbances=tuple(self.disturbances(s["disturbances"])) if "disturbances" in s else None,
            store=self.store(s["store"]) if "store" in s else None,
        )
        expect = self.expect(s["expect"]) if s.get("expect") is not None else None
        if expect is not None and parts["ilc"] is not None:
            self.expect_fits(expect, parts["ilc"].cycles)
        model_fit = self.fit(s.get("model"), parts["model"])
        if self.p.items or "name" not in s or any(v is None for v in parts.values()):
            return None
        sources = [str(p) for p in self.chain] + ([str(self.mould_source)] if self.mould_source else [])
        return Campaign(name=s["name"], description=s.get("description", ""), source=str(self.top),
                        sources=tuple(sources), expect=expect, model_fit=model_fit, **parts)

    def mould(self, raw: str | RawMould) -> Mould | None:
        if isinstance(raw, str):
            path = self.mould_file(raw)
            if not path.is_file():
                here = sorted({q.stem for d in (path.parent, paths.PROJECT_MOULDS) if d.is_dir() for q in d.glob("*.yaml")})
                close = difflib.get_close_matches(raw, here, n=3)
                hint = (f" (did you mean {', '.join(map(repr, close))}?)" if close
                        else f" (available: {', '.join(here)})" if here else "")
                self.p.add(("mould",), f"expected a mould file {display_path(path)}, found no such file{hint}")
                return None
            read = read_yaml(path, self.p)
            if read is None:
                return None
            data, locs = read
            # the mould file's keys appear under 'mould' in messages, with the mould file's lines
            self.p.locs.update({("mould",) + k: loc for k, loc in locs.items() if k})
            try:
                raw = _MOULD_ADAPTER.validate_python(data)
            except ValidationError as exc:
                _report(exc, self.p, ("mould",), ("mould", "<inline>"))
                return None
            self.mould_source = path
        self.raw_mould = raw
        return Mould(name=raw.name, source=str(self.mould_source) if self.mould_source else None,
                     description=raw.description,
                     parameters={k: quantity_to_si(v, None) for k, v in raw.parameters.items()})

    def variable(self, raw: RawVariable, kind: str | None, at: KeyPath) -> VarSpec | None:
        if raw.unit is None:  # the FMU's declared unit (ilc.campaign.checks: an error if it has none)
            return VarSpec(name=raw.name, scale=None)
        try:
            return VarSpec(name=raw.name, scale=unit_scale(raw.unit, kind))
        except QuantityProblem as exc:
            self.p.add(at + ("unit",), str(exc))
            return None

    def spec(self, fmu: tuple[str, KeyPath], roles: tuple[RawRoles, KeyPath],
             record: tuple[list[RawVariable], KeyPath], parameters: dict[str, float],
             integrator: RawIntegrator, isolate: bool = False,
             parameter_map: tuple[dict[str, RawVariable], KeyPath] | None = None,
             timeout: str = "300 s") -> PlantSpec | None:
        """A plant or model; each part comes with the key path it was written at."""
        r = {role: self.variable(getattr(roles[0], role), ROLE_KINDS[role], roles[1] + (role,))
             for role in ROLE_KINDS}
        rec = [self.variable(v, None, record[1] + (i,)) for i, v in enumerate(record[0])]
        pmap = {k: self.variable(v, None, parameter_map[1] + (k,))
                for k, v in (parameter_map[0] if parameter_map else {}).items()}
        if any(v is None for v in [*r.values(), *rec, *pmap.values()]):
            return None
        return PlantSpec(fmu=self.fmu_path(*fmu), roles=Roles(**r), record=tuple(rec),
                         parameters=parameters, integrator=IntegratorSpec(**integrator.model_dump()),
                         isolate=isolate, parameter_map=pmap, timeout=quantity_to_si(timeout, "time"))

    def plant(self, raw: RawPlant, mould: Mould) -> PlantSpec | None:
        params = mould.parameters | {k: quantity_to_si(v, None) for k, v in raw.parameters.items()}
        return self.spec((raw.fmu, ("plant", "fmu")), (raw.roles, ("plant", "roles")),
                         (raw.record, ("plant", "record")), params, raw.integrator, raw.isolate,
                         (raw.parameter_map, ("plant", "parameter_map")), raw.timeout)

    def model(self, raw: RawModel | None, plant: RawPlant, mould: Mould) -> PlantSpec | None:
        raw = raw or RawModel()

        def pick(key: str):  # the model's own value and where it was written, else the plant's
            own = getattr(raw, key)
            return (own, ("model", key)) if own is not None else (getattr(plant, key), ("plant", key))

        params, _ = pick("parameters")
        params = mould.parameters | {k: quantity_to_si(v, None) for k, v in params.items()}
        return self.spec(pick("fmu"), pick("roles"), pick("record"), params, pick("integrator")[0],
                         pick("isolate")[0], model_parameter_map(raw, plant), pick("timeout")[0])

    def fit(self, raw: RawModel | None, model: PlantSpec | None) -> FitSpec | None:
        """``model.fit`` resolved (its names are checked against the model's FMU by ``ilc validate``); each name once,
        and one the model sets must be set to a value the fit can scale."""
        if raw is None or raw.fit is None:
            return None
        if raw.fit is False:       # never fitted, not even by default (ilc.learning.fit.default_fit)
            return FitSpec(parameters=(), range=DEFAULT_FIT_RANGE)
        seen: set[str] = set()
        for i, name in enumerate(raw.fit.parameters):
            at = ("model", "fit", "parameters", i)
            if name in seen:
                self.p.add(at, f"expected each parameter once, found {name!r} again")
            seen.add(name)
            value = (model.parameters.get(name) if model is not None else None)
            if value is not None and not (math.isfinite(value) and value != 0):
                self.p.add(at, f"expected a parameter the fit can scale (a finite, non-zero value), found {name!r} "
                              f"set to {value:g} (model.parameters or the mould)")
        return FitSpec(parameters=tuple(raw.fit.parameters), range=raw.fit.range)

    # -- a real machine (plant.kind: opcua | folder) --------------------------------------------------
    def machine(self, raw: RawOpcuaPlant | RawFolderPlant, traj_raw: RawTrajectories | None):
        """A machine plant in SI: node map, security, checks, safety, timeouts; every problem collected."""
        at = ("plant",)
        n_problems = len(self.p.items)
        duration = quantity_to_si(traj_raw.duration, "time") if traj_raw is not None else 4.0
        common = dict(dry_run=raw.dry_run, approve=raw.approve, on_stop=raw.on_stop,
                      checks=self.shot_checks(raw), safety=SafetySpec(**si_fields(raw.safety)),
                      timeouts=Timeouts(connect=quantity_to_si(raw.timeouts.connect, "time"),
                                        shot=(quantity_to_si(raw.timeouts.shot, "time") if raw.timeouts.shot
                                              else 2.0 * duration + 10.0),
                                        reconnect=quantity_to_si(raw.timeouts.reconnect, "time")))
        if isinstance(raw, RawFolderPlant):
            path = (self.base_dir(at + ("path",)) / raw.path).resolve()
            return FolderPlantSpec(path=str(path), format=raw.format, **common)
        if not raw.endpoint.startswith("opc.tcp://"):
            self.p.add(at + ("endpoint",), f"expected opc.tcp://HOST:PORT, found {show_quantity(raw.endpoint)}")
        nodes = self.node_map(raw.nodes)
        security = self.security(raw.security)
        if nodes is None or security is None or len(self.p.items) > n_problems:
            return None
        return OpcuaPlantSpec(endpoint=raw.endpoint, nodes=nodes, security=security, **common)

    def shot_checks(self, raw) -> ShotChecks:
        ranges = {}
        for sig, kind in (("x", "length"), ("p", "pressure")):
            bounds = []
            for end in ("min", "max"):
                v = getattr(getattr(raw.checks, sig), end)
                try:
                    bounds.append(None if v is None else quantity_to_si(v, kind))
                except QuantityProblem as exc:
                    self.p.add(("plant", "checks", sig, end), str(exc))
                    bounds.append(None)
            ranges[sig] = tuple(bounds)
        return ShotChecks(time_tolerance=quantity_to_si(raw.checks.time_tolerance, "fraction"),
                          max_rejected=raw.checks.max_rejected, **ranges)

    #: each mapped signal's kind (None: a bare integer, no unit)
    NODE_KINDS = {"feedforward": "speed", "x": "length", "p": "pressure", "u": "speed", "u_r": "speed",
                  "time": "time", "ready": None, "cycle": None, "shot_counter": None, "status": None, "shot_cycle": None,
                  "approved": None}

    def node_map(self, raw: str | RawNodeMap) -> NodeMap | None:
        at = ("plant", "nodes")
        source = None
        if isinstance(raw, str):
            path = (self.base_dir(at) / raw).resolve()
            read = read_yaml(path, self.p) if path.is_file() else None
            if read is None:
                if not path.is_file():
                    self.p.add(at, f"expected a node-map file, found no file at {display_path(path)}")
                return None
            data, locs = read
            self.p.locs.update({at + k: loc for k, loc in locs.items() if k})
            try:
                raw = TypeAdapter(RawNodeMap).validate_python(data)
            except ValidationError as exc:
                _report(exc, self.p, at, at + ("<inline>",))
                return None
            source = str(path)
        out, ok = {}, True
        for key, kind in self.NODE_KINDS.items():
            node = getattr(raw, key)
            if node is not None:
                spec = self.node(node, kind, at + (key,))
                ok = ok and spec is not None
                out[key] = spec
        record = {}
        for name, node in raw.record.items():
            spec = self.node(node, "any", at + ("record", name))
            ok = ok and spec is not None
            record[name] = spec
        return NodeMap(source=source, record=record, **out) if ok else None

    def node(self, raw: RawNode, kind: str | None, at: KeyPath) -> NodeSpec | None:
        if kind is None:
            if raw.unit is not None:
                self.p.add(at + ("unit",), f"expected no unit (an integer handshake node), found {show_quantity(raw.unit)}")
                return None
            return NodeSpec(node=raw.node)
        if raw.unit is None:
            self.p.add(at + ("unit",), "expected the unit of the node's values (e.g. "
                       f"{KINDS[kind].example.split(' ', 1)[1] if kind != 'any' else 'bar'}), found none")
            return None
        try:
            scale = unit_scale(raw.unit, None if kind == "any" else kind)
        except QuantityProblem as exc:
            self.p.add(at + ("unit",), str(exc))
            return None
        return NodeSpec(node=raw.node, unit=raw.unit, scale=scale)

    def security(self, raw: RawSecurity) -> SecuritySpec | None:
        at = ("plant", "security")
        ok = True
        insecure = raw.policy == "None" or raw.mode != "SignAndEncrypt"
        if insecure and not raw.allow_insecure:
            self.p.add(at + ("policy" if raw.policy == "None" else "mode",),
                       f"expected SignAndEncrypt with a security policy, found policy {raw.policy}, mode "
                       f"{raw.mode}; an unencrypted connection to a machine needs allow_insecure: true")
            ok = False
        if (raw.policy == "None") != (raw.mode == "None"):
            self.p.add(at + ("mode",), f"expected policy None and mode None together, found policy "
                       f"{raw.policy} with mode {raw.mode}")
            ok = False

        def path(key: str, value: str) -> str:
            return str((self.base_dir(at + (key,)) / value).resolve())

        if raw.policy != "None":
            for key in ("certificate", "private_key"):
                if getattr(raw, key) is None:
                    self.p.add(at + (key,), f"expected the workbench's {key.replace('_', ' ')} file (policy "
                               f"{raw.policy}), found none")
                    ok = False
            if raw.private_key is not None and not raw.private_key.endswith(".pem"):
                self.p.add(at + ("private_key",), f"expected a PEM key file whose name ends in .pem, found "
                           f"{show_quantity(raw.private_key)}")
                ok = False
            if not raw.trust:
                self.p.add(at + ("trust",), "expected the trust list: the server certificate(s) to accept, "
                           "found none")
                ok = False
        cred = raw.credentials
        if cred is not None and (cred.env is None) == (cred.file is None):
            self.p.add(at + ("credentials",), "expected exactly one of env or file, found "
                       + ("both" if cred.env else "neither"))
            ok = False
        if not ok:
            return None
        return SecuritySpec(
            policy=raw.policy, mode=raw.mode,
            certificate=path("certificate", raw.certificate) if raw.certificate else None,
            private_key=path("private_key", raw.private_key) if raw.private_key else None,
            trust=tuple(path("trust", t) for t in raw.trust),
            credentials=None if cred is None else Credentials(
                env=cred.env, file=path("credentials", cred.file) if cred.file else None),
            allow_insecure=raw.allow_insecure)

    def trajectories(self, raw: RawTrajectories) -> Trajectories | None:
        T_a, duration = quantity_to_si(raw.T_a, "time"), quantity_to_si(raw.duration, "time")
        ok = True
        n = duration / T_a
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            self.p.add(("trajectories", "duration"),
                       f"expected a whole number (>= 1) of sample times T_a = {show_quantity(raw.T_a)}, "
                       f"found {show_quantity(raw.duration)} = {n:.6g} samples")
            ok = False
        tol = 1e-9 * duration  # float slack on "covers the cycle"
        x = (self.piecewise(raw.x, duration, tol) if isinstance(raw.x, RawPiecewise)
             else self.table(raw.x, ("trajectories", "x"), "length", duration, tol))
        p = (self.staircase(raw.p, duration) if isinstance(raw.p, RawStaircase)
             else self.table(raw.p, ("trajectories", "p"), "pressure", duration, tol))
        if not ok or x is None or p is None:
            return None
        return Trajectories(T_a=T_a, duration=duration, x=x, p=p)

    def piecewise(self, raw: RawPiecewise, duration: float, tol: float) -> Piecewise | None:
        base = ("trajectories", "x", "segments")
        if not raw.segments:
            self.p.add(base, "expected at least one segment, found none")
            return None
        out, ok, prev = [], True, 0.0
        for i, seg in enumerate(raw.segments):
            given = [k for k in ("ramp", "hold", "to") if getattr(seg, k) is not None]
            until = quantity_to_si(seg.until, "time")
            if len(given) != 1:
                self.p.add(base + (i,), "expected exactly one of ramp, hold or to, found "
                           + (" and ".join(given) if given else "none"))
                ok = False
            elif seg.hold is False:
                self.p.add(base + (i, "hold"), "expected true (or use ramp or to), found false")
                ok = False
            if not until > prev:
                self.p.add(base + (i, "until"), f"expected a time after the previous segment's end "
                           f"({prev:g} s), found {show_quantity(seg.until)}")
                ok = False
            prev = max(prev, until)
            if ok:
                kind = given[0]
                out.append(Segment(
                    kind=kind, until=until,
                    rate=quantity_to_si(seg.ramp, "velocity") if kind == "ramp" else None,
                    value=quantity_to_si(seg.to, "length") if kind == "to" else None))
        if math.isfinite(duration) and prev < duration - tol:
            self.p.add(base + (len(raw.segments) - 1, "until"),
                       f"expected the segments to cover the cycle (until >= duration = {duration:g} s), "
                       f"found the last one ending at {prev:g} s")
            ok = False
        return (Piecewise(start=quantity_to_si(raw.start, "length"), segments=tuple(out),
                          smooth=quantity_to_si(raw.smooth, "time")) if ok else None)

    def staircase(self, raw: RawStaircase, duration: float) -> Staircase | None:
        base = ("trajectories", "p", "steps")
        ok, steps = True, []
        rise = quantity_to_si(raw.rise, "time")
        prev: float | None = None
        rise_reported = False
        for i, step in enumerate(raw.steps):
            t = quantity_to_si(step.t, "time")
            if not 0.0 <= t < duration:
                self.p.add(base + (i, "t"), f"expected a time within the cycle [0 s, {duration:g} s), "
                           f"found {show_quantity(step.t)}")
                ok = False
            if prev is not None and not t > prev:
                self.p.add(base + (i, "t"), f"expected a time after the previous step's ({prev:g} s), "
                           f"found {show_quantity(step.t)}")
                ok = False
            elif prev is not None and rise > t - prev and not rise_reported:
                rise_reported = True
                self.p.add(("trajectories", "p", "rise"),
                           f"expected a rise no longer than the gap between steps "
                           f"({t - prev:g} s before steps[{i}]), found {show_quantity(raw.rise)}")
                ok = False
            prev = t if prev is None else max(prev, t)
            steps.append(Step(t=t, value=quantity_to_si(step.value, "pressure")))
        if not ok:
            return None
        return Staircase(start=quantity_to_si(raw.start, "pressure"), steps=tuple(steps), rise=rise)

    def table(self, raw: RawCsv, at: KeyPath, kind: str, duration: float, tol: float) -> Table | None:
        import numpy as np
        import pandas as pd

        scales = {}
        for key, unit, k in (("time_unit", raw.time_unit, "time"), ("unit", raw.unit, kind)):
            try:
                scales[key] = unit_scale(unit, k)
            except QuantityProblem as exc:
                self.p.add(at + (key,), str(exc))
        path = (self.base_dir(at + ("csv",)) / raw.csv).resolve()
        name = display_path(path)
        try:
            frame = pd.read_csv(path, skipinitialspace=True)
        except FileNotFoundError:
            self.p.add(at + ("csv",), f"expected a CSV file, found no file at {name}")
            return None
        except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            self.p.add(at + ("csv",), f"expected a readable CSV file, found {name}: {reason}")
            return None
        frame.columns = [str(c).strip() for c in frame.columns]
        columns = list(frame.columns)
        arrays = {}
        for key, col in (("time_column", raw.time_column), ("column", raw.column)):
            if col not in columns:
                close = difflib.get_close_matches(col, columns, n=3)
                hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
                self.p.add(at + (key,), f"expected a column of {name} ({', '.join(columns)}), "
                           f"found {col!r}{hint}")
                continue
            values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                row = int(bad[0])
                self.p.add(at + (key,), f"expected numbers in column {col!r} of {name}, found "
                           f"{show_quantity(frame[col].iloc[row])} on line {row + 2}")
                continue
            arrays[key] = values
        if len(arrays) < 2 or len(scales) < 2:
            return None
        t = arrays["time_column"] * scales["time_unit"]
        v = arrays["column"] * scales["unit"]
        if len(t) < 2:
            self.p.add(at + ("csv",), f"expected at least 2 rows in {name}, found {len(t)}")
            return None
        if not np.all(np.diff(t) > 0):
            row = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            self.p.add(at + ("time_column",), f"expected strictly increasing times in {raw.time_column!r} "
                       f"of {name}, found {arrays['time_column'][row]:g} after "
                       f"{arrays['time_column'][row - 1]:g} on line {row + 2}")
            return None
        if t[0] > tol or t[-1] < duration - tol:
            self.p.add(at + ("csv",), f"expected times covering the cycle [0 s, {duration:g} s] in "
                       f"{name}, found [{t[0]:g} s, {t[-1]:g} s]")
            return None
        return Table(source=str(path), column=raw.column, t=tuple(t.tolist()), values=tuple(v.tolist()))

    def switch(self, raw: RawSwitch, traj: Trajectories | None) -> Switch | None:
        cost = "auto" if raw.cost == "auto" else quantity_to_si(raw.cost, "time")
        if cost != "auto" and traj is not None and cost > traj.duration:
            self.p.add(("switch", "cost"), f"expected 'auto' or a time within the cycle "
                       f"(<= {traj.duration:g} s), found {show_quantity(raw.cost)}")
            return None
        return Switch(sp=quantity_to_si(raw.sp, "pressure"), cost=cost)

    def controller(self, raw: RawController) -> Controller | None:
        c = Controller(**si_fields(raw))
        if not c.u_min < c.u_max:
            self.p.add(("controller", "u_max"),
                       f"expected more than u_min ({show_quantity(raw.u_min)}), found {show_quantity(raw.u_max)}")
            return None
        return c

    def store(self, raw: RawStore) -> StoreSpec:
        t = raw.trajectories
        return StoreSpec(trajectories=t if isinstance(t, str) else t["every"], figures=raw.figures, fsync=raw.fsync)

    def ilc(self, raw: RawIlc) -> IlcSettings:
        return IlcSettings(**si_fields(raw))

    def expect(self, raw: RawExpect) -> Expectations | None:
        """The expectations in SI; a bound must say below or above, and below must exceed above."""
        e = si_fields(raw)
        ok = True
        for col, bound in (e["final"] or {}).items():
            if bound is None:
                continue
            if bound["below"] is None and bound["above"] is None:
                self.p.add(("expect", "final", col), "expected {below: ...} and/or {above: ...}, found neither")
                ok = False
            elif None not in (bound["below"], bound["above"]) and not bound["above"] < bound["below"]:
                written = getattr(raw.final, col)
                self.p.add(("expect", "final", col, "below"), f"expected more than above "
                           f"({show_quantity(written.above)}), found {show_quantity(written.below)}")
                ok = False
        if not 0 <= e["monotone_slack"] < 1:
            self.p.add(("expect", "monotone_slack"),
                       f"expected a fraction >= 0 and < 1 (e.g. 0.1 %), found {show_quantity(raw.monotone_slack)}")
            ok = False
        return Expectations(**e) if ok else None

    def expect_fits(self, expect: Expectations, cycles: int) -> None:
        """An expectation inherited through ``extends:`` from a longer campaign, about a cycle this
        campaign never runs, cannot pass: say so before the run (the message's location is the file
        it came from).  A file's own expectations are left to the run, which skips what a shortened
        run did not reach."""
        checks = []
        if expect.within is not None and expect.within.by_cycle > cycles:
            checks.append((("expect", "within", "by_cycle"), expect.within.by_cycle, "at most"))
        if expect.monotone_from is not None and expect.monotone_from >= cycles:
            checks.append((("expect", "monotone_from"), expect.monotone_from, "less than"))
        for at, value, rel in checks:
            loc = self.p.loc(at)
            # the file's own expectations with fewer cycles (an override, ilc.run(overrides=...)) are a
            # try-out, judged as one: what it does not reach is skipped
            if loc.path is None or loc.path.resolve() == self.top.resolve():
                continue
            self.p.add(at, f"expected a cycle {rel} ilc.cycles = {cycles}, found {value} (inherited through "
                       f"extends:); set {format_key(at)} in {display_path(self.top)} for its {cycles} cycles, "
                       "or null to drop it")

    def disturbances(self, raw: list) -> list:
        out = []
        for d in raw:
            if isinstance(d, RawParameterDisturbance):
                out.append(ParameterDisturbance(
                    cycles=expand_cycles(d.cycles),
                    parameters={k: quantity_to_si(v, None) for k, v in d.parameters.items()}))
            elif isinstance(d, RawNoise):
                out.append(NoiseDisturbance(**si_fields(d) | {
                    "cycles": expand_cycles(d.cycles) if d.cycles is not None else None}))
            else:
                out.append(DriftDisturbance(**si_fields(d)))
        return out


def _resolve(path: str | os.PathLike, overrides: dict | None) -> tuple[Campaign | None, Resolver]:
    top = Path(path).resolve()
    problems = ProblemList({(): Loc(display_path(top), 1, top)})
    chain: list[Path] = []
    loaded = load_chain(top, problems, chain)
    data, locs = loaded if loaded is not None else ({}, problems.locs)
    if overrides:
        if not isinstance(overrides, dict):
            raise TypeError("overrides must be a mapping such as {'ilc': {'cycles': 5}}")
        data = merge_mappings(data, locs, overrides, _override_locs(overrides))
    data.pop("extends", None)  # already applied
    problems.locs = locs
    resolver = Resolver(data, top, problems, chain)
    if loaded is None:
        return None, resolver
    return resolver.resolve(), resolver


def load_campaign(path: str | os.PathLike, overrides: dict | None = None) -> Campaign:
    """Read, merge (``extends``, then ``overrides``), check and resolve a campaign file.

    ``overrides`` is deep-merged last, e.g. ``{"ilc": {"cycles": 5}}``;
    relative paths in it are relative to the working directory.  Raises
    :class:`~ilc.errors.CampaignError` listing every problem.  The FMU's
    variable names are not checked here (:func:`validate_campaign` does; the
    runner does when it opens the FMU).
    """
    campaign, resolver = _resolve(path, overrides)
    if campaign is None:
        raise CampaignError(display_path(Path(path).resolve()), resolver.p.sorted())
    return campaign


def model_parameter_map(raw: RawModel | None, plant: RawPlant) -> tuple[dict, KeyPath]:
    """The model's parameter map and where it was written: its own, else the plant's if it shares the FMU."""
    raw = raw or RawModel()
    if raw.parameter_map is not None:
        return raw.parameter_map, ("model", "parameter_map")
    if raw.fmu is None or raw.fmu == plant.fmu:
        return plant.parameter_map, ("plant", "parameter_map")
    return {}, ("model", "parameter_map")
