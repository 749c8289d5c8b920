"""The multi-mission active-learning loop. Orchestration only: every algorithm lives elsewhere.

Per mission: fly online (observe a cell, score it with the current novelty
estimator, ask the planner for the next cell), annotate the collected cells
from the world's ground truth, retrain the segmenter, refit the novelty
estimator, recalibrate alpha and beta, and evaluate mIoU on the whole map.
Mission 1 has no model, so planners that need novelty are replaced by the
bootstrap planner (the small lawnmower by default).

Every call into a plugin runs under ``plugin_checks.guard``: what a plugin
raises or returns against its contract becomes a ``PluginError`` naming the
registered plugin, never an internal error of novelmap's.
"""

from __future__ import annotations

import contextlib
import json
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import novelmap
from novelmap.calibration import novelty_thresholds
from novelmap.config import PipelineConfig, load_config
from novelmap.errors import PluginError, UserError
from novelmap.evaluation import evaluate_map
from novelmap.flight import fly_mission, return_leg_start
from novelmap.grid import Grid
from novelmap.heatmap import cell_novelty, heatmap_gradient
from novelmap.interfaces import Cell, LabelledPool, MapData, MissionSpec, Observation, WorldInfo
from novelmap.plugin_checks import check_heatmaps, check_world, guard, one_line, plugin_label
from novelmap.preflight import RunPlan, preflight
from novelmap.progress import Progress
from novelmap.registry import Registry, get_registry
from novelmap.results import RunStore, json_safe, write_json
from novelmap.scoring import score_map
from novelmap.seeding import derive_rng, derive_seed
from novelmap.starts import mission_start


@dataclass
class RunResult:
    """What ``novelmap.run`` returns: the run directory and one record per mission."""

    run_dir: Path
    config: PipelineConfig
    records: list[dict[str, Any]]

    @property
    def miou(self) -> list[float]:
        return [r["miou"] for r in self.records]


#: Fewer held-out cells than this do not calibrate alpha and beta.
MIN_CALIBRATION_CELLS = 4


class MissionLoop:
    """Holds the run's components and carries the labelled pool from mission to mission."""

    def __init__(
        self,
        config: PipelineConfig,
        registry: Registry,
        store: RunStore,
        progress: Progress,
        plan: RunPlan,
    ):
        self.config, self.store, self.progress = config, store, progress
        self.world_label = plugin_label(registry.get("world", config.world.name))
        with guard(self.world_label, "load()"):
            self.world = plan.source.load()
        check_world(self.world, self.world_label)
        if not (self.world.survey.labels != self.world.ignore_index).any():
            raise UserError(
                f"world: the {config.world.name} world's survey has no labelled pixel; "
                "the segmenter needs labels to train on"
            )
        if WorldInfo.of(self.world) != plan.info:
            raise PluginError(
                "load() gave other maps than describe() announced "
                f"({WorldInfo.of(self.world)} against {plan.info})",
                plugin=self.world_label,
            )
        self.grid = plan.grid
        self.calibration_grid, self.test_grid = plan.calibration_grid, plan.test_grid
        self.labels: dict[str, str] = {}
        self.segmenter = self._build(registry, "segmenter", config.segmenter)
        self.estimator = self._build(registry, "novelty", config.novelty)
        self.planner = self._build(registry, "planner", config.planner)
        self.bootstrap = self._build(registry, "planner", None, config.missions.bootstrap_planner)
        self.pool_cells: list[Cell] = []
        self.thresholds: tuple[float, float] | None = None
        self.cell_novelty: np.ndarray | None = None

    def _build(self, registry: Registry, kind: str, ref, name: str | None = None):
        spec = registry.get(kind, name or ref.name)
        label = plugin_label(spec)
        with guard(label, "building it"):
            obj = spec.build(ref.params if ref is not None else None)
        self.labels[id(obj)] = label
        return obj

    def label(self, plugin: object) -> str:
        return self.labels[id(plugin)]

    # -- resume ---------------------------------------------------------------
    def restore(self, records: list[dict[str, Any]]) -> None:
        """Pick up after the last committed mission of an interrupted run.

        What the run directory holds is read back here, before the run writes
        anything: a file that does not read back is a ``DamagedRunError``.
        """
        store = self.store
        for r in records:
            self.pool_cells.extend(Cell(*c) for c in store.read_path(r["mission"])["collected"])
        last = records[-1]["mission"]
        checkpoint = store.state_file(last, "segmenter.pt")
        where = checkpoint.relative_to(store.root)
        try:
            with guard(self.label(self.segmenter), "load()"):
                self.segmenter.load(str(checkpoint))
        except UserError as exc:  # the plugin's own words on a file it cannot read
            raise store.damaged(where, f"refused ({exc.lines[0][-200:]})") from None
        state = store.read_state_json(last, "planners.json")
        where = store.state_dir(last).relative_to(store.root) / "planners.json"
        for key, planner in (("planner", self.planner), ("bootstrap", self.bootstrap)):
            if not isinstance(state.get(key), dict):
                raise store.damaged(where, f"expected an object {key!r}")
            try:
                planner.load_state_dict(state[key])
            except Exception as exc:
                raise store.damaged(
                    where,
                    f"{self.label(planner)} refuses its {key!r} state "
                    f"({type(exc).__name__}: {one_line(str(exc), 120)})",
                ) from None
        self._refit_novelty(last)
        self.thresholds = (records[-1]["alpha"], records[-1]["beta"])
        # The oracle plans on every cell's novelty under the restored model.
        _, self.cell_novelty = self._score_map(self.grid, self.world.survey)

    # -- one mission ------------------------------------------------------------
    def run_mission(self, mission: int) -> dict[str, Any]:
        cfg, grid, survey = self.config, self.grid, self.world.survey
        model_ready = self.thresholds is not None
        planner = (
            self.planner if (model_ready or not self.planner.requires_novelty) else self.bootstrap
        )
        planner_name = (
            cfg.planner.name if planner is self.planner else cfg.missions.bootstrap_planner
        )
        start = mission_start(cfg.missions.start, cfg.missions.fixed_start, grid.shape, mission)
        spec = MissionSpec(
            grid_shape=grid.shape,
            start=start,
            energy=cfg.missions.energy,
            mission=mission,
            thresholds=self.thresholds,
            cell_novelty=self.cell_novelty if planner.uses_map_novelty else None,
            rng=derive_rng(cfg.seed, mission, "planner"),
        )
        self.progress.mission(mission, planner_name)
        steps = 0

        def observe(cell: Cell, energy_left: int) -> Observation:
            nonlocal steps
            steps += 1
            self.progress.step(steps, energy_left)
            if not model_ready:
                return Observation(cell=cell, energy_left=energy_left)
            heat = self._score(grid.cell_image(survey, cell)[None], [cell])[0]
            return Observation(cell, energy_left, heat, cell_novelty(heat), heatmap_gradient(heat))

        t0 = time.perf_counter()
        path = fly_mission(planner, spec, observe, name=self.label(planner))
        t_fly = time.perf_counter() - t0

        flown = path if cfg.missions.collect_return_path else path[: return_leg_start(path) + 1]
        known = set(self.pool_cells)
        collected = [c for c in dict.fromkeys(flown) if c not in known]
        self.pool_cells.extend(collected)
        pool = self._pool()

        t0 = time.perf_counter()
        self.progress.phase("training")
        with guard(self.label(self.segmenter), "fit()"):
            self.segmenter.fit(
                pool.images,
                pool.labels,
                n_classes=self.world.n_classes,
                ignore_index=self.world.ignore_index,
                seed=derive_seed(cfg.seed, mission, "segmenter"),
                on_epoch=self.progress.epoch,
            )
        t_train = time.perf_counter() - t0

        t0 = time.perf_counter()
        self.progress.phase("refitting novelty")
        self._refit_novelty(mission)
        patch_novelty, self.cell_novelty = self._score_map(grid, survey)
        calibration_source = self._calibrate(pool)
        t_refit = time.perf_counter() - t0

        t0 = time.perf_counter()
        self.progress.phase("evaluating")
        on_test = cfg.evaluation.map == "test"
        with guard(self.label(self.segmenter), "predict_proba()"):
            scores, prediction = evaluate_map(
                self.segmenter,
                self.world.test if on_test else survey,
                self.test_grid if on_test else grid,
                self.world.n_classes,
                self.world.ignore_index,
                overlap=cfg.evaluation.overlap,
                batch_size=cfg.evaluation.batch_size,
            )
        t_eval = time.perf_counter() - t0

        alpha, beta = self.thresholds
        record = {
            "mission": mission,
            "planner": planner_name,
            "start": list(start),
            "labelled_images": len(self.pool_cells),
            "new_images": len(collected),
            "cells_visited": len(set(path)),
            "path_length": len(path) - 1,
            "miou": scores["miou"],
            "pixel_accuracy": scores["pixel_accuracy"],
            "iou": dict(zip(self.world.class_names, scores["iou"], strict=True)),
            "confusion": scores["confusion"],
            "pool_class_pixels": dict(
                zip(self.world.class_names, self._class_pixels(pool), strict=True)
            ),
            "alpha": alpha,
            "beta": beta,
            "calibration": calibration_source,
            "seconds": {"fly": t_fly, "train": t_train, "refit": t_refit, "evaluate": t_eval},
        }
        maps = None
        if cfg.output.save_maps:
            maps = {
                "prediction": prediction.astype(np.uint8),
                "cell_novelty": self.cell_novelty.astype(np.float32),
                "patch_novelty": patch_novelty.astype(np.float16),
            }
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

    def _refit_novelty(self, mission: int) -> None:
        with guard(self.label(self.estimator), "fit()"):
            self.estimator.fit(
                self._pool(),
                self.segmenter,
                grid=self.grid,
                seed=derive_seed(self.config.seed, mission, "novelty"),
            )

    def _thresholds(self, values: np.ndarray) -> tuple[float, float]:
        try:
            return novelty_thresholds(values, self.config.evaluation.quantiles)
        except ValueError as exc:
            raise PluginError(str(exc), plugin=self.label(self.estimator)) from exc

    def _calibrate(self, pool: LabelledPool) -> str:
        """alpha, beta from the calibration map, else from cells the model was not trained on.

        Never from the cells it trained on: by construction they are the most
        familiar, so their quartiles would set the thresholds too low.
        """
        calib, cgrid = self.world.calibration, self.calibration_grid
        if calib is not None and cgrid is not None:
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

    def _write_state(self, directory: Path) -> None:
        with guard(self.label(self.segmenter), "save()"):
            self.segmenter.save(str(directory / "segmenter.pt"))
        if self.config.output.checkpoints:
            mission_dir = directory.parent
            with guard(self.label(self.segmenter), "save()"):
                self.segmenter.save(str(mission_dir / "segmenter.pt"))
        state = {}
        for key, planner in (("planner", self.planner), ("bootstrap", self.bootstrap)):
            with guard(self.label(planner), "state_dict()"):
                state[key] = json_safe(planner.state_dict())
                json.dumps(
                    state[key], allow_nan=False
                )  # what JSON cannot hold is the plugin's fault
        write_json(directory / "planners.json", state)


class _CheckedEstimator:
    """The loop's estimator as ``score_map`` sees it: every batch's output checked."""

    def __init__(self, loop: MissionLoop) -> None:
        self.loop = loop

    def score(self, images: np.ndarray, cells: list[Cell]) -> np.ndarray:
        return self.loop._score(images, cells)


@contextlib.contextmanager
def _torch_threads(threads: int | None) -> Iterator[None]:
    """Set torch's thread count for the run and give the caller's back afterwards."""
    if not threads:
        yield
        return
    import torch

    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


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
        return RunResult(store.root, cfg, store.records())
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
    return RunResult(store.root, cfg, store.records())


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
    done = store.records()
    bar = Progress(cfg.missions.count, enabled=progress)
    begun = False
    try:
        with _torch_threads(cfg.threads):
            loop = MissionLoop(cfg, registry, store, bar, plan)
            if done:
                loop.restore(done)
                bar.skip(len(done))
            # Everything is read and checked: from here on the run writes.
            store.tidy(len(done))
            store.begin(cfg.to_dict(), digest, novelmap.__version__)
            begun = True
            for mission in range(len(done) + 1, cfg.missions.count + 1):
                record = loop.run_mission(mission)
                with guard("a novelmap_mission_finished hook", "novelmap_mission_finished"):
                    registry.pm.hook.novelmap_mission_finished(record=record)
                bar.mission_done(record["miou"])
    except PluginError as exc:
        if begun:
            exc.log_path = str(store.append_log(traceback.format_exc()))
        raise
    finally:
        bar.close()
    store.finish()
