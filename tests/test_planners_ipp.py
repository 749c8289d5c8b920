"""The ipp planner: every branch of Algorithm 1 by hand on small grids, then its behaviour."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support_planners import PLANNERS, blob_field, cell_means, fly, make_spec

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap_planners.ipp import (
    IPPPlanner,
    add_forward_penalty,
    border_penalty_map,
    box_smooth,
    lowest,
    potential,
    push_gradient,
    regime,
    temporary_potential,
)

RNG = np.random.default_rng(0)


def next_cell(phi, cell, novelty, gradient=(0.0, 0.0), prev_novelty=None, heading=None):
    """The neighbour Algorithm 1 picks from a given potential (alpha = 0, beta = 1)."""
    phi_hat = temporary_potential(
        np.asarray(phi, dtype=float),
        cell,
        novelty,
        gradient,
        alpha=0.0,
        beta=1.0,
        prev_novelty=prev_novelty,
        heading=heading,
        gradient_gain=1.0,
        forward_penalty=1.0,
    )
    return lowest(phi_hat, Grid(*np.shape(phi)).neighbours(cell), RNG)


# -- the pure pieces -------------------------------------------------------------


def test_regime_boundaries_belong_to_the_lower_branch():
    assert regime(-1.0, 0.0, 1.0) == "low"
    assert regime(0.0, 0.0, 1.0) == "low"
    assert regime(0.5, 0.0, 1.0) == "medium"
    assert regime(1.0, 0.0, 1.0) == "medium"
    assert regime(1.01, 0.0, 1.0) == "high"


def test_border_penalty_ramps_down_from_the_edge():
    expected = np.array(
        [
            [0.5, 0.5, 0.5, 0.5, 0.5],
            [0.5, 0.25, 0.25, 0.25, 0.5],
            [0.5, 0.25, 0.0, 0.25, 0.5],
            [0.5, 0.25, 0.25, 0.25, 0.5],
            [0.5, 0.5, 0.5, 0.5, 0.5],
        ]
    )
    np.testing.assert_allclose(border_penalty_map((5, 5), 0.5, 2), expected)
    np.testing.assert_allclose(border_penalty_map((5, 5), 0.5, 0), np.zeros((5, 5)))


def test_potential_makes_novel_cells_low_and_penalised_cells_high():
    novelty = np.array([[2.0, 0.5], [0.5, -1.0]])
    visited = np.array([[True, False], [False, False]])
    border = np.array([[0.0, 0.5], [0.0, 0.0]])
    np.testing.assert_allclose(potential(novelty, visited, border, 1.0), [[-1.0, 0.0], [-0.5, 1.0]])


def test_box_smooth_averages_only_cells_inside_the_grid():
    phi = np.arange(9.0).reshape(3, 3)
    smooth = box_smooth(phi)
    assert smooth[0, 0] == pytest.approx((0 + 1 + 3 + 4) / 4)
    assert smooth[0, 1] == pytest.approx((0 + 1 + 2 + 3 + 4 + 5) / 6)
    assert smooth[1, 1] == pytest.approx(4.0)
    np.testing.assert_allclose(box_smooth(np.full((4, 2), 3.0)), np.full((4, 2), 3.0))


def test_push_gradient_pulls_the_neighbours_the_gradient_points_at():
    pushed = push_gradient(np.zeros((3, 3)), (1, 1), (1.0, 1.0), gain=2.0)
    s = 2.0 / math.sqrt(2.0)
    np.testing.assert_allclose(pushed, [[0, 0, 0], [0, 0, -s], [0, -s, 0]])
    # The gradient's length does not matter, only its direction.
    np.testing.assert_allclose(push_gradient(np.zeros((3, 3)), (1, 1), (0, 7.0), 1.0)[1, 2], -1.0)
    np.testing.assert_array_equal(push_gradient(np.ones((3, 3)), (1, 1), (0, 0), 1.0), 1.0)
    np.testing.assert_array_equal(push_gradient(np.ones((3, 3)), (1, 1), (np.nan, 1), 1.0), 1.0)


def test_forward_penalty_lands_straight_ahead_and_nowhere_off_the_grid():
    out = add_forward_penalty(np.zeros((2, 3)), (0, 1), (0, 1), 1.5)
    np.testing.assert_allclose(out, [[0, 0, 1.5], [0, 0, 0]])
    np.testing.assert_array_equal(add_forward_penalty(np.zeros((2, 3)), (0, 2), (0, 1), 1.5), 0)


# -- every branch: given a potential, a novelty and a gradient, the next cell --------

FLAT = np.zeros((5, 5))


def test_low_novelty_leaves_the_potential_alone():
    phi = FLAT.copy()
    phi[2, 1] = -0.3  # W is the most attractive neighbour of (2, 2)
    # The gradient points north, but in the low regime it is ignored.
    assert next_cell(phi, (2, 2), novelty=-0.5, gradient=(-1.0, 0.0)) == Cell(2, 1)


@pytest.mark.parametrize(
    ("gradient", "expected"),
    [
        ((-1.0, 0.0), Cell(1, 2)),  # north (negative d_row)
        ((0.0, 1.0), Cell(2, 3)),  # east
        ((1.0, 0.0), Cell(3, 2)),  # south
        ((0.0, -1.0), Cell(2, 1)),  # west
        ((0.3, -1.0), Cell(2, 1)),  # mostly west, a little south
    ],
)
def test_medium_novelty_follows_the_gradient(gradient, expected):
    assert next_cell(FLAT, (2, 2), novelty=0.5, gradient=gradient) == expected


def test_medium_gradient_overcomes_a_small_preference():
    phi = FLAT.copy()
    phi[2, 1] = -0.3
    assert next_cell(phi, (2, 2), novelty=0.5, gradient=(0.0, 1.0)) == Cell(2, 3)


def test_high_novelty_smoothing_changes_the_choice():
    # W is the lowest neighbour of (1, 2), but E sits next to a very novel column.
    phi = np.zeros((3, 5))
    phi[1, 1] = -1.0
    phi[1, 3] = -0.8
    phi[:, 4] = -3.0
    assert next_cell(phi, (1, 2), novelty=0.5) == Cell(1, 1)  # medium, no gradient
    # Smoothed: E = (-0.8 - 9) / 9 = -1.09, W = -1 / 9, N = S = -1.8 / 6.
    assert next_cell(phi, (1, 2), novelty=1.5) == Cell(1, 3)


@pytest.mark.parametrize("novelty", [0.5, -0.5])  # medium and low after a novel cell
def test_leaving_a_novel_region_penalises_going_straight_on(novelty):
    phi = np.array([[9.0, 0.3, 9.0], [0.2, 0.0, 0.0], [9.0, 0.3, 9.0]])
    heading = (0, 1)  # E is the best cell ahead, straight on from the west
    assert next_cell(phi, (1, 1), novelty, prev_novelty=0.8, heading=heading) == Cell(1, 2)
    assert next_cell(phi, (1, 1), novelty, prev_novelty=2.0, heading=heading) == Cell(1, 0)


def test_no_forward_penalty_while_still_in_the_novel_region():
    phi = np.zeros((3, 3))
    phi_hat = temporary_potential(
        phi, (1, 1), 1.5, (0, 0), alpha=0, beta=1, prev_novelty=2.0, heading=(0, 1),
        gradient_gain=1.0, forward_penalty=1.0,
    )  # fmt: skip
    np.testing.assert_allclose(phi_hat, box_smooth(phi))


def test_ties_are_broken_by_the_rng_reproducibly():
    candidates = Grid(3, 3).neighbours((1, 1))
    picks = [lowest(np.zeros((3, 3)), candidates, np.random.default_rng(s)) for s in range(40)]
    again = [lowest(np.zeros((3, 3)), candidates, np.random.default_rng(s)) for s in range(40)]
    assert picks == again
    assert set(picks) == set(candidates)


# -- the planner, observation by observation ------------------------------------------


def start(planner, grid_shape, home, energy=20, thresholds=(0.0, 1.0), seed=0):
    planner.reset(
        MissionSpec(
            grid_shape=grid_shape,
            start=Cell(*home),
            energy=energy,
            thresholds=thresholds,
            rng=np.random.default_rng(seed),
        )
    )
    return planner


def observe(cell, energy, novelty, gradient=(0.0, 0.0)):
    return Observation(cell=Cell(*cell), energy_left=energy, novelty=novelty, gradient=gradient)


def test_planner_low_keeps_off_the_border_medium_follows_the_gradient():
    # Home (1, 2) of 5 x 5: N is on the edge (+0.5), E and W one in (+0.25), S inside.
    low = start(IPPPlanner(), (5, 5), (1, 2))
    assert low.step(observe((1, 2), 20, novelty=-1.0, gradient=(-1.0, 0.0))) == Cell(2, 2)
    medium = start(IPPPlanner(), (5, 5), (1, 2))
    assert medium.step(observe((1, 2), 20, novelty=0.5, gradient=(-1.0, 0.0))) == Cell(0, 2)


def test_planner_measures_novelty_in_threshold_units():
    planner = start(IPPPlanner(), (5, 5), (2, 2), thresholds=(10.0, 30.0))
    # 20 is halfway between alpha and beta: medium, so the gradient decides.
    assert planner.step(observe((2, 2), 20, novelty=20.0, gradient=(0.0, -4.0))) == Cell(2, 1)
    assert planner.novelty_[2, 2] == pytest.approx(0.5)
    assert planner.novelty_[0, 0] == pytest.approx(0.5)  # unseen: initial_novelty


def test_planner_high_smooths_its_potential():
    planner = start(IPPPlanner(), (4, 4), (1, 1))
    planner.step(observe((1, 1), 20, novelty=3.0))
    np.testing.assert_allclose(planner.phi_hat_, box_smooth(planner.phi_))


def test_planner_turns_away_when_it_leaves_a_novel_region():
    def two_steps(first_novelty):
        planner = start(IPPPlanner(gradient_gain=0.5, border_penalty=0.0), (3, 5), (1, 1))
        planner.visited_[[0, 2, 1], [1, 1, 0]] = True  # only E is open from home
        assert planner.step(observe((1, 1), 20, novelty=first_novelty)) == Cell(1, 2)
        # Rising novelty lies east and a little south.
        return planner.step(observe((1, 2), 19, novelty=0.5, gradient=(0.2, 1.0)))

    assert two_steps(first_novelty=0.5) == Cell(1, 3)  # still inside: follow the gradient
    # After a novel cell: E costs -0.5 - 0.49 + 1, S only -0.5 - 0.098.
    assert two_steps(first_novelty=2.0) == Cell(2, 2)


def test_planner_boxed_in_takes_the_shortest_route_to_the_nearest_unvisited_cell():
    planner = start(IPPPlanner(), (5, 5), (2, 2))
    planner.visited_[[1, 2, 3, 2], [2, 3, 2, 1]] = True
    # Breadth-first in N, E, S, W order finds (0, 2) through (1, 2) first.
    assert planner.step(observe((2, 2), 20, novelty=0.5, gradient=(1.0, 0.0))) == Cell(1, 2)


def test_planner_goes_home_when_nothing_unvisited_is_in_reach():
    planner = start(IPPPlanner(), (1, 4), (0, 0), energy=4)
    path = [planner.step(observe((0, 0), 4, 0.5))]
    path.append(planner.step(observe(path[-1], 3, 0.5)))
    path.append(planner.step(observe(path[-1], 2, 0.5)))  # (0, 2): only homeward now
    path.append(planner.step(observe(path[-1], 1, 0.5)))
    assert path == [Cell(0, 1), Cell(0, 2), Cell(0, 1), Cell(0, 0)]
    assert planner.step(observe((0, 0), 0, 0.5)) is None


def test_planner_treats_a_nan_reading_as_an_unseen_cell():
    planner = start(IPPPlanner(initial_novelty=0.25), (3, 3), (1, 1))
    planner.step(observe((1, 1), 20, novelty=float("nan"), gradient=(float("nan"), 0.0)))
    assert planner.novelty_[1, 1] == pytest.approx(0.25)


def test_planner_needs_thresholds_and_novelty():
    with pytest.raises(UserError, match="no novelty thresholds"):
        start(IPPPlanner(), (3, 3), (0, 0), thresholds=None)
    with pytest.raises(UserError, match=r"alpha <= beta, got \(2.0, 1.0\)"):
        start(IPPPlanner(), (3, 3), (0, 0), thresholds=(2.0, 1.0))
    planner = start(IPPPlanner(), (3, 3), (0, 0))
    with pytest.raises(UserError, match=r"observation at \(0, 0\) has no novelty"):
        planner.step(Observation(cell=Cell(0, 0), energy_left=5))


def test_planner_with_equal_thresholds_still_flies():
    path = fly(IPPPlanner(), (4, 4), (0, 0), 10, np.zeros((32, 32)))
    assert path[0] == path[-1] == Cell(0, 0) and len(path) == 11


def test_state_does_not_leak_from_one_mission_into_the_next():
    grid, field = (8, 8), blob_field((8, 8), (3, 5), 1.5)
    planner = IPPPlanner()
    fly(planner, grid, (6, 1), 30, field, seed=1)
    again = fly(planner, grid, (6, 1), 30, field, seed=1)
    assert again == fly(IPPPlanner(), grid, (6, 1), 30, field, seed=1)


# -- behaviour on a smooth field with a novel blob -------------------------------------


def collected(path, means):
    return float(sum(means[c] for c in set(path)))


def test_ipp_is_drawn_into_the_novel_blob():
    grid, home, energy = (16, 16), (12, 3), 60
    field = blob_field(grid, (5, 10), 2.5)
    means = cell_means(field, grid)
    alpha, beta = make_spec(grid, home, energy, field).thresholds
    gains = {
        name: np.mean(
            [collected(fly(cls(), grid, home, energy, field, s), means) for s in range(5)]
        )
        for name, cls in PLANNERS.items()
        if name in ("ipp", "random_walk", "oracle")
    }
    assert gains["ipp"] > 2 * gains["random_walk"]
    assert gains["ipp"] > 0.75 * gains["oracle"]
    path = fly(IPPPlanner(), grid, home, energy, field, seed=0)
    novel = [c for c in set(path) if means[c] > beta]
    assert len(novel) >= 0.4 * len(set(path))
    # Once inside the blob the drone stays there: the first novel cell comes
    # early and the drone leaves the novel region at most a few times.
    inside = [means[c] > beta for c in path]
    first = inside.index(True)
    exits = sum(a and not b for a, b in zip(inside, inside[1:], strict=False))
    assert first <= 20 and exits <= 4
    assert alpha < beta
