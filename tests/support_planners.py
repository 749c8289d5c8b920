"""Fixtures for the planner tests: the built-in planners by name, the flight simulator,
and for the flight rules' tests a scripted planner, a bare mission and a blind camera.

The novelty fields, fake camera, missions and path checks are the conformance
kit's (``novelmap.testing.flights``), so third-party planners are tested with
exactly the same simulator; they are re-exported here for the planner tests.
"""

from __future__ import annotations

from novelmap.interfaces import Cell, MissionSpec, Observation, Planner
from novelmap.testing.flights import (
    PATCHES,
    blob_field,
    cell_means,
    check_path,
    fly,
    heatmap_of,
    make_memory,
    make_observe,
    make_spec,
    missions,
    random_field,
    revisits_with_fresh_neighbour,
)
from novelmap_planners.big_lawnmower import BigLawnmowerPlanner
from novelmap_planners.ipp import IPPPlanner
from novelmap_planners.oracle import OraclePlanner
from novelmap_planners.random_walk import RandomWalkPlanner
from novelmap_planners.small_lawnmower import SmallLawnmowerPlanner

PLANNERS = {
    "ipp": IPPPlanner,
    "big_lawnmower": BigLawnmowerPlanner,
    "small_lawnmower": SmallLawnmowerPlanner,
    "random_walk": RandomWalkPlanner,
    "oracle": OraclePlanner,
}


class Scripted(Planner):
    """Flies a fixed list of cells, then stops."""

    def __init__(self, moves):
        self.moves = [Cell(*m) for m in moves]

    def reset(self, spec):
        self.todo = list(self.moves)

    def step(self, observation):
        return self.todo.pop(0) if self.todo else None


def small_spec(energy: int = 4, start=(1, 1), shape=(3, 3)) -> MissionSpec:
    """A mission of ``energy`` moves from ``start`` on a ``shape`` grid, and nothing more."""
    return MissionSpec(grid_shape=shape, start=Cell(*start), energy=energy)


def blind(cell, energy_left) -> Observation:
    """The camera before any model exists: no novelty."""
    return Observation(cell=cell, energy_left=energy_left)


__all__ = [
    "PATCHES",
    "PLANNERS",
    "Scripted",
    "blind",
    "blob_field",
    "cell_means",
    "check_path",
    "fly",
    "heatmap_of",
    "make_memory",
    "make_observe",
    "make_spec",
    "missions",
    "random_field",
    "revisits_with_fresh_neighbour",
    "small_spec",
]
