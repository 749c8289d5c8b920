"""``planner``: time per ``step`` of each planner on grids of 10 x 10 to 1000 x 1000 cells.

A mission of ``ENERGY`` moves starts at the grid's centre; the novelty each
step observes comes from a fixed smooth random field over the grid (cell
means and gradients, as the pipeline derives them from heatmaps), and
thresholds are its quartiles. Every step call is timed on its own; the
figure is the median over all steps of ``repeats`` missions, and the ratio
is against the same planner's step on the 10 x 10 grid, timed in the same
process: a step that does not grow with the grid keeps a ratio near 1.

``reset`` (once per mission) is reported apart: it may touch the whole grid
(allocating the visited mask is O(grid) already). The *boxed-in* step, where
every neighbour is visited and the planner searches for the nearest
unvisited cell, is bounded by the energy, not the grid, and is measured
apart too: the drone sits in the middle of a visited disc of radius
``BOX_RADIUS``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from common import ratio
from scipy import ndimage

from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap_planners.big_lawnmower import BigLawnmowerPlanner
from novelmap_planners.ipp import IPPPlanner
from novelmap_planners.oracle import OraclePlanner
from novelmap_planners.random_walk import RandomWalkPlanner
from novelmap_planners.small_lawnmower import SmallLawnmowerPlanner

PLANNERS = {
    "ipp": IPPPlanner,
    "oracle": OraclePlanner,
    "random_walk": RandomWalkPlanner,
    "small_lawnmower": SmallLawnmowerPlanner,
    "big_lawnmower": BigLawnmowerPlanner,
}
GRIDS = (10, 100, 1000)
ENERGY = 60
BOX_RADIUS = 4
#: Planners that search for the nearest unvisited cell when boxed in.
BOXABLE = ("ipp", "random_walk")


def cases(options) -> list[dict]:
    return [{"planner": name} for name in PLANNERS]


def novelty_field(side: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Cell novelty ``(side, side)`` of a smooth random field, and its gradient per cell."""
    field = ndimage.gaussian_filter(rng.standard_normal((side, side)), 2.0, mode="wrap")
    grad = np.stack(np.gradient(field)) if side > 1 else np.zeros((2, side, side))
    return field, grad


def mission_steps(name: str, side: int, seed: int) -> tuple[list[float], float, int]:
    """Per-step seconds of one mission, the reset time and the path length."""
    rng = np.random.default_rng(seed)
    field, grad = novelty_field(side, rng)
    alpha, beta = (float(q) for q in np.quantile(field, [0.25, 0.75]))
    start = Cell(side // 2, side // 2)
    spec = MissionSpec(
        grid_shape=(side, side),
        start=start,
        energy=ENERGY,
        thresholds=(alpha, beta),
        cell_novelty=field,
        rng=np.random.default_rng(seed),
    )
    planner = PLANNERS[name]()
    t0 = time.perf_counter()
    planner.reset(spec)
    reset_s = time.perf_counter() - t0
    here, energy, times = start, ENERGY, []
    while True:
        obs = Observation(
            here, energy, None, float(field[here]), (float(grad[0][here]), float(grad[1][here]))
        )
        t0 = time.perf_counter()
        nxt = planner.step(obs)
        times.append(time.perf_counter() - t0)
        if nxt is None or energy == 0:
            break
        here, energy = nxt, energy - 1
    return times, reset_s, len(times)


def boxed_in_step(name: str, side: int) -> float | None:
    """Seconds of one step from the centre of a visited disc of radius ``BOX_RADIUS``."""
    if name not in BOXABLE or side < 2 * BOX_RADIUS + 3:
        return None
    field = np.zeros((side, side))
    centre = Cell(side // 2, side // 2)
    spec = MissionSpec((side, side), centre, ENERGY, thresholds=(0.0, 1.0), cell_novelty=field)
    planner = PLANNERS[name]()
    planner.reset(spec)
    rows, cols = np.ogrid[:side, :side]
    planner.visited_[np.abs(rows - centre.row) + np.abs(cols - centre.col) <= BOX_RADIUS] = True
    obs = Observation(centre, ENERGY, None, 0.5, (0.0, 0.0))
    t0 = time.perf_counter()
    planner.step(obs)
    return time.perf_counter() - t0


def run(case: dict, options) -> dict:
    name = case["planner"]
    grids = (10, 40) if options.quick else GRIDS
    repeats = 1 if options.quick else max(1, options.repeats // 2)
    out: dict = {"energy": ENERGY, "grids": {}}
    for side in grids:
        mission_steps(name, side, seed=99)  # warm-up: imports, caches
        steps, resets = [], []
        for seed in range(repeats):
            t, reset_s, _ = mission_steps(name, side, seed)
            steps += t
            resets.append(reset_s)
        boxed = [boxed_in_step(name, side) for _ in range(repeats)]
        out["grids"][str(side)] = {
            "step_median_s": statistics.median(steps),
            "step_mean_s": statistics.fmean(steps),
            "step_max_s": max(steps),
            "steps": len(steps),
            "reset_median_s": statistics.median(resets),
            "boxed_in_step_s": statistics.median(boxed) if boxed[0] is not None else None,
        }
    first = out["grids"][str(grids[0])]["step_median_s"]
    for side in grids:
        g = out["grids"][str(side)]
        g["step_vs_smallest_grid"] = ratio(g["step_median_s"], first)
    return out


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    parts = []
    for side, g in row["grids"].items():
        text = f"{side}x{side} step {1e6 * g['step_median_s']:.0f} us (x{g['step_vs_smallest_grid']:.1f})"
        text += f" mean {1e6 * g['step_mean_s']:.0f} us max {1e3 * g['step_max_s']:.2f} ms"
        text += f" reset {1e3 * g['reset_median_s']:.1f} ms"
        if g["boxed_in_step_s"] is not None:
            text += f" boxed {1e3 * g['boxed_in_step_s']:.2f} ms"
        parts.append(text)
    return f"{row['case']['planner']}: " + "; ".join(parts)
