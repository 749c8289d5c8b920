"""Properties every planner keeps over random grids, fields, budgets and starts.

The generic rules (grid, moves, energy, home, determinism, state, memory) are
also the conformance kit's planner checks (``novelmap.testing``); here they
run on larger missions, with the properties only some built-ins promise.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from support_planners import (
    PLANNERS,
    check_path,
    fly,
    make_observe,
    make_spec,
    missions,
    revisits_with_fresh_neighbour,
)

from novelmap.errors import UserError
from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap.testing.flights import record_flight

#: Planners that count the cells earlier missions annotated as visited (ipp's
#: ``memory_annotated``, on by default): "something new" leaves those out.
READS_ANNOTATED = {"ipp"}
#: Larger grids and energies than the conformance kit's own checks draw
#: (tests/test_conformance.py runs those on every built-in planner).
MISSIONS = missions(max_side=12, max_energy=60)


@pytest.mark.parametrize("name", sorted(PLANNERS))
@settings(max_examples=40, deadline=None)
@given(mission=MISSIONS)
def test_every_planner_keeps_the_rules_and_is_deterministic(name, mission):
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
    check_path(path, grid_shape, start, energy)
    assert path == fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)


@pytest.mark.parametrize("name", ["ipp", "random_walk"])
@settings(max_examples=40, deadline=None)
@given(mission=MISSIONS)
def test_no_revisit_while_an_unvisited_neighbour_is_affordable(name, mission):
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
    known = annotated if name in READS_ANNOTATED else None
    assert revisits_with_fresh_neighbour(path, grid_shape, energy, known) == []


@pytest.mark.parametrize("name", ["ipp", "random_walk", "oracle"])
@settings(max_examples=25, deadline=None)
@given(mission=MISSIONS)
def test_exploring_planners_use_their_energy_while_there_is_something_new(name, mission):
    # They land with moves to spare only when no unflown cell is within out-and-back reach.
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
    left = energy - (len(path) - 1)
    rows, cols = grid_shape
    unflown = {(r, c) for r in range(rows) for c in range(cols)} - set(path)
    if name in READS_ANNOTATED and annotated is not None:
        unflown = {c for c in unflown if not annotated[c]}
    assert all(2 * (abs(r - start[0]) + abs(c - start[1])) > left for r, c in unflown)


@pytest.mark.parametrize("name", ["big_lawnmower", "small_lawnmower", "random_walk"])
def test_planners_without_a_model_fly_without_novelty(name):
    planner = PLANNERS[name]()
    assert not planner.requires_novelty
    path = fly(planner, (5, 5), (2, 2), 12, field=None)
    check_path(path, (5, 5), (2, 2), 12)


def test_novelty_flags():
    ipp, oracle = PLANNERS["ipp"].tags, PLANNERS["oracle"].tags
    assert ipp.requires_novelty and not ipp.uses_map_novelty
    assert oracle.requires_novelty and oracle.uses_map_novelty


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_bad_missions_are_user_errors(name):
    planner = PLANNERS[name]()
    with pytest.raises(UserError, match=r"energy must be an integer >= 0 moves, got -1"):
        planner.reset(MissionSpec(grid_shape=(3, 3), start=Cell(0, 0), energy=-1))
    with pytest.raises(UserError, match=r"start cell \(3, 0\) is outside the 3 x 3 grid"):
        planner.reset(MissionSpec(grid_shape=(3, 3), start=Cell(3, 0), energy=4))


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_step_before_reset_is_a_programming_error(name):
    with pytest.raises(RuntimeError, match="call reset"):
        PLANNERS[name]().step(Observation(cell=Cell(0, 0), energy_left=3))


@pytest.mark.parametrize("name", sorted(PLANNERS))
@settings(max_examples=15, deadline=None)
@given(mission=MISSIONS)
def test_the_kits_unenforced_flight_is_the_hosts_flight(name, mission):
    # The kit checks each rule on record_flight; for a planner that keeps the rules it
    # must fly exactly what fly_mission flies, or the kit would check another flight.
    grid_shape, start, energy, field, seed, annotated = mission
    spec = make_spec(grid_shape, start, energy, field, seed, annotated=annotated)
    trace = record_flight(PLANNERS[name](), spec, make_observe(field))
    assert trace.stopped is None
    assert trace.path == fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
