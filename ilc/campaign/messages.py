"""pydantic's validation errors as the workbench's problems: ``expected ..., found ...``."""

from __future__ import annotations

import difflib
import re
import types
from typing import Annotated, Any, Union, get_args, get_origin

from pydantic import BaseModel, Tag, TypeAdapter, ValidationError

from .quantities import show_quantity
from .schema import RawCampaign
from .sources import KeyPath, ProblemList


def _strip_tags(loc: tuple) -> KeyPath:
    """Drop the union tags ('<csv>') and dict-key markers pydantic puts in a loc."""
    return tuple(p for p in loc if not (isinstance(p, str) and (p.startswith("<") or p == "[key]")))


def _is_union(tp: Any) -> bool:
    return get_origin(tp) in (Union, types.UnionType)


def _unwrap(tp: Any) -> Any:
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    return tp


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _descend(tp: Any, key: Any) -> Any:
    """The type found at ``key`` inside type ``tp`` (a tag picks a union member)."""
    tp = _unwrap(tp)
    if _is_model(tp):
        f = tp.model_fields.get(key)
        return f.annotation if f else None
    origin = get_origin(tp)
    if origin in (list, tuple):
        return get_args(tp)[0]
    if origin is dict:
        return get_args(tp)[1]
    if _is_union(tp):
        members = [m for m in get_args(tp) if m is not type(None)]
        if isinstance(key, str) and key.startswith("<"):
            for m in members:
                if get_origin(m) is Annotated and any(isinstance(a, Tag) and a.tag == key
                                                      for a in get_args(m)[1:]):
                    return m
        for m in members:
            found = _descend(m, key)
            if found is not None:
                return found
    return None


def _allowed_keys(loc: tuple) -> list[str]:
    """The keys the mapping at ``loc`` (with tags) may have."""
    tp: Any = RawCampaign
    for part in loc:
        if part == "[key]":
            continue
        tp = _descend(tp, part)
        if tp is None:
            return []
    tp = _unwrap(tp)
    if _is_union(tp):
        tp = next((_unwrap(m) for m in get_args(tp) if _is_model(_unwrap(m))), tp)
    return list(tp.model_fields) if _is_model(tp) else []


def _error_message(err: dict, schema_loc: tuple) -> str:
    """One pydantic error as 'expected ..., found ...'."""
    kind, msg, value = err["type"], err["msg"], err.get("input")
    if kind == "campaign":
        return msg if "found" in msg else f"{msg}, found {show_quantity(value)}"
    if kind == "extra_forbidden":
        key = str(schema_loc[-1])
        allowed = _allowed_keys(schema_loc[:-1])
        close = difflib.get_close_matches(key, allowed, n=3)
        hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
        return f"expected one of the keys {', '.join(allowed)}, found unknown key {key!r}{hint}"
    if kind == "missing":
        return "expected a value (this key is required), found nothing"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a mapping, found {show_quantity(value)}"
    if kind in ("list_type", "tuple_type"):
        return f"expected a list, found {show_quantity(value)}"
    if msg.startswith("Input should be "):
        msg = "expected " + msg[len("Input should be "):].split(", ")[0]
        msg = re.sub(r"^expected (greater|less)", r"expected a value \1", msg)
    return f"{msg}, found {show_quantity(value)}"


def _report(exc: ValidationError, problems: ProblemList, prefix: KeyPath = (), schema_prefix: tuple = ()) -> None:
    for err in exc.errors():
        problems.add(prefix + _strip_tags(err["loc"]), _error_message(err, schema_prefix + tuple(err["loc"])))


_FIELD_ADAPTERS: dict[tuple[type, str], TypeAdapter] = {}


def _valid_fields(model: type[BaseModel], data: Any) -> dict[str, Any]:
    """The fields of ``model`` that validate on their own (defaults for absent ones).

    Used when a section as a whole is invalid, so that the checks that need
    only some of its keys still run and report their problems too.
    """
    if not isinstance(data, dict):
        return {}
    out = {}
    for name, field in model.model_fields.items():
        if name not in data:
            if not field.is_required():
                out[name] = field.get_default(call_default_factory=True)
            continue
        key = (model, name)
        if key not in _FIELD_ADAPTERS:
            tp = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
            _FIELD_ADAPTERS[key] = TypeAdapter(tp)
        try:
            out[name] = _FIELD_ADAPTERS[key].validate_python(data[name])
        except ValidationError:
            pass
    return out
