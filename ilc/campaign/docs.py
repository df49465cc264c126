"""The table of campaign keys for docs/campaign-keys.md, generated from the raw schema."""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_args, get_origin

from pydantic import BaseModel, Tag

from .messages import _is_model, _is_union, _unwrap
from .quantities import _Q, KINDS, _check_cost, _check_cycle, _check_name, show_quantity
from .schema import RawCampaign, RawVariable, _check_trajectories


def _validator_funcs(meta: tuple) -> list:
    return [getattr(m, "func", None) for m in meta]


def _type_label(tp: Any) -> str:
    """What a raw field takes, in a few words."""
    meta = get_args(tp)[1:] if get_origin(tp) is Annotated else ()
    for m in meta:
        if isinstance(m, _Q):
            if m.kind is None:
                return "quantity (any unit, SI inside; bare if dimensionless)"
            k = KINDS[m.kind]
            bound = {">0": " > 0", ">=0": " >= 0"}.get(m.bound, "")
            return f"{k.noun.removeprefix('a ')}{bound} [SI: {k.si}]"
    funcs = _validator_funcs(meta)
    if _check_name in funcs:
        return "name [a-z0-9_-]+"
    if _check_cost in funcs:
        return "auto | time [SI: s]"
    if _check_cycle in funcs:
        return "cycle number or 'a-b' range"
    if _check_trajectories in funcs:
        return "all | first_last | none | {every: k}"
    bounds = "".join(f", {op} {getattr(m, attr)}" for m in meta for attr, op in
                     (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")) if hasattr(m, attr))
    return _type_label_plain(_unwrap(tp), tp) + bounds


def _type_label_plain(base: Any, tp: Any) -> str:
    origin = get_origin(base)
    if origin is Literal:
        return " | ".join(str(a) for a in get_args(base))
    if _is_union(base):
        labels = []
        for m in get_args(base):
            if m is type(None):
                continue
            tags = [a.tag.strip("<>") for a in (get_args(m)[1:] if get_origin(m) is Annotated else ())
                    if isinstance(a, Tag)]
            labels.append(f"mapping ({tags[0]})" if tags and _is_model(_unwrap(m)) else _type_label(m))
        label = " or ".join(dict.fromkeys(labels))
        return label + (" or null" if type(None) in get_args(base) else "")
    if origin is list:
        return f"list of {_type_label(get_args(base)[0])}"
    if origin is dict:
        return f"mapping: name → {_type_label(get_args(base)[1])}"
    if base is RawVariable:
        return "FMU variable name, or {name, unit}"
    if _is_model(base):
        return "mapping"
    return {str: "string", int: "integer", float: "number (bare)", bool: "boolean"}.get(base, str(base))


def _default_text(field) -> str:
    if field.is_required():
        return "required"
    value = field.get_default(call_default_factory=True)
    if isinstance(value, BaseModel) and type(value) is not RawVariable:
        return "see its keys"

    def plain(v: Any) -> Any:
        if isinstance(v, RawVariable) and v.unit is None:
            return v.name
        return v.model_dump(exclude_none=True) if isinstance(v, BaseModel) else v

    value = [plain(v) for v in value] if isinstance(value, list) else plain(value)
    if isinstance(value, dict):
        value = {k: plain(v) for k, v in value.items()}
        value = {k: (v["name"] if isinstance(v, dict) and list(v) == ["name"] else v) for k, v in value.items()}
    return "null" if value is None else show_quantity(value)


def _nested(tp: Any) -> list[tuple[type[BaseModel], str]]:
    """The models a field holds, each with the key-path suffix that leads into it."""
    base = _unwrap(tp)
    if base is RawVariable:
        return []
    if _is_model(base):
        return [(base, ".")]
    if get_origin(base) is list:
        return [(m, s if s.startswith("[kind") else "[]" + s) for m, s in _nested(get_args(base)[0])]
    if _is_union(base):
        out = []
        for m in get_args(base):
            um = _unwrap(m)
            if _is_model(um) and um is not RawVariable:
                kind = um.model_fields.get("kind")
                if kind is not None and get_origin(kind.annotation) is Literal and not kind.is_required():
                    out.append((um, "."))       # the default kind (plant: fmu) keeps the plain key paths
                elif kind is not None and get_origin(kind.annotation) is Literal:
                    out.append((um, f"[kind={get_args(kind.annotation)[0]}]."))
                else:
                    out.append((um, "."))
        return out
    return []


def describe_schema() -> list[tuple[str, str, str, str]]:
    """Every key a campaign file may have, as ``(key_path, unit_or_type, default, description)``.

    Key paths use ``.`` for nesting, ``[]`` for the items of a list and
    ``[kind=noise]`` for the variants of a disturbance; ``trajectories.x``
    and ``trajectories.p`` list the keys of both of their forms.  Defaults
    are written as a campaign file would write them ("required" if none).
    """
    rows: list[tuple[str, str, str, str]] = []

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, field in model.model_fields.items():
            tp = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
            path = prefix + name
            rows.append((path, _type_label(tp), _default_text(field), " ".join((field.description or "").split())))
            for sub, suffix in _nested(field.annotation):
                walk(sub, path + suffix)

    walk(RawCampaign, "")
    return rows
