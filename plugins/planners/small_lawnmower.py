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

Earlier missions' strips (``avoid_annotated``, on by default): when the
mission's memory marks cells as annotated, the area stays the one the rule
above picks, but the candidates widen to every rectangle of that area (any
height x width) that contains home or lies next to it (home one move outside
an edge), whose tour fits the energy. The one whose tour flies the fewest
distinct annotated cells wins; ties go to a rectangle containing home, then
to the order above (so without annotated cells the choice is the plain
rule's). Without memory, or with nothing annotated, the plain rule decides.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import Cell, Configurable, MissionSpec, Observation, PlannerTags, straight_path
from novelmap_planners.base import GridPlanner
from novelmap_planners.sweeps import CORNERS, Axis, Rectangle, boustrophedon, sweep_ends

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
    annotated: np.ndarray | None = None,
) -> SweepPlan:
    """The rectangle and sweep of the module docstring's rule; ``annotated``
    (``grid_shape`` booleans, or ``None``) marks the cells earlier missions annotated."""
    plan = _largest_sweep(grid_shape, home, energy, axis)
    if annotated is None:
        return plan
    annotated = np.asarray(annotated, dtype=bool)
    if annotated.shape != tuple(grid_shape):
        raise ValueError(
            f"annotated cells: expected a {tuple(grid_shape)} mask, got shape {annotated.shape}"
        )
    if not annotated.any():
        return plan
    return _least_annotated_sweep(grid_shape, home, energy, axis, plan.rect.area, annotated)


def _allowed(axis: str) -> np.ndarray:
    return np.array([axis in ("auto", v_axis) for v_axis, _ in VARIANTS])


def _offsets(tops: np.ndarray, lefts: np.ndarray, h: int, w: int, home: tuple[int, int]):
    """Twice the offset of each rectangle's centre from home, kept integer."""
    a, b = home
    return np.abs(2 * tops[:, None] + h - 1 - 2 * a) + np.abs(2 * lefts[None, :] + w - 1 - 2 * b)


def _largest_sweep(
    grid_shape: tuple[int, int], home: tuple[int, int], energy: int, axis: str
) -> SweepPlan:
    """The plain rule: the largest rectangle containing home whose tour fits."""
    rows, cols = grid_shape
    a, b = home
    allowed = _allowed(axis)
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
            off = _offsets(tops, lefts, h, w, home)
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


def _least_annotated_sweep(
    grid_shape: tuple[int, int],
    home: tuple[int, int],
    energy: int,
    axis: str,
    area: int,
    annotated: np.ndarray,
) -> SweepPlan:
    """Among rectangles of ``area`` containing or next to home whose tour fits, the
    one whose tour flies the fewest annotated cells (module docstring)."""
    rows, cols = grid_shape
    a, b = home
    allowed = _allowed(axis)
    # Annotated cells of any rectangle in O(1): a zero-padded 2-D cumulative sum.
    total = np.zeros((rows + 1, cols + 1), dtype=np.int64)
    total[1:, 1:] = annotated.astype(np.int64).cumsum(axis=0).cumsum(axis=1)
    best: tuple | None = None
    for h in range(1, rows + 1):
        w = area // h
        if h * w != area or w > cols:
            continue
        # Rectangles with home inside or in the ring of cells around them.
        tops = np.arange(max(0, a - h), min(a + 1, rows - h) + 1)
        lefts = np.arange(max(0, b - w), min(b + 1, cols - w) + 1)
        costs = tour_costs(home, tops, lefts, h, w)
        off = _offsets(tops, lefts, h, w, home)
        gap_r = np.maximum(0, np.maximum(tops - a, a - (tops + h - 1)))
        gap_c = np.maximum(0, np.maximum(lefts - b, b - (lefts + w - 1)))
        gap = gap_r[:, None] + gap_c[None, :]
        inside = (
            total[tops[:, None] + h, lefts[None, :] + w]
            - total[tops[:, None], lefts[None, :] + w]
            - total[tops[:, None] + h, lefts[None, :]]
            + total[tops[:, None], lefts[None, :]]
        )
        fits = (costs <= energy) & allowed[:, None, None] & (gap <= 1)[None]
        for v, i, j in zip(*np.nonzero(fits), strict=True):
            rect = Rectangle(int(tops[i]), int(lefts[j]), h, w)
            flown = int(inside[i, j])
            if gap[i, j]:
                flown += _annotated_outside(rect, VARIANTS[v], home, annotated)
            key = (
                flown,
                int(gap[i, j]),
                int(off[i, j]),
                int(costs[v, i, j]),
                abs(h - w),
                int(v),
                h,
            )
            if best is None or key < best[0]:
                best = (key, rect, VARIANTS[v])
    assert best is not None, "the plain rule's rectangle is a candidate"
    key, rect, (v_axis, corner) = best
    return SweepPlan(rect, v_axis, corner, cost=key[3])


def _annotated_outside(
    rect: Rectangle, variant: tuple[Axis, str], home: tuple[int, int], annotated: np.ndarray
) -> int:
    """Distinct annotated cells the tour flies outside ``rect`` (its approach and return)."""
    first, last = sweep_ends(rect, *variant)
    outside = {
        c for c in straight_path(home, first) + straight_path(last, home) if not rect.contains(c)
    }
    return sum(1 for c in outside if annotated[c])


class SmallLawnmowerParams(BaseModel):
    """Parameters of ``small_lawnmower``."""

    model_config = ConfigDict(extra="forbid")

    axis: Literal["auto", "rows", "cols"] = Field(
        "auto",
        description="sweep lines along rows, columns, or whichever covers the larger rectangle",
    )
    avoid_annotated: bool = Field(
        True,
        description="among rectangles of the same area containing or next to home, sweep the "
        "one that re-flies the fewest cells earlier missions annotated; false: the largest "
        "rectangle centred on home, whatever was flown before",
    )


class SmallLawnmowerPlanner(Configurable, GridPlanner):
    """Sweeps the largest rectangle around home that fits the energy, then lands.

    Fitted per mission: ``plan_`` (the ``SweepPlan``), ``tour_`` (its cells)
    and ``tour_pos_`` (index of the current cell in the tour).
    """

    tags = PlannerTags(role="baseline")
    name = "small_lawnmower"

    Params = SmallLawnmowerParams

    def _begin(self, spec: MissionSpec) -> None:
        memory = spec.memory if self.avoid_annotated else None
        annotated = None if memory is None else memory.annotated
        self.plan_ = plan_sweep(
            self.grid_.shape, self.home_, int(spec.energy), self.axis, annotated=annotated
        )
        self.tour_ = self.plan_.tour(self.home_)
        self.tour_pos_ = 0

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        # The tour fits the energy as a whole, so each of its moves is affordable.
        if self.tour_pos_ + 1 >= len(self.tour_):
            return None
        self.tour_pos_ += 1
        return self.tour_[self.tour_pos_]
