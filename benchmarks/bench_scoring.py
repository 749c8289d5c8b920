"""``scoring``: what each novelty estimator adds to the segmenter's forward pass on one cell.

The baselines are the forward passes the drone pays for: the segmenter's
``embed`` of one 128 px cell to the estimators' layer (the default layer,
pooled to the 8 x 8 patch grid as the estimators do), and ``predict_proba``
(the whole network, what segmenting the image costs). The flow's own share is
``novelty`` on the cell's 64 vectors (whitening + one flow pass); the target
is under 10 % of the per-image time, i.e. of the whole forward pass.
``score`` times the whole call (its own forward pass included). The random
control needs no forward pass at all.

The flow scores through its frozen fast path (``novelty_flow/frozen.py``);
zuko's own ``log_prob`` on the same fit is timed too (``flow_vectors_zuko``,
the path before issue 16), so the speed-up is a same-run ratio. Issue 16's
other levers are timed on the frozen path: a mission step's ``batch_cells``
cells scored in one call (against ``predict_proba`` on one cell and on the
same batch, per cell), and fewer transforms or a smaller whitened dimension
(``flow_levers``, fitted for a few steps only: the cost does not depend on
the weights).

The segmenter is trained for a few steps only: the forward cost does not
depend on the weights. The estimators are fitted on 200 cells, i.e. 12,800
patch vectors; the flow's fit time on them is reported too.
"""

from __future__ import annotations

import copy

import numpy as np
from common import ratio, timed, timed_once
from textured import N_CLASSES, random_pool, textured_map

from novelmap.embedding import embed_patches
from novelmap.geo.grid import Grid
from novelmap.interfaces import LabelledPool
from novelmap_novelty_flow.estimator import FlowNovelty
from novelmap_novelty_knn.estimator import KNNNovelty
from novelmap_novelty_mc_dropout.estimator import MCDropoutNovelty
from novelmap_novelty_random.estimator import RandomNovelty
from novelmap_novelty_softmax.estimator import SoftmaxNovelty
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

#: The estimators' default patch grid (an 8 x 8 grid of 16 px patches per 128 px cell).
PATCH_GRID = 8

#: Issue 16's cheaper flow settings, timed on one cell (defaults: 3 transforms, pca_dim 32).
FLOW_LEVERS = {
    "transforms_2": {"transforms": 2},
    "transforms_1": {"transforms": 1},
    "pca_dim_4": {"pca_dim": 4},
}


def cases(options) -> list[dict]:
    if options.quick:
        return [{"cells": 4, "pool": 8, "flow_max_steps": 5, "batch_cells": 4}]
    # 32 cells: the evaluation's score_map batch and the estimators' embed batch.
    return [{"cells": 24, "pool": 200, "flow_max_steps": 1000, "batch_cells": 32}]


def run(case: dict, options) -> dict:
    rng = np.random.default_rng(0)
    grid = Grid(case["cells"], case["cells"], 128)
    data = textured_map(case["cells"] * 128, rng)
    cells, images, labels = random_pool(grid, data, case["pool"], rng)
    seg = FCNSegmenter(max_steps=3, epochs=1).fit(
        images, labels, n_classes=N_CLASSES, ignore_index=255, seed=0
    )
    pool = LabelledPool(tuple(cells), images, labels)
    cell = cells[0]
    image = grid.cell_image(data, cell)[None]
    layer = seg.default_layer
    embed = lambda: embed_patches(seg, image, layer, 1, "scoring benchmark", PATCH_GRID)  # noqa: E731
    vectors = embed().reshape(-1, embed().shape[-1])
    r = options.repeats * 4  # one cell is milliseconds: more repeats, steadier medians

    out: dict = {"layer": layer, "vectors_per_cell": len(vectors), "dim": int(vectors.shape[1])}
    out["forward_embed"] = timed(embed, r)
    out["forward_proba"] = timed(lambda: seg.predict_proba(image), r)

    flow = FlowNovelty(max_steps=case["flow_max_steps"])
    _, out["flow_fit_s"] = timed_once(lambda: flow.fit(pool, seg, seed=0))
    out["flow_fit_vectors"] = int(flow.pool_size_)
    out["flow_fit_steps"] = int(flow.training_log_.steps)
    out["flow_fit_epochs"] = int(flow.training_log_.epochs)
    out["flow_vectors"] = timed(lambda: flow.novelty(vectors), r)
    out["flow_score"] = timed(lambda: flow.score(image, [cell]), r)
    zuko = copy.copy(flow)
    zuko.frozen_ = None  # the same fit through zuko's log_prob, the path before issue 16
    out["flow_vectors_zuko"] = timed(lambda: zuko.novelty(vectors), r)
    out["flow_max_abs_diff_vs_zuko"] = float(
        np.abs(flow.novelty(vectors) - zuko.novelty(vectors)).max()
    )
    batch = images[: case["batch_cells"]]
    batch_vectors = embed_patches(seg, batch, layer, len(batch), "scoring benchmark", PATCH_GRID)
    batch_vectors = batch_vectors.reshape(-1, batch_vectors.shape[-1])
    out["batch_cells"] = len(batch)
    out["flow_vectors_batched"] = timed(lambda: flow.novelty(batch_vectors), r)
    out["flow_vectors_batched_zuko"] = timed(lambda: zuko.novelty(batch_vectors), r)
    # A whole batch of forward passes is slow: fewer repeats.
    out["forward_proba_batched"] = timed(lambda: seg.predict_proba(batch), options.repeats)
    pool_vectors = embed_patches(seg, images, layer, 32, "scoring benchmark", PATCH_GRID)
    pool_vectors = pool_vectors.reshape(-1, pool_vectors.shape[-1])
    out["flow_levers"] = {}
    for name, params in FLOW_LEVERS.items():
        lever = FlowNovelty(max_steps=5, **params).fit_vectors(pool_vectors, seed=0)
        out["flow_levers"][name] = timed(lambda e=lever: e.novelty(vectors), r)

    softmax = SoftmaxNovelty().fit(pool, seg, seed=0)
    out["softmax_score"] = timed(lambda: softmax.score(image, [cell]), r)
    random = RandomNovelty()
    random.prepare(grid.shape)
    random.fit(pool, seg, seed=0)
    out["random_score"] = timed(lambda: random.score(image, [cell]), r)
    # The peer's estimator: 50 Monte-Carlo dropout passes (its default), and 10.
    for samples in (50, 10):
        mcd = MCDropoutNovelty(samples=samples).fit(pool, seg, seed=0)
        out[f"mc_dropout{samples}_score"] = timed(lambda m=mcd: m.score(image, [cell]), r)
    knn = KNNNovelty().fit(pool, seg, seed=0)
    out["knn_pool_vectors"] = int(knn.pool_size_)
    out["knn_vectors"] = timed(lambda: knn.novelty(vectors), r)
    out["knn_score"] = timed(lambda: knn.score(image, [cell]), r)

    embed_s, proba_s = out["forward_embed"]["median_s"], out["forward_proba"]["median_s"]
    out["flow_added_vs_forward"] = ratio(out["flow_vectors"]["median_s"], embed_s)
    out["flow_added_vs_full_forward"] = ratio(out["flow_vectors"]["median_s"], proba_s)
    out["flow_zuko_added_vs_full_forward"] = ratio(out["flow_vectors_zuko"]["median_s"], proba_s)
    out["flow_speedup_vs_zuko"] = ratio(
        out["flow_vectors_zuko"]["median_s"], out["flow_vectors"]["median_s"]
    )
    per_cell = out["flow_vectors_batched"]["median_s"] / out["batch_cells"]
    proba_per_cell = out["forward_proba_batched"]["median_s"] / out["batch_cells"]
    out["flow_batched_per_cell_s"] = per_cell
    out["flow_batched_added_vs_full_forward"] = ratio(per_cell, proba_s)
    out["flow_batched_added_vs_batched_forward"] = ratio(per_cell, proba_per_cell)
    zuko_per_cell = out["flow_vectors_batched_zuko"]["median_s"] / out["batch_cells"]
    out["flow_batched_zuko_added_vs_full_forward"] = ratio(zuko_per_cell, proba_s)
    for lever in out["flow_levers"].values():
        lever["added_vs_full_forward"] = ratio(lever["median_s"], proba_s)
    out["knn_added_vs_full_forward"] = ratio(out["knn_vectors"]["median_s"], proba_s)
    out["flow_score_vs_forward"] = ratio(out["flow_score"]["median_s"], embed_s)
    out["knn_added_vs_forward"] = ratio(out["knn_vectors"]["median_s"], embed_s)
    out["softmax_score_vs_forward"] = ratio(out["softmax_score"]["median_s"], proba_s)
    out["random_score_vs_forward"] = ratio(out["random_score"]["median_s"], embed_s)
    for samples in (50, 10):
        out[f"mc_dropout{samples}_vs_knn_score"] = ratio(
            out[f"mc_dropout{samples}_score"]["median_s"], out["knn_score"]["median_s"]
        )
    return out


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    ms = lambda key: f"{1e3 * row[key]['median_s']:.2f} ms"  # noqa: E731
    return (
        f"forward embed ({row['layer']}) {ms('forward_embed')}, proba {ms('forward_proba')}; "
        f"flow adds {ms('flow_vectors')} ({100 * row['flow_added_vs_forward']:.1f} % of embed, "
        f"{100 * row['flow_added_vs_full_forward']:.1f} % of proba; zuko's path "
        f"{ms('flow_vectors_zuko')}, {100 * row['flow_zuko_added_vs_full_forward']:.1f} %, "
        f"x{row['flow_speedup_vs_zuko']:.1f}; {row['batch_cells']} cells batched "
        f"{1e3 * row['flow_batched_per_cell_s']:.3f} ms per cell, "
        f"{100 * row['flow_batched_added_vs_full_forward']:.1f} % of one cell's proba, "
        f"{100 * row['flow_batched_added_vs_batched_forward']:.1f} % of batched proba; "
        + ", ".join(
            f"{name} {100 * lever['added_vs_full_forward']:.1f} %"
            for name, lever in row["flow_levers"].items()
        )
        + "), "
        f"knn adds {ms('knn_vectors')} ({100 * row['knn_added_vs_forward']:.1f} % of embed, "
        f"{100 * row['knn_added_vs_full_forward']:.1f} % of proba), "
        f"softmax score x{row['softmax_score_vs_forward']:.2f}, "
        f"random score x{row['random_score_vs_forward']:.3f}; "
        f"knn score {ms('knn_score')}, mc_dropout score {ms('mc_dropout50_score')} "
        f"(x{row['mc_dropout50_vs_knn_score']:.1f} of knn; 10 passes "
        f"{ms('mc_dropout10_score')}); "
        f"flow fit {row['flow_fit_vectors']} vectors {row['flow_fit_s']:.1f} s; "
        f"peak {row['peak_rss_mb']:.0f} MiB"
    )
