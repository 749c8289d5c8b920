"""Flying one mission: ask the planner step by step and enforce the rules of the interface.

The drone starts at home (``spec.start``) with ``spec.energy`` moves. After
each observation the planner names the next cell; a move must be to a
4-neighbour inside the grid and must leave enough energy to get home. The
mission ends when the planner returns ``None`` at home, or when the energy is
spent at home. Any broken rule raises ``PlannerError``: a planner bug must not
silently become a different experiment. ``step()`` must return ``None`` or a
``(row, col)`` sequence of two integers (Python or numpy; not bools, floats or
strings). An exception a planner raises in ``reset()`` or ``step()`` becomes a
``PluginError`` chained from it; exceptions raised by ``observe`` (the novelty
estimator's scoring) pass unchanged, since they are not the planner's.

``Flight`` holds these rules for one mission, one observation at a time;
``fly_mission`` (the pipeline) and the planner service (``novelmap.serve``,
one HTTP request per image) both drive it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from novelmap.errors import PlannerError
from novelmap.geo.grid import manhattan
from novelmap.interfaces import Cell, MissionSpec, Observation, Planner
from novelmap.plugin_checks import guard, short_repr

Observe = Callable[[Cell, int], Observation]
"""Takes the image at a cell, given the energy left, and returns the observation."""

_EXPECTED = "expected a (row, col) cell of two integers or None"


def _is_int(value: Any) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def as_cell(value: Any) -> Cell | None:
    """The cell a planner's ``step()`` returned, or ``None``; a ``ValueError``
    naming the rule when it is neither."""
    if value is None:
        return None
    kind = type(value).__name__
    is_sequence = isinstance(value, Sequence) and not isinstance(value, str | bytes | bytearray)
    is_vector = isinstance(value, np.ndarray) and value.ndim == 1
    if not (is_sequence or is_vector):
        raise ValueError(f"step() returned {short_repr(value)} ({kind}); {_EXPECTED}")
    if len(value) != 2:
        raise ValueError(
            f"step() returned {short_repr(value)} ({kind} of {len(value)} items); {_EXPECTED}"
        )
    bad = [v for v in value if not _is_int(v)]
    if bad:
        raise ValueError(
            f"step() returned {short_repr(value)} ({kind} holding {type(bad[0]).__name__}); "
            f"{_EXPECTED}"
        )
    return Cell(int(value[0]), int(value[1]))


class Flight:
    """One mission under the rules, step by step: the home, the energy left and the path.

    ``start(spec)`` resets the planner and puts the drone at home;
    ``advance(observation)`` hands the observation at the current cell to the
    planner and returns the checked next cell, or ``None`` when the planner
    ends the mission at home. Once :attr:`over` is true (ended at home, or the
    move just returned spent the last unit of energy and leads home) the
    flight takes no more observations. ``fly_mission`` is a loop over it, and
    the planner service (``novelmap.serve``) drives the same object one HTTP
    request at a time, so both enforce exactly the same rules.

    A broken rule raises ``PlannerError`` and leaves the flight where it was.
    """

    def __init__(self, planner: Planner, name: str | None = None) -> None:
        self.planner, self.name = planner, name
        self.prefix = "" if name else f"{type(planner).__name__} "
        self.spec: MissionSpec | None = None
        self.home = self.here = Cell(0, 0)
        self.energy = 0
        self.path: list[Cell] = []
        self.over = False

    def _fault(self, message: str) -> PlannerError:
        return PlannerError(self.prefix + message, plugin=self.name)

    def start(self, spec: MissionSpec) -> Cell:
        """Reset the planner for ``spec`` and return home, the first cell to observe."""
        rows, cols = spec.grid_shape
        home = Cell(*spec.start)
        if not (0 <= home.row < rows and 0 <= home.col < cols):
            # The pipeline checks the configured start first; this is the last line of defence.
            raise PlannerError(f"start cell {tuple(home)} is outside the {rows} x {cols} grid")
        with guard(self.name, self.prefix + "reset()"):
            self.planner.reset(spec)
        self.spec, self.home, self.here, self.energy = spec, home, home, spec.energy
        self.path, self.over = [home], False
        return home

    def advance(self, observation: Observation) -> Cell | None:
        """The planner's next cell after ``observation`` (taken at :attr:`here`), checked.

        Returns ``None`` when the mission ends at home; otherwise the drone has
        moved there (it is the new :attr:`here`, one unit of energy spent).
        """
        if self.spec is None or self.over:
            raise RuntimeError("the flight is over" if self.over else "start() the flight first")
        rows, cols = self.spec.grid_shape
        here, home, energy = self.here, self.home, self.energy
        with guard(self.name, self.prefix + "step()"):
            returned = self.planner.step(observation)
        try:
            nxt = as_cell(returned)
        except ValueError as exc:
            raise self._fault(str(exc)) from None
        if nxt is None:
            if here != home:
                raise self._fault(f"ended the mission at {tuple(here)}, not at home {tuple(home)}")
            self.over = True
            return None
        if not (0 <= nxt.row < rows and 0 <= nxt.col < cols):
            raise self._fault(f"left the grid: {tuple(here)} -> {tuple(nxt)}")
        if manhattan(here, nxt) != 1:
            raise self._fault(f"jumped: {tuple(here)} -> {tuple(nxt)} is not a 4-neighbour move")
        if energy < 1 or manhattan(nxt, home) > energy - 1:
            raise self._fault(
                f"moved to {tuple(nxt)} with {energy} moves left: it could not get home"
            )
        self.here, self.energy = nxt, energy - 1
        self.path.append(nxt)
        # Out of moves: the rule above guarantees the move leads home.
        self.over = self.energy == 0
        return nxt


def fly_mission(
    planner: Planner, spec: MissionSpec, observe: Observe, name: str | None = None
) -> list[Cell]:
    """Run ``planner`` for one mission and return the flown path (home first and last).

    ``name`` labels the planner in errors, e.g. ``"planner plugin 'ipp'
    (distribution 'novelmap')"`` (``plugin_checks.plugin_label``): it becomes
    the ``plugin`` of the ``PlannerError``/``PluginError`` raised. Without it,
    messages start with the planner's class name.
    """
    flight = Flight(planner, name)
    flight.start(spec)
    while not flight.over:
        flight.advance(observe(flight.here, flight.energy))
    return flight.path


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
