"""Step *plan*: who flies mission N, from where, with what energy, thresholds and memory."""

from __future__ import annotations

import numpy as np

from novelmap.errors import PluginError
from novelmap.interfaces import Candidates, Cell, MissionSpec, plugin_tags
from novelmap.mission.base import Components, MissionPlan, MissionState
from novelmap.mission.calibration import threshold_units
from novelmap.mission.seeding import derive_rng
from novelmap.mission.select import make_candidates
from novelmap.mission.starts import mission_start
from novelmap.plugin_checks import guard


def plan_mission(
    parts: Components,
    state: MissionState,
    mission: int,
    start: Cell | None = None,
    energy: int | None = None,
) -> MissionPlan:
    """Who flies mission ``mission`` and its spec: start (the config's unless given),
    energy (likewise), thresholds, map novelty for the oracle, the derived rng.

    Mission 1 has no model, so a planner that needs novelty is replaced by the
    bootstrap planner (the small lawnmower by default)."""
    cfg, grid = parts.config, parts.grid
    model_ready = state.thresholds is not None
    planner = (
        parts.planner
        if (model_ready or not plugin_tags(parts.planner).requires_novelty)
        else parts.bootstrap
    )
    planner_name = cfg.planner.name if planner is parts.planner else cfg.missions.bootstrap_planner
    if start is None:
        start = mission_start(cfg.missions.start, cfg.missions.fixed_start, grid.shape, mission)
    spec = MissionSpec(
        grid_shape=grid.shape,
        start=start,
        energy=cfg.missions.energy if energy is None else energy,
        mission=mission,
        thresholds=state.thresholds,
        cell_novelty=(
            planning_map(parts, state, mission) if plugin_tags(planner).uses_map_novelty else None
        ),
        rng=derive_rng(cfg.seed, mission, "planner"),
        memory=state.mission_memory(),
    )
    return MissionPlan(planner, planner_name, parts.label(planner), spec)


def planning_map(parts: Components, state: MissionState, mission: int) -> np.ndarray | None:
    """What a planner that sees the whole map plans on in ``mission``: every cell's
    novelty, or with ``missions.plan_on: acquisition`` and a model, the rule's
    value of every cell not yet annotated (``AcquisitionRule.cell_values``; NaN
    on the pool's cells, which are worth nothing more)."""
    if parts.config.missions.plan_on == "novelty" or state.thresholds is None:
        return state.cell_novelty
    grid, annotated = parts.grid, state.annotated()
    cells = [c for c in grid.cells() if not annotated[c]]
    values = np.full(grid.shape, np.nan)
    if not cells:
        return values
    candidates = candidates_from_map(parts, state, cells, mission)
    rows, cols = zip(*cells, strict=True)
    values[list(rows), list(cols)] = acquisition_values(parts, candidates, cells, mission)
    return values


def acquisition_values(
    parts: Components, candidates: Candidates, cells: list[Cell], mission: int
) -> np.ndarray:
    """The rule's ``cell_values`` of ``candidates`` (``cells``), checked; infinities as NaN."""
    label = parts.label(parts.acquisition)
    with guard(label, "cell_values()"):
        found = np.asarray(
            parts.acquisition.cell_values(
                candidates, rng=derive_rng(parts.config.seed, mission, "value")
            ),
            dtype=np.float64,
        )
    if found.shape != (len(cells),):
        raise PluginError(
            f"cell_values() returned shape {found.shape} for {len(cells)} cells", label
        )
    return np.where(np.isinf(found), np.nan, found)


def candidates_from_map(
    parts: Components, state: MissionState, cells: list[Cell], mission: int
) -> Candidates:
    """``cells`` as the rule sees them when it values the map before ``mission``: their
    novelty on the current map in threshold units (NaN where none), the pool and the model."""
    novelty = np.full(len(cells), np.nan)
    if state.cell_novelty is not None:
        novelty = np.array(
            [threshold_units(state.cell_novelty[c], state.thresholds) for c in cells]
        )
    novelty.flags.writeable = False
    return make_candidates(parts, state, cells, novelty, parts.seen, mission)
