"""``gradient_ascent``: follow the novelty gradient the camera sees, one cell at a time.

The rule, in full:

- The drone may move to a 4-neighbour inside the grid only if home stays in
  reach afterwards: ``energy_left - 1 >= |row - home_row| + |col - home_col|``
  (the grid has no obstacles, so the Manhattan distance is the shortest way
  home). At home with no such move, the mission ends.
- Each allowed neighbour scores the cosine between the move and the heatmap's
  mean gradient (``Observation.gradient``, pointing towards higher novelty;
  0 without one), minus ``revisit_penalty`` if the drone flew there this
  mission or, with ``avoid_annotated``, an earlier mission annotated it
  (``MissionSpec.memory``).
- The best score wins; ties are broken with the mission's ``spec.rng``.

Near the end of the energy only the homeward neighbours are allowed, so the
drone comes home on a shortest path. It needs a novelty model
(``requires_novelty``), so novelmap flies its bootstrap planner in mission 1.
"""

from __future__ import annotations

import numpy as np
from novelmap.api import Cell, Configurable, MissionSpec, Observation, Planner, PlannerTags
from pydantic import BaseModel, ConfigDict, Field

MOVES: tuple[Cell, ...] = ((-1, 0), (0, 1), (1, 0), (0, -1))  # N, E, S, W


class GradientAscentParams(BaseModel):
    """Parameters of ``gradient_ascent``."""

    model_config = ConfigDict(extra="forbid")

    revisit_penalty: float = Field(
        3.0,
        ge=0,
        description="score taken off a cell already flown or annotated; the move's cosine "
        "with the gradient is in [-1, 1], so above 2 a fresh cell always wins",
    )
    avoid_annotated: bool = Field(
        True, description="cells annotated by earlier missions count as flown"
    )


class GradientAscentPlanner(Configurable, Planner):
    """Greedy ascent of the observed novelty gradient under novelmap's energy rules."""

    tags = PlannerTags(requires_novelty=True)

    Params = GradientAscentParams

    def reset(self, spec: MissionSpec) -> None:
        rows, cols = spec.grid_shape
        self.shape_ = (int(rows), int(cols))
        self.home_ = (int(spec.start[0]), int(spec.start[1]))
        self.rng_ = spec.rng
        self.flown_ = np.zeros(self.shape_, dtype=bool)
        if self.avoid_annotated and spec.memory is not None:
            self.flown_ |= np.asarray(spec.memory.annotated, dtype=bool)
        self.flown_[self.home_] = True

    def step(self, observation: Observation) -> Cell | None:
        if not hasattr(self, "home_"):
            raise RuntimeError("GradientAscentPlanner.step called before reset")
        here = (int(observation.cell[0]), int(observation.cell[1]))
        self.flown_[here] = True
        moves = self._allowed_moves(here, int(observation.energy_left))
        if not moves:
            return None  # only at home: elsewhere the homeward move is always allowed
        scores = np.array([self._score(here, move, observation.gradient) for move in moves])
        best = np.flatnonzero(scores == scores.max())
        dr, dc = moves[int(best[int(self.rng_.integers(len(best)))])]
        return here[0] + dr, here[1] + dc

    def _allowed_moves(self, here: Cell, energy_left: int) -> list[Cell]:
        rows, cols = self.shape_
        allowed = []
        for dr, dc in MOVES:
            r, c = here[0] + dr, here[1] + dc
            home_distance = abs(r - self.home_[0]) + abs(c - self.home_[1])
            if 0 <= r < rows and 0 <= c < cols and energy_left - 1 >= home_distance:
                allowed.append((dr, dc))
        return allowed

    def _score(self, here: Cell, move: Cell, gradient: tuple[float, float] | None) -> float:
        cosine = 0.0
        if gradient is not None:
            g = np.asarray(gradient, dtype=float)
            norm = float(np.hypot(*g))
            if np.isfinite(norm) and norm > 0:
                cosine = float(g @ move) / norm
        flown = self.flown_[here[0] + move[0], here[1] + move[1]]
        return cosine - (self.revisit_penalty if flown else 0.0)
