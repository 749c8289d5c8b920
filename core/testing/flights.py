"""A flight simulator for planner tests: novelty fields, a fake camera, missions and path rules.

A novelty field is a patch-wise map of the whole site, ``(rows * P, cols * P)``
with ``P = PATCHES``; the heatmap of a cell is its ``P x P`` block, and the
observation carries the mean and gradient the pipeline would derive from it.

:func:`fly` flies a mission under the host's own rules (``novelmap.mission.flight``);
:func:`record_flight` flies it without enforcing them, mirroring only when the
host stops asking, so that each rule can be checked on its own.
:func:`missions` draws random missions with hypothesis.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from hypothesis import strategies as st

from novelmap.geo.grid import manhattan
from novelmap.interfaces import DIRECTIONS, Cell, MissionMemory, MissionSpec, Observation, Planner
from novelmap.mission.calibration import novelty_thresholds
from novelmap.mission.flight import as_cell, fly_mission
from novelmap.mission.heatmap import cell_novelty, heatmap_gradient

PATCHES = 8

Observe = Callable[[Cell, int], Observation]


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
    values = np.exp(-((yc - centre[0]) ** 2 + (xc - centre[1]) ** 2) / (2 * sigma**2))
    if noise:
        values = values + noise * np.random.default_rng(seed).standard_normal(values.shape)
    return values


def random_field(grid_shape: tuple[int, int], seed: int) -> np.ndarray:
    """White noise, a patch field where every heatmap has some random gradient."""
    rows, cols = grid_shape
    return np.random.default_rng(seed).random((rows * PATCHES, cols * PATCHES))


def heatmap_of(field: np.ndarray, cell: tuple[int, int]) -> np.ndarray:
    """The ``PATCHES x PATCHES`` heatmap of ``cell`` in a field."""
    r, c = cell
    return field[r * PATCHES : (r + 1) * PATCHES, c * PATCHES : (c + 1) * PATCHES]


def cell_means(field: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Every cell's novelty D (its heatmap's mean), ``(rows, cols)``."""
    rows, cols = grid_shape
    return field.reshape(rows, PATCHES, cols, PATCHES).mean(axis=(1, 3))


def make_observe(field: np.ndarray | None) -> Observe:
    """The fake camera: the observation at a cell, from a field (or none without a model)."""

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
    the cells' novelty in threshold units of the field and their heatmap gradients."""
    memory = MissionMemory.empty(grid_shape)
    annotated = np.asarray(annotated, dtype=bool)
    novelty, gradient, mission = memory.novelty, memory.gradient, memory.mission
    if field is not None:
        thresholds = novelty_thresholds(cell_means(field, grid_shape))
        for r, c in zip(*np.nonzero(annotated), strict=True):
            heatmap = heatmap_of(field, (r, c))
            novelty[r, c] = MissionMemory.threshold_units(cell_novelty(heatmap), thresholds)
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
    *,
    map_novelty: bool = True,
    readonly: bool = False,
) -> MissionSpec:
    """A mission over a field with quartile thresholds; with ``annotated`` (a
    ``grid_shape`` mask) also the memory of the cells annotated before.

    ``map_novelty`` hands every cell's novelty (``cell_novelty``) over, as the
    pipeline does only for planners with ``uses_map_novelty``; ``readonly``
    makes the memory read-only, as the pipeline hands it.
    """
    means = None if field is None else cell_means(field, grid_shape)
    memory = None if annotated is None else make_memory(grid_shape, annotated, field)
    if memory is not None and readonly:
        memory = memory.copy(readonly=True)
    return MissionSpec(
        grid_shape=grid_shape,
        start=Cell(*start),
        energy=energy,
        mission=mission,
        thresholds=None if means is None else novelty_thresholds(means),
        cell_novelty=means if map_novelty else None,
        rng=np.random.default_rng(seed),
        memory=memory,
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
    """Fly one mission under the host's rules (``fly_mission``) and return the path."""
    spec = make_spec(grid_shape, start, energy, field, seed, annotated=annotated)
    return fly_mission(planner, spec, make_observe(field))


def check_path(
    path: list[Cell], grid_shape: tuple[int, int], start: tuple[int, int], energy: int
) -> None:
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
    path: list[Cell], grid_shape: tuple[int, int], energy: int, known: np.ndarray | None = None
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
            for d in DIRECTIONS:
                n = (here[0] + d.row, here[1] + d.col)
                on_grid = 0 <= n[0] < rows and 0 <= n[1] < cols
                if on_grid and n not in seen and manhattan(n, home) <= left - 1:
                    bad.append(i)
                    break
        seen.add(nxt)
    return bad


@dataclass
class Trace:
    """A mission as the planner flew it, rules unenforced (see :func:`record_flight`).

    ``path`` starts at home; ``energy_before[i]`` is the energy left when the
    planner chose ``path[i + 1]``. ``ended`` is true when ``step()`` returned
    ``None``; ``stopped`` says why recording ended otherwise early (a cell
    off the grid, or a value that is no cell).
    """

    home: Cell
    grid_shape: tuple[int, int]
    energy: int
    path: list[Cell] = dataclasses.field(default_factory=list)
    energy_before: list[int] = dataclasses.field(default_factory=list)
    ended: bool = False
    stopped: str | None = None

    @property
    def moves(self) -> list[tuple[Cell, Cell]]:
        return list(zip(self.path, self.path[1:], strict=False))

    def where(self) -> str:
        """The mission, for messages."""
        rows, cols = self.grid_shape
        return (
            f"on a {rows} x {cols} grid from home {tuple(self.home)} with energy {self.energy}, "
            f"path {[tuple(c) for c in self.path[:30]]}{' ...' if len(self.path) > 30 else ''}"
        )


def record_flight(planner: Planner, spec: MissionSpec, observe: Observe) -> Trace:
    """Fly ``planner`` like the host but without enforcing its rules, and return the trace.

    As in ``novelmap.mission.flight``: ``reset(spec)``, then ``step()`` with the
    observation at the current cell, until it returns ``None`` or a move has
    spent the last unit of energy (the host then stops calling ``step()``).
    A move off the grid, or a value that is no cell, ends the recording.
    """
    home = Cell(*spec.start)
    trace = Trace(home, tuple(spec.grid_shape), spec.energy, [home])
    rows, cols = spec.grid_shape
    planner.reset(spec)
    here, energy = home, spec.energy
    while True:
        returned: Any = planner.step(observe(here, energy))
        try:
            nxt = as_cell(returned)
        except ValueError as exc:
            trace.stopped = str(exc)
            return trace
        if nxt is None:
            trace.ended = True
            return trace
        trace.path.append(nxt)
        trace.energy_before.append(energy)
        if not (0 <= nxt.row < rows and 0 <= nxt.col < cols):
            trace.stopped = f"left the grid: {tuple(here)} -> {tuple(nxt)}"
            return trace
        here, energy = nxt, energy - 1
        if energy <= 0:
            return trace


class Mission(NamedTuple):
    """A drawn mission: grid, home, energy, novelty field (``None``: no model), seed, and
    the cells earlier missions annotated (``None``: no memory)."""

    grid_shape: tuple[int, int]
    start: tuple[int, int]
    energy: int
    field: np.ndarray | None
    seed: int
    annotated: np.ndarray | None


@st.composite
def missions(
    draw: st.DrawFn, max_side: int = 8, max_energy: int = 30, novelty: bool = True
) -> Mission:
    """Random missions: grids up to ``max_side`` cells a side, energies up to ``max_energy``,
    a noise, blob or flat novelty field (none without ``novelty``), and no memory, an
    empty one, a random mask or a strip through home as what earlier missions annotated."""
    rows, cols = draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    start = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    energy = draw(st.integers(0, max_energy))
    seed = draw(st.integers(0, 2**16))
    kind = draw(st.sampled_from(["noise", "blob", "flat"])) if novelty else "none"
    values: np.ndarray | None = None
    if kind == "noise":
        values = random_field((rows, cols), seed)
    elif kind == "blob":
        centre = (draw(st.floats(0, rows - 1)), draw(st.floats(0, cols - 1)))
        values = blob_field(
            (rows, cols), centre, sigma=draw(st.floats(0.5, 4.0)), noise=0.05, seed=seed
        )
    elif kind == "flat":  # every cell equally novel: alpha == beta, every choice a tie
        values = np.full((rows * PATCHES, cols * PATCHES), 0.3)
    memory = draw(st.sampled_from(["none", "empty", "mask", "strip"]))
    annotated = None if memory == "none" else np.zeros((rows, cols), dtype=bool)
    if memory == "mask":
        share = draw(st.floats(0.05, 0.95))
        annotated = np.random.default_rng(seed + 1).random((rows, cols)) < share
    elif memory == "strip":  # an earlier strip through home
        r0 = draw(st.integers(max(0, start[0] - 3), start[0]))
        annotated[r0 : r0 + draw(st.integers(1, 4)), :] = True
    return Mission((rows, cols), start, energy, values, seed, annotated)
