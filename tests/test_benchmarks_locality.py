"""The planners' per-step work is local (issue 8): windowed steps equal whole-grid steps.

``ipp`` builds its potential on the 5 x 5 window around the drone, the
boxed-in search and the oracle's legs on the window the energy can reach.
Each test flies the planner against a reference that does the same on the
whole grid (the oracle's and the route's code before the change; ``ipp``
itself with its window as large as the grid) and checks that both choose
the same cells, on random fields, grids, homes and energies.
"""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.geo.grid import nearest_unvisited
from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap_planners import energy as energy_rules
from novelmap_planners import ipp
from novelmap_planners.ipp import IPPPlanner
from novelmap_planners.oracle import _TIE, OraclePlanner, richest_paths, trace_path


class WholeGridIPP(IPPPlanner):
    """``ipp`` with its window as large as the grid, and the boxed-in route of
    :func:`whole_grid_route`: phi and phi_hat of the whole grid every step."""

    def _choose(self, here, observation):
        with (
            mock.patch.object(ipp, "_REACH", max(self.grid_.shape)),
            mock.patch.object(ipp, "route_to_nearest_unvisited", whole_grid_route),
        ):
            choice = super()._choose(here, observation)
        assert self.window_ == (0, 0) and self.phi_.shape == self.grid_.shape
        return choice


def whole_grid_route(grid, here, home, energy_left, visited):
    """``route_to_nearest_unvisited`` as it was, with masks of the whole grid."""
    if energy_left < 1:
        return None
    blocked = visited | ~energy_rules.reachable_mask(grid.shape, here, home, energy_left)
    max_dist = (energy_left + energy_rules.manhattan(here, home)) // 2
    return nearest_unvisited(grid, here, blocked, max_dist=max_dist)


class WholeGridOracle(OraclePlanner):
    """``oracle`` as it was: every leg planned over the whole grid."""

    def _next_leg(self, here, energy):
        targets = energy_rules.reachable_mask(self.grid_.shape, here, self.home_, energy)
        targets &= ~self.visited_
        if not targets.any():
            return []
        rows, cols = np.indices(self.grid_.shape)
        dist = np.abs(rows - here.row) + np.abs(cols - here.col)
        best, from_row = richest_paths(
            np.where(self.visited_, 0.0, self.values_), here, int(dist[targets].max())
        )
        score = np.where(targets, best / np.maximum(dist, 1), -np.inf)
        tied = np.flatnonzero(score >= score.max() - _TIE)
        goal = np.unravel_index(tied[int(self.rng_.integers(len(tied)))], score.shape)
        return trace_path(from_row, here, (int(goal[0]), int(goal[1])))[1:]


def fly(planner, field: np.ndarray, home: Cell, energy: int, seed: int) -> list[Cell]:
    """Fly one mission on cell novelty ``field``; the gradient is the field's own."""
    grad = np.gradient(field) if min(field.shape) > 1 else (np.zeros_like(field),) * 2
    alpha, beta = np.quantile(field, [0.25, 0.75])
    spec = MissionSpec(
        field.shape, home, energy, thresholds=(float(alpha), float(beta)),
        cell_novelty=field, rng=np.random.default_rng(seed),
    )  # fmt: skip
    planner.reset(spec)
    here, left, path = home, energy, [home]
    while True:
        obs = Observation(here, left, None, float(field[here]), (grad[0][here], grad[1][here]))
        nxt = planner.step(obs)
        if nxt is None:
            return path
        here, left = nxt, left - 1
        path.append(here)


missions = st.tuples(
    st.integers(1, 14),  # rows
    st.integers(1, 14),  # cols
    st.integers(0, 10_000),  # seed
    st.integers(0, 40),  # energy
)


@pytest.mark.parametrize(
    ("windowed", "whole_grid"),
    [(IPPPlanner, WholeGridIPP), (OraclePlanner, WholeGridOracle)],
    ids=["ipp", "oracle"],
)
@settings(max_examples=40, deadline=None)
@given(mission=missions)
def test_windowed_planner_flies_the_whole_grid_path(windowed, whole_grid, mission):
    rows, cols, seed, energy = mission
    rng = np.random.default_rng(seed)
    # Rounded values make exact ties (and so the rng's tie-breaks) common.
    field = np.round(rng.random((rows, cols)) * 4) / 4
    home = Cell(int(rng.integers(rows)), int(rng.integers(cols)))
    expected = fly(whole_grid(), field, home, energy, seed)
    assert fly(windowed(), field, home, energy, seed) == expected


@settings(max_examples=60, deadline=None)
@given(missions, st.floats(0.0, 0.9))
def test_windowed_route_equals_the_whole_grid_route(mission, visited_share):
    rows, cols, seed, energy = mission
    rng = np.random.default_rng(seed)
    grid = energy_rules.Grid(rows, cols)
    visited = rng.random((rows, cols)) < visited_share
    here = (int(rng.integers(rows)), int(rng.integers(cols)))
    home = (int(rng.integers(rows)), int(rng.integers(cols)))
    expected = whole_grid_route(grid, here, home, energy, visited)
    assert energy_rules.route_to_nearest_unvisited(grid, here, home, energy, visited) == expected


def test_a_boxed_in_route_on_a_large_grid_is_found_in_its_window():
    # Home at the centre of 500 x 500; every cell within 3 moves is visited, so the
    # nearest unvisited cell is 4 moves away: north first in N, E, S, W order.
    grid = energy_rules.Grid(500, 500)
    rows, cols = np.ogrid[:500, :500]
    visited = np.abs(rows - 250) + np.abs(cols - 250) <= 3
    route = energy_rules.route_to_nearest_unvisited(grid, (250, 250), (250, 250), 10, visited)
    assert route == [Cell(250 - i, 250) for i in range(5)]


def test_step_towards_goes_rows_first():
    assert energy_rules.step_towards((2, 2), (5, 0)) == Cell(3, 2)
    assert energy_rules.step_towards((5, 2), (5, 0)) == Cell(5, 1)
    assert energy_rules.step_towards((5, 0), (5, 0)) is None
