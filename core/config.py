"""Pipeline configuration: YAML loading, ``--set`` overrides, validation, one line per error.

A pipeline YAML has the sections ``world``, ``segmenter``, ``novelty`` and
``planner`` (each ``{name: ..., params: {...}}``), ``missions``,
``evaluation``, ``output``, ``seed`` and ``threads``. Every section has
defaults. Plugin names are looked up in the registry only (no import strings),
and ``<section>.params`` is validated against the plugin's own pydantic model,
so a third-party plugin's parameters are checked exactly like a built-in's.

Whatever the input, a mistake ends as a ``UserError`` with one line per
problem and never takes long: YAML is read by :mod:`novelmap.yaml_loading`
(duplicate keys, alias bombs, over-deep nesting refused; files over
:data:`MAX_FILE_BYTES` are not read), every value shown in a message is cut
to a few dozen characters, booleans are refused where a number is expected
(pydantic would read ``true`` as 1), and every count has an upper bound.
"""

from __future__ import annotations

import collections.abc
import copy
import difflib
import hashlib
import json
import math
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import annotated_types
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
)
from pydantic.fields import FieldInfo

from novelmap.errors import UserError
from novelmap.grid import Grid
from novelmap.interfaces import KINDS
from novelmap.registry import Registry, get_registry
from novelmap.yaml_loading import YamlProblem, cut, load_yaml, show

#: Bumped whenever a default changes what a run computes (2: mission memory on
#: by default, spread starts that do not cycle; 3: the fcn warm-starts after
#: mission 1 with 8 epochs, channels-last kernels, knn search approximate from
#: 100k pool vectors; 4: the fcn weighs classes by the square root of their
#: inverse frequency and keeps rare classes out of its validation split);
#: part of every config hash.
RESULTS_VERSION = 4

#: The plugin of each section when the config names none.
DEFAULT_PLUGINS = {
    "world": "synthetic",
    "segmenter": "fcn",
    "novelty": "knn",
    "planner": "ipp",
    "acquisition": "novelty_diversity",
}
#: Sections added after RESULTS_VERSION 4 that the config hash leaves out while
#: they name their default plugin with default params, so that every run
#: directory written before the section existed keeps its hash.
HASH_OMITS_DEFAULT = ("acquisition",)
#: Each plugin section of a pipeline config and the kind of plugin it names.
SECTION_KINDS = {kind: kind for kind in KINDS}
#: A config file is a few kB; a larger file is refused before it is parsed.
MAX_FILE_BYTES = 2**20
#: Seeds feed numpy and torch, whose seeds are 32-bit.
MAX_SEED = 2**32 - 1
#: torch threads; a fixed bound, so that a config valid on one machine is valid on all.
MAX_THREADS = 256
#: Longest message (after the ``path:``) of one error line.
MAX_MESSAGE = 240


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(_Strict):
    name: str = Field(description="registered plugin name (see `novelmap plugins`)")
    params: dict[str, Any] = Field(default_factory=dict, description="the plugin's parameters")
    #: The params that differ from the plugin's defaults, set by validation: the
    #: config hash covers only these, so a new parameter whose default keeps the
    #: old behaviour leaves existing run directories valid.
    _set_params: dict[str, Any] | None = PrivateAttr(default=None)


class MissionsConfig(_Strict):
    count: int = Field(
        5, ge=1, le=1000, description="number of missions (fly, annotate, retrain), 1 to 1000"
    )
    energy: int = Field(
        60,
        ge=1,
        le=100_000,
        description="cell moves per mission, 1 to 100000; the start cell is home",
    )
    start: str | list[tuple[int, int]] = Field(
        "spread",
        description="start cells: 'spread' (the quadrant centres, then each the cell farthest from earlier starts), 'fixed', or a list of [row, col]",
    )
    fixed_start: tuple[int, int] | None = Field(
        None,
        description="the start cell with start='fixed', two integers >= 0 "
        "(default: the first spread start)",
    )
    cell_size: int = Field(128, ge=8, le=8192, description="cell side in pixels, 8 to 8192")
    border: Literal["drop", "pad"] = Field(
        "drop", description="partial strip at the map's edge: dropped or padded into cells"
    )
    margin: int = Field(
        0,
        ge=0,
        le=4096,
        description="camera footprint beyond the cell, 0 to 4096 px (context only)",
    )
    bootstrap_planner: str = Field(
        "small_lawnmower", description="planner of mission 1 for planners that need a novelty model"
    )
    collect_return_path: bool = Field(
        True, description="annotate the images taken on the final shortest way home"
    )
    annotation_budget: int | None = Field(
        None,
        ge=1,
        le=100_000,
        description="annotate at most this many of a mission's candidate cells, 1 to 100000, "
        "chosen by the acquisition rule (the `acquisition` section); default: all",
    )
    candidates: Literal["flown", "survey"] = Field(
        "flown",
        description="cells annotation chooses from: 'flown' (the mission's new cells) or "
        "'survey' (every unlabelled survey cell, flown or not: pool-based references "
        "such as random_pool and, without a budget, the ceiling)",
    )

    @field_validator("start", mode="before")
    @classmethod
    def _check_start(cls, value: Any) -> Any:
        if value in ("spread", "fixed"):
            return value
        ok = (
            isinstance(value, list)
            and value
            and all(
                isinstance(c, list | tuple) and len(c) == 2 and all(type(v) is int for v in c)
                for c in value
            )
        )
        if not ok:
            raise ValueError(
                f"expected 'spread', 'fixed' or a list of [row, col] cells, got {show(value)}"
            )
        return value

    @field_validator("fixed_start", mode="before")
    @classmethod
    def _check_fixed_start_cell(cls, value: Any) -> Any:
        ok = value is None or (
            isinstance(value, list | tuple)
            and len(value) == 2
            and all(type(v) is int and v >= 0 for v in value)
        )
        if not ok:
            raise ValueError(f"expected [row, col], two integers >= 0, got {show(value)}")
        return value

    @field_validator("fixed_start")
    @classmethod
    def _fixed_start_needs_fixed(cls, value: Any, info: ValidationInfo) -> Any:
        # Any other start would silently ignore it. (Whether the cell lies on the
        # grid is known only once the world is: the run's pre-flight check.)
        start = info.data.get("start")
        if value is not None and "start" in info.data and start != "fixed":
            given = show(start) if isinstance(start, str) else "a list of cells"
            raise ValueError(f"given, but missions.start is {given}; it is used with start: fixed")
        return value

    def grid_for(self, height: int, width: int) -> Grid:
        """The grid these missions cut a ``height x width`` px map into."""
        return Grid.for_map(
            height, width, cell_size=self.cell_size, border=self.border, margin=self.margin
        )


class EvaluationConfig(_Strict):
    map: Literal["survey", "test"] = Field("survey", description="map mIoU is measured on")
    overlap: int = Field(
        0, ge=0, le=4096, description="tile overlap in px for whole-map prediction, 0 to 4096"
    )
    batch_size: int = Field(32, ge=1, le=4096, description="cells per forward pass, 1 to 4096")
    quantiles: tuple[float, float] = Field(
        (0.25, 0.75),
        description="quantiles [low, high] of calibration-map cell novelty giving alpha and "
        "beta, 0 <= low <= high <= 1",
    )
    thresholds_from: Literal["calibration", "held_out"] = Field(
        "calibration",
        description="cells whose novelty quantiles give alpha and beta: the world's "
        "calibration map where it has one (else held_out), or held_out: pool cells the "
        "segmenter did not train on, which come from the survey itself",
    )

    @field_validator("quantiles")
    @classmethod
    def _check_quantiles(cls, value: tuple[float, float]) -> tuple[float, float]:
        low, high = value
        if not 0 <= low <= high <= 1:  # NaN fails too
            raise ValueError(
                f"expected [low, high] with 0 <= low <= high <= 1, got {show(list(value))}"
            )
        return value


class OutputConfig(_Strict):
    dir: str = Field("runs/default", description="run directory (overridden by --out)")
    save_maps: bool = Field(True, description="store prediction and novelty maps per mission")
    checkpoints: bool = Field(False, description="keep a segmenter checkpoint for every mission")

    @field_validator("dir")
    @classmethod
    def _check_dir(cls, value: str) -> str:
        if not value.strip():  # "" would be the current directory
            raise ValueError(f"expected a directory path, got {show(value)}")
        return value


class PipelineConfig(_Strict):
    world: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["world"]))
    segmenter: PluginRef = Field(
        default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["segmenter"])
    )
    novelty: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["novelty"]))
    planner: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["planner"]))
    acquisition: PluginRef = Field(
        default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["acquisition"])
    )
    missions: MissionsConfig = Field(default_factory=MissionsConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    seed: int = Field(
        0, ge=0, le=MAX_SEED, description="seed of every random choice in the run, 0 to 2**32 - 1"
    )
    threads: int | None = Field(
        None,
        ge=1,
        le=MAX_THREADS,
        description=f"torch threads, 1 to {MAX_THREADS} (default: all cores)",
    )

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def config_hash(self) -> str:
        """Short hash of everything that changes results (not the output section).

        Values equal to their defaults are left out, so adding a parameter (or a
        key) whose default keeps the old behaviour does not change the hash. A
        change of a default that changes results bumps ``RESULTS_VERSION``,
        which is part of the hash, so old run directories are not taken for
        runs of the new behaviour.
        """
        data = self.model_dump(mode="json", exclude_defaults=True)
        data.pop("output", None)
        data["results_version"] = RESULTS_VERSION
        for section in SECTION_KINDS:
            ref: PluginRef = getattr(self, section)
            params = ref.params if ref._set_params is None else ref._set_params
            default = ref.name == DEFAULT_PLUGINS[section] and not params
            if section in HASH_OMITS_DEFAULT and default:
                data.pop(section, None)
                continue
            data[section] = {"name": ref.name, "params": params}
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:10]


# -- loading --------------------------------------------------------------------


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from ``path``; every problem (see :mod:`novelmap.yaml_loading`) is one line."""
    path = Path(path)
    try:
        if not path.is_file():
            raise UserError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise UserError(f"{cut(str(path), 200)}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise UserError(
            f"{path}: larger than {MAX_FILE_BYTES // 2**20} MiB; not read (a config is a few kB)"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file (not UTF-8)") from None
    try:
        data = load_yaml(text)
    except YamlProblem as exc:
        where = f"{path}:{exc.line}" if exc.line is not None else str(path)
        raise UserError(f"{where}: {exc.message}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a mapping of sections, got a {type(data).__name__}")
    return data


def apply_overrides(
    data: dict[str, Any], overrides: list[str] | tuple[str, ...] | collections.abc.Mapping
) -> dict[str, Any]:
    """A copy of ``data`` with dotted-path overrides applied, in order.

    ``overrides`` is either ``--set`` items, ``path.to.key=value``, whose values are
    parsed as YAML (``3``, ``true``, ``[1, 2]``), or a mapping of dotted paths to
    values that are used as they are (a matrix's ``set`` and run assignments).
    A ``--set`` value that is not valid YAML stays the plain string; duplicate
    keys, alias bombs and the like in a value are refused exactly as in a file.
    Sections missing on the way are created; a path through a value that is not
    a section is an error naming the override and the value in the way.
    """
    data = copy.deepcopy(data)
    if isinstance(overrides, collections.abc.Mapping):
        items = [(str(k), copy.deepcopy(v), cut(str(k))) for k, v in overrides.items()]
    else:
        items = [_parse_override(item) for item in overrides]
    for key, value, where in items:
        parts = key.split(".")
        if any(not p for p in parts):
            raise UserError(f"{where}: expected a dotted path such as planner.name")
        node = data
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise UserError(f"{where}: {show('.'.join(parts[: i + 1]))} is not a section")
            node = child
        node[parts[-1]] = value
    return data


def _parse_override(item: str) -> tuple[str, Any, str]:
    """``(path, value, where)`` of one ``--set path.to.key=value`` item."""
    where = f"--set {show(item)}"
    key, sep, raw = item.partition("=")
    if not sep or not key.strip() or any(not p for p in key.split(".")):
        raise UserError(f"{where}: expected path.to.key=value")
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except YamlProblem as exc:
        if not exc.message.startswith("YAML syntax error"):
            raise UserError(f"{where}: {exc.message}") from None
        value = raw
    return key.strip(), value, where


def load_config(
    source: str | Path | dict | PipelineConfig,
    overrides: list[str] | tuple[str, ...] = (),
    registry: Registry | None = None,
) -> PipelineConfig:
    """Read, override and validate a pipeline config; plugin params come back with defaults filled in."""
    if isinstance(source, PipelineConfig):
        data = source.to_dict()
    elif isinstance(source, dict):
        data = source
    else:
        data = read_yaml(source)
    data = apply_overrides(data, overrides)
    return validate_config(data, registry or get_registry())


def validate_config(data: dict[str, Any], registry: Registry) -> PipelineConfig:
    data = dict(data)
    for section, name in DEFAULT_PLUGINS.items():
        # A section that sets only params (say, from --set) keeps the default plugin.
        if isinstance(data.get(section), dict) and "name" not in data[section]:
            data[section] = {"name": name, **data[section]}
    config: PipelineConfig = validate_model(PipelineConfig, data)
    errors: list[str] = []
    for section, kind in SECTION_KINDS.items():
        ref: PluginRef = getattr(config, section)
        try:
            # A name longer than any plugin's is cut before the registry quotes it.
            spec = registry.get(kind, cut(ref.name), where=f"{section}.name")
        except UserError as exc:
            errors.extend(exc.lines)
            continue
        try:
            params = validate_model(spec.params, ref.params, prefix=(section, "params"))
        except UserError as exc:
            errors.extend(exc.lines)
            continue
        ref.params = params.model_dump(mode="json")
        ref._set_params = params.model_dump(mode="json", exclude_defaults=True)
    try:
        registry.get(
            "planner", cut(config.missions.bootstrap_planner), where="missions.bootstrap_planner"
        )
    except UserError as exc:
        errors.extend(exc.lines)
    if errors:
        raise UserError(*errors)
    return config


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
            current = info.annotation
    return current, info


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
            noun = "an integer" if isinstance(err.get("input"), int) else "a number"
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
