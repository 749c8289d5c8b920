"""``segmenter``: the default ``fcn`` fitted on 200 cells, and a whole-map prediction.

The map is 24 x 24 cells of 128 px (``textured.textured_map``); ``fit`` runs
with the default parameters (early stopping decides the epochs), then
``evaluate_map`` predicts and scores every cell. Fit is timed once (it takes
about a minute); the whole-map evaluation ``repeats`` times, capped at 3. The
baseline is one forward pass over a batch of 32 cells, timed in the same
process, so ``map_vs_batch`` says how the whole map scales with it (576
cells = 18 batches: a ratio near 18 means no overhead beyond the network).
CPU time (all threads together) is reported beside wall time; it is the
steadier figure on a shared machine.
"""

from __future__ import annotations

import time

import numpy as np
from common import ratio, timed
from textured import N_CLASSES, random_pool, textured_map

from novelmap.geo.grid import Grid
from novelmap.mission.evaluation import evaluate_map
from novelmap_segmenter_fcn.segmenter import FCNSegmenter


def cases(options) -> list[dict]:
    if options.quick:
        return [{"cells": 4, "pool": 8, "params": {"max_steps": 2, "epochs": 1}}]
    return [{"cells": 24, "pool": 200, "params": {}}]


def run(case: dict, options) -> dict:
    rng = np.random.default_rng(0)
    grid = Grid(case["cells"], case["cells"], 128)
    data = textured_map(case["cells"] * 128, rng)
    _, images, labels = random_pool(grid, data, case["pool"], rng)

    seg = FCNSegmenter(**case["params"])
    t0, c0 = time.perf_counter(), time.process_time()
    seg.fit(images, labels, n_classes=N_CLASSES, ignore_index=255, seed=0)
    fit_s, fit_cpu_s = time.perf_counter() - t0, time.process_time() - c0

    batch = grid.stack_images(data, list(grid.cells())[:32])
    forward = timed(lambda: seg.predict_proba(batch), options.repeats)
    scores: dict = {}

    def whole_map():
        scores.update(evaluate_map(seg, data, grid, N_CLASSES, 255)[0])

    c0 = time.process_time()
    evaluation = timed(whole_map, min(options.repeats, 3), warmup=0)
    eval_cpu_s = (time.process_time() - c0) / evaluation["repeats"]
    return {
        "fit_s": fit_s,
        "fit_cpu_s": fit_cpu_s,
        "epochs": len(seg.history_),
        "best_epoch": seg.best_epoch_,
        "forward_batch": forward,
        "batch_cells": len(batch),
        "whole_map": evaluation,
        "whole_map_cpu_s": eval_cpu_s,
        "whole_map_cells": len(grid),
        "map_vs_batch": ratio(evaluation["median_s"], forward["median_s"]),
        "miou": scores["miou"],
        "pixel_accuracy": scores["pixel_accuracy"],
    }


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    return (
        f"fit {row['case']['pool']} cells {row['fit_s']:.1f} s ({row['epochs']} epochs), "
        f"whole map {row['whole_map_cells']} cells {row['whole_map']['median_s']:.2f} s "
        f"(x{row['map_vs_batch']:.1f} of one {row['batch_cells']}-cell batch), "
        f"mIoU {row['miou']:.3f}, peak {row['peak_rss_mb']:.0f} MiB"
    )
