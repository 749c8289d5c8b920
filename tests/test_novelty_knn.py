"""kNN novelty estimator: hand-worked scores, small pools, the pool cap, layers, errors."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from support_novelty import (
    IdentityEmbedder,
    PatchProjectionSegmenter,
    pool_of,
    unit,
    unseen_class_case,
)

from novelmap.errors import UserError
from novelmap.interfaces import Cell, LabelledPool
from novelmap_novelty_knn.estimator import KNNNovelty, KNNParams

torch.set_num_threads(1)


def embedding_pool(vectors) -> LabelledPool:
    """A pool of one "image" whose embedding grid is ``1 x n`` of the given vectors."""
    emb = np.asarray(vectors, dtype=np.float32)[None, None]  # (1, 1, n, D)
    return pool_of(emb, np.zeros(emb.shape[:3], dtype=np.int64))


def test_score_is_one_minus_mean_cosine_of_k_nearest_worked_by_hand():
    pool = embedding_pool([unit(0), unit(30), unit(90)])
    est = KNNNovelty(k=2).fit(pool, IdentityEmbedder(), seed=0)
    # Query patches at 10 and 60 degrees (stored with length 2: only direction counts).
    query = 2 * np.array([[[unit(10), unit(60)]]], dtype=np.float32)  # (1, 1, 2, 2)
    heat = est.score(query, [Cell(0, 0)])
    # 10 deg: neighbours 0 (10 deg away) and 30 (20 deg). 60 deg: 30 and 90, both 30 deg away.
    expected = [[[1 - (np.cos(np.deg2rad(10)) + np.cos(np.deg2rad(20))) / 2,
                  1 - np.cos(np.deg2rad(30))]]]  # fmt: skip
    assert heat.shape == (1, 1, 2)
    np.testing.assert_allclose(heat, expected, atol=1e-6)


def test_a_patch_identical_to_a_pool_patch_scores_zero_and_an_opposite_one_two():
    pool = embedding_pool([unit(120)])
    est = KNNNovelty(k=1).fit(pool, IdentityEmbedder(), seed=0)
    heat = est.score(np.array([[[unit(120), unit(300)]]], dtype=np.float32), [Cell(0, 0)])
    np.testing.assert_allclose(heat, [[[0.0, 2.0]]], atol=1e-6)


def test_pool_smaller_than_k_averages_over_the_whole_pool():
    pool = embedding_pool([unit(0), unit(90)])
    est = KNNNovelty(k=20).fit(pool, IdentityEmbedder(), seed=0)
    heat = est.score(np.array([[[unit(0)]]], dtype=np.float32), [Cell(0, 0)])
    np.testing.assert_allclose(heat, [[[1 - (1 + 0) / 2]]], atol=1e-6)
    assert est.pool_size_ == 2


@pytest.mark.parametrize(
    "backend", ["auto", "torch", "faiss_flat", "faiss_ivf", "faiss_ivfpq", "faiss_hnsw"]
)
def test_every_backend_scores_the_hand_case(backend):
    pool = embedding_pool([unit(a) for a in range(0, 360, 15)])
    est = KNNNovelty(k=3, backend=backend, patch_grid=None).fit(pool, IdentityEmbedder(), seed=0)
    heat = est.score(np.array([[[unit(5)]]], dtype=np.float32), [Cell(0, 0)])
    # Neighbours at 0, 15 and 345 degrees: 5, 10 and 20 degrees away.
    expected = 1 - np.cos(np.deg2rad([5, 10, 20])).mean()
    np.testing.assert_allclose(heat, [[[expected]]], atol=1e-6)


def test_exact_backends_give_identical_heatmaps_on_the_synthetic_case():
    segmenter, pool, query, _ = unseen_class_case()
    cells = [Cell(0, i) for i in range(len(query))]
    heats = [
        KNNNovelty(backend=b).fit(pool, segmenter, seed=0).score(query, cells)
        for b in ("torch", "faiss_flat")
    ]
    np.testing.assert_allclose(heats[0], heats[1], atol=1e-5)


def test_pool_cap_is_a_seeded_uniform_subsample():
    rng = np.random.default_rng(0)
    vectors = rng.standard_normal((1, 10, 10, 4)).astype(np.float32)  # 100 pool vectors
    pool = pool_of(vectors, np.zeros((1, 10, 10), dtype=np.int64))
    fit = lambda seed: KNNNovelty(k=5, max_pool=30, patch_grid=None).fit(  # noqa: E731
        pool, IdentityEmbedder(), seed=seed
    )
    a, b, c = fit(1), fit(1), fit(2)
    assert a.pool_size_ == 30 and len(np.unique(a.pool_indices_)) == 30
    np.testing.assert_array_equal(a.pool_indices_, b.pool_indices_)
    assert not np.array_equal(a.pool_indices_, c.pool_indices_)
    # Scores equal those of an uncapped estimator fitted on exactly that subsample.
    kept = vectors.reshape(-1, 4)[a.pool_indices_][None, None]
    sub = pool_of(kept, np.zeros(kept.shape[:3], dtype=np.int64))
    ref = KNNNovelty(k=5, patch_grid=None).fit(sub, IdentityEmbedder(), seed=0)
    query = rng.standard_normal((2, 3, 3, 4)).astype(np.float32)
    cells = [Cell(0, 0), Cell(0, 1)]
    np.testing.assert_allclose(a.score(query, cells), ref.score(query, cells), atol=1e-6)


def test_cap_above_pool_size_keeps_everything():
    pool = embedding_pool([unit(0), unit(90)])
    est = KNNNovelty(max_pool=10, patch_grid=None).fit(pool, IdentityEmbedder(), seed=0)
    assert est.pool_indices_ is None and est.pool_size_ == 2


def test_layer_defaults_to_the_segmenter_default_and_can_be_chosen():
    segmenter, pool, query, _ = unseen_class_case(n_pool=3, n_query=2)
    cells = [Cell(0, 0), Cell(0, 1)]
    default = KNNNovelty().fit(pool, segmenter, seed=0)
    assert default.layer_ == "features"
    wide = KNNNovelty(layer="wide").fit(pool, segmenter, seed=0)
    wide.score(query, cells)
    assert wide.index_.dim == PatchProjectionSegmenter.LAYERS["wide"]
    assert segmenter.embed_calls[-1] == (2, "wide")


def test_pool_is_embedded_in_batches():
    segmenter, pool, _, _ = unseen_class_case(n_pool=7)
    KNNNovelty(embed_batch_size=3).fit(pool, segmenter, seed=0)
    assert [n for n, _ in segmenter.embed_calls] == [3, 3, 1]


def test_heatmap_shape_follows_the_embedding_grid():
    segmenter, pool, query, _ = unseen_class_case(n_pool=2, n_query=3)
    est = KNNNovelty().fit(pool, segmenter, seed=0)
    heat = est.score(query, [Cell(0, i) for i in range(3)])
    assert heat.shape == (3, 8, 8) and heat.dtype == np.float32
    assert (heat >= 0).all() and (heat <= 2).all()


def test_patch_grid_scores_block_means_of_a_fine_embedding():
    rng = np.random.default_rng(3)
    fine = rng.random((2, 4, 4, 3)).astype(np.float32)  # 2 pool images, 4 x 4 patches
    blocks = fine.reshape(2, 2, 2, 2, 2, 3).mean(axis=(2, 4))  # their 2 x 2 block means
    pooled = KNNNovelty(k=3, patch_grid=2)
    pooled.fit(pool_of(fine, np.zeros((2, 4, 4), np.int64)), IdentityEmbedder(), seed=0)
    by_hand = KNNNovelty(k=3, patch_grid=None)
    by_hand.fit(pool_of(blocks, np.zeros((2, 2, 2), np.int64)), IdentityEmbedder(), seed=0)
    assert pooled.pool_size_ == by_hand.pool_size_ == 8
    query = rng.random((1, 4, 4, 3)).astype(np.float32)
    q_blocks = query.reshape(1, 2, 2, 2, 2, 3).mean(axis=(2, 4))
    heat = pooled.score(query, [Cell(0, 0)])
    assert heat.shape == (1, 2, 2)
    np.testing.assert_allclose(heat, by_hand.score(q_blocks, [Cell(0, 0)]), atol=1e-6)


def test_errors_name_what_was_expected():
    pool = embedding_pool([unit(0)])
    est = KNNNovelty()
    with pytest.raises(RuntimeError, match="before fit"):
        est.score(np.zeros((1, 1, 1, 2), np.float32), [Cell(0, 0)])
    est.fit(pool, IdentityEmbedder(), seed=0)
    with pytest.raises(UserError, match="2 images but 1 cells"):
        est.score(np.zeros((2, 1, 1, 2), np.float32), [Cell(0, 0)])
    with pytest.raises(UserError, match=r"shape \(N, H, W, C\)"):
        est.score(np.zeros((1, 2), np.float32), [Cell(0, 0)])
    with pytest.raises(UserError, match="queries have dimension 3, the pool has 2"):
        est.score(np.zeros((1, 1, 1, 3), np.float32), [Cell(0, 0)])
    nan_pool = pool_of(np.full((1, 1, 1, 2), np.nan, np.float32), np.zeros((1, 1, 1), np.int64))
    with pytest.raises(UserError, match="NaN or infinite"):
        KNNNovelty().fit(nan_pool, IdentityEmbedder(), seed=0)
    empty = pool_of(np.zeros((0, 1, 1, 2), np.float32), np.zeros((0, 1, 1), np.int64))
    with pytest.raises(UserError, match="no images"):
        KNNNovelty().fit(empty, IdentityEmbedder(), seed=0)


def test_params_validate_and_build_the_estimator():
    params = KNNParams(k=5, backend="faiss_hnsw")
    est = KNNNovelty(**params.model_dump())
    assert est.k == 5 and est.backend == "faiss_hnsw" and est.layer is None
    with pytest.raises(ValueError, match="k"):
        KNNParams(k=0)
    with pytest.raises(ValueError, match="backend"):
        KNNParams(backend="annoy")


def test_neighbours_an_approximate_search_misses_are_left_out_of_the_mean():
    angles = np.r_[np.linspace(-5, 5, 40), np.linspace(85, 95, 40)]
    pool = embedding_pool([unit(a) for a in angles])
    est = KNNNovelty(k=60, backend="faiss_ivf", nlist=2, nprobe=1, patch_grid=None)
    est.fit(pool, IdentityEmbedder(), seed=0)
    heat = est.score(np.array([[[unit(0)]]], dtype=np.float32), [Cell(0, 0)])
    # Only the 40 vectors of the probed list are found: the mean is over those.
    expected = 1 - np.cos(np.deg2rad(np.linspace(-5, 5, 40))).mean()
    np.testing.assert_allclose(heat, [[[expected]]], atol=1e-6)


def clustered_pool(n: int, dim: int, seed: int):
    """``n`` post-ReLU-like vectors as one pool "image" of 1 x n patches."""
    rng = np.random.default_rng(seed)
    centres = rng.random((32, dim))
    vectors = np.maximum(centres[rng.integers(0, 32, n)] + 0.2 * rng.standard_normal((n, dim)), 0)
    return embedding_pool(vectors)


def test_auto_scores_the_same_twice_and_says_which_backend_it_searched():
    pool = clustered_pool(3000, 32, seed=0)
    query = np.random.default_rng(1).random((2, 4, 4, 32)).astype(np.float32)
    cells = [Cell(0, 0), Cell(0, 1)]
    fit = lambda **kw: KNNNovelty(patch_grid=None, **kw).fit(  # noqa: E731
        pool, IdentityEmbedder(), seed=3
    )
    a, b = fit(auto_min_pool=3000), fit(auto_min_pool=3000)
    assert a.backend_ == "faiss_ivfpq" and fit().backend_ == "torch"
    np.testing.assert_array_equal(a.score(query, cells), b.score(query, cells))
    exact = KNNNovelty(patch_grid=None, backend="torch").fit(pool, IdentityEmbedder(), seed=3)
    np.testing.assert_allclose(a.score(query, cells), exact.score(query, cells), atol=2e-3)


def test_params_defaults_agree_with_the_constructor():
    import inspect

    defaults = {name: p.default for name, p in inspect.signature(KNNNovelty).parameters.items()}
    assert defaults == {name: f.default for name, f in KNNParams.model_fields.items()}
    assert all(f.description for f in KNNParams.model_fields.values())


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"backend": "annoy"}, "unknown backend 'annoy'"),
        ({"probe_fraction": 1.5}, "probe_fraction must be in (0, 1]"),
    ],
)
def test_a_bad_index_parameter_fails_in_one_line(options, message):
    ((name, value),) = options.items()
    with pytest.raises(UserError, match=f"^KNNNovelty.{name}: ") as err:
        KNNNovelty(**options)  # refused when built, like a config
    assert "\n" not in str(err.value)
    # Set behind the validation's back, it still fails the fit in one line.
    knn = KNNNovelty()
    setattr(knn, name, value)
    pool = embedding_pool([unit(0), unit(90)])
    with pytest.raises(UserError, match=re.escape(message)) as err:
        knn.fit(pool, IdentityEmbedder(), seed=0)
    assert "\n" not in str(err.value)
