"""Properties every planner keeps over random grids, fields, budgets and starts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_planners import (
    PLANNERS,
    blob_field,
    check_path,
    fly,
    random_field,
    revisits_with_fresh_neighbour,
)

from novelmap.errors import UserError
from novelmap.interfaces import Cell, MissionSpec, Observation

#: Planners that count the cells earlier missions annotated as visited (ipp's
#: ``memory_annotated``, on by default): "something new" leaves those out.
READS_ANNOTATED = {"ipp"}


@st.composite
def missions(draw):
    rows, cols = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    start = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    energy = draw(st.integers(0, 60))
    seed = draw(st.integers(0, 2**16))
    kind = draw(st.sampled_from(["noise", "blob", "flat"]))
    if kind == "noise":
        field = random_field((rows, cols), seed)
    elif kind == "blob":
        centre = (draw(st.floats(0, rows - 1)), draw(st.floats(0, cols - 1)))
        field = blob_field(
            (rows, cols), centre, sigma=draw(st.floats(0.5, 4.0)), noise=0.05, seed=seed
        )
    else:  # every cell equally novel: alpha == beta, every choice a tie
        field = np.full((rows * 8, cols * 8), 0.3)
    # What earlier missions annotated: nothing known (no memory), or a random mask.
    memory = draw(st.sampled_from(["none", "empty", "mask", "strip"]))
    annotated = None if memory == "none" else np.zeros((rows, cols), dtype=bool)
    if memory == "mask":
        annotated = np.random.default_rng(seed + 1).random((rows, cols)) < draw(
            st.floats(0.05, 0.95)
        )
    elif memory == "strip":  # an earlier strip through home
        r0 = draw(st.integers(max(0, start[0] - 3), start[0]))
        annotated[r0 : r0 + draw(st.integers(1, 4)), :] = True
    return (rows, cols), start, energy, field, seed, annotated


@pytest.mark.parametrize("name", sorted(PLANNERS))
@settings(max_examples=40, deadline=None)
@given(mission=missions())
def test_every_planner_keeps_the_rules_and_is_deterministic(name, mission):
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
    check_path(path, grid_shape, start, energy)
    assert path == fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)


@pytest.mark.parametrize("name", ["ipp", "random_walk"])
@settings(max_examples=40, deadline=None)
@given(mission=missions())
def test_no_revisit_while_an_unvisited_neighbour_is_affordable(name, mission):
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(PLANNERS[name](), grid_shape, start, energy, field, seed, annotated)
    known = annotated if name in READS_ANNOTATED else None
    assert revisits_with_fresh_neighbour(path, grid_shape, energy, known) == []


@pytest.mark.parametrize("name", ["ipp", "random_walk", "oracle"])
@settings(max_examples=25, deadline=None)
@given(mission=missions())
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
    assert PLANNERS["ipp"].requires_novelty and not PLANNERS["ipp"].uses_map_novelty
    assert PLANNERS["oracle"].requires_novelty and PLANNERS["oracle"].uses_map_novelty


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
