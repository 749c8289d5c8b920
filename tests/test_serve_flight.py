"""``flight.Flight``: the mission rules one observation at a time, as the planner service uses them."""

from __future__ import annotations

import pytest
from support_planners import Scripted, small_spec

from novelmap.errors import PlannerError
from novelmap.interfaces import Cell, Observation
from novelmap.mission.flight import Flight, fly_mission


def test_step_by_step_is_the_same_flight_as_fly_mission():
    moves = [(1, 2), (2, 2), (2, 1), (1, 1)]
    flight = Flight(Scripted(moves))
    here, seen = flight.start(small_spec(energy=6)), []
    while not flight.over:
        seen.append((here, flight.energy))
        here = flight.advance(Observation(here, flight.energy))
    observed = []
    path = fly_mission(
        Scripted(moves),
        small_spec(energy=6),
        lambda cell, energy: observed.append((cell, energy)) or Observation(cell, energy),
    )
    assert flight.path == path == [(1, 1), (1, 2), (2, 2), (2, 1), (1, 1)]
    assert seen == observed  # the same cells observed with the same energy left
    assert here is None  # the planner ended it at home


def test_the_last_unit_of_energy_leads_home_and_ends_the_flight():
    flight = Flight(Scripted([(0, 1), (1, 1), (0, 1)]))
    flight.start(small_spec(energy=2))
    assert flight.advance(Observation(Cell(1, 1), 2)) == (0, 1) and not flight.over
    assert flight.advance(Observation(Cell(0, 1), 1)) == (1, 1) and flight.over
    assert flight.energy == 0
    with pytest.raises(RuntimeError, match="over"):
        flight.advance(Observation(Cell(1, 1), 0))


def test_a_broken_rule_leaves_the_flight_where_it_was():
    flight = Flight(Scripted([(1, 2), (2, 0)]), name="planner plugin 'scripted' (distribution 't')")
    flight.start(small_spec())
    flight.advance(Observation(Cell(1, 1), 4))
    with pytest.raises(PlannerError, match=r"jumped: \(1, 2\) -> \(2, 0\)") as info:
        flight.advance(Observation(Cell(1, 2), 3))
    assert info.value.plugin == "planner plugin 'scripted' (distribution 't')"
    assert (flight.here, flight.energy, flight.path) == ((1, 2), 3, [(1, 1), (1, 2)])
    assert not flight.over


def test_a_flight_must_be_started_and_start_on_the_grid():
    with pytest.raises(RuntimeError, match="start"):
        Flight(Scripted([])).advance(Observation(Cell(0, 0), 1))
    with pytest.raises(PlannerError, match="outside the 3 x 3 grid"):
        Flight(Scripted([])).start(small_spec(start=(3, 0)))
