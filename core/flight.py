"""Flying one mission: ask the planner step by step and enforce the rules of the interface.

The drone starts at home (``spec.start``) with ``spec.energy`` moves. After
each observation the planner names the next cell; a move must be to a
4-neighbour inside the grid and must leave enough energy to get home. The
mission ends when the planner returns ``None`` at home, or when the energy is
spent at home. Any broken rule raises ``PlannerError``: a planner bug must not
silently become a different experiment.
"""

from __future__ import annotations

from collections.abc import Callable

from novelmap.errors import PlannerError
from novelmap.grid import manhattan
from novelmap.interfaces import Cell, MissionSpec, Observation, Planner

Observe = Callable[[Cell, int], Observation]
"""Takes the image at a cell, given the energy left, and returns the observation."""


def fly_mission(planner: Planner, spec: MissionSpec, observe: Observe) -> list[Cell]:
    """Run ``planner`` for one mission and return the flown path (home first and last)."""
    rows, cols = spec.grid_shape
    home = Cell(*spec.start)
    if not (0 <= home.row < rows and 0 <= home.col < cols):
        raise PlannerError(f"start cell {tuple(home)} is outside the {rows} x {cols} grid")
    planner.reset(spec)
    here, energy = home, spec.energy
    path = [here]
    name = type(planner).__name__
    while True:
        nxt = planner.step(observe(here, energy))
        if nxt is None:
            if here != home:
                raise PlannerError(
                    f"{name} ended the mission at {tuple(here)}, not at home {tuple(home)}"
                )
            return path
        nxt = Cell(int(nxt[0]), int(nxt[1]))
        if not (0 <= nxt.row < rows and 0 <= nxt.col < cols):
            raise PlannerError(f"{name} left the grid: {tuple(here)} -> {tuple(nxt)}")
        if manhattan(here, nxt) != 1:
            raise PlannerError(
                f"{name} jumped: {tuple(here)} -> {tuple(nxt)} is not a 4-neighbour move"
            )
        if energy < 1 or manhattan(nxt, home) > energy - 1:
            raise PlannerError(
                f"{name} moved to {tuple(nxt)} with {energy} moves left: it could not get home"
            )
        here, energy = nxt, energy - 1
        path.append(here)
        if energy == 0:
            # Out of moves: the rule above guarantees we are home.
            return path


def return_leg_start(path: list[Cell]) -> int:
    """Index where the final shortest way home begins.

    The return leg is the longest suffix of ``path`` along which every move
    brings the drone one step closer to home (``path[0]``). Images taken on it
    are the ones ``missions.collect_return_path: false`` leaves unannotated.
    """
    home = path[0]
    i = len(path) - 1
    while i > 0 and manhattan(path[i - 1], home) == manhattan(path[i], home) + 1:
        i -= 1
    return i
