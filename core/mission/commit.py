"""Step *commit*: a mission's record, maps and resume state into the run directory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.geo.geo_output import write_mission_geodata
from novelmap.interfaces import Cell, LabelledPool
from novelmap.mission.annotation import labelling_costs
from novelmap.mission.base import Components, Learned, MissionPlan, MissionState, OverviewPass
from novelmap.plugin_checks import guard
from novelmap.rundir.records import MissionRecord
from novelmap.rundir.results import (
    MEMORY_STATE,
    PLANNER_STATE,
    SEGMENTER_STATE,
    RunStore,
    json_safe,
    write_json,
    write_npz,
)


def mission_record(
    parts: Components,
    state: MissionState,
    plan: MissionPlan,
    flown: tuple[list[Cell], list[Cell], int],
    pool: LabelledPool,
    learned: Learned,
    seconds_fly: float,
    overview: OverviewPass | None = None,
) -> MissionRecord:
    """The record of a mission: ``state`` is the state after it (pool, thresholds),
    ``flown`` its path, the cells annotated and the flown cells already in the pool,
    ``overview`` the pass at altitude it flew first (None: none)."""
    path, collected, revisited = flown
    world = parts.world
    assert learned.evaluation is not None, "a committed mission is evaluated"
    scores, _ = learned.evaluation
    alpha, beta = state.thresholds
    seconds = {
        "fly": seconds_fly,
        "train": learned.seconds_train,
        "refit": learned.seconds_refit,
        "evaluate": learned.seconds_evaluate,
    }
    if learned.seconds_pretrain is not None:  # mission 1 with pretraining only
        seconds["pretrain"] = learned.seconds_pretrain
    labels = pool.labels[pool.labels != world.ignore_index]
    class_pixels = np.bincount(labels.ravel().astype(np.int64), minlength=world.n_classes)
    cost = parts.config.missions.annotation_cost
    spent = None  # the default cost: the count of labels says it, and records stay as they were
    if cost != type(cost)():
        spent = float(labelling_costs(pool.labels, world.ignore_index, cost).sum())
    return MissionRecord(
        mission=plan.spec.mission,
        planner=plan.planner_name,
        start=(int(plan.spec.start[0]), int(plan.spec.start[1])),
        labelled_images=len(state.pool_cells),
        new_images=len(collected),
        cells_visited=len(set(path)),
        revisited_cells=revisited,
        path_length=len(path) - 1,
        miou=scores["miou"],
        pixel_accuracy=scores["pixel_accuracy"],
        iou=dict(zip(world.class_names, scores["iou"], strict=True)),
        confusion=scores["confusion"],
        pool_class_pixels=dict(zip(world.class_names, class_pixels.tolist(), strict=True)),
        alpha=float(alpha),
        beta=float(beta),
        calibration=learned.calibration,
        annotation_cost=spent,
        evaluation_sample=scores.get("sample"),
        overview_energy=None if overview is None else overview.energy,
        overview_images=None if overview is None else len(overview.blocks),
        seconds=seconds,
    )


def commit_mission(
    parts: Components,
    state: MissionState,
    store: RunStore,
    record: MissionRecord,
    flown: tuple[list[Cell], list[Cell]],
    learned: Learned,
) -> None:
    """Write the mission's files (maps and geodata where ``output.save_maps``), its
    resume state, and last its record (``RunStore.commit_mission``, the commit)."""
    path, collected = flown
    maps = None
    if parts.config.output.save_maps:
        _, prediction = learned.evaluation
        maps = {
            "prediction": prediction.astype(np.uint8),
            "cell_novelty": state.cell_novelty.astype(np.float32),
            "patch_novelty": learned.patch_novelty.astype(np.float16),
        }
        # GeoTIFFs, GeoJSON and a QGroundControl plan where the survey is georeferenced;
        # written into the mission's folder before the commit, like the other files.
        write_mission_geodata(
            store.mission_dir(record.mission),
            parts.world,
            parts.grid,
            prediction,
            state.cell_novelty,
            learned.patch_novelty,
            path,
            collected,
            record.planner,
            record.mission,
            parts.config.evaluation.map,
        )

    def write_state(directory: Path) -> None:
        save_segmenter(parts, directory / SEGMENTER_STATE)
        if parts.config.output.checkpoints:
            save_segmenter(parts, directory.parent / SEGMENTER_STATE)
        write_json(directory / PLANNER_STATE, planner_state(parts))
        write_npz(directory / MEMORY_STATE, **state.mission_memory().arrays())

    store.commit_mission(
        record, [list(c) for c in path], [list(c) for c in collected], maps, write_state
    )


def save_segmenter(parts: Components, path: Path) -> None:
    with guard(parts.label(parts.segmenter), "save()"):
        parts.segmenter.save(str(path))


def planner_state(parts: Components) -> dict[str, Any]:
    """Both planners' ``state_dict()``, JSON-safe: what ``restore.load_planners`` restores."""
    state = {}
    for key, planner in (("planner", parts.planner), ("bootstrap", parts.bootstrap)):
        with guard(parts.label(planner), "state_dict()"):
            state[key] = json_safe(planner.state_dict())
            json.dumps(state[key], allow_nan=False)  # what JSON cannot hold is the plugin's fault
    return state
