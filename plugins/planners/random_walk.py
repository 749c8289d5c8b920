"""``random_walk``: a uniformly random choice among the unvisited cells next door.

The rule: each step picks uniformly (with ``spec.rng``) among the affordable
4-neighbours not yet visited in this mission. When there is none, the drone
takes a shortest route to the nearest unvisited cell it can still reach and
come back from; when there is no such cell either, it flies home. So it never
re-flies a cell while an unvisited neighbour is affordable, and once the slack
runs out it only picks among the homeward neighbours, which brings it home on
a shortest path.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from novelmap.api import Cell, Configurable, MissionSpec, Observation, PlannerTags
from novelmap_planners.base import GridPlanner
from novelmap_planners.energy import affordable_neighbours, route_to_nearest_unvisited


class RandomWalkParams(BaseModel):
    """``random_walk`` has no parameters; its randomness comes from the mission's rng."""

    model_config = ConfigDict(extra="forbid")


class RandomWalkPlanner(Configurable, GridPlanner):
    """Random exploration under the same energy rules as every planner here."""

    name = "random_walk"
    tags = PlannerTags(requires_novelty=False)

    Params = RandomWalkParams

    def _begin(self, spec: MissionSpec) -> None:
        self.rng_ = spec.rng

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        energy = observation.energy_left
        moves = affordable_neighbours(self.grid_, here, self.home_, energy)
        fresh = [n for n in moves if not self.visited_[n]]
        if fresh:
            return fresh[int(self.rng_.integers(len(fresh)))]
        route = route_to_nearest_unvisited(self.grid_, here, self.home_, energy, self.visited_)
        return route[1] if route else None
