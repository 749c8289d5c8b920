"""Cosine k-nearest-neighbour search over a pool of embedding vectors.

Every index L2-normalises what it is given, so the inner product it ranks by
is the cosine similarity. Searches return ``(similarities, indices)``, both
``(n_queries, k)``, best first; ``indices`` refer to rows of the pool as it
was passed to :func:`build_index`.

Backends (``BACKENDS``):

``torch``
    Exact. The pool is cut into chunks; for each chunk one ``torch.mm`` gives
    the query-by-chunk similarities and ``torch.topk`` its best ``k``, which
    are merged into the running best ``k``. Memory stays at
    ``query_chunk x pool_chunk`` floats however large the pool is.
``faiss_flat``
    Exact, faiss ``IndexFlatIP``. Same neighbours as ``torch`` up to ties
    and float rounding.
``faiss_ivf``
    Approximate, ``IndexIVFFlat``: k-means into ``nlist`` cells, ``nprobe``
    of them searched. k-means is seeded, so the index is a function of the
    data and the seed.
``faiss_hnsw``
    Approximate, ``IndexHNSWFlat`` graph with ``M`` links per node,
    ``ef_construction`` / ``ef_search`` beam widths. Node levels are drawn
    from a seeded generator and the graph is built on one thread, because a
    multi-threaded insert order can change the graph from run to run.

:func:`recall_at_k` measures an approximate backend against exact search.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

import numpy as np
import torch

from novelmap.errors import UserError

Backend = Literal["torch", "faiss_flat", "faiss_ivf", "faiss_hnsw"]
BACKENDS: tuple[str, ...] = ("torch", "faiss_flat", "faiss_ivf", "faiss_hnsw")
EXACT_BACKENDS: tuple[str, ...] = ("torch", "faiss_flat")

#: faiss warns below this many training points per k-means centroid; the IVF
#: index lowers ``nlist`` instead of training on too few points per list.
MIN_POINTS_PER_CENTROID = 39


def l2_normalize(vectors: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length, as C-contiguous float32.

    An all-zero row stays zero (its cosine similarity to anything is 0), rather
    than becoming NaN: dead ReLU features can produce such rows.
    """
    x = np.ascontiguousarray(vectors, dtype=np.float32)
    if x.ndim != 2:
        raise UserError(f"cosine search: expected vectors of shape (n, dim), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise UserError("cosine search: vectors hold NaN or infinite values")
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return np.ascontiguousarray(x / np.maximum(norms, np.finfo(np.float32).tiny))


class CosineIndex(ABC):
    """A searchable pool of vectors; build it with :func:`build_index`."""

    #: Number of pool vectors.
    size: int
    #: Their dimension.
    dim: int

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` most similar pool vectors of each query, best first.

        Returns similarities ``(n, k)`` float32 and pool indices ``(n, k)``
        int64. ``k`` larger than the pool is lowered to the pool size. An
        approximate backend may find fewer than ``k`` neighbours for a query;
        the missing slots hold similarity NaN and index -1.
        """
        if k < 1:
            raise UserError(f"cosine search: k must be >= 1, got {k}")
        q = l2_normalize(queries)
        if q.shape[1] != self.dim:
            raise UserError(
                f"cosine search: queries have dimension {q.shape[1]}, the pool has {self.dim}"
            )
        k = min(k, self.size)
        if q.shape[0] == 0:
            return np.zeros((0, k), np.float32), np.zeros((0, k), np.int64)
        return self._search(q, k)

    @abstractmethod
    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Search unit-length queries with ``1 <= k <= size``."""


class TorchExactIndex(CosineIndex):
    """Exact search: chunked ``torch.mm`` and ``torch.topk`` with merged partial results."""

    def __init__(self, pool: np.ndarray, *, pool_chunk: int = 8192, query_chunk: int = 1024):
        if pool_chunk < 1 or query_chunk < 1:
            raise UserError(
                f"torch search: chunk sizes must be >= 1, got pool_chunk={pool_chunk}, "
                f"query_chunk={query_chunk}"
            )
        self.pool_ = torch.from_numpy(pool)
        self.size, self.dim = pool.shape
        self.pool_chunk = pool_chunk
        self.query_chunk = query_chunk

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        q_all = torch.from_numpy(queries)
        sims, idx = [], []
        with torch.inference_mode():
            for q0 in range(0, q_all.shape[0], self.query_chunk):
                s, i = self._search_block(q_all[q0 : q0 + self.query_chunk], k)
                sims.append(s)
                idx.append(i)
        return torch.cat(sims).numpy(), torch.cat(idx).numpy()

    def _search_block(self, q: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        best_s = torch.full((q.shape[0], 0), -torch.inf)
        best_i = torch.zeros((q.shape[0], 0), dtype=torch.int64)
        for p0 in range(0, self.size, self.pool_chunk):
            chunk = self.pool_[p0 : p0 + self.pool_chunk]
            s = torch.mm(q, chunk.T)
            s, i = torch.topk(s, min(k, chunk.shape[0]), dim=1)
            # The best k of the union are the best k of (best so far + chunk's best k).
            cand_s = torch.cat([best_s, s], dim=1)
            cand_i = torch.cat([best_i, i + p0], dim=1)
            best_s, pos = torch.topk(cand_s, min(k, cand_s.shape[1]), dim=1)
            best_i = torch.gather(cand_i, 1, pos)
        return best_s, best_i


class FaissIndex(CosineIndex):
    """A faiss inner-product index over unit vectors (flat, IVF or HNSW)."""

    def __init__(self, index, size: int, dim: int):
        self.index_ = index
        self.size, self.dim = size, dim

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        sims, idx = self.index_.search(queries, k)
        sims = sims.astype(np.float32, copy=False)
        idx = idx.astype(np.int64, copy=False)
        # faiss pads with index -1 (and a sentinel similarity) where it found fewer than k.
        sims[idx < 0] = np.nan
        return sims, idx


@contextmanager
def _faiss_threads(n: int) -> Iterator[None]:
    """Run faiss on ``n`` threads, restoring the previous setting afterwards."""
    import faiss

    old = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(n)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(old)


def _faiss_flat(pool: np.ndarray) -> FaissIndex:
    import faiss

    index = faiss.IndexFlatIP(pool.shape[1])
    index.add(pool)
    return FaissIndex(index, *pool.shape)


def _faiss_ivf(pool: np.ndarray, *, nlist: int, nprobe: int, seed: int) -> FaissIndex:
    import faiss

    n, dim = pool.shape
    nlist = max(1, min(nlist, n // MIN_POINTS_PER_CENTROID))
    quantizer = faiss.IndexFlatIP(dim)
    index = faiss.IndexIVFFlat(quantizer, dim, nlist, faiss.METRIC_INNER_PRODUCT)
    index.cp.seed = int(seed) % 2**31  # k-means initialisation and subsampling
    index.train(pool)
    index.add(pool)
    index.nprobe = min(nprobe, nlist)
    wrapped = FaissIndex(index, n, dim)
    wrapped.quantizer_ = quantizer  # faiss does not own it: keep it alive with the index
    return wrapped


def _faiss_hnsw(
    pool: np.ndarray, *, m: int, ef_construction: int, ef_search: int, seed: int
) -> FaissIndex:
    import faiss

    index = faiss.IndexHNSWFlat(pool.shape[1], m, faiss.METRIC_INNER_PRODUCT)
    index.hnsw.rng = faiss.RandomGenerator(int(seed) % 2**31)  # node levels
    index.hnsw.efConstruction = ef_construction
    with _faiss_threads(1):
        index.add(pool)
    index.hnsw.efSearch = ef_search
    return FaissIndex(index, *pool.shape)


def build_index(
    pool: np.ndarray,
    backend: Backend = "torch",
    *,
    seed: int = 0,
    pool_chunk: int = 8192,
    query_chunk: int = 1024,
    nlist: int = 64,
    nprobe: int = 8,
    hnsw_m: int = 32,
    ef_construction: int = 128,
    ef_search: int = 128,
) -> CosineIndex:
    """An index over the rows of ``pool`` ``(n, dim)``; options only apply to their backend.

    ``nlist`` is lowered to ``n // 39`` (at least 1) so that k-means has the
    points per centroid faiss asks for, and ``nprobe`` to ``nlist``.
    """
    vectors = l2_normalize(pool)
    if vectors.shape[0] == 0:
        raise UserError("cosine search: the pool is empty; expected at least one vector")
    for name, value in [
        ("nlist", nlist),
        ("nprobe", nprobe),
        ("hnsw_m", hnsw_m),
        ("ef_construction", ef_construction),
        ("ef_search", ef_search),
    ]:
        if value < 1:
            raise UserError(f"cosine search: {name} must be >= 1, got {value}")
    if backend == "torch":
        return TorchExactIndex(vectors, pool_chunk=pool_chunk, query_chunk=query_chunk)
    if backend == "faiss_flat":
        return _faiss_flat(vectors)
    if backend == "faiss_ivf":
        return _faiss_ivf(vectors, nlist=nlist, nprobe=nprobe, seed=seed)
    if backend == "faiss_hnsw":
        return _faiss_hnsw(
            vectors, m=hnsw_m, ef_construction=ef_construction, ef_search=ef_search, seed=seed
        )
    raise UserError(f"cosine search: unknown backend {backend!r}; expected one of {BACKENDS}")


def neighbour_recall(found: np.ndarray, exact: np.ndarray) -> float:
    """Fraction of the exact neighbours that ``found`` also lists, over all queries.

    Both are ``(n_queries, k)`` index arrays; order within a row does not
    matter and -1 (not found) never matches.
    """
    found, exact = np.asarray(found), np.asarray(exact)
    if found.shape != exact.shape:
        raise ValueError(f"recall: found {found.shape} vs exact {exact.shape} neighbour arrays")
    if exact.size == 0:
        raise ValueError("recall: no neighbours to compare")
    hits = sum(
        np.intersect1d(f[f >= 0], e, assume_unique=False).size
        for f, e in zip(found, exact, strict=True)
    )
    return hits / exact.size


def recall_at_k(
    pool: np.ndarray, queries: np.ndarray, k: int, backend: Backend, **options
) -> float:
    """recall@k of ``backend`` (with its ``options``, see :func:`build_index`)
    against exact search with the ``torch`` backend on the same data."""
    _, exact = build_index(pool, "torch").search(queries, k)
    _, found = build_index(pool, backend, **options).search(queries, k)
    return neighbour_recall(found, exact)
