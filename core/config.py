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
:data:`MAX_FILE_BYTES` are not read), every model is validated by
:func:`novelmap.validation.validate_model` (every value shown in a message is
cut to a few dozen characters, booleans are refused where a number is expected:
pydantic would read ``true`` as 1), and every count has an upper bound.
``validate_model``, ``format_errors`` and ``MAX_MESSAGE`` can still be imported
from here.
"""

from __future__ import annotations

import collections.abc
import copy
import hashlib
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationInfo,
    field_validator,
    model_validator,
)

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import KINDS
from novelmap.registry import Registry, get_registry
from novelmap.validation import MAX_MESSAGE as MAX_MESSAGE
from novelmap.validation import format_errors as format_errors
from novelmap.validation import validate_model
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


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(_Strict):
    name: str = Field(description="registered plugin name (see `novelmap plugins`)")
    params: dict[str, Any] = Field(default_factory=dict, description="the plugin's parameters")
    #: The params that differ from the plugin's defaults, set by validation: the
    #: config hash covers only these, so a new parameter whose default keeps the
    #: old behaviour leaves existing run directories valid.
    _set_params: dict[str, Any] | None = PrivateAttr(default=None)


_BOUNDARY_COST = (
    "cost of each pixel edge between two classes in a cell's labels, >= 0 (the boundary "
    "an annotator traces); known only once the cell is labelled"
)
_UNIT, _UNIT_TEXT = r"^[\w %./-]+$", "the unit the costs are in, for the summaries (e.g. minutes)"


class AnnotationCostConfig(_Strict):
    """What labelling a cell costs: ``per_cell`` for every cell, plus
    ``per_boundary_px`` for each pixel edge between two classes in its labels (an
    annotator traces class boundaries: polygon tools cost about their length)."""

    per_cell: float = Field(
        1.0, gt=0, le=1e6, description="cost of labelling any one cell, > 0 (in `unit`)"
    )
    per_boundary_px: float = Field(0.0, ge=0, le=1e6, description=_BOUNDARY_COST)
    unit: str = Field("cells", min_length=1, max_length=32, pattern=_UNIT, description=_UNIT_TEXT)

    @property
    def uniform(self) -> bool:
        """Every cell costs the same (the default: the cost is the count of labels)."""
        return self.per_boundary_px == 0


class OverviewConfig(_Strict):
    """A pass at altitude before the low flight, paid from the same battery
    (``novelmap.mission.overview``)."""

    altitude: int = Field(
        ...,
        ge=2,
        le=64,
        description="footprint side in cells, 2 to 64: each image covers altitude x altitude "
        "cells at 1/altitude of the resolution",
    )
    when: Literal["first", "every"] = Field(
        "first",
        description="'first': one pass in mission 1, its images rescored by every new model; "
        "'every': a pass at the start of every mission",
    )
    energy: int | None = Field(
        None,
        ge=1,
        le=100_000,
        description="most moves the pass may spend, climb and descent included, 1 to 100000 "
        "(default: half of missions.energy)",
    )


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
    annotation_cost: AnnotationCostConfig = Field(
        default_factory=AnnotationCostConfig,
        description="what labelling a cell costs (per_cell, per_boundary_px, unit); the "
        "acquisition rule sees what is known before labelling (Candidates.costs), the "
        "records and summaries what was spent; default: 1 per cell, so cost = labels",
    )
    plan_on: Literal["novelty", "acquisition"] = Field(
        "novelty",
        description="what a planner that sees the whole map (the oracle) plans on: "
        "'novelty' (every cell's novelty) or 'acquisition' (the acquisition rule's value of "
        "every survey cell not yet annotated, from mission 2 on; a rule with a value per cell: "
        "entropy, margin, bald, class_balance)",
    )
    candidates: Literal["flown", "survey"] = Field(
        "flown",
        description="cells annotation chooses from: 'flown' (the mission's new cells) or "
        "'survey' (every unlabelled survey cell, flown or not: pool-based references "
        "such as random_pool and, without a budget, the ceiling)",
    )

    overview: OverviewConfig | None = Field(
        None,
        description="a pass at altitude before the low flight, from the same battery: "
        "{altitude: k, when: first|every, energy: moves}; default: none",
    )

    @field_validator("overview")
    @classmethod
    def _check_overview(cls, value: OverviewConfig | None, info: ValidationInfo) -> Any:
        if value is None or "energy" not in info.data:
            return value
        energy = info.data["energy"]
        spend = overview_energy_cap(value, energy)
        if spend >= energy:
            raise ValueError(
                f"energy {spend} leaves nothing of missions.energy {energy} for the low flight"
            )
        climb = value.altitude - 1
        if spend < climb:
            raise ValueError(
                f"energy {spend} does not pay the climb and descent to altitude "
                f"{value.altitude} ({climb} moves)"
            )
        return value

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


def overview_energy_cap(overview: OverviewConfig, energy: int) -> int:
    """The most moves a pass at altitude may spend: its ``energy``, else half the mission's."""
    return overview.energy if overview.energy is not None else energy // 2


class EvaluationConfig(_Strict):
    map: Literal["survey", "test"] = Field("survey", description="map mIoU is measured on")
    overlap: int = Field(
        0, ge=0, le=4096, description="tile overlap in px for whole-map prediction, 0 to 4096"
    )
    batch_size: int = Field(32, ge=1, le=4096, description="cells per forward pass, 1 to 4096")
    sample: float = Field(
        1.0,
        gt=0,
        le=1,
        description="share of the evaluation map's cells mIoU is measured on (a fixed, seeded "
        "subsample; its error bound goes into the record); 1 = every cell, the full map",
    )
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

    @model_validator(mode="after")
    def _sample_needs_tiles(self) -> EvaluationConfig:
        if self.sample < 1 and self.overlap:
            raise ValueError(
                f"sample {self.sample} needs overlap 0 (overlapping tiles cover every cell); "
                f"got overlap {self.overlap}"
            )
        return self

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


class EmbeddingConfig(_Strict):
    """What novelty estimators and acquisition rules embed cells with (``embed``).

    ``segmenter``: the segmenter itself, retrained every mission, so its
    embeddings move with its training. ``frozen``: a second instance of the
    segmenter plugin, built with the segmenter's params overridden by
    ``params``, pretrained where those params ask, fitted once on the first
    labelled pool and never again (``novelmap.mission.embedder``); prediction,
    probabilities and Monte-Carlo passes still come from the segmenter.
    """

    source: Literal["segmenter", "frozen"] = Field(
        "segmenter",
        description="segmenter: embed with the segmenter being trained; frozen: with a copy "
        "fitted once on the first labelled pool, then kept",
    )
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="with source frozen: the segmenter plugin's params for the copy, over the "
        "segmenter's own (e.g. freeze: encoder keeps the fcn's encoder at its initial or "
        "pretrained weights)",
    )

    @model_validator(mode="after")
    def _params_need_frozen(self) -> EmbeddingConfig:
        if self.params and self.source != "frozen":
            raise ValueError("params given, but source is segmenter; they are used with frozen")
        return self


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
    embedding: EmbeddingConfig = Field(default_factory=EmbeddingConfig)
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
    if config.embedding.source == "frozen" and not errors:
        errors.extend(_embedding_param_errors(config, registry))
    try:
        registry.get(
            "planner", cut(config.missions.bootstrap_planner), where="missions.bootstrap_planner"
        )
    except UserError as exc:
        errors.extend(exc.lines)
    if errors:
        raise UserError(*errors)
    return config


def _embedding_param_errors(config: PipelineConfig, registry: Registry) -> list[str]:
    """``embedding.params`` over the segmenter's, checked against the segmenter plugin's
    params; the merged params are kept in ``embedding.params``."""
    spec = registry.get("segmenter", config.segmenter.name)
    merged = {**config.segmenter.params, **config.embedding.params}
    try:
        params = validate_model(spec.params, merged, prefix=("embedding", "params"))
    except UserError as exc:
        return list(exc.lines)
    own = params.model_dump(mode="json")
    # Only what differs from the segmenter's own params is kept: the hash then
    # changes with what the copy does differently, not with the segmenter's defaults.
    config.embedding.params = {k: v for k, v in own.items() if config.segmenter.params.get(k) != v}
    return []
