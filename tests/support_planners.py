"""Fixtures for the planner tests: novelty fields, a fake camera, missions and path checks.

A novelty field is a patch-wise map of the whole site, ``(rows * P, cols * P)``
with ``P = PATCHES``; the heatmap of a cell is its ``P x P`` block, and the
observation carries the mean and gradient the pipeline would derive from it.
"""

from __future__ import annotations

import numpy as np

from novelmap.calibration import novelty_thresholds
from novelmap.flight import fly_mission
from novelmap.grid import manhattan
from novelmap.heatmap import cell_novelty, heatmap_gradient
from novelmap.interfaces import Cell, MissionSpec, Observation, Planner
from novelmap_planners.big_lawnmower import BigLawnmowerPlanner
from novelmap_planners.ipp import IPPPlanner
from novelmap_planners.oracle import OraclePlanner
from novelmap_planners.random_walk import RandomWalkPlanner
from novelmap_planners.small_lawnmower import SmallLawnmowerPlanner

PATCHES = 8

PLANNERS = {
    "ipp": IPPPlanner,
    "big_lawnmower": BigLawnmowerPlanner,
    "small_lawnmower": SmallLawnmowerPlanner,
    "random_walk": RandomWalkPlanner,
    "oracle": OraclePlanner,
}


def blob_field(
    grid_shape: tuple[int, int],
    centre: tuple[float, float],
    sigma: float,
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """A smooth Gaussian bump of novelty (in cell units) on a zero background, plus noise."""
    rows, cols = grid_shape
    y, x = np.indices((rows * PATCHES, cols * PATCHES))
    # Patch centres in cell coordinates, so ``centre`` is a (row, col) of the grid.
    yc, xc = (y + 0.5) / PATCHES - 0.5, (x + 0.5) / PATCHES - 0.5
    field = np.exp(-((yc - centre[0]) ** 2 + (xc - centre[1]) ** 2) / (2 * sigma**2))
    if noise:
        field = field + noise * np.random.default_rng(seed).standard_normal(field.shape)
    return field


def random_field(grid_shape: tuple[int, int], seed: int) -> np.ndarray:
    """White noise, a patch field where every heatmap has some random gradient."""
    rows, cols = grid_shape
    return np.random.default_rng(seed).random((rows * PATCHES, cols * PATCHES))


def heatmap_of(field: np.ndarray, cell: tuple[int, int]) -> np.ndarray:
    r, c = cell
    return field[r * PATCHES : (r + 1) * PATCHES, c * PATCHES : (c + 1) * PATCHES]


def cell_means(field: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    rows, cols = grid_shape
    return field.reshape(rows, PATCHES, cols, PATCHES).mean(axis=(1, 3))


def make_observe(field: np.ndarray | None):
    """The fake camera: the observation at a cell, from ``field`` (or none without a model)."""

    def observe(cell: Cell, energy_left: int) -> Observation:
        if field is None:
            return Observation(cell=cell, energy_left=energy_left)
        heatmap = heatmap_of(field, cell)
        return Observation(
            cell=cell,
            energy_left=energy_left,
            heatmap=heatmap,
            novelty=cell_novelty(heatmap),
            gradient=heatmap_gradient(heatmap),
        )

    return observe


def make_spec(
    grid_shape: tuple[int, int],
    start: tuple[int, int],
    energy: int,
    field: np.ndarray | None,
    seed: int = 0,
    mission: int = 2,
) -> MissionSpec:
    """A mission over ``field`` with quartile thresholds and the map novelty for the oracle."""
    means = None if field is None else cell_means(field, grid_shape)
    return MissionSpec(
        grid_shape=grid_shape,
        start=Cell(*start),
        energy=energy,
        mission=mission,
        thresholds=None if means is None else novelty_thresholds(means),
        cell_novelty=means,
        rng=np.random.default_rng(seed),
    )


def fly(
    planner: Planner,
    grid_shape: tuple[int, int],
    start: tuple[int, int],
    energy: int,
    field: np.ndarray | None,
    seed: int = 0,
) -> list[Cell]:
    spec = make_spec(grid_shape, start, energy, field, seed)
    return fly_mission(planner, spec, make_observe(field))


def check_path(path: list[Cell], grid_shape: tuple[int, int], start: tuple[int, int], energy: int):
    """Assert the rules of a mission on a flown path, independently of ``fly_mission``."""
    rows, cols = grid_shape
    assert path[0] == start and path[-1] == start, "starts and ends at home"
    assert len(path) - 1 <= energy, "never more moves than the energy"
    for r, c in path:
        assert 0 <= r < rows and 0 <= c < cols, "stays on the grid"
    for i, (a, b) in enumerate(zip(path, path[1:], strict=False)):
        assert manhattan(a, b) == 1, "4-connected"
        assert manhattan(b, start) <= energy - (i + 1), "can always get home"


def revisits_with_fresh_neighbour(path: list[Cell], grid_shape, energy: int) -> list[int]:
    """Steps that re-fly a cell although an unvisited, affordable neighbour was available."""
    rows, cols = grid_shape
    home = path[0]
    seen = {path[0]}
    bad = []
    for i, (here, nxt) in enumerate(zip(path, path[1:], strict=False)):
        left = energy - i
        if nxt in seen:
            for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
                n = (here[0] + dr, here[1] + dc)
                on_grid = 0 <= n[0] < rows and 0 <= n[1] < cols
                if on_grid and n not in seen and manhattan(n, home) <= left - 1:
                    bad.append(i)
                    break
        seen.add(nxt)
    return bad
