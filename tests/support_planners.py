"""Fixtures for the planner tests: the built-in planners by name, and the flight simulator.

The novelty fields, fake camera, missions and path checks are the conformance
kit's (``novelmap.testing.flights``), so third-party planners are tested with
exactly the same simulator; they are re-exported here for the planner tests.
"""

from __future__ import annotations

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

__all__ = [
    "PATCHES",
    "PLANNERS",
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
]
