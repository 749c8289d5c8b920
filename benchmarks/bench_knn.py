"""``knn``: scoring one cell's patch embeddings against pools of 1k to 1M vectors.

One cell of 128 px gives 64 query vectors (its 8 x 8 patch grid); each is
matched to its k = 20 nearest pool vectors by cosine similarity. The
**bound** is what any exact search must at least do: one ``torch.mm`` of the
queries against the whole (unit-length) pool and one ``torch.topk``,
unchunked. The project's exact backends (chunked torch, faiss
``IndexFlatIP``) are reported as ratios to it, the approximate ones (IVF,
IVF-PQ, HNSW and what the estimator's ``auto`` picks) as speed-up over exact
torch with their recall@20 against it. Times are of one cell (64 queries);
recall is over 8 cells (512 queries, 10,240 neighbours), for a steadier figure.

Two kinds of pool:

* **clustered** (``dim`` 64, 512): non-negative vectors around 256 random
  centres, like post-ReLU embeddings. The queries come from 256 *other*
  centres, i.e. they are novel to the pool, and their neighbours are spread
  over many IVF lists: the hard case for an ANN.
* **real** (``data`` = ``real``): embeddings of the default ``synthetic``
  world by the default ``fcn``, see :func:`real_embeddings`.
"""

from __future__ import annotations

import math
import statistics

import faiss  # noqa: F401  (imported before run.py sets the thread counts)
import numpy as np
import torch
from common import ratio, spread, timed, timed_once

from novelmap.embedding import embed_patches
from novelmap.geo.grid import Grid
from novelmap_novelty_knn.search import (
    build_index,
    ivf_nlist,
    l2_normalize,
    neighbour_recall,
    resolve_backend,
)

QUERIES, K = 64, 20
#: Recall is measured over this many cells of queries (timing over one).
RECALL_CELLS = 8
DIMS = (64, 512)
POOLS = (1_000, 10_000, 100_000, 1_000_000)
#: Real embeddings: layer -> (its dimension at the default width 0.125, largest pool).
#: conv5_1 stops at 100k: more of its vectors need 16 shifted passes of the map (minutes).
REAL_LAYERS = {"conv1_2": (8, 1_000_000), "conv5_1": (64, 100_000)}
REAL_POOLS = (100_000, 1_000_000)
#: Approximate indexes are built where pool size x dimension stays below this:
#: IVF's k-means (and HNSW's insertions) at 1M x 512 take minutes on 2 cores.
APPROX_MAX_ELEMENTS = 64_000_000
CELL, PATCH = 128, 16


def cases(options) -> list[dict]:
    if options.quick:
        return [{"dim": 16, "pool": n} for n in (500, 2_000)]
    out = [{"dim": d, "pool": n} for d in DIMS for n in POOLS if n <= options.knn_max_pool]
    for layer, (dim, top) in REAL_LAYERS.items():
        pools = [n for n in REAL_POOLS if n <= min(top, options.knn_max_pool)]
        out += [{"data": "real", "layer": layer, "dim": dim, "pool": n} for n in pools]
    return out


def clustered_vectors(
    n: int, dim: int, rng: np.random.Generator, chunk: int = 65_536
) -> np.ndarray:
    """``(n, dim)`` float32, non-negative, around 256 centres; built in chunks so
    that no float64 temporary of the whole pool exists."""
    centres = rng.random((256, dim), dtype=np.float32)
    out = np.empty((n, dim), dtype=np.float32)
    for i in range(0, n, chunk):
        m = min(chunk, n - i)
        block = centres[rng.integers(0, 256, m)]
        block += 0.35 * rng.standard_normal((m, dim), dtype=np.float32)
        np.maximum(block, 0.0, out=block)
        out[i : i + m] = block
    return out


def real_embeddings(layer: str, n: int, dim: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """Pool ``(n, dim)`` and queries ``(8 * 64, dim)`` of the default world's embeddings.

    The default ``synthetic`` world (24 x 24 cells of 128 px) and the default
    ``fcn`` (width 0.125), fitted for 100 steps on 64 random cells. Queries:
    the 8 x 8 grid of 16 px patch vectors (as ``KNNNovelty`` embeds a cell) of
    8 other random cells. Pool: 16 px patches of the whole survey map, one
    forward pass of the map, at a stride of 16, 8, 4 or 2 px (the largest that
    gives n; conv5_1, one vector per 16 px, gets its finer strides from passes
    of the map shifted by that stride), leaving out every patch that overlaps
    a query cell, then a seeded uniform subsample of n. No vector is tiled or
    jittered; overlapping patches are near neighbours of each other, as the
    overlapping views of a survey are. conv1_2 of the whole map equals that of
    its cells bit for bit away from cell borders; conv5_1 sees across them.
    """
    from novelmap_segmenter_fcn.segmenter import FCNSegmenter
    from novelmap_worlds.synthetic import SyntheticWorld

    world = SyntheticWorld().load()
    survey = world.survey
    h, w = survey.labels.shape
    grid = Grid(h // CELL, w // CELL, CELL)
    rng = np.random.default_rng(0)
    cells = list(grid.cells())
    order = rng.permutation(len(cells))
    held = [cells[i] for i in order[:RECALL_CELLS]]
    fit = [cells[i] for i in order[RECALL_CELLS : RECALL_CELLS + 64]]
    seg = FCNSegmenter(max_steps=100, epochs=5).fit(
        grid.stack_images(survey, fit),
        grid.stack_labels(survey, fit, world.ignore_index),
        n_classes=len(world.class_names),
        ignore_index=world.ignore_index,
        seed=0,
    )
    images = grid.stack_images(survey, held)
    queries = embed_patches(seg, images, layer, 8, "knn benchmark", CELL // PATCH)
    if queries.shape[-1] != dim:
        raise RuntimeError(f"{layer}: expected dimension {dim}, got {queries.shape[-1]}")
    step = CELL // seg.embed(images[:1], layer).shape[1]  # px per feature: 1 or 16
    stride = next(s for s in (16, 8, 4, 2) if 0.9 * (h // s) * (w // s) >= n)
    shifts = range(0, step, stride) if stride < step else (0,)
    per_feature = max(stride, step) // step
    parts = []
    for dy in shifts:
        for dx in shifts:
            x = torch.from_numpy(seg.embed(survey.image[None, dy:, dx:], layer))
            x = torch.nn.functional.avg_pool2d(x.permute(0, 3, 1, 2), PATCH // step, per_feature)
            pooled = x[0].permute(1, 2, 0).numpy()
            ys = dy + np.arange(pooled.shape[0]) * per_feature * step
            xs = dx + np.arange(pooled.shape[1]) * per_feature * step
            keep = (ys[:, None] + PATCH <= h) & (xs[None, :] + PATCH <= w)
            for r, c in held:  # no pool patch overlaps a query cell
                oy = (ys < (r + 1) * CELL) & (ys + PATCH > r * CELL)
                ox = (xs < (c + 1) * CELL) & (xs + PATCH > c * CELL)
                keep &= ~(oy[:, None] & ox[None, :])
            parts.append(pooled[keep])
            del x, pooled
    pool = np.concatenate(parts)
    info = {"stride_px": stride, "shifted_passes": len(shifts) ** 2, "patches": len(pool)}
    pick = np.sort(rng.choice(len(pool), size=min(n, len(pool)), replace=False))
    return np.ascontiguousarray(pool[pick]), queries.reshape(-1, dim), info


def _approx(index, queries, exact, exact_fn, repeats, build_s) -> dict:
    """Time on one cell, recall@k on all queries, speed-up over exact torch.

    The speed-up is *paired*: exact torch search and this index are called in
    turn, so that both medians see the same load (on the shared machine the
    load moved 2x within a case, more than the gap being measured).
    """
    k = exact.shape[1]
    cell = queries[:QUERIES]
    index.search(cell, k)
    ann, ref = [], []
    for _ in range(max(1, repeats)):
        for fn, times in ((lambda: index.search(cell, k), ann), (exact_fn, ref)):
            times.append(timed_once(fn)[1])
    return {
        **spread(ann),
        "torch_paired_s": statistics.median(ref),
        "build_s": build_s,
        "recall_at_20": neighbour_recall(index.search(queries, k)[1], exact),
        "speedup_vs_torch": ratio(statistics.median(ref), statistics.median(ann)),
    }


def _sweep(index, queries, exact, exact_fn, repeats, settings) -> list[dict]:
    """:func:`_approx` per setting; each setting is (label dict, function applying it)."""
    out = []
    for label, apply in settings:
        apply()
        out.append({**label, **_approx(index, queries, exact, exact_fn, repeats, None)})
    return out


def run(case: dict, options) -> dict:
    n, dim = case["pool"], case["dim"]
    out: dict = {"queries": QUERIES, "recall_queries": QUERIES * RECALL_CELLS}
    if case.get("data") == "real":
        (pool, queries, info), out["data_s"] = timed_once(
            lambda: real_embeddings(case["layer"], n, dim)
        )
        out["real"] = info
    else:
        rng = np.random.default_rng(0)
        pool = clustered_vectors(n, dim, rng)
        queries = clustered_vectors(QUERIES * RECALL_CELLS, dim, rng)
    repeats = options.repeats
    k = min(K, n)
    out.update(k=k, pool_mb=pool.nbytes / 2**20)
    cell = queries[:QUERIES]

    # The bound: one matrix product and one top-k over the whole unit pool.
    # Held in a dict so that the 2 GB of a 1M x 512 unit pool can be freed
    # before the indexes build their own copies.
    unit = {"pool": torch.from_numpy(l2_normalize(pool)), "q": torch.from_numpy(l2_normalize(cell))}

    def bound():
        with torch.inference_mode():
            return torch.topk(torch.mm(unit["q"], unit["pool"].T), k, dim=1)

    out["bound"] = timed(bound, repeats)
    exact_bound = bound().indices.numpy()
    unit.clear()

    index, out["torch_build_s"] = timed_once(lambda: build_index(pool, "torch"))
    out["torch"] = timed(lambda: index.search(cell, k), repeats)
    _, exact = index.search(queries, k)
    out["torch_recall_vs_bound"] = neighbour_recall(exact[:QUERIES], exact_bound)
    del index

    index, out["faiss_flat_build_s"] = timed_once(lambda: build_index(pool, "faiss_flat"))
    out["faiss_flat"] = timed(lambda: index.search(cell, k), repeats)
    out["faiss_flat_recall"] = neighbour_recall(index.search(queries, k)[1], exact)
    del index

    base = out["bound"]["median_s"]
    out["torch_vs_bound"] = ratio(out["torch"]["median_s"], base)
    out["faiss_flat_vs_bound"] = ratio(out["faiss_flat"]["median_s"], base)
    # What ``auto`` searches with at this size, and its ANN from AUTO_MIN_POOL on.
    out["auto_backend"] = resolve_backend("auto", n, dim)
    out["auto_ann"] = resolve_backend("auto", n, dim, auto_min_pool=1)

    if n * dim > APPROX_MAX_ELEMENTS:
        out["ivf_skipped"] = f"pool x dim = {n * dim:,} > {APPROX_MAX_ELEMENTS:,}"
        out["hnsw_skipped"] = out["ivf_skipped"]
        return out
    exact_index = build_index(pool, "torch")  # timed in turn with each ANN
    exact_fn = lambda: exact_index.search(cell, k)  # noqa: E731
    _ivf(out, pool, queries, exact, exact_fn, repeats)
    if n <= options.hnsw_max_pool:
        index, build_s = timed_once(lambda: build_index(pool, "faiss_hnsw", seed=0))
        out["hnsw"] = _approx(index, queries, exact, exact_fn, repeats, build_s)
        hnsw = index.index_.hnsw
        out["hnsw_sweep"] = _sweep(
            index, queries, exact, exact_fn, repeats,
            [({"ef_search": ef}, lambda ef=ef: setattr(hnsw, "efSearch", ef)) for ef in (256, 512)],
        )  # fmt: skip
    else:
        out["hnsw_skipped"] = f"pool {n:,} > --hnsw-max-pool {options.hnsw_max_pool:,}"
    return out


def _ivf(out: dict, pool, queries, exact, exact_fn, repeats) -> None:
    """IVF at sqrt(n) lists (nprobe 8, 32), and both ANNs of ``auto`` with sweeps."""
    n = len(pool)
    nlist = max(1, int(round(math.sqrt(n))))
    for nprobe in (8, 32):
        index, build_s = timed_once(
            lambda nprobe=nprobe: build_index(pool, "faiss_ivf", seed=0, nlist=nlist, nprobe=nprobe)
        )
        out[f"ivf_nprobe{nprobe}"] = {
            **_approx(index, queries, exact, exact_fn, repeats, build_s),
            "nlist": int(index.index_.nlist),
        }
        del index
    # What ``auto`` builds at this size and dimension (auto_pq_min_dim picks one of the two).
    index, build_s = timed_once(lambda: build_index(pool, "faiss_ivf", seed=0, nlist=ivf_nlist(n)))
    ivf = index.index_
    out["ann_ivf"] = {
        **_approx(index, queries, exact, exact_fn, repeats, build_s),
        "nlist": int(ivf.nlist),
        "nprobe": int(ivf.nprobe),
    }
    out["ann_ivf_sweep"] = _sweep(
        index, queries, exact, exact_fn, repeats,
        [({"nprobe": p}, lambda p=p: setattr(ivf, "nprobe", min(p, ivf.nlist))) for p in (4, 16)],
    )  # fmt: skip
    del index
    index, build_s = timed_once(lambda: build_index(pool, "faiss_ivfpq", seed=0))
    out["ann_ivfpq"] = _approx(index, queries, exact, exact_fn, repeats, build_s)
    if hasattr(index, "wide_"):  # not a tiny pool searched exactly
        wide = index.wide_
        out["ann_ivfpq"].update(
            nlist=int(wide.nlist), nprobe_8bit=int(index.near_.nprobe), nprobe_4bit=int(wide.nprobe)
        )
        out["ann_ivfpq_sweep"] = _sweep(
            index, queries, exact, exact_fn, repeats,
            [
                ({"nprobe_4bit": p}, lambda p=p: setattr(wide, "nprobe", p))
                for p in sorted({max(1, wide.nprobe // 2), min(wide.nlist, 3 * wide.nprobe // 2)})
            ],
        )  # fmt: skip
        wide.nprobe = out["ann_ivfpq"]["nprobe_4bit"]


def summary(row: dict) -> str:
    c = row["case"]
    name = f"{c.get('layer', 'clustered')} D={c['dim']} N={c['pool']:,}"
    if "error" in row:
        return f"{name}: ERROR {row['error']}"
    ms = lambda f: f"{1e3 * f['median_s']:.2f} ms"  # noqa: E731
    parts = [
        f"{name}: bound {ms(row['bound'])}",
        f"torch {ms(row['torch'])} (x{row['torch_vs_bound']:.2f})",
        f"faiss flat {ms(row['faiss_flat'])} (x{row['faiss_flat_vs_bound']:.2f})",
    ]
    for key in ("ivf_nprobe8", "ivf_nprobe32", "ann_ivf", "ann_ivfpq", "hnsw"):
        if key in row:
            f = row[key]
            parts.append(
                f"{key} {ms(f)} recall {f['recall_at_20']:.3f} x{f['speedup_vs_torch']:.1f} "
                f"build {f['build_s']:.1f}s"
            )
    parts.append(f"auto = {row['auto_backend']} (ANN {row['auto_ann']})")
    parts.append(f"peak {row['peak_rss_mb']:.0f} MiB")
    return ", ".join(parts)
