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
``faiss_ivfpq``
    Approximate, two IVF scans over one k-means quantizer of about sqrt(n)
    lists (see :class:`HybridIVFIndex`): 8-bit codes of the ``nprobe``
    nearest lists, 4-bit fast-scan codes (one 16-level code book per
    dimension) of a larger share of lists (:func:`pq_nprobe`); the best
    ``refine_factor * k`` candidates of each are re-ranked by their exact
    similarity. Pools under 624 vectors (too few to train 16 codes per
    dimension) are searched exactly with ``IndexFlatIP``.
``faiss_hnsw``
    Approximate, ``IndexHNSWFlat`` graph with ``M`` links per node,
    ``ef_construction`` / ``ef_search`` beam widths. Node levels are drawn
    from a seeded generator and the graph is built on one thread, because a
    multi-threaded insert order can change the graph from run to run.

``auto`` (the estimator's default) is exact ``torch`` below ``auto_min_pool``
vectors. From there it is ``faiss_ivf`` with about sqrt(n) lists and
``nprobe`` of them below ``auto_pq_min_dim`` dimensions, where floats are
cheap to scan and 4-bit codes too coarse (the 20 neighbours lie within 0.001
in cosine), and ``faiss_ivfpq`` from it (see :func:`resolve_backend`).

:func:`recall_at_k` measures an approximate backend against exact search.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

import numpy as np
import torch

from novelmap.api import UserError

Backend = Literal["auto", "torch", "faiss_flat", "faiss_ivf", "faiss_ivfpq", "faiss_hnsw"]
#: The concrete backends; ``auto`` picks one of them by pool size and dimension.
BACKENDS: tuple[str, ...] = ("torch", "faiss_flat", "faiss_ivf", "faiss_ivfpq", "faiss_hnsw")
INDEX_CHOICES: tuple[str, ...] = ("auto", *BACKENDS)
EXACT_BACKENDS: tuple[str, ...] = ("torch", "faiss_flat")

#: ``auto`` searches approximately from this pool size on, exactly below. Measured
#: (BENCHMARKS.md, knn): the smallest pool size benchmarked where the ANN at its
#: defaults beats exact torch search with recall@20 >= 0.95 on clustered and real
#: embeddings at D = 8, 64 and 512 (at 50k an earlier variant gave 0.949 at D = 64).
AUTO_MIN_POOL = 100_000
#: ``auto``'s ANN is ``faiss_ivfpq`` from this dimension on, ``faiss_ivf`` below.
AUTO_PQ_MIN_DIM = 32
#: ``faiss_ivfpq`` defaults: share of lists scanned by 4-bit codes at 1M vectors,
#: candidates re-ranked per neighbour and scan.
PROBE_FRACTION = 0.16
REFINE_FACTOR = 6

#: faiss warns below this many training points per k-means centroid; the IVF
#: index lowers ``nlist`` instead of training on too few points per list.
MIN_POINTS_PER_CENTROID = 39
#: ``faiss_ivfpq`` trains k-means on at most this many points per list: at 1M
#: vectors the build stays at seconds, and more points did not raise recall.
IVFPQ_TRAIN_POINTS_PER_LIST = 64
#: :func:`pq_nprobe`'s reference: the lists of a 1M-vector pool.
PQ_REFERENCE_NLIST = 1000


def resolve_backend(
    backend: str,
    n: int,
    dim: int,
    auto_min_pool: int = AUTO_MIN_POOL,
    auto_pq_min_dim: int = AUTO_PQ_MIN_DIM,
) -> str:
    """The concrete backend for a pool of ``n`` vectors of ``dim`` (``auto``: by both)."""
    if backend == "auto":
        if n < auto_min_pool:
            return "torch"
        return "faiss_ivfpq" if dim >= auto_pq_min_dim else "faiss_ivf"
    if backend not in BACKENDS:
        raise UserError(
            f"cosine search: unknown backend {backend!r}; expected one of {INDEX_CHOICES}"
        )
    return backend


def ivf_nlist(n: int) -> int:
    """About sqrt(n) lists (the IVF rule of thumb), at most ``n // 39``, at least 1."""
    return max(1, min(round(math.sqrt(n)), n // MIN_POINTS_PER_CENTROID))


def pq_nprobe(nlist: int, probe_fraction: float) -> int:
    """Lists ``faiss_ivfpq`` scans by codes: ``probe_fraction`` of them at 1000
    lists (1M vectors), a larger share of fewer lists, as ``nlist ** -0.35``
    (measured: 0.16 of 1000 lists and 0.24 of 316 both give recall@20 about 0.96)."""
    share = probe_fraction * (PQ_REFERENCE_NLIST / nlist) ** 0.35
    return min(nlist, max(1, math.ceil(share * nlist)))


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


class HybridIVFIndex(CosineIndex):
    """``faiss_ivfpq``: candidates from two IVF scans over one k-means
    quantizer, re-ranked by their exact similarity.

    8-bit codes of the ``nprobe`` nearest lists find the neighbours of real
    embeddings, which lie close together in a few lists where 4-bit codes
    cannot rank them; 4-bit fast-scan codes of many more lists find those of
    queries far from the pool (novel ones), spread over many lists that only
    such codes are cheap enough to scan. Scanning codes instead of floats
    also cuts the memory traffic, which bounds an IVF scan at 1M vectors.
    """

    def __init__(self, pool, near, wide, parts, refine_factor: int):
        self.pool_, self.near_, self.wide_, self.parts_ = pool, near, wide, parts
        self.refine_factor = refine_factor
        self.size, self.dim = pool.shape

    def _search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        kc = min(self.size, self.refine_factor * k)
        # Blocks of queries keep the gathered candidates under 64 MB (a whole map at once).
        rows = max(1, 2**24 // (2 * kc * self.dim))
        parts = [self._block(queries[i : i + rows], k, kc) for i in range(0, len(queries), rows)]
        return np.concatenate([s for s, _ in parts]), np.concatenate([i for _, i in parts])

    def _block(self, queries: np.ndarray, k: int, kc: int) -> tuple[np.ndarray, np.ndarray]:
        cand = np.c_[self.near_.search(queries, kc)[1], self.wide_.search(queries, kc)[1]]
        ok = cand >= 0
        sims = np.einsum("qd,qcd->qc", queries, self.pool_[np.where(ok, cand, 0)])
        return _merge(sims, np.where(ok, cand, -1), k)


def _merge(sims: np.ndarray, idx: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Best ``k`` distinct indices per row, best first; -1 / NaN where fewer."""
    sims = np.where(idx >= 0, sims, -np.inf).astype(np.float32)
    order = np.argsort(idx, axis=1, kind="stable")
    idx, sims = np.take_along_axis(idx, order, 1), np.take_along_axis(sims, order, 1)
    dup = np.zeros(idx.shape, bool)
    dup[:, 1:] = idx[:, 1:] == idx[:, :-1]  # the same vector from both indexes
    sims[dup] = -np.inf
    best = np.argsort(-sims, axis=1, kind="stable")[:, :k]
    sims, idx = np.take_along_axis(sims, best, 1), np.take_along_axis(idx, best, 1)
    missing = ~np.isfinite(sims)
    sims[missing], idx[missing] = np.nan, -1
    return sims, idx


def _faiss_ivfpq(
    pool: np.ndarray, *, nprobe: int, probe_fraction: float, refine_factor: int, seed: int
) -> CosineIndex:
    import faiss

    n, dim = pool.shape
    if n < 16 * MIN_POINTS_PER_CENTROID:  # too few to train 16 codes per dimension
        return _faiss_flat(pool)
    nlist = ivf_nlist(n)
    quantizer = faiss.IndexFlatIP(dim)
    ip = faiss.METRIC_INNER_PRODUCT
    wide = faiss.IndexIVFPQFastScan(quantizer, dim, nlist, dim, 4, ip)
    wide.cp.seed = wide.pq.cp.seed = int(seed) % 2**31
    wide.cp.max_points_per_centroid = IVFPQ_TRAIN_POINTS_PER_LIST
    near = faiss.IndexIVFScalarQuantizer(quantizer, dim, nlist, faiss.ScalarQuantizer.QT_8bit, ip)
    for index in (wide, near):  # the first trains the shared quantizer, both their codes
        index.train(pool)
        index.add(pool)
    wide.nprobe = pq_nprobe(nlist, probe_fraction)
    near.nprobe = min(nprobe, nlist)
    return HybridIVFIndex(pool, near, wide, quantizer, refine_factor)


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
    probe_fraction: float = PROBE_FRACTION,
    refine_factor: int = REFINE_FACTOR,
    auto_min_pool: int = AUTO_MIN_POOL,
    auto_pq_min_dim: int = AUTO_PQ_MIN_DIM,
) -> CosineIndex:
    """An index over the rows of ``pool`` ``(n, dim)``; options only apply to their backend.

    ``nlist`` is lowered to ``n // 39`` (at least 1) so that k-means has the
    points per centroid faiss asks for, and ``nprobe`` to ``nlist``. ``auto``
    replaces ``nlist`` by about sqrt(n) (as ``faiss_ivfpq`` does).
    """
    if not 0.0 < probe_fraction <= 1.0:
        raise UserError(f"cosine search: probe_fraction must be in (0, 1], got {probe_fraction}")
    vectors = l2_normalize(pool)
    if vectors.shape[0] == 0:
        raise UserError("cosine search: the pool is empty; expected at least one vector")
    for name, value in [
        ("nlist", nlist),
        ("nprobe", nprobe),
        ("hnsw_m", hnsw_m),
        ("ef_construction", ef_construction),
        ("ef_search", ef_search),
        ("refine_factor", refine_factor),
        ("auto_min_pool", auto_min_pool),
        ("auto_pq_min_dim", auto_pq_min_dim),
    ]:
        if value < 1:
            raise UserError(f"cosine search: {name} must be >= 1, got {value}")
    n, dim = vectors.shape
    if backend == "auto" and n >= auto_min_pool:
        nlist = ivf_nlist(n)
    backend = resolve_backend(backend, n, dim, auto_min_pool, auto_pq_min_dim)
    if backend == "torch":
        return TorchExactIndex(vectors, pool_chunk=pool_chunk, query_chunk=query_chunk)
    if backend == "faiss_flat":
        return _faiss_flat(vectors)
    if backend == "faiss_ivf":
        return _faiss_ivf(vectors, nlist=nlist, nprobe=nprobe, seed=seed)
    if backend == "faiss_ivfpq":
        return _faiss_ivfpq(
            vectors,
            nprobe=nprobe,
            probe_fraction=probe_fraction,
            refine_factor=refine_factor,
            seed=seed,
        )
    return _faiss_hnsw(
        vectors, m=hnsw_m, ef_construction=ef_construction, ef_search=ef_search, seed=seed
    )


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
