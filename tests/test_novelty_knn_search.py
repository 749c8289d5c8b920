"""Cosine kNN search backends: exact hand cases, chunk merging, faiss agreement, recall, auto."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from support_novelty import unit

from novelmap.errors import UserError
from novelmap_novelty_knn.search import (
    AUTO_MIN_POOL,
    BACKENDS,
    HybridIVFIndex,
    TorchExactIndex,
    _merge,
    build_index,
    l2_normalize,
    neighbour_recall,
    recall_at_k,
    resolve_backend,
)

torch.set_num_threads(1)


def clustered(n_clusters: int, per_cluster: int, dim: int, spread: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((n_clusters, dim))
    points = centres[:, None] + spread * rng.standard_normal((n_clusters, per_cluster, dim))
    return points.reshape(-1, dim).astype(np.float32)


def test_l2_normalize_makes_unit_rows_and_keeps_zero_rows_zero():
    out = l2_normalize(np.array([[3.0, 4.0], [0.0, 0.0], [0.0, -2.0]]))
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.0, 0.0], [0.0, -1.0]], rtol=1e-6)
    assert out.dtype == np.float32 and out.flags.c_contiguous


def test_l2_normalize_rejects_non_finite_and_wrong_rank():
    with pytest.raises(UserError, match="NaN or infinite"):
        l2_normalize(np.array([[1.0, np.nan]]))
    with pytest.raises(UserError, match=r"shape \(n, dim\)"):
        l2_normalize(np.zeros(3))


@pytest.mark.parametrize("backend", ["torch", "faiss_flat"])
def test_exact_backends_on_unit_vectors_at_known_angles(backend):
    # Pool at 0, 30, 90 and 180 degrees, stored with different lengths: only the angle counts.
    pool = np.array([unit(0), np.multiply(3, unit(30)), np.multiply(0.5, unit(90)), unit(180)])
    sims, idx = build_index(pool, backend).search(np.array([unit(10), unit(100)]), k=2)
    np.testing.assert_array_equal(idx, [[0, 1], [2, 1]])
    expected = np.cos(np.deg2rad([[10, 20], [10, 70]]))
    np.testing.assert_allclose(sims, expected, atol=1e-6)


def test_k_larger_than_pool_returns_the_whole_pool_in_order():
    pool = np.array([unit(0), unit(45), unit(90)])
    for backend in BACKENDS:
        sims, idx = build_index(pool, backend).search(np.array([unit(80)]), k=20)
        assert idx.shape == (1, 3), backend
        np.testing.assert_array_equal(idx, [[2, 1, 0]], err_msg=backend)
        np.testing.assert_allclose(sims, np.cos(np.deg2rad([[10, 35, 80]])), atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(
    n_pool=st.integers(1, 60),
    n_query=st.integers(1, 20),
    k=st.integers(1, 12),
    pool_chunk=st.integers(1, 70),
    query_chunk=st.integers(1, 25),
    seed=st.integers(0, 2**16),
)
def test_chunked_torch_search_equals_brute_force(n_pool, n_query, k, pool_chunk, query_chunk, seed):
    rng = np.random.default_rng(seed)
    pool = rng.standard_normal((n_pool, 5))
    queries = rng.standard_normal((n_query, 5))
    index = build_index(pool, "torch", pool_chunk=pool_chunk, query_chunk=query_chunk)
    sims, idx = index.search(queries, k)
    full = l2_normalize(queries).astype(np.float64) @ l2_normalize(pool).astype(np.float64).T
    k_eff = min(k, n_pool)
    expected = -np.sort(-full, axis=1)[:, :k_eff]
    np.testing.assert_allclose(sims, expected, atol=1e-5)
    # The indices point at vectors with exactly those similarities (robust to ties).
    np.testing.assert_allclose(np.take_along_axis(full, idx, axis=1), expected, atol=1e-5)
    assert all(len(set(row)) == k_eff for row in idx.tolist())


def test_torch_and_faiss_flat_find_the_same_neighbours():
    rng = np.random.default_rng(3)
    pool = rng.standard_normal((3000, 32)).astype(np.float32)
    queries = rng.standard_normal((200, 32)).astype(np.float32)
    s_torch, i_torch = build_index(pool, "torch", pool_chunk=700).search(queries, 20)
    s_faiss, i_faiss = build_index(pool, "faiss_flat").search(queries, 20)
    np.testing.assert_array_equal(i_torch, i_faiss)
    np.testing.assert_allclose(s_torch, s_faiss, atol=1e-5)


@pytest.mark.parametrize(
    ("backend", "options"),
    [
        ("faiss_ivf", {"nlist": 32, "nprobe": 4}),
        ("faiss_hnsw", {"hnsw_m": 16, "ef_search": 64}),
    ],
)
def test_approximate_backends_reach_high_recall_on_clustered_data(backend, options):
    pool = clustered(n_clusters=40, per_cluster=100, dim=24, spread=0.3, seed=0)
    queries = clustered(n_clusters=40, per_cluster=5, dim=24, spread=0.3, seed=0)[::2] + 0.01
    recall = recall_at_k(pool, queries, k=20, backend=backend, seed=1, **options)
    assert recall >= 0.9


def test_exact_backend_has_recall_one_and_a_starved_ivf_does_not():
    pool = clustered(n_clusters=40, per_cluster=100, dim=24, spread=0.3, seed=0)
    queries = np.random.default_rng(5).standard_normal((100, 24)).astype(np.float32)
    assert recall_at_k(pool, queries, k=10, backend="faiss_flat") == pytest.approx(1.0)
    starved = recall_at_k(pool, queries, k=10, backend="faiss_ivf", nlist=64, nprobe=1)
    assert starved < 0.9  # recall measures something: one probed list misses neighbours


@pytest.mark.parametrize("backend", ["faiss_ivf", "faiss_hnsw"])
def test_approximate_indices_are_a_function_of_data_and_seed(backend):
    pool = clustered(n_clusters=30, per_cluster=80, dim=16, spread=0.5, seed=2)
    queries = np.random.default_rng(9).standard_normal((300, 16)).astype(np.float32)
    opts = {"nlist": 48, "nprobe": 2, "hnsw_m": 4, "ef_search": 4, "ef_construction": 8}
    a = build_index(pool, backend, seed=7, **opts).search(queries, 10)[1]
    b = build_index(pool, backend, seed=7, **opts).search(queries, 10)[1]
    c = build_index(pool, backend, seed=8, **opts).search(queries, 10)[1]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # the seed really reaches k-means / the HNSW levels


def test_neighbour_recall_counts_matches_regardless_of_order_and_skips_missing():
    found = np.array([[1, 2], [3, -1]])
    exact = np.array([[2, 1], [3, 4]])
    assert neighbour_recall(found, exact) == pytest.approx(3 / 4)
    with pytest.raises(ValueError, match="found"):
        neighbour_recall(found[:1], exact)


def test_search_rejects_bad_input_with_a_clear_message():
    index = build_index(np.eye(3), "torch")
    with pytest.raises(UserError, match="queries have dimension 2, the pool has 3"):
        index.search(np.ones((1, 2)), 1)
    with pytest.raises(UserError, match="k must be >= 1"):
        index.search(np.ones((1, 3)), 0)
    with pytest.raises(UserError, match="unknown backend 'annoy'"):
        build_index(np.eye(3), "annoy")
    with pytest.raises(UserError, match="pool is empty"):
        build_index(np.zeros((0, 3)), "torch")


def test_empty_query_batch_gives_empty_result():
    sims, idx = build_index(np.eye(3), "faiss_flat").search(np.zeros((0, 3)), 2)
    assert sims.shape == (0, 2) and idx.shape == (0, 2)


def two_clusters_2d(per_cluster: int = 40) -> np.ndarray:
    """Unit vectors spread within +-5 degrees around 0 and around 90 degrees."""
    angles = np.r_[np.linspace(-5, 5, per_cluster), np.linspace(85, 95, per_cluster)]
    return np.array([unit(a) for a in angles], dtype=np.float32)


def test_ivf_lowers_nlist_to_what_kmeans_can_train_and_nprobe_to_nlist():
    index = build_index(two_clusters_2d(), "faiss_ivf", nlist=64, nprobe=16)
    assert index.index_.nlist == 80 // 39 == 2
    assert index.index_.nprobe == 2


def test_ivf_pads_missing_neighbours_with_nan_and_minus_one():
    # Two lists of 40 vectors; probing one list cannot yield 60 neighbours.
    index = build_index(two_clusters_2d(), "faiss_ivf", nlist=2, nprobe=1)
    sims, idx = index.search(np.array([unit(0)]), k=60)
    assert (idx[0, :40] >= 0).all() and (idx[0, :40] < 40).all()
    assert (idx[0, 40:] == -1).all() and np.isnan(sims[0, 40:]).all()


def mixed_clusters(n: int, dim: int, seed: int, n_queries: int = 256):
    """Pool and fresh queries around the same non-negative centres (post-ReLU-like)."""
    rng = np.random.default_rng(seed)
    centres = rng.random((64, dim))
    points = centres[rng.integers(0, 64, n + n_queries)]
    points = np.maximum(points + 0.15 * rng.standard_normal(points.shape), 0).astype(np.float32)
    return points[:n], points[n:]


def test_auto_is_exact_below_the_threshold_and_picks_the_ann_by_dimension_above():
    assert resolve_backend("auto", 99_999, 64) == "torch"
    assert resolve_backend("auto", AUTO_MIN_POOL, 64) == "faiss_ivfpq"
    assert resolve_backend("auto", AUTO_MIN_POOL, 8) == "faiss_ivf"
    assert resolve_backend("faiss_hnsw", 10, 8) == "faiss_hnsw"  # explicit choices stay
    pool, _ = mixed_clusters(2000, 32, seed=0)
    assert isinstance(build_index(pool, "auto", auto_min_pool=2001), TorchExactIndex)
    assert isinstance(build_index(pool, "auto", auto_min_pool=2000), HybridIVFIndex)
    ivf = build_index(pool[:, :8], "auto", auto_min_pool=2000)
    assert ivf.index_.nlist == round(2000**0.5) and ivf.index_.nprobe == 8


@pytest.mark.parametrize("dim", [8, 64])
def test_auto_ann_recall_at_20_is_at_least_095_against_exact(dim):
    pool, queries = mixed_clusters(20_000, dim, seed=1)
    recall = recall_at_k(pool, queries, k=20, backend="auto", auto_min_pool=10_000)
    assert recall >= 0.95


def test_ivfpq_returns_distinct_neighbours_best_first_with_exact_similarities():
    pool, queries = mixed_clusters(3000, 32, seed=2, n_queries=50)
    sims, idx = build_index(pool, "faiss_ivfpq").search(queries, 20)
    assert all(len(set(row)) == 20 for row in idx.tolist()) and (idx >= 0).all()
    assert (np.diff(sims, axis=1) <= 0).all()
    exact = np.take_along_axis(l2_normalize(queries) @ l2_normalize(pool).T, idx, axis=1)
    np.testing.assert_allclose(sims, exact, atol=1e-5)


def test_merge_drops_duplicates_and_pads_what_is_missing():
    sims = np.array([[0.9, 0.5, 0.9, 0.7]], np.float32)
    s, i = _merge(sims, np.array([[3, 1, 3, -1]]), 3)
    np.testing.assert_array_equal(i, [[3, 1, -1]])
    assert s[0, 0] == np.float32(0.9) and s[0, 1] == np.float32(0.5) and np.isnan(s[0, 2])


def test_ivfpq_search_is_deterministic_for_the_same_data_and_seed():
    pool, queries = mixed_clusters(3000, 32, seed=3)
    a = build_index(pool, "faiss_ivfpq", seed=4).search(queries, 20)
    b = build_index(pool, "faiss_ivfpq", seed=4).search(queries, 20)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"backend": "annoy"}, "unknown backend 'annoy'; expected one of ('auto', 'torch'"),
        ({"probe_fraction": 0.0}, "probe_fraction must be in (0, 1], got 0.0"),
        ({"refine_factor": 0}, "refine_factor must be >= 1, got 0"),
        ({"auto_min_pool": 0}, "auto_min_pool must be >= 1, got 0"),
    ],
)
def test_bad_index_parameters_give_a_one_line_error(options, message):
    with pytest.raises(UserError) as err:
        build_index(np.eye(3), **{"backend": "auto", **options})
    assert message in str(err.value) and "\n" not in str(err.value)


def test_ivfpq_answers_a_large_batch_in_blocks_as_it_answers_each_query():
    pool, queries = mixed_clusters(3000, 32, seed=5, n_queries=2300)  # > one 64 MB block
    index = build_index(pool, "faiss_ivfpq")
    sims, idx = index.search(queries, 20)
    s_one, i_one = index.search(queries[-5:], 20)
    np.testing.assert_array_equal(idx[-5:], i_one)
    np.testing.assert_allclose(sims[-5:], s_one, atol=1e-6)
