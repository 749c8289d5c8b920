"""Pipeline configuration: YAML loading, ``--set`` overrides, validation, one line per error.

A pipeline YAML has the sections ``world``, ``segmenter``, ``novelty`` and
``planner`` (each ``{name: ..., params: {...}}``), ``missions``,
``evaluation``, ``output``, ``seed`` and ``threads``. Every section has
defaults. Plugin names are looked up in the registry only (no import strings),
and ``<section>.params`` is validated against the plugin's own pydantic model,
so a third-party plugin's parameters are checked exactly like a built-in's.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import annotated_types
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from novelmap.errors import UserError
from novelmap.registry import Registry, get_registry

#: The plugin of each section when the config names none.
DEFAULT_PLUGINS = {"world": "synthetic", "segmenter": "fcn", "novelty": "knn", "planner": "ipp"}
SECTION_KINDS = {
    "world": "world",
    "segmenter": "segmenter",
    "novelty": "novelty",
    "planner": "planner",
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(_Strict):
    name: str = Field(description="registered plugin name (see `novelmap plugins`)")
    params: dict[str, Any] = Field(default_factory=dict, description="the plugin's parameters")


class MissionsConfig(_Strict):
    count: int = Field(5, ge=1, description="number of missions (fly, annotate, retrain)")
    energy: int = Field(60, ge=1, description="cell moves per mission; the start cell is home")
    start: str | list[tuple[int, int]] = Field(
        "spread",
        description="start cells: 'spread' (quadrant centres, cycling), 'fixed', or a list of [row, col]",
    )
    fixed_start: tuple[int, int] | None = Field(
        None, description="the start cell with start='fixed' (default: the first spread start)"
    )
    cell_size: int = Field(128, ge=8, description="cell side in pixels")
    border: Literal["drop", "pad"] = Field(
        "drop", description="partial strip at the map's edge: dropped or padded into cells"
    )
    margin: int = Field(0, ge=0, description="camera footprint beyond the cell, px (context only)")
    bootstrap_planner: str = Field(
        "small_lawnmower", description="planner of mission 1 for planners that need a novelty model"
    )
    collect_return_path: bool = Field(
        True, description="annotate the images taken on the final shortest way home"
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
                f"expected 'spread', 'fixed' or a list of [row, col] cells, got {value!r}"
            )
        return value


class EvaluationConfig(_Strict):
    map: Literal["survey", "test"] = Field("survey", description="map mIoU is measured on")
    overlap: int = Field(0, ge=0, description="tile overlap in px for whole-map prediction")
    batch_size: int = Field(32, ge=1, description="cells per forward pass")
    quantiles: tuple[float, float] = Field(
        (0.25, 0.75), description="quantiles of calibration-map cell novelty giving alpha and beta"
    )


class OutputConfig(_Strict):
    dir: str = Field("runs/default", description="run directory (overridden by --out)")
    save_maps: bool = Field(True, description="store prediction and novelty maps per mission")
    checkpoints: bool = Field(False, description="keep a segmenter checkpoint for every mission")


class PipelineConfig(_Strict):
    world: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["world"]))
    segmenter: PluginRef = Field(
        default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["segmenter"])
    )
    novelty: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["novelty"]))
    planner: PluginRef = Field(default_factory=lambda: PluginRef(name=DEFAULT_PLUGINS["planner"]))
    missions: MissionsConfig = Field(default_factory=MissionsConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    seed: int = Field(0, ge=0, description="seed of every random choice in the run")
    threads: int | None = Field(None, ge=1, description="torch threads (default: all cores)")

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    def config_hash(self) -> str:
        """Short hash of everything that changes results (not the output section)."""
        data = self.to_dict()
        data.pop("output")
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:10]


# -- loading --------------------------------------------------------------------


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from ``path``; missing files and syntax errors are one line each."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UserError(f"{where}: YAML syntax error: {problem}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a mapping of sections, got a {type(data).__name__}")
    return data


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Apply ``path.to.key=value`` overrides; values are parsed as YAML (``3``, ``true``, ``[1, 2]``)."""
    data = copy.deepcopy(data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip() or any(not p for p in key.split(".")):
            raise UserError(f"--set {item!r}: expected path.to.key=value")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise UserError(f"--set {item!r}: {part!r} is not a section")
            node = child
        node[parts[-1]] = value
    return data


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
    try:
        config = PipelineConfig.model_validate(data)
    except ValidationError as exc:
        raise UserError(*format_errors(exc, PipelineConfig)) from None
    errors: list[str] = []
    for section, kind in SECTION_KINDS.items():
        ref: PluginRef = getattr(config, section)
        try:
            spec = registry.get(kind, ref.name, where=f"{section}.name")
        except UserError as exc:
            errors.extend(exc.lines)
            continue
        try:
            ref.params = spec.params.model_validate(ref.params).model_dump(mode="json")
        except ValidationError as exc:
            errors.extend(format_errors(exc, spec.params, prefix=(section, "params")))
    try:
        registry.get(
            "planner", config.missions.bootstrap_planner, where="missions.bootstrap_planner"
        )
    except UserError as exc:
        errors.extend(exc.lines)
    if errors:
        raise UserError(*errors)
    return config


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
    if info is None:
        return ""
    parts = []
    for m in info.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            if isinstance(m, getattr(annotated_types, attr.capitalize())):
                parts.append(f"{sym} {getattr(m, attr)}")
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
    exc: ValidationError, model: type[BaseModel], prefix: tuple[str, ...] = ()
) -> list[str]:
    """Turn pydantic's errors into ``path.to.key: what is wrong`` lines."""
    lines: list[str] = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path = ".".join(str(p) for p in prefix + loc) or "config"
        kind = err["type"]
        given = err.get("input")
        owner, info = _field_at(model, loc)
        if kind == "extra_forbidden":
            what = "parameter" if "params" in prefix else "key"
            known = list(owner.model_fields) if owner else []
            hint = difflib.get_close_matches(str(loc[-1]), known, n=1)
            msg = f"unknown {what}"
            msg += f"; did you mean {hint[0]!r}?" if hint else f" (known: {', '.join(known)})"
        elif kind == "value_error":
            msg = str(err["ctx"]["error"])
        elif kind == "missing":
            msg = "required key is missing"
        elif kind == "literal_error":
            msg = f"expected {err['ctx']['expected']}, got {given!r}"
        elif kind in ("greater_than_equal", "greater_than", "less_than_equal", "less_than"):
            noun = "an integer" if isinstance(given, int) else "a number"
            msg = f"expected {noun}{_bounds(info)}, got {given!r}"
        elif (noun := _expected(kind)) is not None:
            msg = f"expected {noun}{_bounds(info)}, got {given!r}"
        else:
            msg = f"{err['msg'][0].lower()}{err['msg'][1:]}, got {given!r}"
        lines.append(f"{path}: {msg}")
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
