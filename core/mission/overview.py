"""Step *overview*: a pass at altitude before the low flight, paid from the same battery,
and the coarse map it gives every planner (``missions.overview``).

Footprint. At altitude ``k`` one image covers a block of ``k x k`` cells.
Blocks are aligned to the grid: block ``(i, j)`` holds the cells
``(i*k .. i*k+k-1, j*k .. j*k+k-1)``, cut at the grid's edges. The drone
climbs at home and images home's block, flies from block to block imaging
each, comes back over home's block and descends at home.

Energy, in moves of the mission's battery (``missions.energy``):

* a move at altitude between neighbouring blocks flies ``k`` cells: ``k`` moves
  (blocks farther apart: ``k`` times their Manhattan distance in blocks);
* the climb and the descent together: ``k - 1`` moves. A camera with a 90 degree
  field of view sees a footprint twice its altitude, so a footprint of ``k``
  cells flies ``(k - 1) / 2`` cells higher than a footprint of one; climbing
  and descending that height cost a move per cell of height each, as flying
  it level would.

The pass visits blocks nearest first (Manhattan distance in blocks from the
block it is over, ties in row-major order), taking each block only while the
cap (``missions.overview.energy``, default half the mission's energy) still
pays for flying there, back to home's block and the climb and descent. The
low flight gets what the pass left: ``missions.energy`` minus the pass's energy.

Resolution. The image of a block is the block at ``1/k`` resolution: the mean
of every ``k x k`` pixels, so a block of ``k`` cells of ``S`` px becomes one
image of ``S`` px (with ``missions.margin`` ``m``, the block's footprint widened by
``k * m`` px becomes ``S + 2m`` px, the size of a cell's image); what lies
outside the map is black. The estimator scores it like any cell's image:
a low-resolution view, each patch of its heatmap ``k`` times more ground.
Each cell of the block gets the mean of the heatmap's patches over it (the
heatmap repeated ``k`` times along each axis, then cut into the block's
``k x k`` cells, so any ``k`` works).

The coarse map (``MissionMemory.overview``): every cell the passes so far saw
(``when: first``, mission 1's pass, its images kept and rescored by every new
model; ``when: every``, the passes of every mission so far), scored with the
current model, in threshold units of the seen cells' own quantiles
(``evaluation.quantiles``): a low-resolution view has a scale of its own,
which the full-resolution alpha and beta do not measure. NaN where no pass
saw; ``None`` without a model (mission 1) or without an overview. It is
computed at the start of every mission from the model and the config alone,
so a resumed run computes what the uninterrupted one did.

With ``missions.plan_on: acquisition`` the coarse value is the acquisition
rule's instead (``AcquisitionRule.cell_values``, a rule that values each
cell): each seen cell not in the pool as a low-resolution view of its own
(``low_res_view``: its pixels averaged ``k x k`` at a time and repeated back
to the cell's size, what its share of the block's image holds), the
candidates' novelty unknown; the pool's cells are worth nothing (NaN). The
same quantiles make its threshold units.

The pass's images are never annotated and never candidates: nothing of the
pass enters the pool, and the mission's record counts its energy and images
(``overview_energy``, ``overview_images``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from novelmap.config import overview_energy_cap
from novelmap.geo.grid import Grid, manhattan
from novelmap.interfaces import Cell, MapData
from novelmap.mission.base import Components, MissionState, OverviewPass
from novelmap.mission.calibration import novelty_thresholds
from novelmap.mission.plan import acquisition_values, candidates_from_map
from novelmap.mission.starts import mission_start


def block_shape(grid_shape: tuple[int, int], altitude: int) -> tuple[int, int]:
    """Blocks of ``altitude x altitude`` cells over the grid, the last ones cut."""
    rows, cols = grid_shape
    return -(-rows // altitude), -(-cols // altitude)


def block_cells(block: tuple[int, int], altitude: int, grid_shape: tuple[int, int]) -> list[Cell]:
    """The grid cells of ``block``, row by row."""
    k, (rows, cols) = altitude, grid_shape
    return [
        Cell(r, c)
        for r in range(block[0] * k, min((block[0] + 1) * k, rows))
        for c in range(block[1] * k, min((block[1] + 1) * k, cols))
    ]


def block_tour(
    grid_shape: tuple[int, int], home: tuple[int, int], altitude: int, cap: int
) -> OverviewPass:
    """The pass from ``home`` within ``cap`` moves (module docstring): blocks nearest first."""
    k = altitude
    shape = block_shape(grid_shape, k)
    start = Cell(home[0] // k, home[1] // k)
    blocks, here = [start], start
    spent = k - 1  # the climb and the descent
    left = [Cell(r, c) for r in range(shape[0]) for c in range(shape[1]) if (r, c) != start]
    while left:
        left.sort(key=lambda b: manhattan(b, here))  # stable: ties stay row-major
        nxt = next(
            (b for b in left if spent + k * (manhattan(here, b) + manhattan(b, start)) <= cap),
            None,
        )
        if nxt is None:
            break
        spent += k * manhattan(here, nxt)
        blocks.append(nxt)
        left.remove(nxt)
        here = nxt
    spent += k * manhattan(here, start)
    return OverviewPass(tuple(blocks), spent, k)


def mission_pass(parts: Components, mission: int) -> OverviewPass | None:
    """The pass mission ``mission`` flies, or None (no overview; ``when: first`` after mission 1)."""
    cfg = parts.config.missions
    if cfg.overview is None or (cfg.overview.when == "first" and mission != 1):
        return None
    home = mission_start(cfg.start, cfg.fixed_start, parts.grid.shape, mission)
    cap = overview_energy_cap(cfg.overview, cfg.energy)
    return block_tour(parts.grid.shape, home, cfg.overview.altitude, cap)


def block_image(grid: Grid, survey: MapData, block: tuple[int, int], altitude: int) -> np.ndarray:
    """The image at altitude over ``block``: its footprint (margin included) at 1/k resolution."""
    k = altitude
    # The blocks are the cells of a grid k times coarser, its margin k times wider.
    blocks = Grid(*block_shape(grid.shape, k), grid.cell_size * k, grid.margin * k)
    full = blocks.cell_image(survey, block)
    side = full.shape[0] // k
    return full.reshape(side, k, side, k, -1).mean(axis=(1, 3)).astype(np.float32)


def heatmap_cells(heat: np.ndarray, altitude: int) -> np.ndarray:
    """``(k, k)``: each cell's mean of the heatmap patches over it (module docstring)."""
    k = altitude
    h, w = heat.shape
    fine = np.repeat(np.repeat(np.asarray(heat, dtype=np.float64), k, axis=0), k, axis=1)
    return fine.reshape(k, h, k, w).mean(axis=(1, 3))


def overview_map(parts: Components, state: MissionState, mission: int) -> np.ndarray | None:
    """The coarse map before mission ``mission``'s low flight (module docstring)."""
    cfg = parts.config
    if cfg.missions.overview is None or state.thresholds is None:
        return None
    k = cfg.missions.overview.altitude
    flown = [mission_pass(parts, m) for m in range(1, mission + 1)]
    blocks = list(dict.fromkeys(b for p in flown if p is not None for b in p.blocks))
    if cfg.missions.plan_on == "acquisition":
        raw = rule_values(parts, state, blocks, mission)
    else:
        raw = novelty_values(parts, blocks, k)
    return coarse_units(raw, cfg.evaluation.quantiles)


def novelty_values(parts: Components, blocks: list[Cell], k: int) -> np.ndarray:
    """Each seen cell's novelty: the heatmap of its block's image over it (module docstring)."""
    cfg = parts.config
    raw = np.full(parts.grid.shape, np.nan)
    batch = cfg.evaluation.batch_size
    for i in range(0, len(blocks), batch):
        chunk = blocks[i : i + batch]
        images = np.stack([block_image(parts.grid, parts.world.survey, b, k) for b in chunk])
        firsts = [Cell(b[0] * k, b[1] * k) for b in chunk]
        for block, heat in zip(chunk, parts.score(images, firsts), strict=True):
            values = heatmap_cells(heat, k)
            for cell in block_cells(block, k, parts.grid.shape):
                raw[cell] = values[cell[0] - block[0] * k, cell[1] - block[1] * k]
    return raw


def low_res_view(image: np.ndarray, altitude: int) -> np.ndarray:
    """A cell's image as the pass saw it: the mean of every ``k x k`` pixels, each
    repeated ``k x k`` times back to the cell's size (a side not divisible by ``k``
    is padded with black first, then cut)."""
    k, (h, w, bands) = altitude, image.shape
    padded = np.zeros((-(-h // k) * k, -(-w // k) * k, bands), dtype=np.float64)
    padded[:h, :w] = image
    small = padded.reshape(padded.shape[0] // k, k, padded.shape[1] // k, k, bands).mean(
        axis=(1, 3)
    )
    return np.repeat(np.repeat(small, k, axis=0), k, axis=1)[:h, :w].astype(np.float32)


def rule_values(
    parts: Components, state: MissionState, blocks: list[Cell], mission: int
) -> np.ndarray:
    """With ``missions.plan_on: acquisition``: the rule's value of each seen cell not in
    the pool, on the cells' low-resolution views (``low_res_view``; the pool's cells
    are worth nothing, NaN)."""
    k, grid, survey = parts.config.missions.overview.altitude, parts.grid, parts.world.survey
    annotated = state.annotated()
    seen = [c for b in blocks for c in block_cells(b, k, grid.shape) if not annotated[c]]
    raw = np.full(grid.shape, np.nan)
    if not seen:
        return raw
    unknown = np.full(len(seen), np.nan)  # the full-resolution novelty is the oracle's
    unknown.flags.writeable = False
    candidates = dataclasses.replace(
        candidates_from_map(parts, state, seen, mission),
        novelty=unknown,
        read_images=lambda cells: np.stack(
            [low_res_view(grid.cell_image(survey, c), k) for c in cells]
        ),
    )
    values = acquisition_values(parts, candidates, seen, mission)
    rows, cols = zip(*seen, strict=True)
    raw[list(rows), list(cols)] = values
    return raw


def coarse_units(raw: np.ndarray, quantiles: tuple[float, float]) -> np.ndarray:
    """``raw`` in threshold units of its own finite cells' quantiles; all NaN stays NaN."""
    raw = np.where(np.isfinite(raw), raw, np.nan)
    if not np.isfinite(raw).any():
        return raw
    alpha, beta = novelty_thresholds(raw, quantiles)
    return (raw - alpha) / (beta - alpha if beta > alpha else 1.0)


def before_flight(
    parts: Components, state: MissionState, mission: int
) -> tuple[MissionState, OverviewPass | None, int]:
    """The overview's part of mission ``mission``: the state with the coarse map the
    planner will see, the pass flown (None: none), and the energy left for the low flight."""
    flown = mission_pass(parts, mission)
    state = state.replace(overview=overview_map(parts, state, mission))
    energy = parts.config.missions.energy - (flown.energy if flown is not None else 0)
    return state, flown, energy
