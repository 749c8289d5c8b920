"""Time the default ``fcn`` segmenter on a synthetic textured map (a developer tool).

    python -m novelmap_segmenter_fcn.benchmark --threads 2 --repeats 2

Generates a 24 x 24-cell map of 128 px cells whose classes differ mainly in
texture (their mean colours are close), trains the segmenter on 200 random
cells, times ``fit`` and a whole-map ``evaluate_map`` (prediction and scoring
of every cell), and prints the loss curve and the whole-map scores. Nothing
is downloaded; the map is drawn from the seed. Wall-clock times depend on
what else runs on the machine; the CPU times (all threads together) are
steadier.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from scipy import ndimage

from novelmap.evaluation import evaluate_map
from novelmap.grid import Grid
from novelmap.interfaces import MapData
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

N_CLASSES = 4


def textured_map(size: int, rng: np.random.Generator, blob: float = 48.0) -> MapData:
    """A ``size x size`` 3-band map with 4 classes in smooth blobs:
    0 smooth, 1 stripes, 2 speckle, 3 blocks; colours differ by only 0.05."""
    field = ndimage.gaussian_filter(rng.standard_normal((N_CLASSES, size, size)), (0, blob, blob))
    labels = field.argmax(axis=0).astype(np.int64)
    yy, xx = np.mgrid[0:size, 0:size]
    textures = np.stack(
        [
            0.03 * ndimage.gaussian_filter(rng.standard_normal((size, size)), 6) * 20,
            0.25 * np.sin(2 * np.pi * (xx + yy) / 12.0),
            0.25 * np.tanh(ndimage.gaussian_filter(rng.standard_normal((size, size)), 1.0) * 4),
            0.25 * np.sign(np.sin(2 * np.pi * xx / 24.0) * np.sin(2 * np.pi * yy / 24.0)),
        ]
    )
    texture = np.take_along_axis(textures, labels[None], axis=0)[0]
    base = 0.5 + 0.05 * (np.arange(N_CLASSES)[:, None] - 1.5) * np.array([1.0, -0.5, 0.3])
    image = base[labels] + texture[..., None] * np.array([1.0, 0.9, 0.8])
    image += 0.03 * rng.standard_normal(image.shape)
    return MapData(np.clip(image, 0, 1).astype(np.float32), labels)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--cells", type=int, default=24, help="map side in cells")
    parser.add_argument("--pool", type=int, default=200, help="labelled cells to train on")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--params", default="{}", help="JSON dict of segmenter parameters")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    grid = Grid(args.cells, args.cells, 128)
    data = textured_map(args.cells * 128, rng)
    cells = list(grid.cells())
    pick = rng.choice(len(cells), size=args.pool, replace=False)
    pool = [cells[i] for i in sorted(pick)]
    images = grid.stack_images(data, pool)
    labels = grid.stack_labels(data, pool, 255)
    params = json.loads(args.params)
    for repeat in range(args.repeats):
        seg = FCNSegmenter(**params)
        t0, c0 = time.perf_counter(), time.process_time()
        seg.fit(images, labels, n_classes=N_CLASSES, ignore_index=255, seed=args.seed)
        t_fit, c_fit = time.perf_counter() - t0, time.process_time() - c0
        t0, c0 = time.perf_counter(), time.process_time()
        scores, _ = evaluate_map(seg, data, grid, N_CLASSES, 255)  # predicts the whole map
        t_map, c_map = time.perf_counter() - t0, time.process_time() - c0
        print(
            f"run {repeat + 1}: fit {t_fit:.1f} s (CPU {c_fit:.1f} s; {len(seg.history_)} epochs, "
            f"best {seg.best_epoch_}), whole-map evaluation {args.cells}x{args.cells} cells {t_map:.1f} s "
            f"(CPU {c_map:.1f} s), "
            f"mIoU {scores['miou']:.3f}, pixel accuracy {scores['pixel_accuracy']:.3f}"
        )
        print(f"  losses {[round(h['loss'], 3) for h in seg.history_]}")


if __name__ == "__main__":
    main()
