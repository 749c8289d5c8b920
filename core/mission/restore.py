"""The state after mission N, read back: from a run directory (resume) or a service's store.

What is read back is checked before anything is written: a file that does
not read back is a ``DamagedRunError`` (the ``damaged(problem)`` the caller
gives names the file).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import Cell, LabelledPool, MissionMemory
from novelmap.mission.base import Components, MissionState
from novelmap.mission.evaluate import score_novelty_map
from novelmap.mission.learn import fit_embedder, needs_novelty_map, refit_novelty
from novelmap.mission.select import labelled_pool
from novelmap.plugin_checks import guard, one_line
from novelmap.rundir.records import MissionRecord
from novelmap.rundir.results import MEMORY_STATE, PLANNER_STATE, SEGMENTER_STATE, RunStore

Damaged = Callable[[str], Exception]


def restore_run(
    parts: Components, state: MissionState, store: RunStore, records: list[MissionRecord]
) -> MissionState:
    """The state after the last committed mission of an interrupted run, its models
    loaded into ``parts``, from ``state`` (the one before mission 1)."""
    collected = [[Cell(*c) for c in store.read_path(r.mission)["collected"]] for r in records]
    state = state.replace(pool_cells=tuple(c for cells in collected for c in cells))
    last = records[-1].mission
    state_dir = store.state_dir(last).relative_to(store.root)

    def damaged(name: str) -> Damaged:
        return lambda problem: store.damaged(state_dir / name, problem)

    state = load_segmenter(
        parts, state, store.state_file(last, SEGMENTER_STATE), damaged(SEGMENTER_STATE)
    )
    load_planners(parts, store.read_state_json(last, PLANNER_STATE), damaged(PLANNER_STATE))
    memory = store.read_state_npz(last, MEMORY_STATE)
    state = load_memory(state, memory, damaged(MEMORY_STATE))
    # The frozen embedder is fitted again on the first labelled pool, as learn fitted it.
    first = next((cells for cells in collected if cells), None)
    if state.embedder_pending and first is not None:
        first_pool = labelled_pool(parts, state.replace(pool_cells=tuple(first)))
        state = fit_embedder(parts, state, first_pool)
    thresholds = (records[-1].alpha, records[-1].beta)
    return restore_novelty(parts, state, last, labelled_pool(parts, state), thresholds)


def load_memory(
    state: MissionState, arrays: dict[str, np.ndarray], damaged: Damaged
) -> MissionState:
    """``state`` with the memory ``commit`` stored (``memory.npz``); its ``annotated``
    must be ``state``'s pool."""
    missing = [k for k in MissionMemory.FIELDS if k not in arrays]
    if missing:
        raise damaged(f"has no array {missing[0]!r}")
    memory = MissionMemory(**{k: arrays[k] for k in MissionMemory.FIELDS})
    problem = memory.problem(state.memory.shape)
    if problem is not None:
        raise damaged(problem)
    if not np.array_equal(memory.annotated, state.annotated()):
        raise damaged("its annotated cells are not the labelled pool's")
    return state.replace(memory=memory.copy(annotated=np.zeros(state.memory.shape, dtype=bool)))


def load_segmenter(
    parts: Components, state: MissionState, checkpoint: Path, damaged: Damaged
) -> MissionState:
    """Load a checkpoint ``commit.save_segmenter`` wrote into the run's segmenter; the
    state has no pretraining pending (the checkpoint holds what it learnt)."""
    try:
        with guard(parts.label(parts.segmenter), "load()"):
            parts.segmenter.load(str(checkpoint))
    except UserError as exc:  # the plugin's own words on a file it cannot read
        raise damaged(f"refused ({exc.lines[0][-200:]})") from None
    return state.replace(pretrain_pending=False)


def load_planners(parts: Components, state: dict[str, Any], damaged: Damaged) -> None:
    """Restore both planners from what ``commit.planner_state`` returned."""
    for key, planner in (("planner", parts.planner), ("bootstrap", parts.bootstrap)):
        if not isinstance(state.get(key), dict):
            raise damaged(f"expected an object {key!r}")
        try:
            planner.load_state_dict(state[key])
        except Exception as exc:
            raise damaged(
                f"{parts.label(planner)} refuses its {key!r} state "
                f"({type(exc).__name__}: {one_line(str(exc), 120)})"
            ) from None


def restore_novelty(
    parts: Components,
    state: MissionState,
    mission: int,
    pool: LabelledPool,
    thresholds: tuple[float, float],
) -> MissionState:
    """After loading the segmenter trained after ``mission``: refit the estimator as
    ``learn`` did (same derived seed), take the stored thresholds, rescore the map."""
    refit_novelty(parts, mission, pool)
    cell_novelty = None
    if needs_novelty_map(parts):  # e.g. the oracle plans on every cell's novelty
        _, cell_novelty = score_novelty_map(parts, parts.grid, parts.world.survey)
    return state.replace(thresholds=thresholds, cell_novelty=cell_novelty)
