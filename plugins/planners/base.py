"""Mission bookkeeping shared by every planner of this package.

A subclass implements ``_begin(spec)`` (per-mission set-up) and
``_choose(here, observation)``, which names the next cell or ``None`` for
"nothing left worth flying to". From the first ``None`` on, the mission is
over for the subclass: the base class flies home on the straight shortest
path and ends the mission there. Committing to the return matters: a planner
asked again on the way home could turn back towards a goal it can no longer
afford and waste the rest of its energy going back and forth.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from novelmap.api import Cell, Grid, MissionSpec, Observation, Planner, UserError
from novelmap_planners.energy import step_home


def _check_spec(spec: MissionSpec, planner: str) -> None:
    rows, cols = (int(v) for v in spec.grid_shape)
    if rows < 1 or cols < 1:
        raise UserError(f"{planner}: grid shape must be at least 1 x 1 cells, got {rows} x {cols}")
    if int(spec.energy) != spec.energy or spec.energy < 0:
        raise UserError(
            f"{planner}: mission energy must be an integer >= 0 moves, got {spec.energy}"
        )
    r, c = spec.start
    if not (0 <= r < rows and 0 <= c < cols):
        raise UserError(
            f"{planner}: start cell {(int(r), int(c))} is outside the {rows} x {cols} grid"
        )


class GridPlanner(Planner):
    """Base of the planners here: validates the mission, tracks visited cells, flies home.

    Per-mission state, set by ``reset``: ``spec_``, ``grid_``, ``home_``,
    ``visited_`` (boolean ``(rows, cols)``, cells seen in this mission; a
    subclass's ``_begin`` may mark more, as ``ipp`` marks the cells earlier
    missions annotated, ``spec.memory.annotated``) and
    ``returning_`` (the subclass has given up and the drone is on its way home).
    """

    #: Name used in error messages; subclasses set their registered name.
    name: str = "planner"

    def reset(self, spec: MissionSpec) -> None:
        _check_spec(spec, self.name)
        self.spec_ = spec
        self.grid_ = Grid(int(spec.grid_shape[0]), int(spec.grid_shape[1]))
        self.home_ = Cell(int(spec.start[0]), int(spec.start[1]))
        self.visited_ = np.zeros(self.grid_.shape, dtype=bool)
        self.returning_ = False
        self._begin(spec)

    def step(self, observation: Observation) -> Cell | None:
        if not hasattr(self, "spec_"):
            raise RuntimeError(f"{self.name}: call reset(spec) before step()")
        here = Cell(int(observation.cell[0]), int(observation.cell[1]))
        self.visited_[here] = True
        if not self.returning_:
            move = self._choose(here, observation)
            if move is not None:
                return Cell(int(move[0]), int(move[1]))
            self.returning_ = True
        return step_home(here, self.home_)

    @abstractmethod
    def _begin(self, spec: MissionSpec) -> None:
        """Per-mission set-up, after the base class has validated ``spec``."""

    @abstractmethod
    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        """The next cell (an affordable 4-neighbour of ``here``), or ``None`` to go home."""
