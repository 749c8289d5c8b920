"""``small_lawnmower``: the largest rectangle around home that one mission can sweep.

The rule: among all axis-aligned rectangles of cells that contain the start
cell and lie in the grid, and all eight ways to sweep each (lines along rows
or columns, from any of the four corners), pick the largest rectangle whose
whole tour fits in the energy. The tour is

    home -> start corner (straight path, inside the rectangle)
         -> boustrophedon over the rectangle (``area - 1`` moves)
         -> end corner -> home (straight path).

Among rectangles of equal area the one centred best on home wins, then the
cheapest tour, then the squarest, then a fixed order (so the choice never
needs randomness). The drone flies the tour and ends the mission at home; any
energy left over is not used. With too little energy for anything else the
rectangle is the start cell alone and the mission has no moves. This planner
needs no novelty model and is the bootstrap planner of the first mission.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.grid import straight_path
from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap_planners.base import GridPlanner
from novelmap_planners.sweeps import CORNERS, Axis, Rectangle, boustrophedon

#: The eight sweeps of a rectangle, in tie-break order.
VARIANTS: tuple[tuple[Axis, str], ...] = tuple(product(("rows", "cols"), CORNERS))


@dataclass(frozen=True)
class SweepPlan:
    """A rectangle, how to sweep it, and the moves of the whole tour from home and back."""

    rect: Rectangle
    axis: Axis
    corner: str
    cost: int

    def tour(self, home: tuple[int, int]) -> list[Cell]:
        """The cells flown, home first and last; ``len(tour) - 1 == cost``."""
        sweep = boustrophedon(self.rect, self.axis, self.corner)
        approach = straight_path(home, sweep[0])
        back = straight_path(sweep[-1], home)
        return approach[:-1] + sweep + back[1:]


def tour_costs(
    home: tuple[int, int], tops: np.ndarray, lefts: np.ndarray, height: int, width: int
) -> np.ndarray:
    """Tour moves of every variant for rectangles at ``tops x lefts``: ``(8, n_tops, n_lefts)``.

    Closed form of ``len(SweepPlan.tour(home)) - 1``: the approach to the
    start corner, ``area - 1`` moves of sweep, and the way back from the end
    corner. The sweep ends on the far side across its lines, and along its
    lines on the side it started on when the number of lines is even.
    """
    a, b = home
    top, left = np.meshgrid(tops, lefts, indexing="ij")
    bottom, right = top + height - 1, left + width - 1
    costs = []
    for axis, corner in VARIANTS:
        north, west = corner[0] == "n", corner[1] == "w"
        first_r, first_c = (top if north else bottom), (left if west else right)
        far_r, far_c = (bottom if north else top), (right if west else left)
        if axis == "rows":
            last_r = far_r
            last_c = far_c if height % 2 == 1 else first_c
        else:
            last_c = far_c
            last_r = far_r if width % 2 == 1 else first_r
        approach = np.abs(first_r - a) + np.abs(first_c - b)
        back = np.abs(last_r - a) + np.abs(last_c - b)
        costs.append(approach + height * width - 1 + back)
    return np.stack(costs)


def plan_sweep(
    grid_shape: tuple[int, int],
    home: tuple[int, int],
    energy: int,
    axis: Literal["auto", "rows", "cols"] = "auto",
) -> SweepPlan:
    """The rectangle and sweep of the module docstring's rule."""
    rows, cols = grid_shape
    a, b = home
    allowed = np.array([axis in ("auto", v_axis) for v_axis, _ in VARIANTS])
    # A sweep alone takes area - 1 moves, which bounds the sizes worth trying.
    sizes = [(h, w) for h in range(1, rows + 1) for w in range(1, cols + 1) if h * w - 1 <= energy]
    by_area: dict[int, list[tuple[int, int]]] = {}
    for h, w in sizes:
        by_area.setdefault(h * w, []).append((h, w))
    for area in sorted(by_area, reverse=True):
        best: tuple | None = None
        for h, w in by_area[area]:
            tops = np.arange(max(0, a - h + 1), min(a, rows - h) + 1)
            lefts = np.arange(max(0, b - w + 1), min(b, cols - w) + 1)
            costs = tour_costs(home, tops, lefts, h, w)
            # Twice the offset of the rectangle's centre from home, kept integer.
            off = np.abs(2 * tops[:, None] + h - 1 - 2 * a) + np.abs(
                2 * lefts[None, :] + w - 1 - 2 * b
            )
            for v, i, j in zip(
                *np.nonzero((costs <= energy) & allowed[:, None, None]), strict=True
            ):
                key = (int(off[i, j]), int(costs[v, i, j]), abs(h - w), int(v), h)
                if best is None or key < best[0]:
                    best = (key, Rectangle(int(tops[i]), int(lefts[j]), h, w), VARIANTS[v])
        if best is not None:
            key, rect, (v_axis, corner) = best
            return SweepPlan(rect, v_axis, corner, cost=key[1])
    raise AssertionError("the 1 x 1 rectangle at home always fits")  # pragma: no cover


class SmallLawnmowerParams(BaseModel):
    """Parameters of ``small_lawnmower``."""

    model_config = ConfigDict(extra="forbid")

    axis: Literal["auto", "rows", "cols"] = Field(
        "auto",
        description="sweep lines along rows, columns, or whichever covers the larger rectangle",
    )


class SmallLawnmowerPlanner(GridPlanner):
    """Sweeps the largest rectangle around home that fits the energy, then lands.

    Fitted per mission: ``plan_`` (the ``SweepPlan``), ``tour_`` (its cells)
    and ``tour_pos_`` (index of the current cell in the tour).
    """

    name = "small_lawnmower"
    requires_novelty = False

    def __init__(self, *, axis: Literal["auto", "rows", "cols"] = "auto") -> None:
        self.axis = axis

    def _begin(self, spec: MissionSpec) -> None:
        self.plan_ = plan_sweep(self.grid_.shape, self.home_, int(spec.energy), self.axis)
        self.tour_ = self.plan_.tour(self.home_)
        self.tour_pos_ = 0

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        # The tour fits the energy as a whole, so each of its moves is affordable.
        if self.tour_pos_ + 1 >= len(self.tour_):
            return None
        self.tour_pos_ += 1
        return self.tour_[self.tour_pos_]
