"""The multi-mission active-learning loop. Orchestration only: every algorithm lives elsewhere.

Per mission: fly online (observe a cell, score it with the current novelty
estimator, ask the planner for the next cell), annotate the collected cells
from the world's ground truth, retrain the segmenter, refit the novelty
estimator, recalibrate alpha and beta, and evaluate mIoU on the whole map.
Mission 1 has no model, so planners that need novelty are replaced by the
bootstrap planner (the small lawnmower by default).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import novelmap
from novelmap.calibration import novelty_thresholds
from novelmap.config import PipelineConfig, load_config
from novelmap.evaluation import evaluate_map
from novelmap.flight import fly_mission, return_leg_start
from novelmap.grid import Grid
from novelmap.heatmap import cell_novelty, heatmap_gradient
from novelmap.interfaces import Cell, LabelledPool, MissionSpec, Observation, World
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


class MissionLoop:
    """Holds the run's components and carries the labelled pool from mission to mission."""

    def __init__(
        self, config: PipelineConfig, registry: Registry, store: RunStore, progress: Progress
    ):
        self.config, self.store, self.progress = config, store, progress
        self.world: World = registry.build("world", config.world.name, config.world.params).load()
        survey = self.world.survey
        m = config.missions
        self.grid = Grid.for_map(
            *survey.shape, cell_size=m.cell_size, border=m.border, margin=m.margin
        )
        self.segmenter = registry.build("segmenter", config.segmenter.name, config.segmenter.params)
        self.estimator = registry.build("novelty", config.novelty.name, config.novelty.params)
        self.planner = registry.build("planner", config.planner.name, config.planner.params)
        self.bootstrap = registry.build("planner", m.bootstrap_planner)
        self.pool_cells: list[Cell] = []
        self.thresholds: tuple[float, float] | None = None
        self.cell_novelty: np.ndarray | None = None

    # -- resume ---------------------------------------------------------------
    def restore(self, records: list[dict[str, Any]]) -> None:
        """Pick up after the last finished mission of an interrupted run."""
        for r in records:
            self.pool_cells.extend(
                Cell(*c) for c in self.store.read_path(r["mission"])["collected"]
            )
        last = records[-1]
        self.segmenter.load(str(self.store.state_path("segmenter.pt")))
        state = json.loads(self.store.state_path("planners.json").read_text())
        self.planner.load_state_dict(state["planner"])
        self.bootstrap.load_state_dict(state["bootstrap"])
        self._refit_novelty(last["mission"])
        self.thresholds = (last["alpha"], last["beta"])
        # The oracle plans on every cell's novelty under the restored model.
        _, self.cell_novelty = score_map(
            self.estimator, self.grid, self.world.survey, self.config.evaluation.batch_size
        )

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
            heat = self.estimator.score(grid.cell_image(survey, cell)[None], [cell])[0]
            return Observation(cell, energy_left, heat, cell_novelty(heat), heatmap_gradient(heat))

        t0 = time.perf_counter()
        path = fly_mission(planner, spec, observe)
        t_fly = time.perf_counter() - t0

        flown = path if cfg.missions.collect_return_path else path[: return_leg_start(path) + 1]
        known = set(self.pool_cells)
        collected = [c for c in dict.fromkeys(flown) if c not in known]
        self.pool_cells.extend(collected)
        pool = self._pool()

        t0 = time.perf_counter()
        self.progress.phase("training")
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
        calibration_source = self._calibrate()
        t_refit = time.perf_counter() - t0

        t0 = time.perf_counter()
        self.progress.phase("evaluating")
        eval_map = self.world.survey if cfg.evaluation.map == "survey" else self.world.test
        scores, prediction = evaluate_map(
            self.segmenter,
            eval_map,
            self.grid,
            self.world.n_classes,
            self.world.ignore_index,
            overlap=cfg.evaluation.overlap,
            batch_size=cfg.evaluation.batch_size,
        )
        patch_novelty, self.cell_novelty = score_map(
            self.estimator, grid, survey, cfg.evaluation.batch_size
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
        self._save_state(mission)
        self.store.write_mission(
            record, [list(c) for c in path], [list(c) for c in collected], maps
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

    def _refit_novelty(self, mission: int) -> None:
        self.estimator.fit(
            self._pool(),
            self.segmenter,
            grid=self.grid,
            seed=derive_seed(self.config.seed, mission, "novelty"),
        )

    def _calibrate(self) -> str:
        """alpha, beta from the calibration map, or from the survey cells seen so far."""
        q = self.config.evaluation.quantiles
        calib = self.world.calibration
        if calib is not None and calib.shape == self.world.survey.shape:
            _, values = score_map(
                self.estimator, self.grid, calib, self.config.evaluation.batch_size
            )
            self.thresholds = novelty_thresholds(values, q)
            return "calibration map"
        cells = self.pool_cells
        heat = self.estimator.score(self.grid.stack_images(self.world.survey, cells), cells)
        self.thresholds = novelty_thresholds(np.nanmean(heat, axis=(1, 2)), q)
        return "survey cells seen so far (the world has no calibration map)"

    def _save_state(self, mission: int) -> None:
        target = self.store.state_path("segmenter.pt")
        tmp = target.with_suffix(".pt.tmp")
        self.segmenter.save(str(tmp))
        os.replace(tmp, target)
        if self.config.output.checkpoints:
            self.segmenter.save(str(self.store.mission_dir(mission) / "segmenter.pt"))
        write_json(
            self.store.state_path("planners.json"),
            json_safe(
                {"planner": self.planner.state_dict(), "bootstrap": self.bootstrap.state_dict()}
            ),
        )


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
    its last finished mission; ``fresh=True`` starts over.
    """
    registry = registry or get_registry()
    cfg = load_config(config, overrides, registry)
    if out is not None:
        cfg.output.dir = str(out)
    store = RunStore(cfg.output.dir)
    digest = cfg.config_hash()
    if store.is_complete and store.stored_hash() == digest and not fresh:
        return RunResult(store.root, cfg, store.records())
    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    store.begin(cfg.to_dict(), digest, novelmap.__version__, fresh)
    done = [] if fresh else store.records()
    bar = Progress(cfg.missions.count, enabled=progress)
    try:
        loop = MissionLoop(cfg, registry, store, bar)
        if done:
            loop.restore(done)
            bar.skip(len(done))
        records = list(done)
        for mission in range(len(done) + 1, cfg.missions.count + 1):
            record = loop.run_mission(mission)
            records.append(record)
            registry.pm.hook.novelmap_mission_finished(record=record)
            bar.mission_done(record["miou"])
    finally:
        bar.close()
    store.finish()
    return RunResult(store.root, cfg, store.records())
