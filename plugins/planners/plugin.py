"""Hook implementations of the planners plugin: registers the six built-in planners."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_planners.big_lawnmower import BigLawnmowerPlanner
from novelmap_planners.ipp import IPPPlanner
from novelmap_planners.oracle import OraclePlanner
from novelmap_planners.random_walk import RandomWalkPlanner
from novelmap_planners.small_lawnmower import SmallLawnmowerPlanner
from novelmap_planners.tour import TourPlanner


@hookimpl
def novelmap_register_planners(register) -> None:
    register(
        "ipp",
        IPPPlanner,
        description="potential-field planner drawn towards novel cells (Algorithm 1)",
    )
    register(
        "big_lawnmower",
        BigLawnmowerPlanner,
        description="one boustrophedon over the whole site, continued mission after mission",
    )
    register(
        "small_lawnmower",
        SmallLawnmowerPlanner,
        description="sweeps the largest rectangle around home that the energy allows",
    )
    register(
        "random_walk",
        RandomWalkPlanner,
        description="uniformly random moves to unvisited neighbours",
    )
    register(
        "oracle",
        OraclePlanner,
        description="greedy novelty collector that knows every cell's novelty (the ceiling)",
    )
    register(
        "tour",
        TourPlanner,
        description="orienteering tour home through the cells worth most, solved again as it learns",
    )
