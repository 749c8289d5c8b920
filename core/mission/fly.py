"""Step *fly*: what the drone observes at a cell, and a whole mission flown on the survey."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from novelmap.interfaces import Cell, Observation
from novelmap.mission.base import Components, MissionPlan, MissionState
from novelmap.mission.flight import fly_mission
from novelmap.mission.heatmap import cell_novelty, heatmap_gradient
from novelmap.reporting import MissionEvents


def observation_from_heatmap(cell: Cell, energy_left: int, heat: np.ndarray | None) -> Observation:
    """What the planner sees at ``cell``: the heatmap, its mean (the cell's novelty D) and
    its gradient; without a heatmap (no model yet) only the cell and the energy left."""
    if heat is None:
        return Observation(cell=cell, energy_left=energy_left)
    return Observation(cell, energy_left, heat, cell_novelty(heat), heatmap_gradient(heat))


def observe(
    parts: Components,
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
    heat = parts.score(image[None], [cell])[0]
    return observation_from_heatmap(cell, energy_left, heat)


def fly_survey(
    parts: Components, state: MissionState, plan: MissionPlan, events: MissionEvents
) -> tuple[list[Cell], MissionState, float]:
    """Fly ``plan`` over the world's survey, each cell's image read from the map: the
    path, the state with what the drone observed remembered, and the seconds it took."""
    grid, survey = parts.grid, parts.world.survey
    observations: list[Observation] = []

    def observe_cell(cell: Cell, energy_left: int) -> Observation:
        events.step(len(observations) + 1, energy_left)
        obs = observe(parts, plan, cell, energy_left, lambda: grid.cell_image(survey, cell))
        observations.append(obs)
        return obs

    t0 = time.perf_counter()
    path = fly_mission(plan.planner, plan.spec, observe_cell, name=plan.label)
    seconds = time.perf_counter() - t0
    remembered = state.remember(plan.spec.mission, plan.spec.thresholds, observations)
    return path, remembered, seconds
