"""Statistics of a matrix over seeds: ``summary.csv`` and ``summary.md`` in the matrix directory.

A **method** is one cell of the matrix's axes other than the replicate axes
(``seed`` and every key ending in ``.seed``, e.g. ``world.params.seed``); its
complete runs are the replicates the statistics pool. Incomplete and failed
runs are counted but left out. Definitions (per run, then mean and 95 %
Student-t confidence interval over a method's runs; one run has no interval):

* **mIoU after mission k**: the record's ``miou``; likewise the labelled images.
* **Images to target**: ``labelled_images`` of the first mission whose mIoU
  reaches the target (no interpolation between missions). A method reaches
  the target only if every one of its runs does; otherwise the table says in
  how many runs it was reached. **vs best lawnmower**: the method's mean
  divided by that of the baseline method (planners whose ``role`` is
  ``"baseline"``: the lawnmowers among the built-ins) that needs the fewest
  images; below 1 means fewer images.
* **AUC**: the area under the piecewise-linear curve of mIoU against labelled
  images, over the range of labelled images *every* complete run of the
  matrix covers (from the largest first-mission count to the smallest
  last-mission count), divided by that range's width. It is the mean mIoU over
  a common budget, so methods that collect more images per mission gain
  nothing from the wider range they span. Ceiling runs (below) are left out of
  that range, which their one mission of every cell would empty, and have no
  AUC (n/a).
* **Reference arms**, recognised from each run's resolved ``config.yaml``
  (names play no part; a config without ``missions.candidates`` or the
  ``acquisition`` section reads as their defaults, ``flown`` and the default
  rule): the **ceiling** has ``missions.candidates: survey`` and no
  ``missions.annotation_budget`` (trained on every survey cell);
  **random_pool** has ``missions.candidates: survey``, a budget and the
  control acquisition rule (run.json ``roles.acquisition == "control"``, or
  ``acquisition.name == "random"`` where run.json predates the role: K cells
  a mission drawn from the whole survey); the **random walk** has
  ``planner.name: random_walk`` and the flown candidates. A method is a
  reference when all its runs are (the ``reference`` column).
* **Labels to 90 % of the ceiling**: ``labelled_images`` of the first mission
  whose mIoU reaches 0.9 times the ceiling's mean final mIoU (mean over the
  ceiling runs of the last record's ``miou``) on the run's world (runs whose
  ``world`` sections are equal; reached to within 1e-9, for rounding; no
  interpolation, as for the target). Reached or not as for the target; n/a
  when the matrix has no ceiling run on the world of one of the method's runs.
* **vs random pool** and **vs random walk**: the method's mean labels to 90 %
  of the ceiling, or mean AUC, divided by that of the reference method: below
  1 the method needs fewer labels, above 1 its AUC is higher (better). n/a
  where the matrix has no such reference or either mean is n/a. A method's
  random walk is the one with the method's acquisition rule where the matrix
  has one, else the one with the default rule (``novelty_diversity``); where
  several random walks (or random pools) remain, the one whose axis values
  agree with the method's on the most axes, the first on a tie. A reference
  compared with itself is 1.
* **High-novelty cells caught**: for missions k >= 2, the cells whose novelty
  under the model the mission flew with (``missions/k-1/maps.npz``
  ``cell_novelty``) is above that model's beta (record k-1); the share of them
  annotated in mission k (``path.json`` ``collected``), summed over missions.
  **Catch ratio** (vs oracle): a run's share divided by that of the oracle run
  (a planner whose ``role`` is ``"oracle"``)
  whose config is the same except for the planner and ``missions.overview``
  (same world, seed, estimator, starts and energy: a pass at altitude is part
  of how a method plans, paid from the battery the oracle flies without
  one), then mean and interval over the method's
  paired runs (runs paired: how many had such an oracle run with a share above
  0); needs the oracle in the matrix. The goal for ipp is a catch ratio of at
  least 70 % (0.70); the table says whether the mean reaches it.
* **Cells re-flown**: the record's ``revisited_cells``, the distinct cells a
  mission flew that an earlier mission had annotated (mean over runs per
  mission; all missions: each run's sum). Records written before the field
  existed lack it: n/a.
* **Classes forgotten**: from the records' per-class ``iou`` (a class whose IoU
  is null in a mission, absent from the map, is skipped there). A class of a
  run is forgotten at the first mission whose IoU is below 0.25 after an
  earlier mission's reached 0.5, and counted once; per method, the runs with a forgotten
  class and the (run, class) pairs forgotten. **Worst drop**: per run, the
  largest fall of a class's IoU below its best in the earlier missions (0:
  none fell). Records without per-class IoUs: n/a.
* **Class balance**: each class's share of the labelled pixels after the last
  mission (``pool_class_pixels``), and their entropy divided by log(number of
  classes): 1 is perfectly balanced, 0 is one class only.

Damaged runs (not part of the definitions above): before anything is
computed every complete run is read back whole (:meth:`RunData.check`:
``run.json``, ``config.yaml``, ``metrics.jsonl`` and each committed mission's
``path.json`` and ``maps.npz``). A run that does not read back is left out and
named, once, through ``warn`` (the command line prints it as a warning); the
other runs are summarised as if it were not complete. A matrix none of whose
complete runs reads back is a ``UserError``. Nothing in a run directory is
written: the summary goes into the matrix directory.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from novelmap.errors import DamagedRunError, UserError
from novelmap.experiments.matrix import canonical, read_matrix_json, run_status
from novelmap.experiments.references import (
    CEILING,
    CEILING_SHARE,
    DEFAULT_ACQUISITION,
    RANDOM_POOL,
    RANDOM_WALK,
    acquisition_name,
    pick,
    ratio,
    reference_of,
    world_key,
    world_text,
)
from novelmap.experiments.stability import (
    FORGOTTEN_IOU,
    LEARNT_IOU,
    forgotten_classes,
    has_class_ious,
    worst_drop,
)
from novelmap.rundir.records import MissionRecord
from novelmap.rundir.results import CONFIG, METRICS, RunStore, write_text

CONFIDENCE = 0.95
ORACLE = "oracle"
#: Planner roles of run directories from before run.json recorded them.
LEGACY_ROLES = {"big_lawnmower": "baseline", "small_lawnmower": "baseline", "oracle": "oracle"}
#: The catch ratio (vs oracle) ipp is meant to reach.
CATCH_RATIO_GOAL = 0.70
#: What the tables show where the records predate a field.
NOT_AVAILABLE = "n/a"
#: The status of a complete run that does not read back.
DAMAGED = "damaged"

Warn = Callable[[str], None]
"""Told one line per damaged run (the ``DamagedRunError``'s), which is then left out."""


# -- reading stored runs ---------------------------------------------------------------


def damaged(run_dir: Path, name: str, problem: str) -> DamagedRunError:
    """A ``DamagedRunError`` for what only the readers check, worded as ``RunStore``'s."""
    return RunStore(run_dir).damaged(name, problem)


def _is_cell(value: Any) -> bool:
    return (
        isinstance(value, list | tuple)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    )


@dataclass
class RunData:
    """One run directory as the statistics see it (read lazily, never written).

    Reading raises ``DamagedRunError`` for a file that does not read back;
    :meth:`check` reads everything once so that the statistics never meet one.
    """

    name: str
    run_dir: Path
    assignment: dict[str, Any] = field(default_factory=dict)
    #: The ``DamagedRunError`` line once :meth:`check` found the run damaged.
    damage: str | None = None
    _paths: dict[int, dict[str, list]] = field(default_factory=dict, init=False, repr=False)
    _novelty: dict[int, np.ndarray | None] = field(default_factory=dict, init=False, repr=False)

    @cached_property
    def store(self) -> RunStore:
        return RunStore(self.run_dir)

    @property
    def status(self) -> str:
        return DAMAGED if self.damage is not None else self._status

    @cached_property
    def _status(self) -> str:
        return run_status(self.run_dir)

    @cached_property
    def config(self) -> dict[str, Any]:
        path = self.run_dir / CONFIG
        if not path.is_file():
            return {}
        try:
            config = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError):
            raise damaged(self.run_dir, CONFIG, "not valid YAML") from None
        if not isinstance(config, dict):
            raise damaged(self.run_dir, CONFIG, "expected a mapping")
        return config

    @cached_property
    def records(self) -> list[MissionRecord]:
        return self.store.mission_records()

    @property
    def planner(self) -> str:
        return str((self.config.get("planner") or {}).get("name", ""))

    @property
    def planner_role(self) -> str | None:
        """The planner's declared ``role`` (run.json); for runs written before roles
        were recorded, the built-ins' roles by name."""
        roles = (self.store.run_info() or {}).get("roles")
        if isinstance(roles, dict) and "planner" in roles:
            return roles["planner"]
        return LEGACY_ROLES.get(self.planner)

    @cached_property
    def reference(self) -> str | None:
        """The reference arm the run is (:func:`references.reference_of`), or ``None``."""
        roles = (self.store.run_info() or {}).get("roles")
        return reference_of(self.config, roles if isinstance(roles, dict) else None)

    def path(self, mission: int) -> dict[str, list]:
        """``path.json`` of a committed mission: ``path`` (flown) and ``collected``."""
        if mission not in self._paths:
            self._paths[mission] = self.store.read_path(mission)
        return self._paths[mission]

    def collected(self, mission: int) -> list[tuple[int, int]]:
        return [tuple(c) for c in self.path(mission)["collected"]]

    def has_maps(self, mission: int) -> bool:
        return self.store.has_maps(mission)

    def maps(self, mission: int) -> dict[str, np.ndarray]:
        """Every array of a committed mission's ``maps.npz``."""
        return self.store.read_maps(mission)

    def cell_novelty(self, mission: int) -> np.ndarray | None:
        if mission not in self._novelty:
            maps = self.maps(mission) if self.has_maps(mission) else {}
            self._novelty[mission] = _novelty_of(maps)
        return self._novelty[mission]

    def check(self) -> None:
        """Read back everything the summary and the report use; ``DamagedRunError`` if
        anything does not: ``run.json``, ``config.yaml`` (there and a mapping),
        ``metrics.jsonl`` (at least one record, each with its labelled images) and
        every committed mission's ``path.json`` and ``maps.npz``. The maps must be there
        when the config says ``output.save_maps: true`` (a resolved config always says
        one or the other), or else when any mission of the run has them."""
        self.store.run_info()
        if not (self.run_dir / CONFIG).is_file():
            raise damaged(self.run_dir, CONFIG, "missing")
        if not self.records:
            raise damaged(self.run_dir, METRICS, "no committed mission")
        missions = self.config.get("missions")
        count = missions.get("count") if isinstance(missions, dict) else None
        if self.store.is_complete and isinstance(count, int) and len(self.records) < count:
            # Only damage shortens a finished run's records (every write is atomic).
            raise damaged(
                self.run_dir,
                METRICS,
                f"{len(self.records)} of {count} missions, though the run is marked complete "
                "(resuming the run redoes the missing one)",
            )
        output = self.config.get("output")
        if isinstance(output, dict) and isinstance(output.get("save_maps"), bool):
            save_maps = output["save_maps"]
        else:
            save_maps = any(self.has_maps(r.mission) for r in self.records)
        shape = None
        for record in self.records:
            mission = record.mission
            if save_maps or self.has_maps(mission):
                # read_maps reads every array: a truncated or corrupt file fails here.
                self._novelty[mission] = _novelty_of(self.maps(mission))
                if self._novelty[mission] is not None:
                    shape = shape or self._novelty[mission].shape
            path = self.path(mission)
            cells = path["path"] + path["collected"]
            if not all(_is_cell(c) for c in cells) or (
                shape is not None
                and not all(0 <= r < shape[0] and 0 <= c < shape[1] for r, c in cells)
            ):
                name = self.store.mission_dir(mission).relative_to(self.run_dir) / "path.json"
                raise damaged(self.run_dir, str(name), "expected cells [row, col] on the grid")


def _novelty_of(maps: dict[str, np.ndarray]) -> np.ndarray | None:
    novelty = maps.get("cell_novelty")
    return None if novelty is None else np.asarray(novelty, dtype=np.float64)


def check_runs(runs: Sequence[RunData], warn: Warn | None = None) -> dict[str, str]:
    """Check every complete run (:meth:`RunData.check`); the damaged ones are marked
    (their status becomes ``damaged``), told to ``warn`` and returned by name."""
    found: dict[str, str] = {}
    for run in runs:
        if run.status != "complete":
            continue
        try:
            run.check()
        except DamagedRunError as exc:
            run.damage = exc.lines[0]
            found[run.name] = run.damage
            if warn is not None:
                warn(run.damage)
    return found


def load_runs(matrix_dir: str | Path) -> tuple[dict[str, Any], list[RunData]]:
    """``matrix.json`` and the matrix's runs, in the order it lists them."""
    directory = Path(matrix_dir)
    meta = read_matrix_json(directory)
    runs = [
        RunData(r["name"], directory / r["name"], dict(r.get("assignment") or {}))
        for r in meta["runs"]
    ]
    return meta, runs


# -- methods --------------------------------------------------------------------------------


def is_replicate_key(key: str) -> bool:
    """Seeds repeat an experiment; every other axis defines a method."""
    return key == "seed" or key.endswith(".seed")


@dataclass
class Method:
    """The runs that differ only in their replicate axes."""

    label: str
    assignment: dict[str, Any]
    runs: list[RunData]  # complete runs
    incomplete: list[str]
    damaged: list[str] = field(default_factory=list)  # complete but not readable


def _short_keys(keys: Sequence[str]) -> dict[str, str]:
    short = {
        k: k.removesuffix(".name") if k.endswith(".name") else k.rsplit(".", 1)[-1] for k in keys
    }
    clashes = {s for s in short.values() if list(short.values()).count(s) > 1}
    return {k: (k if s in clashes else s) for k, s in short.items()}


def _text(value: Any) -> str:
    """An axis value as the user wrote it, in a label: a string as is, a plugin section
    as ``name(key=value, ...)`` (its params), a mapping as ``{key=value, ...}``, a list
    as ``[a, b]``, YAML's ``true``/``false``/``null``."""
    if isinstance(value, str):
        return value
    if value is None or isinstance(value, bool):
        return {None: "null", True: "true", False: "false"}[value]
    if isinstance(value, Mapping):
        if isinstance(value.get("name"), str) and set(value) <= {"name", "params"}:
            params = value.get("params") or {}
            if isinstance(params, Mapping):
                inner = ", ".join(f"{k}={_text(v)}" for k, v in params.items())
                return f"{value['name']}({inner})" if inner else value["name"]
        return "{" + ", ".join(f"{k}={_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return canonical(value)


def group_methods(runs: Sequence[RunData]) -> list[Method]:
    """Methods in the order their first run appears."""
    keys = sorted({k for r in runs for k in r.assignment if not is_replicate_key(k)})
    short = _short_keys(keys)
    methods: dict[str, Method] = {}
    for run in runs:
        assignment = {k: v for k, v in run.assignment.items() if not is_replicate_key(k)}
        key = canonical(assignment)
        if key not in methods:
            label = (
                ", ".join(f"{short[k]}={_text(assignment[k])}" for k in sorted(assignment))
                or "base"
            )
            if any(m.label == label for m in methods.values()):
                # Two values that read alike (1 and "1"): their exact form tells them apart.
                label = ", ".join(
                    f"{short[k]}={canonical(assignment[k])}" for k in sorted(assignment)
                )
            methods[key] = Method(label, assignment, [], [])
        if run.status == "complete":
            methods[key].runs.append(run)
        elif run.status == DAMAGED:
            methods[key].damaged.append(run.name)
        else:
            methods[key].incomplete.append(run.name)
    return list(methods.values())


# -- statistics --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A mean with its confidence interval (``None`` bounds for a single value)."""

    mean: float
    low: float | None
    high: float | None
    n: int

    @property
    def half_width(self) -> float | None:
        return None if self.high is None else self.high - self.mean


def mean_interval(
    values: Sequence[float | None], confidence: float = CONFIDENCE
) -> Interval | None:
    """Mean and Student-t interval of the finite ``values``; ``None`` if there are none."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return None
    mean = float(v.mean())
    if v.size == 1:
        return Interval(mean, None, None, 1)
    from scipy.stats import t

    half = float(t.ppf((1 + confidence) / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return Interval(mean, mean - half, mean + half, int(v.size))


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) else math.nan


def images_to_target(records: Sequence[Mapping[str, Any]], target: float) -> int | None:
    """Labelled images when the mIoU first reaches ``target``; ``None`` if it never does."""
    for r in records:
        if _number(r.get("miou")) >= target:
            return int(r["labelled_images"])
    return None


def mean_over_range(x: Sequence[float], y: Sequence[float], low: float, high: float) -> float:
    """Mean of the piecewise-linear curve through ``(x, y)`` over ``[low, high]``.

    The trapezoid rule on the curve clipped to the range, divided by its width.
    ``x`` must be non-decreasing and cover the range.
    """
    if not high > low:
        raise ValueError(f"empty range [{low}, {high}]")
    area = 0.0
    for x0, y0, x1, y1 in zip(x[:-1], y[:-1], x[1:], y[1:], strict=True):
        a, b = max(x0, low), min(x1, high)
        if b <= a:
            continue
        slope = (y1 - y0) / (x1 - x0)
        area += (b - a) * ((y0 + slope * (a - x0)) + (y0 + slope * (b - x0))) / 2
    return area / (high - low)


def common_range(runs: Sequence[RunData]) -> tuple[float, float] | None:
    """The labelled-image range that every run's curve covers, or ``None``."""
    firsts = [r.records[0]["labelled_images"] for r in runs if r.records]
    lasts = [r.records[-1]["labelled_images"] for r in runs if r.records]
    if not firsts:
        return None
    low, high = float(max(firsts)), float(min(lasts))
    return (low, high) if high > low else None


def high_novelty_catch(run: RunData) -> tuple[int, int] | None:
    """``(caught, high)`` summed over missions 2..K (see the module docstring); ``None``
    when the run stored no novelty maps or had no mission after a model existed."""
    caught = high = 0
    used = False
    for prev, record in zip(run.records[:-1], run.records[1:], strict=True):
        novelty = run.cell_novelty(prev["mission"])
        beta = prev.get("beta")
        if novelty is None or not isinstance(beta, int | float):
            return None
        is_high = novelty > beta
        collected = run.collected(record["mission"])
        high += int(is_high.sum())
        caught += sum(1 for r, c in collected if is_high[r, c])
        used = True
    return (caught, high) if used else None


def revisited_cells(records: Sequence[Mapping[str, Any]]) -> list[float | None]:
    """Each record's ``revisited_cells`` (``None`` where the record lacks it)."""
    out: list[float | None] = []
    for r in records:
        v = r.get("revisited_cells")
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        out.append(float(v) if ok else None)
    return out


def _rate(counts: tuple[int, int] | None) -> float | None:
    if counts is None or counts[1] == 0:
        return None
    return counts[0] / counts[1]


def class_balance(records: Sequence[Mapping[str, Any]]) -> tuple[dict[str, float], float] | None:
    """Pixel share per class and normalised entropy of the final labelled pool."""
    if not records or not records[-1].get("pool_class_pixels"):
        return None
    pixels = {k: float(v) for k, v in records[-1]["pool_class_pixels"].items()}
    total = sum(pixels.values())
    if total <= 0:
        return None
    shares = {k: v / total for k, v in pixels.items()}
    p = np.array([s for s in shares.values() if s > 0])
    entropy = float(-(p * np.log(p)).sum() / math.log(len(shares))) if len(shares) > 1 else math.nan
    return shares, entropy


def _config_without_planner(run: RunData) -> str:
    config = {k: v for k, v in run.config.items() if k not in ("planner", "output")}
    if isinstance(config.get("missions"), dict):
        # The pass at altitude is part of how a method plans (module docstring).
        config["missions"] = {k: v for k, v in config["missions"].items() if k != "overview"}
    return canonical(config)


# -- the summary ------------------------------------------------------------------------------


@dataclass
class MethodSummary:
    label: str
    assignment: dict[str, Any]
    n_runs: int
    incomplete: list[str]
    damaged: list[str]
    miou: list[Interval | None]
    labelled: list[Interval | None]
    images_to_target: Interval | None
    reached: int
    vs_best_lawnmower: float | None
    auc: Interval | None
    catch_rate: Interval | None
    catch_vs_oracle: Interval | None
    #: Per mission, the mean ``revisited_cells`` (``None``: no run's record has it).
    revisited: list[Interval | None]
    #: Each run's ``revisited_cells`` summed over its missions (runs whose records all have it).
    revisited_total: Interval | None
    #: Runs with per-class IoUs; of them, those with a forgotten class; (run, class) pairs.
    iou_runs: int
    forgotten_runs: int
    forgotten_classes: int
    #: Each run's worst drop of a class's IoU below its earlier best.
    worst_drop: Interval | None
    class_share: dict[str, Interval | None]
    class_entropy: Interval | None
    is_lawnmower: bool
    is_oracle: bool
    #: The reference arm every run of the method is (``None``: not a reference).
    reference: str | None = None
    #: The acquisition rule of the method's runs (the first run's config).
    acquisition: str = DEFAULT_ACQUISITION
    #: Labels to 90 % of the ceiling; ``None`` where not every run reached it or had one.
    labels_to_ceiling: Interval | None = None
    #: Runs that reached 90 % of their world's ceiling.
    ceiling_reached: int = 0
    #: Whether every run of the method has a ceiling on its world.
    has_ceiling: bool = False
    #: The mIoU target (90 % of the ceiling) when the method's runs share one world.
    ceiling_target: float | None = None
    #: What the labels of the last mission's pool cost (``missions.annotation_cost``),
    #: over runs whose records carry it (``None``: every cell cost the same), and its unit.
    annotation_cost: Interval | None = None
    cost_unit: str | None = None
    labels_vs_random_pool: float | None = None
    labels_vs_random_walk: float | None = None
    auc_vs_random_pool: float | None = None
    auc_vs_random_walk: float | None = None
    #: The labels of the reference methods the ratios divide by.
    random_pool_of: str | None = None
    random_walk_of: str | None = None


@dataclass(frozen=True)
class Ceiling:
    """The ceiling runs of one world: what "labels to 90 % of the ceiling" aims at."""

    world: str
    final_miou: Interval
    methods: list[str]

    @property
    def target(self) -> float:
        return CEILING_SHARE * self.final_miou.mean


@dataclass
class Summary:
    directory: Path
    target: float
    methods: list[MethodSummary]
    missions: int
    auc_range: tuple[float, float] | None
    class_names: list[str]
    replicate_keys: list[str]
    description: str = ""
    notes: list[str] = field(default_factory=list)
    #: Damaged runs left out: name -> the ``DamagedRunError`` line.
    damaged: dict[str, str] = field(default_factory=dict)
    #: Every run of the matrix, checked (complete, damaged, incomplete).
    runs: list[RunData] = field(default_factory=list)
    #: The ceiling of each world that has one, by :func:`references.world_key`.
    ceilings: dict[str, Ceiling] = field(default_factory=dict)


def check_target(target: float) -> None:
    if not 0.0 <= target <= 1.0:
        raise UserError(f"--target: expected an mIoU between 0 and 1, got {target}")


def summarize(matrix_dir: str | Path, target: float = 0.5, warn: Warn | None = None) -> Summary:
    """Compute every statistic of the module docstring for a matrix directory.

    Damaged runs are told to ``warn`` and left out (see the module docstring).
    """
    check_target(target)
    meta, runs = load_runs(matrix_dir)
    found = check_runs(runs, warn)
    if not any(r.status == "complete" for r in runs):
        if found:
            raise UserError(
                f"{matrix_dir}: nothing to summarize: all {len(found)} complete runs are "
                "damaged and were left out"
            )
        raise UserError(f"{matrix_dir}: no complete run to summarize yet")
    return summarize_runs(Path(matrix_dir), meta, runs, target)


def summarize_runs(
    directory: Path, meta: dict[str, Any], runs: list[RunData], target: float
) -> Summary:
    """The statistics of checked runs (:func:`check_runs`), at least one complete."""
    methods = group_methods(runs)
    complete = [r for m in methods for r in m.runs]
    missions = max(len(r.records) for r in complete)
    # The ceiling's one mission of every cell would empty the common range.
    span = common_range([r for r in complete if r.reference != CEILING])
    ceilings = ceilings_of(methods)
    class_names = list(
        dict.fromkeys(k for r in complete for k in (r.records[-1].get("pool_class_pixels") or {}))
    )
    oracle_rates = {
        _config_without_planner(r): _rate(high_novelty_catch(r))
        for r in complete
        if r.planner_role == ORACLE
    }
    summaries = [
        _summarize_method(m, target, missions, span, class_names, oracle_rates, ceilings)
        for m in methods
    ]
    _compare_to_lawnmowers(summaries)
    _compare_to_references(summaries)
    notes = []
    if not oracle_rates:
        notes.append("no oracle run in the matrix: catches are not compared with the oracle")
    if span is None:
        notes.append("the runs share no range of labelled images: no AUC")
    replicate = sorted({k for r in runs for k in r.assignment if is_replicate_key(k)})
    return Summary(
        directory,
        target,
        summaries,
        missions,
        span,
        class_names,
        replicate,
        meta.get("description") or "",
        notes,
        {r.name: r.damage for r in runs if r.damage is not None},
        list(runs),
        ceilings,
    )


def method_reference(runs: Sequence[RunData]) -> str | None:
    """The reference arm all of ``runs`` are; ``None`` if they are none or differ."""
    found = {r.reference for r in runs}
    return found.pop() if len(found) == 1 else None


def ceilings_of(methods: Sequence[Method]) -> dict[str, Ceiling]:
    """Per world, the mean final mIoU of its ceiling runs (complete, checked)."""
    finals: dict[str, list[float]] = {}
    names: dict[str, list[str]] = {}
    texts: dict[str, str] = {}
    for method in methods:
        for run in method.runs:
            if run.reference != CEILING:
                continue
            key = world_key(run.config)
            finals.setdefault(key, []).append(_number(run.records[-1].get("miou")))
            if method.label not in names.setdefault(key, []):
                names[key].append(method.label)
            texts[key] = world_text(run.config)
    out = {}
    for key, values in finals.items():
        final = mean_interval(values)
        if final is not None:
            out[key] = Ceiling(texts[key], final, names[key])
    return out


#: Tolerance of "reaches 90 % of the ceiling": 0.9 x 0.8 is 0.7200000000000001 in floats.
_CEILING_TOLERANCE = 1e-9


def _to_ceiling(
    runs: Sequence[RunData], ceilings: Mapping[str, Ceiling]
) -> tuple[Interval | None, int, bool, float | None]:
    """Labels to 90 % of the ceiling: interval (all runs reached), runs reached, whether
    every run has a ceiling on its world, and the target when they share one world."""
    keys = [world_key(r.config) for r in runs]
    if not runs or any(k not in ceilings for k in keys):
        return None, 0, False, None
    values = [
        images_to_target(r.records, ceilings[k].target - _CEILING_TOLERANCE)
        for r, k in zip(runs, keys, strict=True)
    ]
    reached = sum(v is not None for v in values)
    interval = mean_interval(values) if reached == len(runs) else None
    target = ceilings[keys[0]].target if len(set(keys)) == 1 else None
    return interval, reached, True, target


def _summarize_method(
    method: Method,
    target: float,
    missions: int,
    span: tuple[float, float] | None,
    class_names: list[str],
    oracle_rates: dict[str, float | None],
    ceilings: Mapping[str, Ceiling] | None = None,
) -> MethodSummary:
    runs = method.runs
    reference = method_reference(runs)
    per_mission = [[r.records[k] for r in runs if len(r.records) > k] for k in range(missions)]
    miou = [mean_interval([_number(rec.get("miou")) for rec in recs]) for recs in per_mission]
    labelled = [mean_interval([rec["labelled_images"] for rec in recs]) for recs in per_mission]
    to_target = [images_to_target(r.records, target) for r in runs]
    reached = sum(v is not None for v in to_target)
    auc = None
    if span is not None:
        auc = mean_interval(
            [
                mean_over_range(
                    [rec["labelled_images"] for rec in r.records],
                    [_number(rec.get("miou")) for rec in r.records],
                    *span,
                )
                for r in runs
                if r.reference != CEILING
            ]
        )
    rates, relative = [], []
    for run in runs:
        rate = _rate(high_novelty_catch(run))
        rates.append(rate)
        oracle = oracle_rates.get(_config_without_planner(run))
        if rate is not None and oracle:
            relative.append(rate / oracle)
    revisits = [revisited_cells(r.records) for r in runs]
    revisited = [mean_interval([v[k] for v in revisits if len(v) > k]) for k in range(missions)]
    totals = [sum(v) for v in revisits if v and all(x is not None for x in v)]
    balances = [class_balance(r.records) for r in runs]
    balances = [b for b in balances if b is not None]
    forgotten = [forgotten_classes(r.records) for r in runs if has_class_ious(r.records)]
    to_ceiling, ceiling_reached, has_ceiling, ceiling_target = _to_ceiling(runs, ceilings or {})
    spent = [_number(r.records[-1]["annotation_cost"]) for r in runs if _costed(r)]
    return MethodSummary(
        label=method.label,
        assignment=method.assignment,
        n_runs=len(runs),
        incomplete=method.incomplete,
        damaged=method.damaged,
        miou=miou,
        labelled=labelled,
        images_to_target=mean_interval(to_target) if runs and reached == len(runs) else None,
        reached=reached,
        vs_best_lawnmower=None,
        auc=auc,
        catch_rate=mean_interval(rates),
        catch_vs_oracle=mean_interval(relative),
        revisited=revisited,
        revisited_total=mean_interval(totals),
        iou_runs=len(forgotten),
        forgotten_runs=sum(1 for f in forgotten if f),
        forgotten_classes=sum(len(f) for f in forgotten),
        worst_drop=mean_interval([worst_drop(r.records) for r in runs]),
        class_share={c: mean_interval([b[0].get(c, 0.0) for b in balances]) for c in class_names},
        class_entropy=mean_interval([b[1] for b in balances]),
        is_lawnmower=bool(runs) and all(r.planner_role == "baseline" for r in runs),
        is_oracle=bool(runs) and all(r.planner_role == ORACLE for r in runs),
        reference=reference,
        acquisition=acquisition_name(runs[0].config) if runs else DEFAULT_ACQUISITION,
        labels_to_ceiling=to_ceiling,
        ceiling_reached=ceiling_reached,
        has_ceiling=has_ceiling,
        ceiling_target=ceiling_target,
        annotation_cost=mean_interval(spent) if spent else None,
        cost_unit=_cost_unit(runs[0].config) if spent else None,
    )


def _costed(run: RunData) -> bool:
    return bool(run.records) and run.records[-1].get("annotation_cost") is not None


def _cost_unit(config: Mapping[str, Any]) -> str:
    cost = (config.get("missions") or {}).get("annotation_cost") or {}
    return str(cost.get("unit", "cells"))


def _compare_to_lawnmowers(methods: list[MethodSummary]) -> None:
    reached = [m for m in methods if m.is_lawnmower and m.images_to_target is not None]
    if not reached:
        return
    best = min(m.images_to_target.mean for m in reached)
    for m in methods:
        if m.images_to_target is not None and best > 0:
            m.vs_best_lawnmower = m.images_to_target.mean / best


def _mean(value: Interval | None) -> float | None:
    return None if value is None else value.mean


def _compare_to_references(methods: list[MethodSummary]) -> None:
    """The ratios to ``random_pool`` and to the random walk (see the module docstring)."""
    pools = [m for m in methods if m.n_runs and m.reference == RANDOM_POOL]
    walks = [m for m in methods if m.n_runs and m.reference == RANDOM_WALK]
    for m in methods:
        if not m.n_runs:
            continue
        same = [w for w in walks if w.acquisition == m.acquisition]
        same = same or [w for w in walks if w.acquisition == DEFAULT_ACQUISITION]
        pool, walk = pick(m.assignment, pools), pick(m.assignment, same)
        if pool is not None:
            m.random_pool_of = pool.label
            m.labels_vs_random_pool = ratio(
                _mean(m.labels_to_ceiling), _mean(pool.labels_to_ceiling)
            )
            m.auc_vs_random_pool = ratio(_mean(m.auc), _mean(pool.auc))
        if walk is not None:
            m.random_walk_of = walk.label
            m.labels_vs_random_walk = ratio(
                _mean(m.labels_to_ceiling), _mean(walk.labels_to_ceiling)
            )
            m.auc_vs_random_walk = ratio(_mean(m.auc), _mean(walk.auc))


# -- output --------------------------------------------------------------------------------------


def _interval_columns(prefix: str, value: Interval | None) -> dict[str, Any]:
    if value is None:
        return {f"{prefix}_mean": "", f"{prefix}_ci_low": "", f"{prefix}_ci_high": ""}
    return {
        f"{prefix}_mean": value.mean,
        f"{prefix}_ci_low": "" if value.low is None else value.low,
        f"{prefix}_ci_high": "" if value.high is None else value.high,
    }


def summary_rows(summary: Summary) -> list[dict[str, Any]]:
    """One flat row per method, as ``summary.csv`` holds them (empty where undefined)."""
    keys = sorted({k for m in summary.methods for k in m.assignment})
    rows = []
    for m in summary.methods:
        row: dict[str, Any] = {"method": m.label}
        row.update({k: _text(m.assignment[k]) if k in m.assignment else "" for k in keys})
        row["n_runs"] = m.n_runs
        row["n_incomplete"] = len(m.incomplete)
        row["n_damaged"] = len(m.damaged)
        for k in range(summary.missions):
            row.update(_interval_columns(f"miou_m{k + 1}", m.miou[k]))
            row[f"labelled_m{k + 1}_mean"] = "" if m.labelled[k] is None else m.labelled[k].mean
        row.update(_interval_columns("images_to_target", m.images_to_target))
        row["target_reached_runs"] = m.reached
        row["images_vs_best_lawnmower"] = "" if m.vs_best_lawnmower is None else m.vs_best_lawnmower
        row.update(_interval_columns("auc", m.auc))
        row.update(_interval_columns("high_novelty_caught", m.catch_rate))
        row.update(_interval_columns("caught_vs_oracle", m.catch_vs_oracle))
        row["catch_pairs"] = 0 if m.catch_vs_oracle is None else m.catch_vs_oracle.n
        for k in range(summary.missions):
            row.update(_interval_columns(f"revisited_m{k + 1}", m.revisited[k]))
        row.update(_interval_columns("revisited_total", m.revisited_total))
        row["forgotten_runs"] = m.forgotten_runs if m.iou_runs else ""
        row["forgotten_classes"] = m.forgotten_classes if m.iou_runs else ""
        row.update(_interval_columns("worst_drop", m.worst_drop))
        row.update(_interval_columns("class_entropy", m.class_entropy))
        for c in summary.class_names:
            share = m.class_share.get(c)
            row[f"share_{c}"] = "" if share is None else share.mean
        row["reference"] = m.reference or ""
        row.update(_interval_columns("labels_to_ceiling", m.labels_to_ceiling))
        row["ceiling_reached_runs"] = m.ceiling_reached if m.has_ceiling else ""
        row["ceiling_target"] = "" if m.ceiling_target is None else m.ceiling_target
        for name in ("random_pool", "random_walk"):
            for stat in ("labels", "auc"):
                value = getattr(m, f"{stat}_vs_{name}")
                row[f"{stat}_vs_{name}"] = "" if value is None else value
            row[f"{name}_method"] = getattr(m, f"{name}_of") or ""
        if any(other.annotation_cost is not None for other in summary.methods):
            row.update(_interval_columns("annotation_cost", m.annotation_cost))
            row["annotation_cost_unit"] = m.cost_unit or ""
        rows.append(row)
    return rows


def summary_csv(summary: Summary) -> str:
    rows = summary_rows(summary)
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return out.getvalue()


def fmt(value: Interval | None, digits: int = 3, percent: bool = False) -> str:
    """``mean ± half-width`` (or just the mean for one run; ``–`` for nothing)."""
    if value is None:
        return "–"
    scale, unit = (100.0, " %") if percent else (1.0, "")
    text = f"{value.mean * scale:.{digits}f}"
    if value.half_width is not None:
        text += f" ± {value.half_width * scale:.{digits}f}"
    return text + unit


def _or_na(text: str, value: Interval | None) -> str:
    return NOT_AVAILABLE if value is None else text


def _count(n: int, one: str, many: str | None = None) -> str:
    return f"{n} {one if n == 1 else (many or one + 's')}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines + [""]


def _cost_table(methods: Sequence[MethodSummary]) -> list[str]:
    """What the labels cost (``missions.annotation_cost``), where any run priced them."""
    costed = [m for m in methods if m.annotation_cost is not None]
    if not costed:
        return []
    lines = [
        "### Labelling cost",
        "",
        "What the pool's labels cost after the last mission (`missions.annotation_cost`: "
        "per cell plus per pixel of class boundary), beside the labels it holds.",
        "",
    ]
    rows = [
        [
            m.label,
            str(m.n_runs),
            f"{fmt(m.annotation_cost, 1)} {m.cost_unit}",
            fmt(m.labelled[-1], 1),
        ]
        for m in costed
    ]
    return lines + _table(["method", "n", "cost", "labels"], rows)


def markdown_tables(summary: Summary) -> list[str]:
    """The summary's tables as Markdown lines (``summary.md`` and the report share them)."""
    ms = summary.methods
    lines = [
        "### mIoU after each mission",
        "",
        f"Mean ± half-width of the {CONFIDENCE:.0%} confidence interval over runs (Student t); "
        "n = complete runs. Labelled images (mean) in brackets.",
        "",
    ]
    header = ["method", "n"] + [f"mission {k + 1}" for k in range(summary.missions)]
    rows = []
    for m in ms:
        cells = []
        for k in range(summary.missions):
            lab = m.labelled[k]
            cells.append(fmt(m.miou[k]) + (f" ({lab.mean:.0f})" if lab is not None else ""))
        rows.append([m.label, str(m.n_runs)] + cells)
    lines += _table(header, rows)

    span = summary.auc_range
    auc_head = f"AUC ({span[0]:.0f}–{span[1]:.0f} images)" if span else "AUC"
    lines += ["### Data efficiency", ""]
    rows = []
    for m in ms:
        if m.images_to_target is not None:
            to_target = fmt(m.images_to_target, digits=1)
        else:
            to_target = f"not reached ({m.reached}/{m.n_runs} runs)" if m.n_runs else "–"
        vs = "–" if m.vs_best_lawnmower is None else f"{m.vs_best_lawnmower:.2f}×"
        auc = NOT_AVAILABLE if m.reference == CEILING else fmt(m.auc)
        rows.append([m.label, to_target, vs, auc])
    lines += _table(
        ["method", f"images to mIoU ≥ {summary.target:g}", "vs best lawnmower", auc_head], rows
    )
    lines += _cost_table(ms)

    lines += [
        "### Cells re-flown",
        "",
        "Distinct cells each mission flew that an earlier mission had annotated "
        f"({NOT_AVAILABLE}: runs recorded before novelmap counted them).",
        "",
    ]
    rows = []
    for m in ms:
        cells = [_or_na(fmt(m.revisited[k], 1), m.revisited[k]) for k in range(summary.missions)]
        rows.append(
            [m.label, str(m.n_runs)]
            + cells
            + [_or_na(fmt(m.revisited_total, 1), m.revisited_total)]
        )
    lines += _table(
        ["method", "n"] + [f"mission {k + 1}" for k in range(summary.missions)] + ["all missions"],
        rows,
    )

    lines += [
        "### Classes forgotten",
        "",
        f"Classes whose IoU fell below {FORGOTTEN_IOU:g} after reaching {LEARNT_IOU:g} (each "
        "class of a run once); worst drop: a run's largest fall of a class's IoU below its best "
        f"in the earlier missions ({NOT_AVAILABLE}: the records have no per-class IoU).",
        "",
    ]
    rows = []
    for m in ms:
        forgot = NOT_AVAILABLE
        if m.iou_runs:
            forgot = (
                f"{m.forgotten_runs} of {_count(m.iou_runs, 'run')}, "
                f"{_count(m.forgotten_classes, 'class', 'classes')}"
            )
        rows.append([m.label, str(m.n_runs), forgot, _or_na(fmt(m.worst_drop, 2), m.worst_drop)])
    lines += _table(["method", "n", "forgotten", "worst drop"], rows)

    lines += [
        "### High-novelty cells caught",
        "",
        "Catch ratio: the share caught divided by the share the oracle run of the same config "
        f"caught, mean over the paired runs; the goal is at least {CATCH_RATIO_GOAL:.0%}.",
        "",
    ]
    rows = []
    for m in ms:
        ratio = m.catch_vs_oracle
        if m.is_oracle and ratio is not None:
            vs, goal = "1 (oracle)", "–"
        else:
            vs = fmt(ratio, 2)
            goal = "–" if ratio is None else ("yes" if ratio.mean >= CATCH_RATIO_GOAL else "no")
        pairs = "0" if ratio is None else str(ratio.n)
        rows.append([m.label, fmt(m.catch_rate, 1, percent=True), vs, pairs, goal])
    lines += _table(
        [
            "method",
            "caught",
            "vs oracle (catch ratio)",
            "runs paired",
            f"catch ratio ≥ {CATCH_RATIO_GOAL:.2f}",
        ],
        rows,
    )

    lines += _reference_tables(summary)

    lines += ["### Class balance of the labelled pool after the last mission", ""]
    rows = [
        [m.label, fmt(m.class_entropy, 2)]
        + [fmt(m.class_share.get(c), 1, percent=True) for c in summary.class_names]
        for m in ms
    ]
    lines += _table(["method", "entropy"] + summary.class_names, rows)
    return lines


def _ratio_text(value: float | None) -> str:
    return NOT_AVAILABLE if value is None else f"{value:.2f}×"


def _reference_tables(summary: Summary) -> list[str]:
    """The section on the reference arms: what was found, then each method against them."""
    ms = summary.methods
    found = {
        kind: [m.label for m in ms if m.n_runs and m.reference == kind]
        for kind in (CEILING, RANDOM_POOL, RANDOM_WALK)
    }
    names = {CEILING: "ceiling", RANDOM_POOL: "random pool", RANDOM_WALK: "random walk"}
    lines = [
        "### Against the reference arms",
        "",
        "Reference arms found in the runs' configs: "
        + "; ".join(
            f"{names[kind]}: " + (", ".join(labels) if labels else "none")
            for kind, labels in found.items()
        )
        + f". {NOT_AVAILABLE}: no such reference (or its number is {NOT_AVAILABLE}). "
        "Labels ratios below 1: fewer labels; AUC ratios above 1: better.",
        "",
    ]
    for c in summary.ceilings.values():
        lines.append(
            f"- ceiling on {c.world}: final mIoU {fmt(c.final_miou)} (n = {c.final_miou.n}), "
            f"target {CEILING_SHARE * 100:g} % of it: {c.target:.3f}"
        )
    # Which reference a method is compared with only needs saying where there is a choice.
    paired = []
    for kind in (RANDOM_POOL, RANDOM_WALK):
        if len(found[kind]) < 2:
            continue
        groups: dict[str, list[str]] = {}
        for m in ms:
            of = m.random_pool_of if kind == RANDOM_POOL else m.random_walk_of
            if of is not None:
                groups.setdefault(of, []).append(m.label)
        paired += [
            f"- compared with the {names[kind]} {of}: " + ", ".join(labels)
            for of, labels in groups.items()
        ]
    lines += paired
    if summary.ceilings or paired:
        lines.append("")
    rows = []
    for m in ms:
        if not m.has_ceiling:
            to_ceiling = NOT_AVAILABLE
        elif m.labels_to_ceiling is not None:
            to_ceiling = fmt(m.labels_to_ceiling, digits=1)
        else:
            to_ceiling = f"not reached ({m.ceiling_reached}/{m.n_runs} runs)"
        auc = NOT_AVAILABLE if m.reference == CEILING or m.auc is None else fmt(m.auc)
        rows.append(
            [
                m.label,
                m.reference or "–",
                to_ceiling,
                _ratio_text(m.labels_vs_random_pool),
                _ratio_text(m.labels_vs_random_walk),
                auc,
                _ratio_text(m.auc_vs_random_pool),
                _ratio_text(m.auc_vs_random_walk),
            ]
        )
    header = [
        "method",
        "reference",
        f"labels to {CEILING_SHARE * 100:g} % of ceiling",
        "vs random pool",
        "vs random walk",
        "AUC",
        "AUC vs random pool",
        "AUC vs random walk",
    ]
    return lines + _table(header, rows)


#: Runs left out that summary.md names one by one; the rest are counted.
MAX_LISTED = 10


def summary_markdown(summary: Summary) -> str:
    lines = [f"# Summary of {summary.directory}", ""]
    if summary.description:
        lines += [summary.description, ""]
    n_complete = sum(m.n_runs for m in summary.methods)
    incomplete = [name for m in summary.methods for name in m.incomplete]
    pooled = ", ".join(summary.replicate_keys) or "nothing (one run per method)"
    lines += [
        f"{_count(n_complete, 'complete run')} in {_count(len(summary.methods), 'method')}; "
        "replicates pooled over "
        f"{pooled}. Target mIoU {summary.target:g}.",
        "",
    ]
    if incomplete:
        # A matrix under way leaves most of its runs out: name a few, count the rest.
        shown = ", ".join(incomplete[:MAX_LISTED])
        more = len(incomplete) - MAX_LISTED
        shown += (
            f", and {more} more (`novelmap matrix FILE --dry-run` lists them)" if more > 0 else ""
        )
        lines += [f"Left out, not complete ({len(incomplete)}): {shown}", ""]
    if summary.damaged:
        lines += [
            f"Left out, damaged ({len(summary.damaged)}): " + ", ".join(summary.damaged),
            "",
        ]
    lines += [f"Note: {n}." for n in summary.notes] + ([""] if summary.notes else [])
    lines += markdown_tables(summary)
    lines += ["### Definitions", "", *_definitions(), ""]
    return "\n".join(lines)


def _definitions() -> list[str]:
    """The module docstring's definitions as plain Markdown, for the people who read
    summary.md: ``x`` is `x`, and references into the code (roles such as :meth:) go."""
    doc = (__doc__ or "").split("one run has no interval):", 1)[-1]
    doc = doc.split("\nDamaged runs (not part of the definitions above)", 1)[0]
    return [plain_markdown(line.removeprefix("  ")) for line in doc.strip().splitlines()]


def plain_markdown(text: str) -> str:
    """reST inline markup as Markdown: ``code`` as `code`, :role:`target` as `target`."""
    text = re.sub(r":(?:meth|func|class|mod|attr|data):`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def write_summary(summary: Summary) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.md`` into the matrix directory (atomically)."""
    csv_path = summary.directory / "summary.csv"
    md_path = summary.directory / "summary.md"
    write_text(csv_path, summary_csv(summary))
    write_text(md_path, summary_markdown(summary))
    return csv_path, md_path
