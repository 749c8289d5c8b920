"""``realtime``: one planner step with a 1M-vector labelled pool, against the 100 ms budget.

One step is what the pipeline does per image in flight: embed the cell with
the default FCN, search the 64 patch vectors' 20 nearest neighbours in the
pool (``KNNNovelty.score``), take the heatmap's mean and gradient, and let
``ipp`` choose the next cell. The pool holds 1,000,000 conv5_1-sized
vectors (D = 64, clustered as in ``bench_knn``; the search cost depends on
the pool's size and list balance, not on where the vectors came from), in an
IVF index (nlist = 1000) and, with ``--hnsw-max-pool`` >= the pool, an HNSW
graph. The baseline in the same process is the exact torch search of the
same pool, and the budget is 100 ms per step (real time at one image per
0.1 s; a drone takes far fewer).
"""

from __future__ import annotations

import statistics
import time

import faiss  # noqa: F401  (imported before run.py sets the thread counts)
import numpy as np
from bench_knn import clustered_vectors
from common import ratio, timed, timed_once
from textured import N_CLASSES, random_pool, textured_map

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MissionSpec, Observation
from novelmap.mission.heatmap import cell_novelty, heatmap_gradient
from novelmap_novelty_knn.estimator import KNNNovelty
from novelmap_novelty_knn.search import build_index
from novelmap_planners.ipp import IPPPlanner
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

BUDGET_S = 0.100


def cases(options) -> list[dict]:
    if options.quick:
        return [{"pool": 20_000, "nlist": 64, "backends": ["faiss_ivf", "torch"]}]
    backends = ["faiss_ivf", "torch"]
    if options.hnsw_max_pool >= 1_000_000:
        backends.insert(1, "faiss_hnsw")
    return [{"pool": 1_000_000, "nlist": 1000, "backends": backends}]


def fly_steps(knn: KNNNovelty, data, grid: Grid, steps: int) -> dict:
    """Time ``steps`` pipeline steps of ``ipp`` with ``knn`` scoring, phase by phase."""
    home = Cell(grid.rows // 2, grid.cols // 2)
    planner = IPPPlanner()
    planner.reset(MissionSpec(grid.shape, home, steps + 2, thresholds=(0.2, 0.4)))
    here, left = home, steps + 2
    phases = {"camera_s": [], "score_s": [], "heatmap_s": [], "planner_s": [], "step_s": []}
    for _ in range(steps):
        t0 = time.perf_counter()
        image = grid.cell_image(data, here)[None]
        t1 = time.perf_counter()
        heat = knn.score(image, [here])[0]
        t2 = time.perf_counter()
        obs = Observation(here, left, heat, cell_novelty(heat), heatmap_gradient(heat))
        t3 = time.perf_counter()
        nxt = planner.step(obs)
        t4 = time.perf_counter()
        for key, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0), strict=True):
            phases[key].append(dt)
        if nxt is None:
            break
        here, left = nxt, left - 1
    out = {key: statistics.median(v) for key, v in phases.items()}
    out["step_max_s"] = max(phases["step_s"])
    out["steps"] = len(phases["step_s"])
    return out


def run(case: dict, options) -> dict:
    rng = np.random.default_rng(0)
    # The drone flies a 16 x 16-cell map: the step's cost does not depend on the
    # grid's size (see bench_planner), only on the pool's.
    grid_map = Grid(16, 16, 128)
    data = textured_map(16 * 128, rng)
    cells, images, labels = random_pool(grid_map, data, 8, rng)
    seg = FCNSegmenter(max_steps=3, epochs=1).fit(
        images, labels, n_classes=N_CLASSES, ignore_index=255, seed=0
    )
    dim = int(seg.embed(images[:1]).shape[-1])
    pool = clustered_vectors(case["pool"], dim, rng)
    steps = 20 if options.quick else 60
    out: dict = {"pool": case["pool"], "dim": dim, "budget_s": BUDGET_S, "backends": {}}
    for backend in case["backends"]:
        index, build_s = timed_once(
            lambda backend=backend: build_index(pool, backend, seed=0, nlist=case["nlist"])
        )
        knn = KNNNovelty(backend=backend)
        # Fitted by hand on the synthetic pool: ``fit`` would embed 15,625 cells first.
        knn.index_, knn.segmenter_, knn.layer_ = index, seg, seg.default_layer
        knn.pool_size_ = len(pool)
        search = timed(lambda knn=knn: knn.novelty(pool[:64]), options.repeats)
        figures = fly_steps(knn, data, grid_map, steps)
        figures.update(build_s=build_s, search_only=search)
        figures["within_budget"] = figures["step_s"] < BUDGET_S
        out["backends"][backend] = figures
        del index, knn
    exact = out["backends"]["torch"]["step_s"]
    for figures in out["backends"].values():
        figures["step_vs_exact"] = ratio(figures["step_s"], exact)
    return out


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    parts = [
        f"{name}: step {1e3 * f['step_s']:.1f} ms (score {1e3 * f['score_s']:.1f}, "
        f"planner {1e3 * f['planner_s']:.2f}; max {1e3 * f['step_max_s']:.0f}) build {f['build_s']:.0f}s"
        for name, f in row["backends"].items()
    ]
    return f"pool {row['pool']:,}: " + "; ".join(parts) + f"; peak {row['peak_rss_mb']:.0f} MiB"
