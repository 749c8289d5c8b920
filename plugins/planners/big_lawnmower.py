"""``big_lawnmower``: one boustrophedon over the whole site, continued mission after mission.

The rule: the sweep order is fixed the first time the planner sees a grid, a
boustrophedon over every cell from the corner nearest to that first mission's
start (ties in N-W, N-E, S-E, S-W order), or from a fixed ``corner``. Each
mission flies from home on a straight path to the next unflown cell of the
sweep (taking images on the way, as always), follows the sweep for as long as
the next sweep cell is affordable, then flies home. The next mission goes on
where this one stopped: ``next_index_`` survives ``reset``. A mission that
completes the sweep flies home and ends; the next one starts a new pass from
the first cell (re-flying the site rather than idling). If the next sweep cell
is out of reach of a mission's energy, that mission flies towards it for as
far as it can and back, and the sweep does not move on.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    Cell,
    Configurable,
    MissionSpec,
    Observation,
    PlannerTags,
    UserError,
    manhattan,
)
from novelmap_planners.base import GridPlanner
from novelmap_planners.energy import can_afford, step_towards
from novelmap_planners.sweeps import CORNERS, Rectangle, boustrophedon


def nearest_corner(rect: Rectangle, cell: tuple[int, int]) -> str:
    """The name of the corner of ``rect`` closest to ``cell``; ties in ``CORNERS`` order."""
    return min(CORNERS, key=lambda name: manhattan(rect.corner(name), cell))


class BigLawnmowerParams(BaseModel):
    """Parameters of ``big_lawnmower``."""

    model_config = ConfigDict(extra="forbid")

    axis: Literal["rows", "cols"] = Field(
        "rows", description="sweep lines along rows (east-west) or columns (north-south)"
    )
    corner: Literal["nearest", "nw", "ne", "se", "sw"] = Field(
        "nearest", description="corner the sweep starts in; 'nearest' to the first mission's start"
    )


class BigLawnmowerPlanner(Configurable, GridPlanner):
    """Covers the whole site line by line over as many missions as it takes.

    State kept across missions: ``sweep_`` (the cell order), ``sweep_shape_``
    (the grid it was built for; a different grid starts a new sweep),
    ``sweep_corner_`` (where it starts), ``next_index_`` (the next sweep cell
    to fly) and ``passes_`` (completed sweeps of the site). ``state_dict``
    saves all but the cell order, which is rebuilt from the rest.
    """

    tags = PlannerTags(role="baseline")
    name = "big_lawnmower"

    Params = BigLawnmowerParams

    def _begin(self, spec: MissionSpec) -> None:
        if getattr(self, "sweep_shape_", None) != self.grid_.shape:
            site = Rectangle(0, 0, *self.grid_.shape)
            corner = nearest_corner(site, self.home_) if self.corner == "nearest" else self.corner
            self._start_sweep(self.grid_.shape, corner, next_index=0, passes=0)

    def _start_sweep(self, shape: tuple[int, int], corner: str, next_index: int, passes: int):
        self.sweep_ = boustrophedon(Rectangle(0, 0, *shape), self.axis, corner)
        self.sweep_shape_ = shape
        self.sweep_corner_ = corner
        self.next_index_ = next_index
        self.passes_ = passes

    def state_dict(self) -> dict:
        """Where the sweep stands: ``{}`` before the first mission."""
        if not hasattr(self, "sweep_"):
            return {}
        return {
            "grid_shape": list(self.sweep_shape_),
            "axis": self.axis,
            "corner": self.sweep_corner_,
            "next_index": self.next_index_,
            "passes": self.passes_,
        }

    def load_state_dict(self, state: dict) -> None:
        if not state:
            return
        try:
            rows, cols = (int(v) for v in state["grid_shape"])
            axis, corner = state["axis"], state["corner"]
            next_index, passes = int(state["next_index"]), int(state["passes"])
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(
                f"big_lawnmower state: expected grid_shape, axis, corner, next_index and "
                f"passes, got {state!r} ({exc})"
            ) from exc
        if axis != self.axis:
            raise UserError(
                f"big_lawnmower state: saved with axis {axis!r}, this planner sweeps {self.axis!r}"
            )
        if corner not in CORNERS or rows < 1 or cols < 1 or not 0 <= next_index < rows * cols:
            raise UserError(
                f"big_lawnmower state: corner {corner!r}, grid {rows} x {cols} and next index "
                f"{next_index} do not describe a sweep"
            )
        self._start_sweep((rows, cols), corner, next_index, passes)

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        if here == self.sweep_[self.next_index_]:
            self.next_index_ += 1
            if self.next_index_ == len(self.sweep_):
                self.next_index_ = 0
                self.passes_ += 1
                return None
        # Sweep cells follow each other, so on the sweep this is the next one;
        # off the sweep it is the next cell of the approach.
        move = step_towards(here, self.sweep_[self.next_index_])
        return move if can_afford(move, self.home_, observation.energy_left) else None
