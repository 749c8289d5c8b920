"""What the overview's reduced resolution costs the novelty signal (issue 24).

The protocol of ``novelmap novelty-eval`` (``novelmap.experiments.novelty_eval``):
hold out a class (default: the rarest that is the majority of 3 cells), train
the segmenter on ``--pool`` cells without it and fit kNN; then score every
other cell at full resolution (one image per cell) and from altitude ``k``
(``novelmap.mission.overview``: one image per ``k x k`` block at ``1/k``
resolution, each cell the mean of the heatmap's patches over it). AUROC of
each map for telling cells whose majority class is the held-out one from
cells without it.

    .venv/bin/python examples/overview_signal.py --seed 0 --altitudes 2,4,6,12 [--held-out water]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from novelmap.config import load_config
from novelmap.experiments.novelty_eval import class_fractions
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, LabelledPool
from novelmap.mission.metrics import auroc
from novelmap.mission.overview import block_cells, block_image, block_shape, heatmap_cells
from novelmap.mission.scoring import score_map
from novelmap.mission.seeding import derive_rng, derive_seed
from novelmap.registry import get_registry


def coarse_map(estimator, grid: Grid, survey, k: int) -> np.ndarray:
    out = np.full(grid.shape, np.nan)
    rows, cols = block_shape(grid.shape, k)
    blocks = [(r, c) for r in range(rows) for c in range(cols)]
    for i in range(0, len(blocks), 32):
        chunk = blocks[i : i + 32]
        images = np.stack([block_image(grid, survey, b, k) for b in chunk])
        heats = estimator.score(images, [Cell(b[0] * k, b[1] * k) for b in chunk])
        for b, heat in zip(chunk, heats, strict=True):
            values = heatmap_cells(heat, k)
            for cell in block_cells(b, k, grid.shape):
                out[cell] = values[cell[0] - b[0] * k, cell[1] - b[1] * k]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pool", type=int, default=100)
    parser.add_argument("--altitudes", default="2,4,6,12")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--held-out", default=None, help="a class name (default: the rarest)")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    registry = get_registry()
    cfg = load_config({"seed": args.seed})
    world = registry.build("world", cfg.world.name, cfg.world.params).load()
    grid = cfg.missions.grid_for(*world.survey.shape)
    frac = class_fractions(grid, world.survey.labels, world.n_classes, world.ignore_index)
    majority_cells = np.bincount(frac.argmax(axis=2).ravel(), minlength=world.n_classes)
    share = frac.sum(axis=(0, 1))
    share[majority_cells < 3] = np.inf
    k_class = int(np.argmin(share))
    if args.held_out is not None:
        k_class = world.class_names.index(args.held_out)
    clean = [c for c in grid.cells() if frac[c][k_class] == 0]
    rng = derive_rng(cfg.seed, 0, "bootstrap")
    pool_cells = [clean[i] for i in sorted(rng.choice(len(clean), args.pool, replace=False))]
    pool = LabelledPool(
        tuple(pool_cells),
        grid.stack_images(world.survey, pool_cells),
        grid.stack_labels(world.survey, pool_cells, world.ignore_index),
    )
    segmenter = registry.build("segmenter", cfg.segmenter.name, cfg.segmenter.params)
    segmenter.fit(
        pool.images,
        pool.labels,
        n_classes=world.n_classes,
        ignore_index=world.ignore_index,
        seed=derive_seed(cfg.seed, 0, "segmenter"),
    )
    estimator = registry.build("novelty", "knn", {})
    estimator.prepare(grid.shape)
    estimator.fit(pool, segmenter, seed=derive_seed(cfg.seed, 0, "novelty"))
    in_pool = np.zeros(grid.shape, dtype=bool)
    for c in pool_cells:
        in_pool[c] = True
    has = frac.sum(axis=2) > 0
    novel = has & (frac.argmax(axis=2) == k_class) & ~in_pool
    seen = has & (frac[..., k_class] == 0) & ~in_pool
    truth = np.r_[np.ones(novel.sum(), bool), np.zeros(seen.sum(), bool)]

    def score(m: np.ndarray) -> float:
        return round(float(auroc(np.r_[m[novel], m[seen]], truth)), 4)

    _, full = score_map(estimator, grid, world.survey, cfg.evaluation.batch_size)
    out = {
        "seed": args.seed,
        "held_out_class": world.class_names[k_class],
        "novel_cells": int(novel.sum()),
        "seen_cells": int(seen.sum()),
        "auroc": {"full resolution": score(full)},
    }
    for k in (int(a) for a in args.altitudes.split(",")):
        out["auroc"][f"altitude {k}"] = score(coarse_map(estimator, grid, world.survey, k))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
