"""``knn``: scoring one cell's patch embeddings against pools of 1k to 1M vectors.

One cell of 128 px gives 64 query vectors (the 8 x 8 patch grid of conv5_1);
each is matched to its k = 20 nearest pool vectors by cosine similarity. The
**bound** is what any exact search must at least do: one ``torch.mm`` of the
queries against the whole (unit-length) pool and one ``torch.topk``,
unchunked. The project's exact backends (chunked torch, faiss
``IndexFlatIP``) are reported as ratios to it, the approximate ones (IVF,
HNSW) as speed-up over exact torch with their recall@20 against it.

Pool vectors are post-ReLU-like: non-negative, clustered around 256 random
centres (real conv5_1 embeddings are clustered by class and texture, which
is what makes IVF and HNSW work; uniform noise would be an unfair worst case).
"""

from __future__ import annotations

import math

import faiss  # noqa: F401  (imported before run.py sets the thread counts)
import numpy as np
import torch
from common import ratio, timed, timed_once

from novelmap_novelty_knn.search import build_index, l2_normalize, neighbour_recall

QUERIES, K = 64, 20
DIMS = (64, 512)
POOLS = (1_000, 10_000, 100_000, 1_000_000)
#: Approximate indexes are built where pool size x dimension stays below this:
#: IVF's k-means (and HNSW's insertions) at 1M x 512 take minutes on 2 cores.
APPROX_MAX_ELEMENTS = 64_000_000


def cases(options) -> list[dict]:
    if options.quick:
        return [{"dim": 16, "pool": n} for n in (500, 2_000)]
    return [{"dim": d, "pool": n} for d in DIMS for n in POOLS if n <= options.knn_max_pool]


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


def ivf_nlist(n: int) -> int:
    """The usual rule of thumb, about sqrt(n) lists (search.py lowers it for tiny pools)."""
    return max(1, int(round(math.sqrt(n))))


def run(case: dict, options) -> dict:
    n, dim = case["pool"], case["dim"]
    rng = np.random.default_rng(0)
    pool = clustered_vectors(n, dim, rng)
    queries = clustered_vectors(QUERIES, dim, rng)
    repeats = options.repeats
    k = min(K, n)
    out: dict = {"queries": QUERIES, "k": k, "pool_mb": pool.nbytes / 2**20}

    # The bound: one matrix product and one top-k over the whole unit pool.
    # Held in a dict so that the 2 GB of a 1M x 512 unit pool can be freed
    # before the indexes build their own copies.
    unit = {
        "pool": torch.from_numpy(l2_normalize(pool)),
        "q": torch.from_numpy(l2_normalize(queries)),
    }

    def bound():
        with torch.inference_mode():
            return torch.topk(torch.mm(unit["q"], unit["pool"].T), k, dim=1)

    out["bound"] = timed(bound, repeats)
    exact_bound = bound().indices.numpy()
    unit.clear()

    index, out["torch_build_s"] = timed_once(lambda: build_index(pool, "torch"))
    out["torch"] = timed(lambda: index.search(queries, k), repeats)
    _, exact = index.search(queries, k)
    out["torch_recall_vs_bound"] = neighbour_recall(exact, exact_bound)
    del index

    index, out["faiss_flat_build_s"] = timed_once(lambda: build_index(pool, "faiss_flat"))
    out["faiss_flat"] = timed(lambda: index.search(queries, k), repeats)
    out["faiss_flat_recall"] = neighbour_recall(index.search(queries, k)[1], exact)
    del index

    base = out["bound"]["median_s"]
    out["torch_vs_bound"] = ratio(out["torch"]["median_s"], base)
    out["faiss_flat_vs_bound"] = ratio(out["faiss_flat"]["median_s"], base)

    exact_s = out["torch"]["median_s"]
    if n * dim <= APPROX_MAX_ELEMENTS:
        nlist = ivf_nlist(n)
        for nprobe in (8, 32):
            index, build_s = timed_once(
                lambda nprobe=nprobe: build_index(
                    pool, "faiss_ivf", seed=0, nlist=nlist, nprobe=nprobe
                )
            )
            t = timed(lambda index=index: index.search(queries, k), repeats)
            out[f"ivf_nprobe{nprobe}"] = {
                **t,
                "nlist": int(index.index_.nlist),
                "build_s": build_s,
                "recall_at_20": neighbour_recall(index.search(queries, k)[1], exact),
                "speedup_vs_torch": ratio(exact_s, t["median_s"]),
            }
            del index
    else:
        out["ivf_skipped"] = f"pool x dim = {n * dim:,} > {APPROX_MAX_ELEMENTS:,}"
    if n <= options.hnsw_max_pool and n * dim <= APPROX_MAX_ELEMENTS:
        index, build_s = timed_once(lambda: build_index(pool, "faiss_hnsw", seed=0))
        t = timed(lambda: index.search(queries, k), repeats)
        out["hnsw"] = {
            **t,
            "build_s": build_s,
            "recall_at_20": neighbour_recall(index.search(queries, k)[1], exact),
            "speedup_vs_torch": ratio(exact_s, t["median_s"]),
        }
    else:
        out["hnsw_skipped"] = f"pool {n:,} > --hnsw-max-pool {options.hnsw_max_pool:,}"
    return out


def summary(row: dict) -> str:
    c = row["case"]
    if "error" in row:
        return f"D={c['dim']} N={c['pool']}: ERROR {row['error']}"
    ms = lambda f: f"{1e3 * f['median_s']:.2f} ms"  # noqa: E731
    parts = [
        f"D={c['dim']} N={c['pool']:,}: bound {ms(row['bound'])}",
        f"torch {ms(row['torch'])} (x{row['torch_vs_bound']:.2f})",
        f"faiss flat {ms(row['faiss_flat'])} (x{row['faiss_flat_vs_bound']:.2f})",
    ]
    for key in ("ivf_nprobe8", "ivf_nprobe32", "hnsw"):
        if key in row:
            f = row[key]
            parts.append(f"{key} {ms(f)} recall {f['recall_at_20']:.3f} build {f['build_s']:.1f}s")
    parts.append(f"peak {row['peak_rss_mb']:.0f} MiB")
    return ", ".join(parts)
