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
from novelmap.interfaces import Cell, MissionMemory, MissionSpec, Observation, Planner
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


def make_memory(
    grid_shape: tuple[int, int], annotated: np.ndarray, field: np.ndarray | None
) -> MissionMemory:
    """What an earlier mission (mission 1) would leave after annotating ``annotated``:
    the cells' novelty in threshold units of ``field`` and their heatmap gradients."""
    memory = MissionMemory.empty(grid_shape)
    annotated = np.asarray(annotated, dtype=bool)
    novelty, gradient, mission = memory.novelty, memory.gradient, memory.mission
    if field is not None:
        alpha, beta = novelty_thresholds(cell_means(field, grid_shape))
        width = beta - alpha if beta > alpha else 1.0
        for r, c in zip(*np.nonzero(annotated), strict=True):
            heatmap = heatmap_of(field, (r, c))
            novelty[r, c] = (cell_novelty(heatmap) - alpha) / width
            gradient[r, c] = heatmap_gradient(heatmap)
            mission[r, c] = 1
    return MissionMemory(annotated=annotated, novelty=novelty, gradient=gradient, mission=mission)


def make_spec(
    grid_shape: tuple[int, int],
    start: tuple[int, int],
    energy: int,
    field: np.ndarray | None,
    seed: int = 0,
    mission: int = 2,
    annotated: np.ndarray | None = None,
) -> MissionSpec:
    """A mission over ``field`` with quartile thresholds and the map novelty for the oracle;
    with ``annotated`` (a ``grid_shape`` mask) also the memory of the cells annotated before."""
    means = None if field is None else cell_means(field, grid_shape)
    return MissionSpec(
        grid_shape=grid_shape,
        start=Cell(*start),
        energy=energy,
        mission=mission,
        thresholds=None if means is None else novelty_thresholds(means),
        cell_novelty=means,
        rng=np.random.default_rng(seed),
        memory=None if annotated is None else make_memory(grid_shape, annotated, field),
    )


def fly(
    planner: Planner,
    grid_shape: tuple[int, int],
    start: tuple[int, int],
    energy: int,
    field: np.ndarray | None,
    seed: int = 0,
    annotated: np.ndarray | None = None,
) -> list[Cell]:
    spec = make_spec(grid_shape, start, energy, field, seed, annotated=annotated)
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


def revisits_with_fresh_neighbour(
    path: list[Cell], grid_shape, energy: int, known: np.ndarray | None = None
) -> list[int]:
    """Steps that re-fly a cell although an unvisited, affordable neighbour was available;
    ``known`` (a ``grid_shape`` mask) marks cells that count as visited from the start."""
    rows, cols = grid_shape
    home = path[0]
    seen = {path[0]}
    if known is not None:
        seen |= {Cell(int(r), int(c)) for r, c in zip(*np.nonzero(known), strict=True)}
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
