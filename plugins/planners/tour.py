"""``tour``: plans the whole mission as one tour that collects the most value (orienteering).

Where ``ipp`` decides on the four neighbouring cells, ``tour`` solves the
budgeted tour informative path planning is usually posed as: from the
current cell, back home within the energy left, through the cells worth
most (``tour_solver``: a prize-collecting TSP with a length limit, solved by
PyVRP). It flies the tour's legs on the richest shortest paths between
stops (``oracle.richest_paths``), so cells on the way are collected too, and
solves again as the drone learns.

What a cell is worth, in threshold units (alpha = 0, beta = 1) and never
below 0 (a cell below alpha is familiar: worth nothing):

* nothing, once flown in this mission or annotated in an earlier one
  (``spec.memory.annotated``: its image is in the pool);
* else the overview's coarse value of the cell (``spec.memory.overview``,
  the pass at altitude of ``missions.overview``) where it has one;
* else the novelty an earlier mission observed there (``spec.memory.novelty``:
  flown, but not annotated);
* else ``initial_novelty``.

The planner never sees the map's true novelty (``cell_novelty``, the oracle's
privilege): what it knows comes from the memory and from its own camera. An
observation replaces nothing the tour can still collect (the cell is flown),
but its *residual*, observed minus prior, says what the prior got wrong
nearby: each unvisited 4-neighbour of an observed cell is worth its prior
plus ``neighbour_weight`` times the mean residual of its observed neighbours.

When it solves again: after ``replan_every`` moves, at once when an
observation's residual exceeds ``replan_tolerance`` in size, and whenever
the planned tour is flown. Each solve is bounded by ``iterations`` of the
solver's search with a seed drawn once per mission from ``spec.rng``, so a
mission is reproducible; ``time_limit`` (seconds, off by default) cuts a
search short at the price of reproducibility. The solve sees the
``max_stops`` richest reachable cells (ties: nearer first), which keeps a step
within the planner service's 100 ms on the default 24 x 24 grid
(BENCHMARKS.md, "tour planner").

Energy: the tour the solver returns ends at home within the energy left
(checked again here), and every leg is a shortest path, so every move along
it is affordable; a replan starts from the current cell with the energy
left. When no stop is worth flying to, the base class flies home.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    DIRECTIONS,
    Cell,
    Configurable,
    MissionMemory,
    MissionSpec,
    Observation,
    PlannerTags,
    UserError,
)
from novelmap_planners.base import GridPlanner
from novelmap_planners.oracle import richest_paths, trace_path
from novelmap_planners.tour_solver import solve_tour, tour_length


class TourParams(BaseModel):
    """Parameters of ``tour``; values are in threshold units (alpha = 0, beta = 1)."""

    model_config = ConfigDict(extra="forbid")

    initial_novelty: float = Field(
        0.5, ge=0.0, description="value of a cell nothing is known of, in threshold units"
    )
    replan_every: int = Field(
        5, ge=1, le=10_000, description="moves after which the tour is solved again, >= 1"
    )
    replan_tolerance: float = Field(
        0.5,
        ge=0.0,
        description="solve again at once when an observation differs from its prior by more "
        "than this (threshold units)",
    )
    neighbour_weight: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="share of an observation's residual (observed minus prior) its unvisited "
        "4-neighbours take on, 0 to 1",
    )
    max_stops: int = Field(
        32, ge=1, le=1000, description="richest reachable cells offered to the solver per solve"
    )
    iterations: int = Field(
        100, ge=1, le=1_000_000, description="iterations of the solver's search per solve"
    )
    time_limit: float | None = Field(
        None,
        gt=0.0,
        le=60.0,
        description="seconds a solve may take at most; off by default, since a limit makes "
        "the tour depend on the machine's speed",
    )


def prior_values(
    memory: MissionMemory | None, shape: tuple[int, int], initial: float
) -> np.ndarray:
    """Every cell's value before the mission sees it (the module docstring's list),
    threshold units, >= 0."""
    prior = np.full(shape, float(initial))
    if memory is None:
        return prior
    novelty = np.asarray(memory.novelty, dtype=np.float64)
    seen = np.isfinite(novelty) & (np.asarray(memory.mission) > 0)
    prior = np.where(seen, novelty, prior)
    if memory.overview is not None:
        overview = np.asarray(memory.overview, dtype=np.float64)
        prior = np.where(np.isfinite(overview), overview, prior)
    prior = np.where(np.asarray(memory.annotated, dtype=bool), 0.0, prior)
    return np.maximum(prior, 0.0)


class TourPlanner(Configurable, GridPlanner):
    """Orienteering tour through the cells worth most, solved again as it learns.

    Fitted per mission: ``prior_`` (the values before any observation),
    ``annotated_`` (the memory's annotated cells),
    ``residual_`` (observed minus prior, NaN where not observed), ``route_``
    (the cells still to fly of the current tour), ``moves_since_plan_``,
    ``replan_`` (an observation asks for a new tour), ``seed_`` (the solver's
    seed, drawn from ``spec.rng``) and ``solve_seconds_`` (each solve's time,
    for the benchmarks).
    """

    name = "tour"
    tags = PlannerTags(requires_novelty=True)

    Params = TourParams

    def _begin(self, spec: MissionSpec) -> None:
        memory = spec.memory
        if memory is not None:
            problem = memory.problem(self.grid_.shape)
            if problem is not None:
                raise UserError(
                    f"tour planner: the mission memory does not fit the grid: {problem}"
                )
        self.thresholds_ = None if spec.thresholds is None else tuple(spec.thresholds)
        self.prior_ = prior_values(memory, self.grid_.shape, self.initial_novelty)
        self.annotated_ = np.zeros(self.grid_.shape, dtype=bool)
        if memory is not None:
            self.annotated_ = np.array(memory.annotated, dtype=bool)
        self.residual_ = np.full(self.grid_.shape, np.nan)
        self.route_: deque[Cell] = deque()
        self.moves_since_plan_ = 0
        self.replan_ = True
        self.seed_ = int(spec.rng.integers(2**31))
        self.solve_seconds_: list[float] = []

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        self._observe(here, observation)
        due = self.moves_since_plan_ >= self.replan_every
        if self.replan_ or due or not self.route_:
            self.route_ = deque(self._plan(here, observation.energy_left))
            self.moves_since_plan_, self.replan_ = 0, False
        self.moves_since_plan_ += 1
        return self.route_.popleft() if self.route_ else None

    def _observe(self, here: Cell, observation: Observation) -> None:
        """Remember the residual of a finite reading (one without thresholds or a finite
        novelty counts as none) and ask for a new tour where it is large."""
        if observation.novelty is None or self.thresholds_ is None:
            return
        novelty = float(observation.novelty)
        if not np.isfinite(novelty):
            return
        z = MissionMemory.threshold_units(novelty, self.thresholds_)
        residual = max(z, 0.0) - self.prior_[here]
        self.residual_[here] = residual
        if abs(residual) > self.replan_tolerance:
            self.replan_ = True

    def values(self) -> np.ndarray:
        """What every cell is worth now: the prior, moved by the residuals of observed
        4-neighbours; flown cells (and annotated ones, through the prior) worth 0."""
        rows, cols = self.grid_.shape
        total, count = np.zeros((rows, cols)), np.zeros((rows, cols))
        observed = np.isfinite(self.residual_)
        residual = np.where(observed, self.residual_, 0.0)
        for d in DIRECTIONS:
            # Each cell gathers the residual of the neighbour at -d from it.
            src = np.s_[
                max(-d.row, 0) : rows - max(d.row, 0), max(-d.col, 0) : cols - max(d.col, 0)
            ]
            dst = np.s_[
                max(d.row, 0) : rows - max(-d.row, 0), max(d.col, 0) : cols - max(-d.col, 0)
            ]
            total[dst] += residual[src]
            count[dst] += observed[src]
        mean = np.where(count > 0, total / np.maximum(count, 1), 0.0)
        moved = np.maximum(self.prior_ + self.neighbour_weight * mean, 0.0)
        return np.where(self.visited_ | self.annotated_, 0.0, moved)

    def _plan(self, here: Cell, energy: int) -> list[Cell]:
        """The cells after ``here`` of a new tour home within ``energy``."""
        values = self.values()
        tour = solve_tour(
            values,
            here,
            self.home_,
            energy,
            max_stops=self.max_stops,
            iterations=self.iterations,
            seed=self.seed_,
            time_limit=self.time_limit,
        )
        self.solve_seconds_.append(tour.seconds)
        if tour_length(tour.stops, here, self.home_) > energy:
            return []  # solve_tour never returns such a tour; the base class flies home
        route: list[Cell] = []
        position = here
        for stop in [*tour.stops, self.home_]:
            route += richest_leg(values, position, stop)
            # What the leg flies over is collected: later legs gain nothing from it.
            for cell in route:
                values[cell] = 0.0
            position = stop
        return route


def richest_leg(values: np.ndarray, start: Cell, goal: Cell) -> list[Cell]:
    """The cells after ``start`` of the shortest path to ``goal`` over the most value."""
    r0, r1 = min(start.row, goal.row), max(start.row, goal.row) + 1
    c0, c1 = min(start.col, goal.col), max(start.col, goal.col) + 1
    box = values[r0:r1, c0:c1]
    local_start, local_goal = (start.row - r0, start.col - c0), (goal.row - r0, goal.col - c0)
    _, from_row = richest_paths(box, local_start)
    leg = trace_path(from_row, local_start, local_goal)[1:]
    return [Cell(r + r0, c + c0) for r, c in leg]
