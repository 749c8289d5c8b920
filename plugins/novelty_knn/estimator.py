"""kNN novelty: how far a patch's embedding is from its nearest labelled ones.

Every labelled cell is embedded with the segmenter (layer ``layer``, by
default the segmenter's ``default_layer``, ``conv1_2`` for the FCN) and the
layer's map average-pooled to a ``patch_grid x patch_grid`` patch grid (8 x 8:
16 px patches of a 128 px cell; see ``novelmap.api.pool_patch_grid``);
each patch gives one vector, all of them L2-normalised form the pool. A new patch's novelty is

    novelty = 1 - (1/k) * sum_{j=1..k} cos(e, e_j)

over its ``k`` nearest pool vectors ``e_j`` by cosine similarity, i.e. the
mean cosine distance to them. The paper's score D is the mean cosine
*similarity* of the k neighbours (high = familiar); this is ``1 - D``, so
higher means more novel as ``NoveltyEstimator`` requires, and the ranking of
patches is exactly reversed, nothing else. Values lie in ``[0, 2]``;
non-negative embeddings (after a ReLU) keep them in ``[0, 1]``.

A pool with fewer than ``k`` vectors uses all of them. ``max_pool`` caps the
pool by a uniform subsample drawn from the fit seed.

The default ``backend`` ``auto`` searches exactly below ``auto_min_pool``
vectors (100k; the default 24 x 24-cell world gives at most 36,864) and
approximately from there, with recall@20 >= 0.95 against exact search in the
benchmark (see ``novelmap_novelty_knn.search``, BENCHMARKS.md knn). Scores
are deterministic for a given pool, seed and faiss thread count.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from novelmap.api import Configurable, PatchEmbeddingEstimator, PooledEmbeddingParams
from novelmap_novelty_knn.search import (
    AUTO_MIN_POOL,
    AUTO_PQ_MIN_DIM,
    PROBE_FRACTION,
    REFINE_FACTOR,
    CosineIndex,
    build_index,
    resolve_backend,
)


class KNNParams(PooledEmbeddingParams):
    """Parameters of the kNN novelty estimator."""

    k: int = Field(20, ge=1, description="number of nearest labelled patches averaged per patch")
    backend: Literal["auto", "torch", "faiss_flat", "faiss_ivf", "faiss_ivfpq", "faiss_hnsw"] = (
        Field(
            "auto",
            description="search backend: auto = exact torch below auto_min_pool vectors, "
            "approximate from there; exact torch or faiss flat; approximate IVF, IVF-PQ or HNSW",
        )
    )
    max_pool: int | None = Field(
        None, ge=1, description="cap on pool vectors, by seeded uniform subsampling; null = all"
    )
    pool_chunk: int = Field(
        8192, ge=1, description="torch backend: pool vectors per similarity-matrix chunk"
    )
    nlist: int = Field(
        64, ge=1, description="faiss_ivf: number of k-means lists (auto: about sqrt(pool))"
    )
    nprobe: int = Field(
        8, ge=1, description="faiss_ivf, faiss_ivfpq (8-bit scan), auto: lists searched per query"
    )
    probe_fraction: float = Field(
        PROBE_FRACTION,
        gt=0.0,
        le=1.0,
        description="faiss_ivfpq: share of lists scanned by 4-bit codes at 1M vectors "
        "(a larger share of smaller pools)",
    )
    refine_factor: int = Field(
        REFINE_FACTOR,
        ge=1,
        description="faiss_ivfpq: candidates per neighbour and scan re-ranked exactly",
    )
    auto_min_pool: int = Field(
        AUTO_MIN_POOL, ge=1, description="auto: pool size from which search is approximate"
    )
    auto_pq_min_dim: int = Field(
        AUTO_PQ_MIN_DIM,
        ge=1,
        description="auto: embedding dimension from which the ANN is faiss_ivfpq, faiss_ivf below",
    )
    hnsw_m: int = Field(32, ge=2, description="faiss_hnsw: graph links per node (M)")
    ef_construction: int = Field(128, ge=1, description="faiss_hnsw: beam width while building")
    ef_search: int = Field(128, ge=1, description="faiss_hnsw: beam width while searching")


class KNNNovelty(Configurable, PatchEmbeddingEstimator):
    """Mean cosine distance to the ``k`` nearest labelled patches (see module docstring).

    ``fit`` and ``score`` are ``PatchEmbeddingEstimator``'s: they embed the
    pool or the images and call :meth:`fit_vectors` or :meth:`novelty`.
    """

    Params = KNNParams
    who = "knn novelty"

    def fit_vectors(self, vectors: np.ndarray, *, seed: int) -> KNNNovelty:
        """Index raw embedding vectors ``(n, D)`` as the pool (no segmenter needed)."""
        self.pool_indices_ = self._subsample(len(vectors), seed)
        if self.pool_indices_ is not None:
            vectors = vectors[self.pool_indices_]
        self.index_: CosineIndex = build_index(
            vectors,
            self.backend,
            seed=seed,
            pool_chunk=self.pool_chunk,
            nlist=self.nlist,
            nprobe=self.nprobe,
            hnsw_m=self.hnsw_m,
            ef_construction=self.ef_construction,
            ef_search=self.ef_search,
            probe_fraction=self.probe_fraction,
            refine_factor=self.refine_factor,
            auto_min_pool=self.auto_min_pool,
            auto_pq_min_dim=self.auto_pq_min_dim,
        )
        #: The concrete backend searched (``auto`` resolved by pool size and dimension).
        self.backend_ = resolve_backend(
            self.backend, len(vectors), vectors.shape[1], self.auto_min_pool, self.auto_pq_min_dim
        )
        self.pool_size_ = len(vectors)
        return self

    def _subsample(self, n: int, seed: int) -> np.ndarray | None:
        """Sorted row indices of a seeded uniform subsample, or None to keep all ``n``."""
        if self.max_pool is None or n <= self.max_pool:
            return None
        rng = np.random.default_rng(seed)
        return np.sort(rng.choice(n, size=self.max_pool, replace=False))

    def novelty(self, vectors: np.ndarray) -> np.ndarray:
        """Novelty of raw embedding vectors ``(n, D)`` against the fitted pool, ``(n,)``."""
        sims, _ = self.index_.search(vectors, self.k)
        # Approximate backends may miss neighbours (NaN); average the ones found. A
        # query with none found is given similarity 0, i.e. novelty 1.
        found = np.isfinite(sims)
        total = np.where(found, sims, 0.0).sum(axis=1, dtype=np.float64)
        mean_sim = total / np.maximum(found.sum(axis=1), 1)
        # Rounding can push a similarity a hair above 1; novelty is a distance, never negative.
        return np.clip(1.0 - mean_sim, 0.0, 2.0).astype(np.float32)
