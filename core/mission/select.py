"""Step *select*: which of a mission's cells are annotated, and what the rule sees of them."""

from __future__ import annotations

import numpy as np

from novelmap.interfaces import Candidates, Cell, LabelledPool, Segmenter
from novelmap.mission.annotation import prior_costs, select_for_annotation
from novelmap.mission.base import Components, MissionPlan, MissionState
from novelmap.mission.flight import return_leg_start
from novelmap.mission.seeding import derive_rng
from novelmap.plugin_checks import guard


def new_cells(
    parts: Components,
    state: MissionState,
    path: list[Cell],
    plan: MissionPlan,
    observed: set[Cell] | None = None,
) -> list[Cell]:
    """The cells to annotate after flying ``path``: the candidates, or under
    ``missions.annotation_budget`` those the acquisition rule picks
    (``novelmap.mission.annotation``), in candidates' order.

    The candidates (``missions.candidates``) are the flown cells (not on the
    return leg unless ``missions.collect_return_path``, not already in the
    pool, each once, in flown order; only those in ``observed`` where given:
    the service's cells whose image arrived), or every survey cell not in the
    pool, row by row, whatever was flown. ``state`` must hold what the drone
    observed in ``plan``'s mission.
    """
    cfg = parts.config.missions
    known = set(state.pool_cells)
    if cfg.candidates == "survey":
        new = [c for c in parts.grid.cells() if c not in known]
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
    candidates = flown_candidates(parts, state, new, plan)
    label = parts.label(parts.acquisition)
    rng = derive_rng(parts.config.seed, candidates.mission, "acquisition")
    with guard(label, "select()"):
        return select_for_annotation(parts.acquisition, candidates, budget, rng, label)


def flown_candidates(
    parts: Components, state: MissionState, cells: list[Cell], plan: MissionPlan
) -> Candidates:
    """What the acquisition rule sees of ``cells``: the novelty the drone observed there
    in ``plan``'s mission (the memory; None if that mission had no model), the pool,
    and the segmenter once one is trained."""
    novelty = None
    mission = plan.spec.mission
    if plan.scored:
        memory = state.memory
        novelty = np.array(
            [memory.novelty[c] if memory.mission[c] == mission else np.nan for c in cells],
            dtype=np.float64,
        )
        novelty.flags.writeable = False
    segmenter = parts.seen if state.thresholds is not None else None
    return make_candidates(parts, state, cells, novelty, segmenter, mission)


def make_candidates(
    parts: Components,
    state: MissionState,
    cells: list[Cell],
    novelty: np.ndarray | None,
    segmenter: Segmenter | None,
    mission: int,
) -> Candidates:
    """``Candidates`` of ``cells`` with the pool of ``state``; images read on demand."""
    world, grid = parts.world, parts.grid
    survey = world.survey
    pool_cells = tuple(state.pool_cells)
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
        read_pool_labels=lambda: grid.stack_labels(survey, list(pool_cells), world.ignore_index),
        costs=prior_costs(len(cells), parts.config.missions.annotation_cost),
    )


def labelled_pool(parts: Components, state: MissionState) -> LabelledPool:
    """The pool of ``state`` with its images and labels read from the survey: what the
    segmenter and the estimator learn from (the world's ground truth is the annotation)."""
    survey, grid, cells = parts.world.survey, parts.grid, list(state.pool_cells)
    return LabelledPool(
        cells=tuple(cells),
        images=grid.stack_images(survey, cells),
        labels=grid.stack_labels(survey, cells, parts.world.ignore_index),
    )
