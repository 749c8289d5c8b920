"""The multi-mission active-learning loop. Orchestration only: every algorithm lives elsewhere.

Per mission: fly online (observe a cell, score it with the current novelty
estimator, ask the planner for the next cell), annotate the collected cells
from the world's ground truth, retrain the segmenter, refit the novelty
estimator, recalibrate alpha and beta, and evaluate mIoU on the whole map.
Mission 1 has no model, so planners that need novelty are replaced by the
bootstrap planner (the small lawnmower by default).

The loop keeps the mission memory (``interfaces.MissionMemory``): every
scored observation is remembered in threshold units of its mission
(:meth:`MissionLoop.remember`), and each mission's spec carries a read-only
copy with the pool's cells as ``annotated``. With
``missions.annotation_budget`` only K of a mission's new cells are annotated
(``novelmap.annotation``).

Every call into a plugin runs under ``plugin_checks.guard``: what a plugin
raises or returns against its contract becomes a ``PluginError`` naming the
registered plugin, never an internal error of novelmap's.
"""

from __future__ import annotations

import contextlib
import json
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.annotation import select_for_annotation
from novelmap.calibration import novelty_thresholds, threshold_units
from novelmap.config import PipelineConfig, load_config
from novelmap.errors import PluginError, UserError
from novelmap.evaluation import evaluate_map
from novelmap.flight import fly_mission, return_leg_start
from novelmap.geo_output import survey_affine, survey_crs, write_mission_geodata
from novelmap.grid import Grid
from novelmap.heatmap import cell_novelty, heatmap_gradient
from novelmap.interfaces import (
    Candidates,
    Cell,
    LabelledPool,
    MapData,
    MissionMemory,
    MissionSpec,
    Observation,
    Planner,
    Segmenter,
    World,
    WorldInfo,
    plugin_tags,
)
from novelmap.plugin_checks import check_heatmaps, check_world, guard, one_line, plugin_label
from novelmap.preflight import RunPlan, preflight
from novelmap.progress import terminal_reporter
from novelmap.records import MissionRecord
from novelmap.registry import Registry, get_registry
from novelmap.reporting import MissionEvents, RunEvents
from novelmap.results import (
    MEMORY_STATE,
    PLANNER_STATE,
    SEGMENTER_STATE,
    RunStore,
    json_safe,
    write_json,
    write_npz,
)
from novelmap.scoring import NoveltyField, score_map
from novelmap.seeding import derive_rng, derive_seed
from novelmap.shared_forward import SharedForward
from novelmap.starts import mission_start
from novelmap.threads import compute_platform, torch_threads
from novelmap.version import __version__
from novelmap.windowed import any_labelled


@dataclass
class RunResult:
    """What ``novelmap.run`` returns: the run directory and one record per mission."""

    run_dir: Path
    config: PipelineConfig
    records: list[MissionRecord]

    @property
    def miou(self) -> list[float | None]:
        return [r.miou for r in self.records]


#: Fewer held-out cells than this do not calibrate alpha and beta.
MIN_CALIBRATION_CELLS = 4


@dataclass(frozen=True)
class MissionPlan:
    """Mission N as it will be flown: the planner that flies it and its ``MissionSpec``.

    ``scored`` says whether observations carry novelty (a model exists).
    """

    planner: Planner
    planner_name: str
    label: str
    spec: MissionSpec

    @property
    def scored(self) -> bool:
        return self.spec.thresholds is not None


@dataclass(frozen=True)
class Learned:
    """What the post-flight learning step produced besides the loop's new state.

    ``patch_novelty`` is None when nothing reads the survey's novelty map
    (:meth:`MissionLoop.needs_novelty_map`); ``evaluation`` is
    ``evaluate_map``'s ``(scores, prediction)`` when ``learn`` was asked to
    evaluate, with ``seconds_evaluate`` its time.
    """

    patch_novelty: np.ndarray | None
    calibration: str
    seconds_train: float
    seconds_refit: float
    evaluation: tuple[dict[str, Any], np.ndarray] | None = None
    seconds_evaluate: float = 0.0
    #: Time of the segmenter's ``pretrain`` (mission 1 only), None where it did not run.
    seconds_pretrain: float | None = None


def observation_from_heatmap(cell: Cell, energy_left: int, heat: np.ndarray | None) -> Observation:
    """What the planner sees at ``cell``: the heatmap, its mean (the cell's novelty D) and
    its gradient; without a heatmap (no model yet) only the cell and the energy left."""
    if heat is None:
        return Observation(cell=cell, energy_left=energy_left)
    return Observation(cell, energy_left, heat, cell_novelty(heat), heatmap_gradient(heat))


def pretraining_images(
    source: str | None, world: World, grid: Grid, calibration_grid: Grid | None
) -> np.ndarray | None:
    """The cells a segmenter's ``pretrain`` gets for its ``pretrain_on``: every cell of
    the calibration map, or of the survey (the flagged upper bound), else None."""
    if source == "calibration" and world.calibration is not None and calibration_grid is not None:
        return calibration_grid.stack_images(world.calibration, list(calibration_grid.cells()))
    if source == "survey":  # an upper bound only: this map is what the missions fly
        return grid.stack_images(world.survey, list(grid.cells()))
    return None


def load_world(config: PipelineConfig, registry: Registry, plan: RunPlan) -> World:
    """The world of ``plan`` loaded and checked against what ``describe()`` announced."""
    world_label = plugin_label(registry.get("world", config.world.name))
    with guard(world_label, "load()"):
        world = plan.source.load()
    check_world(world, world_label)
    # A georeferencing the outputs could not use is found now, not after training.
    survey_affine(world)
    survey_crs(world)
    if not any_labelled(world.survey.labels, world.ignore_index):
        raise UserError(
            f"world: the {config.world.name} world's survey has no labelled pixel; "
            "the segmenter needs labels to train on"
        )
    if WorldInfo.of(world) != plan.info:
        raise PluginError(
            "load() gave other maps than describe() announced "
            f"({WorldInfo.of(world)} against {plan.info})",
            plugin=world_label,
        )
    return world


def check_plan_on_acquisition(config: PipelineConfig, planner, tags) -> None:
    """``missions.plan_on: acquisition`` needs a rule that values each cell and a planner
    that plans on a map of every cell; one line each, before anything is written."""
    problems = []
    if not tags.cell_values:
        problems.append(
            f"missions.plan_on: acquisition: the acquisition rule {config.acquisition.name!r} "
            "values a batch, not each cell (AcquisitionTags.cell_values is false); choose "
            "entropy, margin, bald or class_balance, or plan_on: novelty"
        )
    if not plugin_tags(planner).uses_map_novelty:
        problems.append(
            f"missions.plan_on: acquisition: the planner {config.planner.name!r} plans on what "
            "it observes, not on a map of every cell; only such planners (the oracle) can plan "
            "on the rule's value"
        )
    if problems:
        raise UserError(*problems)


class MissionLoop:
    """Holds the run's components and carries the labelled pool from mission to mission.

    The planner service (``novelmap.serve``) holds one per session, with
    ``store=None`` and an already loaded ``world``: it plans missions with
    :meth:`plan_mission`, scores the drone's images with :meth:`observation`,
    remembers each observation with :meth:`remember`, picks the cells to
    annotate with :meth:`new_cells` and learns with :meth:`learn`, the very
    code ``run_mission`` runs, so both see the same mission memory.
    """

    def __init__(
        self,
        config: PipelineConfig,
        registry: Registry,
        store: RunStore | None,
        progress: MissionEvents,
        plan: RunPlan,
        world: World | None = None,
    ):
        self.config, self.store, self.progress = config, store, progress
        self.world = world if world is not None else load_world(config, registry, plan)
        self.grid = plan.grid
        self.calibration_grid, self.test_grid = plan.calibration_grid, plan.test_grid
        self.labels: dict[str, str] = {}
        self.segmenter = self._build(registry, "segmenter", config.segmenter)
        # What estimators get: passes through, except in the survey pass, where
        # prediction and embedding share one forward pass per batch.
        self.shared = SharedForward(self.segmenter)
        self.estimator = self._build(registry, "novelty", config.novelty)
        # Once, before the estimator's first fit: the survey grid's shape.
        with guard(self.label(self.estimator), "prepare()"):
            self.estimator.prepare(self.grid.shape)
        self.planner = self._build(registry, "planner", config.planner)
        self.bootstrap = self._build(registry, "planner", None, config.missions.bootstrap_planner)
        self.acquisition = self._build(registry, "acquisition", config.acquisition)
        if config.missions.plan_on == "acquisition":
            check_plan_on_acquisition(config, self.planner, plugin_tags(self.acquisition))
        self.pool_cells: list[Cell] = []
        self.thresholds: tuple[float, float] | None = None
        self.cell_novelty: np.ndarray | None = None
        #: What the drone observed so far (``annotated`` is not kept here: it is
        #: the pool, see :meth:`mission_memory`).
        self.memory = MissionMemory.empty(self.grid.shape)
        # Pretraining (SegmenterTags.pretrain_on) runs before mission 1's first fit;
        # a missing calibration map is refused now, before anything is written.
        wanted = plugin_tags(self.segmenter).pretrain_on
        self.pretrain_pending = wanted in ("calibration", "survey", "own")
        if wanted == "calibration" and (
            self.world.calibration is None or self.calibration_grid is None
        ):
            raise UserError(
                f"segmenter: pretraining on the calibration map, but the {config.world.name} "
                "world has none; give it one or choose another pretrain source"
            )

    def _build(self, registry: Registry, kind: str, ref, name: str | None = None):
        spec = registry.get(kind, name or ref.name)
        label = plugin_label(spec)
        with guard(label, "building it"):
            obj = spec.build(ref.params if ref is not None else None)
        with guard(label, "its tags"):  # a tags of the wrong type is refused before any run
            plugin_tags(obj)
        self.labels[id(obj)] = label
        return obj

    def label(self, plugin: object) -> str:
        return self.labels[id(plugin)]

    # -- resume ---------------------------------------------------------------
    def restore(self, records: list[MissionRecord]) -> None:
        """Pick up after the last committed mission of an interrupted run.

        What the run directory holds is read back here, before the run writes
        anything: a file that does not read back is a ``DamagedRunError``.
        """
        store = self.store
        for r in records:
            self.pool_cells.extend(Cell(*c) for c in store.read_path(r.mission)["collected"])
        last = records[-1].mission
        checkpoint = store.state_file(last, SEGMENTER_STATE)
        where_checkpoint = checkpoint.relative_to(store.root)
        self.load_segmenter(checkpoint, lambda problem: store.damaged(where_checkpoint, problem))
        state = store.read_state_json(last, PLANNER_STATE)
        where_state = store.state_dir(last).relative_to(store.root) / PLANNER_STATE
        self.load_planners(state, lambda problem: store.damaged(where_state, problem))
        where_memory = store.state_dir(last).relative_to(store.root) / MEMORY_STATE
        self.load_memory(
            store.read_state_npz(last, MEMORY_STATE),
            lambda problem: store.damaged(where_memory, problem),
        )
        self.restore_novelty(last, self._pool(), (records[-1].alpha, records[-1].beta))

    def load_memory(
        self, arrays: dict[str, np.ndarray], damaged: Callable[[str], Exception]
    ) -> None:
        """Restore the memory ``_write_state`` stored (``memory.npz``); its ``annotated``
        must be the pool's cells, restored before."""
        missing = [k for k in MissionMemory.FIELDS if k not in arrays]
        if missing:
            raise damaged(f"has no array {missing[0]!r}")
        memory = MissionMemory(**{k: arrays[k] for k in MissionMemory.FIELDS})
        problem = memory.problem(self.grid.shape)
        if problem is not None:
            raise damaged(problem)
        if not np.array_equal(memory.annotated, self._annotated()):
            raise damaged("its annotated cells are not the labelled pool's")
        self.memory = memory.copy(annotated=np.zeros(self.grid.shape, dtype=bool))

    def load_segmenter(self, checkpoint: Path, damaged: Callable[[str], Exception]) -> None:
        """Load a checkpoint ``save_segmenter`` wrote; ``damaged(problem)`` is the error if refused."""
        self.pretrain_pending = False  # the checkpoint holds what pretraining learnt
        try:
            with guard(self.label(self.segmenter), "load()"):
                self.segmenter.load(str(checkpoint))
        except UserError as exc:  # the plugin's own words on a file it cannot read
            raise damaged(f"refused ({exc.lines[0][-200:]})") from None

    def load_planners(self, state: dict[str, Any], damaged: Callable[[str], Exception]) -> None:
        """Restore both planners from what :meth:`planner_state` returned."""
        for key, planner in (("planner", self.planner), ("bootstrap", self.bootstrap)):
            if not isinstance(state.get(key), dict):
                raise damaged(f"expected an object {key!r}")
            try:
                planner.load_state_dict(state[key])
            except Exception as exc:
                raise damaged(
                    f"{self.label(planner)} refuses its {key!r} state "
                    f"({type(exc).__name__}: {one_line(str(exc), 120)})"
                ) from None

    def restore_novelty(
        self, mission: int, pool: LabelledPool, thresholds: tuple[float, float]
    ) -> None:
        """After loading the segmenter trained after ``mission``: refit the estimator as
        ``learn`` did (same derived seed), take the stored thresholds, rescore the map."""
        self._refit_novelty(mission, pool)
        self.thresholds = thresholds
        if self.needs_novelty_map():  # e.g. the oracle plans on every cell's novelty
            _, self.cell_novelty = self._score_map(self.grid, self.world.survey)

    # -- one mission ------------------------------------------------------------
    def plan_mission(
        self, mission: int, start: Cell | None = None, energy: int | None = None
    ) -> MissionPlan:
        """Who flies mission ``mission`` and its spec: start (the config's unless given),
        energy (likewise), thresholds, map novelty for the oracle, the derived rng."""
        cfg, grid = self.config, self.grid
        model_ready = self.thresholds is not None
        planner = (
            self.planner
            if (model_ready or not plugin_tags(self.planner).requires_novelty)
            else self.bootstrap
        )
        planner_name = (
            cfg.planner.name if planner is self.planner else cfg.missions.bootstrap_planner
        )
        if start is None:
            start = mission_start(cfg.missions.start, cfg.missions.fixed_start, grid.shape, mission)
        spec = MissionSpec(
            grid_shape=grid.shape,
            start=start,
            energy=cfg.missions.energy if energy is None else energy,
            mission=mission,
            thresholds=self.thresholds,
            cell_novelty=(
                self.planning_map(mission) if plugin_tags(planner).uses_map_novelty else None
            ),
            rng=derive_rng(cfg.seed, mission, "planner"),
            memory=self.mission_memory(),
        )
        return MissionPlan(planner, planner_name, self.label(planner), spec)

    def planning_map(self, mission: int) -> np.ndarray | None:
        """What a planner that sees the whole map plans on in ``mission``: every cell's
        novelty, or with ``missions.plan_on: acquisition`` and a model, the rule's
        value of every cell not yet annotated (``AcquisitionRule.cell_values``; NaN
        on the pool's cells, which are worth nothing more)."""
        if self.config.missions.plan_on == "novelty" or self.thresholds is None:
            return self.cell_novelty
        grid, annotated = self.grid, self._annotated()
        cells = [c for c in grid.cells() if not annotated[c]]
        values = np.full(grid.shape, np.nan)
        if not cells:
            return values
        candidates = self.candidates_from_map(cells, mission)
        label = self.label(self.acquisition)
        with guard(label, "cell_values()"):
            found = np.asarray(
                self.acquisition.cell_values(
                    candidates, rng=derive_rng(self.config.seed, mission, "value")
                ),
                dtype=np.float64,
            )
        if found.shape != (len(cells),):
            raise PluginError(
                f"cell_values() returned shape {found.shape} for {len(cells)} cells", label
            )
        rows, cols = zip(*cells, strict=True)
        values[list(rows), list(cols)] = np.where(np.isinf(found), np.nan, found)
        return values

    def candidates_from_map(self, cells: list[Cell], mission: int) -> Candidates:
        """``cells`` as the rule sees them when it values the map before ``mission``:
        their novelty on the current map in threshold units (NaN where none), the
        pool and the model."""
        novelty = np.full(len(cells), np.nan)
        if self.cell_novelty is not None:
            novelty = np.array(
                [threshold_units(self.cell_novelty[c], self.thresholds) for c in cells]
            )
        novelty.flags.writeable = False
        return self._candidates(cells, novelty, self.segmenter, mission)

    def mission_memory(self) -> MissionMemory:
        """A read-only copy of the memory, the pool's cells as ``annotated``: what planners get."""
        return self.memory.copy(annotated=self._annotated(), readonly=True)

    def _annotated(self) -> np.ndarray:
        mask = np.zeros(self.grid.shape, dtype=bool)
        for cell in self.pool_cells:
            mask[cell] = True
        return mask

    def remember(self, plan: MissionPlan, observation: Observation) -> None:
        """Keep ``observation`` (made in ``plan``'s mission) in the memory: see :meth:`remember_at`."""
        self.remember_at(plan.spec.mission, plan.spec.thresholds, observation)

    def remember_at(
        self, mission: int, thresholds: tuple[float, float] | None, observation: Observation
    ) -> None:
        """The cell's novelty in threshold units of ``thresholds`` (the mission's alpha,
        beta), its gradient and ``mission``; the latest observation wins. An observation
        without a model or without a finite novelty is not remembered."""
        if thresholds is None or observation.novelty is None:
            return
        d = float(observation.novelty)
        if not np.isfinite(d):
            return
        cell = (int(observation.cell[0]), int(observation.cell[1]))
        memory = self.memory
        memory.novelty[cell] = MissionMemory.threshold_units(d, thresholds)
        g = observation.gradient
        memory.gradient[cell] = (np.nan, np.nan) if g is None else (float(g[0]), float(g[1]))
        memory.mission[cell] = mission

    def observation(
        self,
        plan: MissionPlan,
        cell: Cell,
        energy_left: int,
        image: np.ndarray | Callable[[], np.ndarray],
    ) -> Observation:
        """The observation at ``cell``: its image ``(H, W, C)`` (or a function giving it)
        scored by the estimator into a heatmap, its mean and its gradient, once a model exists."""
        if not plan.scored:
            return observation_from_heatmap(cell, energy_left, None)
        if callable(image):
            image = image()
        heat = self._score(image[None], [cell])[0]
        return observation_from_heatmap(cell, energy_left, heat)

    def new_cells(
        self,
        path: list[Cell],
        plan: MissionPlan,
        observed: set[Cell] | None = None,
    ) -> list[Cell]:
        """The cells to annotate after flying ``path``: the candidates, or under
        ``missions.annotation_budget`` those the acquisition rule picks
        (``novelmap.annotation``), in candidates' order.

        The candidates (``missions.candidates``) are the flown cells (not on the
        return leg unless ``missions.collect_return_path``, not already in the
        pool, each once, in flown order; only those in ``observed`` where given:
        the service's cells whose image arrived), or every survey cell not in
        the pool, row by row, whatever was flown.
        """
        cfg = self.config.missions
        known = set(self.pool_cells)
        if cfg.candidates == "survey":
            new = [c for c in self.grid.cells() if c not in known]
        else:
            flown = path if cfg.collect_return_path else path[: return_leg_start(path) + 1]
            new = [
                c
                for c in dict.fromkeys(flown)
                if c not in known and (observed is None or c in observed)
            ]
        budget = cfg.annotation_budget
        if budget is None or len(new) <= budget:
            return new
        candidates = self.candidates(new, plan)
        label = self.label(self.acquisition)
        rng = derive_rng(self.config.seed, candidates.mission, "acquisition")
        with guard(label, "select()"):
            return select_for_annotation(self.acquisition, candidates, budget, rng, label)

    def candidates(self, cells: list[Cell], plan: MissionPlan) -> Candidates:
        """What the acquisition rule sees of ``cells``: the novelty the drone observed
        there in ``plan``'s mission (the memory; None if that mission had no model),
        the pool, and the segmenter once one is trained."""
        novelty = None
        mission = plan.spec.mission
        if plan.scored:
            memory = self.memory
            novelty = np.array(
                [memory.novelty[c] if memory.mission[c] == mission else np.nan for c in cells],
                dtype=np.float64,
            )
            novelty.flags.writeable = False
        segmenter = self.segmenter if self.thresholds is not None else None
        return self._candidates(cells, novelty, segmenter, mission)

    def _candidates(
        self,
        cells: list[Cell],
        novelty: np.ndarray | None,
        segmenter: Segmenter | None,
        mission: int,
    ) -> Candidates:
        """``Candidates`` of ``cells`` with the pool as it is now; images read on demand."""
        survey, grid, world = self.world.survey, self.grid, self.world
        pool_cells = tuple(self.pool_cells)
        return Candidates(
            cells=tuple(Cell(int(r), int(c)) for r, c in cells),
            novelty=novelty,
            pool_cells=pool_cells,
            segmenter=segmenter,
            n_classes=world.n_classes,
            ignore_index=world.ignore_index,
            grid_shape=grid.shape,
            mission=mission,
            read_images=lambda which: grid.stack_images(survey, list(which)),
            read_pool_labels=lambda: grid.stack_labels(
                survey, list(pool_cells), world.ignore_index
            ),
        )

    def needs_novelty_map(self) -> bool:
        """Whether anything reads the survey's novelty map: the saved maps, a planner
        that plans on map novelty, or calibration without a calibration map."""
        return (
            self.config.output.save_maps
            or plugin_tags(self.planner).uses_map_novelty
            or plugin_tags(self.bootstrap).uses_map_novelty
            or self.world.calibration is None
            or self.calibration_grid is None
        )

    def learn(
        self,
        mission: int,
        pool: LabelledPool,
        phase: Callable[[str], None] | None = None,
        on_epoch: Callable[[int, float], None] | None = None,
        evaluate: bool = False,
    ) -> Learned:
        """The post-flight steps: retrain on ``pool``, refit the novelty estimator,
        rescore the map and recalibrate alpha and beta (seeds derived from
        ``mission``); with ``evaluate``, evaluate the segmenter too.

        Where the evaluation predicts the survey cell by cell (``evaluation.map``
        survey, overlap 0), the novelty map is scored in the same pass: one
        forward pass per cell gives both (``novelmap.shared_forward``).
        """
        cfg = self.config
        phase = phase or self.progress.phase
        t_pretrain = self._pretrain(phase) if self.pretrain_pending else None
        t0 = time.perf_counter()
        phase("training")
        with guard(self.label(self.segmenter), "fit()"):
            self.segmenter.fit(
                pool.images,
                pool.labels,
                n_classes=self.world.n_classes,
                ignore_index=self.world.ignore_index,
                seed=derive_seed(cfg.seed, mission, "segmenter"),
                on_epoch=on_epoch or self.progress.epoch,
            )
        t_train = time.perf_counter() - t0

        t0 = time.perf_counter()
        phase("refitting novelty")
        self._refit_novelty(mission, pool)
        t_refit = time.perf_counter() - t0
        cfg_eval = cfg.evaluation
        shared = evaluate and cfg_eval.map == "survey" and cfg_eval.overlap == 0
        evaluation, t_eval, patch_novelty = None, 0.0, None
        t0 = time.perf_counter()
        if shared:
            phase("evaluating")
            evaluation, field = self._evaluate(self.needs_novelty_map())
            if field is not None:
                patch_novelty, self.cell_novelty = field.result()
            t_eval = time.perf_counter() - t0
        elif self.needs_novelty_map():
            patch_novelty, self.cell_novelty = self._score_map(self.grid, self.world.survey)
            t_refit += time.perf_counter() - t0
        t0 = time.perf_counter()
        calibration_source = self._calibrate(pool)
        t_refit += time.perf_counter() - t0
        if evaluate and not shared:
            t0 = time.perf_counter()
            phase("evaluating")
            evaluation, _ = self._evaluate(False)
            t_eval = time.perf_counter() - t0
        return Learned(
            patch_novelty, calibration_source, t_train, t_refit, evaluation, t_eval, t_pretrain
        )

    def _pretrain(self, phase: Callable[[str], None]) -> float:
        """The segmenter's ``pretrain`` on the imagery it asked for, once per run; seconds."""
        t0 = time.perf_counter()
        phase("pretraining")
        images = pretraining_images(
            plugin_tags(self.segmenter).pretrain_on, self.world, self.grid, self.calibration_grid
        )
        with guard(self.label(self.segmenter), "pretrain()"):
            self.segmenter.pretrain(images, seed=derive_seed(self.config.seed, 0, "segmenter"))
        self.pretrain_pending = False
        return time.perf_counter() - t0

    def _evaluate(self, with_novelty: bool) -> tuple[tuple[dict, np.ndarray], NoveltyField | None]:
        """mIoU of the segmenter on the evaluation map; with ``with_novelty`` (survey,
        overlap 0 only) the survey's novelty map from the same forward passes."""
        cfg = self.config.evaluation
        on_test = cfg.map == "test"
        data = self.world.test if on_test else self.world.survey
        grid = self.test_grid if on_test else self.grid
        field = NoveltyField(grid) if with_novelty else None

        def score(images: np.ndarray, cells: list[Cell]) -> None:
            field.add(cells, self._score(images, cells))

        with self.shared.sharing(), guard(self.label(self.segmenter), "predict_proba()"):
            scores, prediction = evaluate_map(
                self.shared,
                data,
                grid,
                self.world.n_classes,
                self.world.ignore_index,
                overlap=cfg.overlap,
                batch_size=cfg.batch_size,
                on_batch=score if with_novelty else None,
            )
        return (scores, prediction), field

    def run_mission(self, mission: int) -> MissionRecord:
        cfg, grid, survey = self.config, self.grid, self.world.survey
        plan = self.plan_mission(mission)
        start, planner_name = plan.spec.start, plan.planner_name
        self.progress.mission(mission, planner_name)
        steps = 0

        def observe(cell: Cell, energy_left: int) -> Observation:
            nonlocal steps
            steps += 1
            self.progress.step(steps, energy_left)
            obs = self.observation(plan, cell, energy_left, lambda: grid.cell_image(survey, cell))
            self.remember(plan, obs)
            return obs

        t0 = time.perf_counter()
        path = fly_mission(plan.planner, plan.spec, observe, name=plan.label)
        t_fly = time.perf_counter() - t0

        revisited = len(set(path) & set(self.pool_cells))
        collected = self.new_cells(path, plan)
        self.pool_cells.extend(collected)
        pool = self._pool()
        learned = self.learn(mission, pool, evaluate=True)
        patch_novelty, calibration_source = learned.patch_novelty, learned.calibration
        t_train, t_refit = learned.seconds_train, learned.seconds_refit
        assert learned.evaluation is not None
        scores, prediction = learned.evaluation
        t_eval = learned.seconds_evaluate

        alpha, beta = self.thresholds
        seconds = {"fly": t_fly, "train": t_train, "refit": t_refit, "evaluate": t_eval}
        if learned.seconds_pretrain is not None:  # mission 1 with pretraining only
            seconds["pretrain"] = learned.seconds_pretrain
        record = MissionRecord(
            mission=mission,
            planner=planner_name,
            start=(int(start[0]), int(start[1])),
            labelled_images=len(self.pool_cells),
            new_images=len(collected),
            cells_visited=len(set(path)),
            revisited_cells=revisited,
            path_length=len(path) - 1,
            miou=scores["miou"],
            pixel_accuracy=scores["pixel_accuracy"],
            iou=dict(zip(self.world.class_names, scores["iou"], strict=True)),
            confusion=scores["confusion"],
            pool_class_pixels=dict(
                zip(self.world.class_names, self._class_pixels(pool), strict=True)
            ),
            alpha=float(alpha),
            beta=float(beta),
            calibration=calibration_source,
            seconds=seconds,
        )
        maps = None
        if cfg.output.save_maps:
            maps = {
                "prediction": prediction.astype(np.uint8),
                "cell_novelty": self.cell_novelty.astype(np.float32),
                "patch_novelty": patch_novelty.astype(np.float16),
            }
            # GeoTIFFs, GeoJSON and a QGroundControl plan where the survey is georeferenced;
            # written into the mission's folder before the commit, like the other files.
            write_mission_geodata(
                self.store.mission_dir(mission),
                self.world,
                grid,
                prediction,
                self.cell_novelty,
                patch_novelty,
                path,
                collected,
                planner_name,
                mission,
                cfg.evaluation.map,
            )
        self.store.commit_mission(
            record, [list(c) for c in path], [list(c) for c in collected], maps, self._write_state
        )
        return record

    # -- pieces -------------------------------------------------------------------
    def _pool(self) -> LabelledPool:
        survey, grid = self.world.survey, self.grid
        return LabelledPool(
            cells=tuple(self.pool_cells),
            images=grid.stack_images(survey, self.pool_cells),
            labels=grid.stack_labels(survey, self.pool_cells, self.world.ignore_index),
        )

    def _class_pixels(self, pool: LabelledPool) -> list[int]:
        labels = pool.labels[pool.labels != self.world.ignore_index]
        return np.bincount(labels.ravel().astype(np.int64), minlength=self.world.n_classes).tolist()

    def _score(self, images: np.ndarray, cells: list[Cell]) -> np.ndarray:
        label = self.label(self.estimator)
        with guard(label, "score()"):
            heat = self.estimator.score(images, cells)
        return check_heatmaps(heat, len(images), label)

    def _score_map(self, grid: Grid, data: MapData) -> tuple[np.ndarray, np.ndarray]:
        label = self.label(self.estimator)
        with guard(label, "score()"):
            return score_map(_CheckedEstimator(self), grid, data, self.config.evaluation.batch_size)

    def _refit_novelty(self, mission: int, pool: LabelledPool) -> None:
        with guard(self.label(self.estimator), "fit()"):
            self.estimator.fit(
                pool,
                self.shared,
                seed=derive_seed(self.config.seed, mission, "novelty"),
            )

    def _thresholds(self, values: np.ndarray) -> tuple[float, float]:
        try:
            return novelty_thresholds(values, self.config.evaluation.quantiles)
        except ValueError as exc:
            raise PluginError(str(exc), plugin=self.label(self.estimator)) from exc

    def _calibrate(self, pool: LabelledPool) -> str:
        """alpha, beta from the calibration map (unless ``evaluation.thresholds_from`` is
        ``held_out``), else from cells the model was not trained on.

        Never from the cells it trained on: by construction they are the most
        familiar, so their quartiles would set the thresholds too low. A
        calibration map of another epoch can err the other way: every cell of
        it may be more novel than the survey's (docs/results.md, mission memory).
        """
        calib, cgrid = self.world.calibration, self.calibration_grid
        from_map = self.config.evaluation.thresholds_from == "calibration"
        if from_map and calib is not None and cgrid is not None:
            _, values = self._score_map(cgrid, calib)
            self.thresholds = self._thresholds(values)
            h, w = calib.shape
            return f"calibration map ({w} x {h} px, {cgrid.cols} x {cgrid.rows} cells)"
        with guard(self.label(self.segmenter), "held_out()"):
            held = self.segmenter.held_out()
        if held is not None and len(held) >= MIN_CALIBRATION_CELLS:
            idx = np.asarray(held, dtype=np.int64)
            if idx.ndim != 1 or idx.min() < 0 or idx.max() >= len(pool):
                raise PluginError(
                    f"held_out() returned indices outside the pool of {len(pool)} images",
                    plugin=self.label(self.segmenter),
                )
            cells = [pool.cells[i] for i in idx]
            heat = self._score(pool.images[idx], cells)
            self.thresholds = self._thresholds(np.nanmean(heat, axis=(1, 2)))
            return f"held-out pool cells ({len(idx)} the model was not trained on)"
        outside = np.ones(self.grid.shape, dtype=bool)
        for cell in pool.cells:
            outside[cell] = False
        values = self.cell_novelty[outside] if outside.any() else self.cell_novelty.ravel()
        self.thresholds = self._thresholds(values)
        return (
            f"survey cells outside the pool ({int(outside.sum())} cells; the world has no "
            "calibration map and the segmenter held too few cells out)"
        )

    def save_segmenter(self, path: Path) -> None:
        with guard(self.label(self.segmenter), "save()"):
            self.segmenter.save(str(path))

    def planner_state(self) -> dict[str, Any]:
        """Both planners' ``state_dict()``, JSON-safe: what ``load_planners`` restores."""
        state = {}
        for key, planner in (("planner", self.planner), ("bootstrap", self.bootstrap)):
            with guard(self.label(planner), "state_dict()"):
                state[key] = json_safe(planner.state_dict())
                json.dumps(
                    state[key], allow_nan=False
                )  # what JSON cannot hold is the plugin's fault
        return state

    def _write_state(self, directory: Path) -> None:
        self.save_segmenter(directory / SEGMENTER_STATE)
        if self.config.output.checkpoints:
            self.save_segmenter(directory.parent / SEGMENTER_STATE)
        write_json(directory / PLANNER_STATE, self.planner_state())
        write_npz(directory / MEMORY_STATE, **self.mission_memory().arrays())


class _CheckedEstimator:
    """The loop's estimator as ``score_map`` sees it: every batch's output checked."""

    def __init__(self, loop: MissionLoop) -> None:
        self.loop = loop

    def score(self, images: np.ndarray, cells: list[Cell]) -> np.ndarray:
        return self.loop._score(images, cells)


def _current_torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def run_pipeline(
    config: Any,
    *,
    out: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    progress: bool = False,
    fresh: bool = False,
    registry: Registry | None = None,
) -> RunResult:
    """Run (or resume, or return the finished) pipeline for ``config``.

    A run directory that already holds this config's finished run is returned
    as it is; one holding an interrupted run of this config is resumed after
    its last committed mission; ``fresh=True`` starts over. Nothing is
    written before the config, the world's metadata and the run directory
    have passed every check.
    """
    registry = registry or get_registry()
    cfg = load_config(config, overrides, registry)
    if out is not None:
        cfg.output.dir = str(out)
    if not cfg.output.dir.strip():
        raise UserError("output.dir: empty; expected the path of a run directory")
    store = RunStore(cfg.output.dir)
    store.check_claimable()
    digest = cfg.config_hash()
    if not fresh and store.is_run and store.is_complete and store.stored_hash() == digest:
        done = store.mission_records()
        # Finished, unless a record was cut short since: then that mission is redone.
        if len(done) == cfg.missions.count:
            return RunResult(store.root, cfg, done)
    plan = preflight(cfg, registry)
    created = not store.root.exists()
    store.claim()
    try:
        with store.locked():
            _run_locked(cfg, registry, store, plan, digest, fresh, progress)
    except BaseException:
        if created:
            store.unclaim()  # nothing was written: leave no trace of the attempt
        raise
    return RunResult(store.root, cfg, store.mission_records())


def _run_locked(
    cfg: PipelineConfig,
    registry: Registry,
    store: RunStore,
    plan: RunPlan,
    digest: str,
    fresh: bool,
    progress: bool,
) -> None:
    if fresh:
        store.clear()
    old = store.stored_hash()
    if old is not None and old != digest:
        raise UserError(
            f"{store.root}: holds a run of another config (hash {old}, this one {digest}); "
            "choose another --out or pass --fresh to replace it"
        )
    done = store.mission_records()
    # What the run reports goes through the reporter hooks: the progress line is
    # the terminal reporter plugin, registered for this run only.
    events = RunEvents(registry.pm)
    run_dir = str(store.root)
    begun, status = False, "failed"
    with terminal_reporter(registry.pm, enabled=progress):
        try:
            events.run_started(run_dir, cfg.missions.count, len(done))
            with torch_threads(cfg.threads):
                loop = MissionLoop(cfg, registry, store, events, plan)
                if done:
                    loop.restore(done)
                # Everything is read and checked: from here on the run writes.
                store.tidy(len(done))
                roles = {
                    "planner": plugin_tags(loop.planner).role,
                    "novelty": plugin_tags(loop.estimator).role,
                    "acquisition": plugin_tags(loop.acquisition).role,
                }
                store.begin(
                    cfg.to_dict(),
                    digest,
                    __version__,
                    roles,
                    threads=_current_torch_threads(),
                    platform=compute_platform(),
                )
                begun = True
                for mission in range(len(done) + 1, cfg.missions.count + 1):
                    record = loop.run_mission(mission)
                    events.mission_finished(record)
            store.finish()
            status = "complete"
        except PluginError as exc:
            if begun:
                # A full disk must not turn the plugin's error into another one.
                with contextlib.suppress(OSError):
                    exc.log_path = str(store.append_log(traceback.format_exc()))
            raise
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            events.run_finished(run_dir, status)
