"""Validating a pydantic model from a user's data: one ``UserError`` line per problem.

The pipeline config (:mod:`novelmap.config`), every plugin's parameters (the
config's ``<section>.params`` and ``Configurable`` constructors,
:mod:`novelmap.params`) and the matrix file are all checked by
:func:`validate_model`, so a mistake reads the same wherever it is made:
``path.to.key: what is wrong``. Booleans are refused where a number is
expected (pydantic would read ``true`` as 1) and NaN where a float is; every
value shown is cut to a few dozen characters (:func:`novelmap.yaml_loading.show`)
and no message runs past :data:`MAX_MESSAGE` characters.

It sits below the config and the registry and imports neither: ``Configurable``
(which the registry imports) validates its keyword arguments here, so it does
not depend on the config, which depends on the registry.
"""

from __future__ import annotations

import collections.abc
import difflib
import math
import types
import typing
from typing import Annotated, Any, Literal

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from novelmap.errors import UserError
from novelmap.yaml_loading import cut, show

#: Longest message (after the ``path:``) of one error line.
MAX_MESSAGE = 240


def validate_model(
    model: type[BaseModel],
    data: Any,
    prefix: tuple[str, ...] = (),
    *,
    unknown: str | None = None,
) -> Any:
    """``model`` validated from ``data`` exactly as the config validates plugin params
    (booleans and NaN refused where numbers go); a ``UserError`` with one
    ``prefix.key: what is wrong`` line per problem: pydantic's errors and the
    refused booleans. ``unknown`` names an unknown key in the message (default:
    "parameter" under a ``params`` prefix, else "key")."""
    lines = [f"{_path(prefix + loc)}: {msg}" for loc, msg in _boolean_problems(model, data)]
    try:
        instance = model.model_validate(data)
    except ValidationError as exc:
        taken = [line.split(": ", 1)[0] for line in lines]
        for line in format_errors(exc, model, prefix=prefix, unknown=unknown):
            head = line.split(": ", 1)[0]
            # A refused boolean was coerced by pydantic, and whatever it then found
            # wrong at that place (or in the field around it) is the same problem.
            if not any(h == head or h.startswith(head + ".") for h in taken):
                lines.append(line)
    if lines:
        raise UserError(*lines)
    return instance


# -- booleans are not numbers --------------------------------------------------------
#
# pydantic's lax mode reads true as 1 and false as 0 into int and float fields,
# so `count: true` would be one mission. Strict mode would refuse booleans but
# also the list YAML gives for a tuple field, so instead the data is walked
# along the model's annotations first, and a bool is refused wherever the
# annotation takes numbers but not bool: int, float, their Annotated and
# constrained forms, Optional[int], unions without bool, and the items of
# list[int], tuple[int, int], dict[str, float] and nested models. The same walk
# refuses NaN in float fields (it passes any unbounded float field).


def _path(loc: tuple) -> str:
    return ".".join(cut(str(p)) for p in loc) or "config"


def _unwrap(annotation: Any) -> tuple[Any, list]:
    """``annotation`` without ``Annotated[...]``, and the metadata it carried."""
    metadata: list = []
    while typing.get_origin(annotation) is Annotated:
        annotation, *extra = typing.get_args(annotation)
        for m in extra:
            metadata.extend(m.metadata if isinstance(m, FieldInfo) else [m])
    return annotation, metadata


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


def _number_noun(annotation: Any) -> str | None:
    """ "an integer" or "a number" if ``annotation`` takes numbers but not booleans."""
    annotation, _ = _unwrap(annotation)
    if _is_union(annotation):
        members = [_unwrap(a)[0] for a in typing.get_args(annotation)]
        if any(m is bool or m is Any for m in members):
            return None
        nouns = {_number_noun(m) for m in members} - {None}
        return "a number" if "a number" in nouns else nouns.pop() if nouns else None
    if typing.get_origin(annotation) is Literal:
        values = typing.get_args(annotation)
        if any(type(v) is bool for v in values) or not any(type(v) in (int, float) for v in values):
            return None
        shown = [repr(v) for v in values]
        return shown[0] if len(shown) == 1 else ", ".join(shown[:-1]) + " or " + shown[-1]
    if not isinstance(annotation, type) or annotation is bool:
        return None
    if issubclass(annotation, float):
        return "a number"
    if issubclass(annotation, int):
        return "an integer"
    return None


def _shaped_like(annotation: Any, value: Any) -> bool:
    """Whether ``value`` has the shape (list or mapping) this annotation walks into."""
    annotation, _ = _unwrap(annotation)
    origin = typing.get_origin(annotation) or annotation
    if isinstance(value, list | tuple):
        return (
            isinstance(origin, type)
            and issubclass(origin, collections.abc.Iterable)
            and (not issubclass(origin, str | bytes | collections.abc.Mapping))
        )
    if isinstance(value, dict):
        return isinstance(origin, type) and (
            issubclass(origin, collections.abc.Mapping) or issubclass(origin, BaseModel)
        )
    return False


def _boolean_problems(model: type[BaseModel], data: Any) -> list[tuple[tuple, str]]:
    problems: list[tuple[tuple, str]] = []
    if isinstance(data, dict):
        _walk_model(model, data, (), problems)
    return problems


def _walk_model(model: type[BaseModel], data: dict, loc: tuple, out: list) -> None:
    fields: dict[Any, FieldInfo] = {}
    for name, info in model.model_fields.items():
        fields[name] = info
        if isinstance(info.alias, str):
            fields[info.alias] = info
        if isinstance(info.validation_alias, str):
            fields[info.validation_alias] = info
    for key, value in data.items():
        info = fields.get(key)
        if info is not None:  # an unknown key is pydantic's to report
            _walk(info.annotation, value, loc + (key,), out, list(info.metadata))


def _walk(annotation: Any, value: Any, loc: tuple, out: list, metadata: list) -> None:
    annotation, more = _unwrap(annotation)
    metadata = metadata + more
    noun = _number_noun(annotation)
    if noun is not None and (
        type(value) is bool
        or (noun == "a number" and isinstance(value, float) and math.isnan(value))
    ):
        out.append((loc, f"expected {noun}{_bounds_of(metadata)}, got {show(value)}"))
        return
    if annotation is Any or not isinstance(value, list | tuple | dict):
        return
    if _is_union(annotation):
        for member in typing.get_args(annotation):
            if _shaped_like(member, value):
                _walk(member, value, loc, out, [])
                return
        return
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        if isinstance(value, dict):
            _walk_model(annotation, value, loc, out)
        return
    if not _shaped_like(annotation, value):
        return
    args = typing.get_args(annotation)
    if isinstance(value, dict):
        item = args[1] if len(args) == 2 else Any
        for key, v in value.items():
            _walk(item, v, loc + (key,), out, [])
    elif typing.get_origin(annotation) is tuple and args and args[-1] is not Ellipsis:
        for i, (item, v) in enumerate(zip(args, value, strict=False)):
            _walk(item, v, loc + (i,), out, [])
    else:
        item = args[0] if args else Any
        for i, v in enumerate(value):
            _walk(item, v, loc + (i,), out, [])


# -- one line per validation error -------------------------------------------------


def _field_at(model: type[BaseModel], loc: tuple) -> tuple[type[BaseModel] | None, Any]:
    """The model holding the last element of ``loc`` and that element's FieldInfo."""
    current: Any = model
    info = None
    for i, part in enumerate(loc):
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None, None
        info = current.model_fields.get(part) if isinstance(part, str) else None
        if info is None:
            return (current if i == len(loc) - 1 else None), None
        if i < len(loc) - 1:
            current = _optional_model(info.annotation)
    return current, info


def _optional_model(annotation: Any) -> Any:
    """``M`` for an ``M | None`` section (``missions.overview``), else ``annotation``."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        models = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(models) == 1:
            return models[0]
    return annotation


def _bounds(info) -> str:
    return "" if info is None else _bounds_of(info.metadata)


def _bounds_of(metadata: list) -> str:
    """`` >= 1``, `` >= 1 and <= 1000``, `` >= 0 and < 1``: the field's bounds."""
    found: dict[str, Any] = {}
    flat = []
    for m in metadata:  # conint() and Interval group several bounds
        flat.extend(m if isinstance(m, annotated_types.GroupedMetadata) else [m])
    for m in flat:
        for attr in ("ge", "gt", "le", "lt"):
            if isinstance(m, getattr(annotated_types, attr.capitalize())):
                found[attr] = getattr(m, attr)
    symbols = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<"}
    parts = [f"{symbols[attr]} {found[attr]}" for attr in symbols if attr in found]
    return (" " + " and ".join(parts)) if parts else ""


_EXPECTED = {
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "string": "a string",
    "list": "a list",
    "tuple": "a list",
    "dict": "a mapping",
    "model": "a mapping",
}


def _expected(err_type: str) -> str | None:
    for key, text in _EXPECTED.items():
        if err_type.startswith(key + "_") or err_type == f"{key}_type":
            return text
    return None


def format_errors(
    exc: ValidationError,
    model: type[BaseModel],
    prefix: tuple[str, ...] = (),
    *,
    unknown: str | None = None,
) -> list[str]:
    """Turn pydantic's errors into ``path.to.key: what is wrong`` lines.

    A user's value is shown cut to a few dozen characters (:func:`show`), keys in
    the path too, and no message runs past ``MAX_MESSAGE`` characters, whatever
    a validator wrote.
    """
    lines: list[str] = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path = _path(prefix + loc)
        kind = err["type"]
        given = show(err.get("input"))
        owner, info = _field_at(model, loc)
        if kind == "extra_forbidden":
            what = unknown or ("parameter" if "params" in prefix else "key")
            known = list(owner.model_fields) if owner else []
            hint = difflib.get_close_matches(cut(str(loc[-1])), known, n=1)
            msg = f"unknown {what}"
            msg += f"; did you mean {hint[0]!r}?" if hint else f" (known: {', '.join(known)})"
        elif kind == "value_error":
            msg = str(err["ctx"]["error"])
        elif kind == "missing":
            msg = "required key is missing"
        elif kind == "literal_error":
            msg = f"expected {err['ctx']['expected']}, got {given}"
        elif kind in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
            # The field's type names it (a whole number given to a float field is still
            # outside "a number"'s bounds); the input's type only when the field is unknown.
            noun = (_number_noun(info.annotation) if info else None) or (
                "an integer" if isinstance(err.get("input"), int) else "a number"
            )
            msg = f"expected {noun}{_bounds(info)}, got {given}"
        elif kind == "finite_number":  # .inf or .nan
            noun = (_number_noun(info.annotation) if info else None) or "a number"
            msg = f"expected {noun}{_bounds(info)}, got {given}"
        elif (noun := _expected(kind)) is not None:
            msg = f"expected {noun}{_bounds(info)}, got {given}"
        else:
            msg = f"{err['msg'][0].lower()}{err['msg'][1:]}, got {given}"
        lines.append(f"{path}: {cut(msg, MAX_MESSAGE)}")
    return _dedupe_union_paths(lines)


def _dedupe_union_paths(lines: list[str]) -> list[str]:
    """A union field (e.g. ``missions.start``) fails once per alternative: keep the first."""
    out, heads = [], set()
    for line in lines:
        head = line.split(": ", 1)[0]
        # pydantic locates union members as path.<member> (e.g. missions.start.literal[...]).
        base = head.split(".literal[")[0].split(".list[")[0]
        if base in heads:
            continue
        heads.add(base)
        out.append(line.replace(head, base, 1))
    return out
