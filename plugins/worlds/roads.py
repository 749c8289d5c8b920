"""Roads and footpaths: least-cost routes on a coarse lattice, smoothed into curves.

A road is the cheapest 8-connected path on a lattice of ``ROUTE_STEP`` px
nodes whose cost rises near water, on slopes, in forest and along the map
border, so roads bend around the lake and follow flat ground the way real ones
do. The jagged lattice path is then resampled and smoothed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from novelmap_worlds import polylines
from novelmap_worlds.noise import smooth_noise

ROUTE_STEP = 16
#: Lattice moves and their lengths (the other four are the reverse edges).
_MOVES = ((0, 1), (1, 0), (1, 1), (1, -1))


@dataclass(frozen=True)
class Road:
    """A road or footpath: centreline ``points`` ``(n, 2)`` in px (row, col) and width."""

    points: np.ndarray
    width: float
    kind: str  # "main", "branch" or "path"


def lattice_graph(cost: np.ndarray):
    """Undirected graph over the lattice nodes; an edge costs its length times
    the mean cost of its two ends."""
    h, w = cost.shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    for dy, dx in _MOVES:
        ys_a, ys_b = slice(0, h - dy), slice(dy, h)
        xs_a, xs_b = (
            (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
        )
        a, b = idx[ys_a, xs_a].ravel(), idx[ys_b, xs_b].ravel()
        weight = 0.5 * (cost[ys_a, xs_a] + cost[ys_b, xs_b]).ravel() * np.hypot(dy, dx)
        rows.append(a)
        cols.append(b)
        weights.append(weight)
    r, c, wgt = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    return coo_matrix((wgt, (r, c)), shape=(h * w, h * w)).tocsr()


def cheapest_path(graph, shape: tuple[int, int], start: int, goals: np.ndarray) -> list[int]:
    """Node indices from ``start`` to the cheapest-to-reach node in ``goals``."""
    dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    goal = int(goals[np.argmin(dist[goals])])
    path = [goal]
    while path[-1] != start and pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def route_cost(
    rng: np.random.Generator,
    shape: tuple[int, int],
    avoid: np.ndarray,
    forest: np.ndarray,
    slope: np.ndarray,
) -> np.ndarray:
    """Lattice cost from full-resolution masks: ``avoid`` (lake and beach with a
    margin) is nearly forbidden, forest and slopes are dearer, so is the border.
    A smooth random term (fields, property lines: whatever made the surveyor
    swerve) keeps roads on open ground from running dead straight along the lattice."""
    lh, lw = -(-shape[0] // ROUTE_STEP), -(-shape[1] // ROUTE_STEP)

    def to_lattice(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a.astype(np.float32), (lw, lh), interpolation=cv2.INTER_AREA)

    cost = 1.0 + 200.0 * to_lattice(avoid) + 1.5 * to_lattice(forest) + 4.0 * to_lattice(slope)
    cost += 0.8 * (1.0 + np.tanh(smooth_noise(rng, (lh, lw), scale=6.0)))
    border = np.zeros((lh, lw), np.float32)
    border[:2, :] = border[-2:, :] = border[:, :2] = border[:, -2:] = 2.0
    return cost + border


def edge_node(rng: np.random.Generator, lattice: tuple[int, int], side: str) -> tuple[int, int]:
    """A lattice node on one side of the map ("n", "e", "s", "w"), away from the corners."""
    lh, lw = lattice
    if side in "ns":
        col = int(rng.uniform(0.15, 0.85) * (lw - 1))
        return (0 if side == "n" else lh - 1), col
    row = int(rng.uniform(0.15, 0.85) * (lh - 1))
    return row, (0 if side == "w" else lw - 1)


def _to_pixels(nodes: list[int], lattice: tuple[int, int]) -> np.ndarray:
    rc = np.array(np.unravel_index(nodes, lattice), dtype=np.float64).T
    return (rc + 0.5) * ROUTE_STEP


def _run_off_the_edge(points: np.ndarray, side: str, shape: tuple[int, int]) -> np.ndarray:
    """Extend the first point past the map edge on ``side`` so the road leaves the map."""
    y, x = points[0]
    out = {"n": (-40.0, x), "s": (shape[0] + 40.0, x), "w": (y, -40.0), "e": (y, shape[1] + 40.0)}
    return np.vstack([out[side], points])


def smooth_route(
    nodes: list[int], lattice: tuple[int, int], spacing: float = 4.0, sigma_px: float = 40.0
) -> np.ndarray:
    """Lattice nodes to a smooth centreline sampled every ``spacing`` px."""
    pts = polylines.resample(_to_pixels(nodes, lattice), spacing)
    return polylines.smooth(pts, sigma_px / spacing)


def plan_roads(
    rng: np.random.Generator,
    shape: tuple[int, int],
    cost: np.ndarray,
    n_branches: int,
) -> list[Road]:
    """One main road across the map between opposite sides, then ``n_branches``
    roads from other edge points to the nearest point of the network."""
    lattice = cost.shape
    graph = lattice_graph(cost)
    across = ("w", "e") if rng.random() < 0.5 else ("n", "s")
    if rng.random() < 0.5:
        across = across[::-1]
    a, b = (edge_node(rng, lattice, s) for s in across)
    goal = np.array([np.ravel_multi_index(b, lattice)])
    nodes = cheapest_path(graph, lattice, int(np.ravel_multi_index(a, lattice)), goal)
    main = smooth_route(nodes, lattice)
    main = _run_off_the_edge(main, across[0], shape)
    main = _run_off_the_edge(main[::-1], across[1], shape)[::-1]
    roads = [Road(main, width=float(rng.uniform(20, 24)), kind="main")]
    network = list(nodes)
    sides = [s for s in "nesw" if s not in across] + list(across)
    for i in range(n_branches):
        side = sides[i % len(sides)]
        start = int(np.ravel_multi_index(edge_node(rng, lattice, side), lattice))
        branch = cheapest_path(graph, lattice, start, np.array(network))
        if len(branch) < 3:
            continue
        pts = _run_off_the_edge(smooth_route(branch, lattice), side, shape)
        roads.append(Road(pts, width=float(rng.uniform(14, 18)), kind="branch"))
        network.extend(branch)
    return roads


def _longest_run(flags: np.ndarray) -> tuple[int, int]:
    """``(start, length)`` of the longest circular run of True in ``flags``."""
    n = len(flags)
    if flags.all():
        return 0, n
    first_false = int(np.argmin(flags))
    rolled = np.roll(flags, -first_false)
    best, best_start, run, run_start = 0, 0, 0, 0
    for i, f in enumerate(rolled):
        if f:
            if run == 0:
                run_start = i
            run += 1
            if run > best:
                best, best_start = run, run_start
        else:
            run = 0
    return (best_start + first_false) % n, best


def lakeside_path(
    rng: np.random.Generator, shore_distance: np.ndarray, distance: float, min_length: float = 60.0
) -> Road | None:
    """A footpath that follows part of the shore ``distance`` px inland.

    The path is an arc of the iso-distance line around the lake; where that
    line runs along the map border (a lake cut by the edge) it is left out.
    """
    near = (shore_distance < distance).view(np.uint8)
    contours, _ = cv2.findContours(near, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    ring = max(contours, key=len)[:, 0, ::-1].astype(np.float64)  # (row, col)
    h, w = shore_distance.shape
    inside = (ring[:, 0] > 2) & (ring[:, 0] < h - 3) & (ring[:, 1] > 2) & (ring[:, 1] < w - 3)
    start, length = _longest_run(inside)
    ring = np.roll(ring, -start, axis=0)[:length]
    if len(ring) < 4:
        return None
    keep = int(len(ring) * rng.uniform(0.55, 0.8))
    first = (
        int(rng.integers(len(ring) - keep + 1))
        if length < len(inside)
        else int(rng.integers(len(ring)))
    )
    arc = np.roll(ring, -first, axis=0)[:keep]
    pts = polylines.smooth(polylines.resample(arc, 3.0), 6.0)
    if polylines.arc_length(pts)[-1] < min_length:
        return None
    return Road(pts, width=float(rng.uniform(6, 8)), kind="path")
