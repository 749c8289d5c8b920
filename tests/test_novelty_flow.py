"""Flow novelty: whitening algebra, density of a known Gaussian, early stopping, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import zuko
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal
from support_novelty import IdentityEmbedder, pool_of, unseen_class_case

from novelmap.errors import UserError
from novelmap.interfaces import Cell
from novelmap_novelty_flow.estimator import FlowNovelty, FlowParams
from novelmap_novelty_flow.frozen import FrozenMAF
from novelmap_novelty_flow.training import FlowConfig, mean_nll, train_flow
from novelmap_novelty_flow.whitening import PCAWhitener

torch.set_num_threads(1)


def known_gaussian(dim: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((dim, dim))
    return 3 * rng.standard_normal(dim), a @ a.T + 0.5 * np.eye(dim)


@pytest.fixture(scope="module")
def gaussian_fit():
    """A flow fitted on 3000 samples of a known 4-D Gaussian, and 400 test points."""
    mean, cov = known_gaussian(4, seed=0)
    rng = np.random.default_rng(1)
    train = rng.multivariate_normal(mean, cov, size=3000)
    test = rng.multivariate_normal(mean, cov, size=400)
    est = FlowNovelty(pca_dim=None).fit_vectors(train, seed=0)
    return est, test, multivariate_normal(mean, cov).logpdf(test)


# -- whitening ---------------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(10, 80), full=st.integers(2, 7), dim=st.integers(1, 7), seed=st.integers(0, 999)
)
@example(n=10, full=7, dim=7, seed=133)  # a near-singular random mixing once hit the floor
def test_whitened_pool_has_zero_mean_and_unit_covariance(n, full, dim, seed):
    rng = np.random.default_rng(seed)
    # A well-conditioned mixing (rotation times scales in [0.3, 3]): directions
    # below RELATIVE_VARIANCE_FLOOR are floored on purpose and not unit after.
    rotation, _ = np.linalg.qr(rng.standard_normal((full, full)))
    mixing = rotation * rng.uniform(0.3, 3.0, size=full)
    shift = rng.standard_normal(full)
    x = rng.standard_normal((n, full)) @ mixing + shift
    w = PCAWhitener.fit(x, dim)
    assert w.dim == min(dim, full, n - 1)
    z = w.transform(x).astype(np.float64)
    np.testing.assert_allclose(z.mean(axis=0), 0, atol=1e-4)
    np.testing.assert_allclose(
        np.cov(z, rowvar=False).reshape(w.dim, w.dim), np.eye(w.dim), atol=1e-3
    )
    np.testing.assert_allclose(w.components.T @ w.components, np.eye(w.dim), atol=1e-8)
    assert np.all(np.diff(w.variances) <= 0)  # largest variance first


def test_whitening_jacobian_is_minus_half_log_det_of_the_covariance():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((500, 3)) @ np.diag([1.0, 2.0, 5.0])
    w = PCAWhitener.fit(x)
    _, logdet = np.linalg.slogdet(np.cov(x, rowvar=False))
    assert w.log_det_jacobian == pytest.approx(-0.5 * logdet, rel=1e-10)
    np.testing.assert_allclose(w.variances, np.sort(np.var(x, axis=0, ddof=1))[::-1], rtol=0.2)


def test_whitening_is_reproducible_including_eigenvector_signs():
    x = np.random.default_rng(0).standard_normal((50, 4))
    a, b = PCAWhitener.fit(x, 3), PCAWhitener.fit(x.copy(), 3)
    np.testing.assert_array_equal(a.components, b.components)
    largest = np.abs(a.components).argmax(axis=0)
    assert (a.components[largest, np.arange(3)] > 0).all()


def test_dead_feature_does_not_blow_up_whitening():
    x = np.random.default_rng(0).standard_normal((100, 3))
    x[:, 2] = 0.0  # a ReLU unit that never fires
    z = PCAWhitener.fit(x).transform(x)
    assert np.isfinite(z).all()


# -- density of a known Gaussian ---------------------------------------------
def test_flow_recovers_the_log_density_of_a_known_gaussian(gaussian_fit):
    est, test, true_log_p = gaussian_fit
    err = est.log_density(test, space="projected") - true_log_p
    # A Gaussian fitted by maximum likelihood to 3000 samples in 4-D already errs
    # by ~0.05 nats per point; the flow has more freedom and stops early, so allow
    # a few times that per point, and much less for the average (the bias).
    assert abs(err.mean()) < 0.1
    assert np.abs(err).mean() < 0.25
    assert np.corrcoef(est.log_density(test, space="projected"), true_log_p)[0, 1] > 0.99


def test_novelty_is_whitened_nll_and_differs_from_the_input_nll_by_the_jacobian(gaussian_fit):
    est, test, true_log_p = gaussian_fit
    whitened = est.log_density(test, space="whitened")
    projected = est.log_density(test, space="projected")
    # The constant is the whitening Jacobian, -1/2 log det of the fitted covariance.
    np.testing.assert_allclose(projected - whitened, est.whitener_.log_det_jacobian, atol=1e-9)
    np.testing.assert_allclose(est.novelty(test), -whitened, rtol=1e-5, atol=1e-5)
    # So both spaces rank points identically.
    np.testing.assert_array_equal(np.argsort(whitened), np.argsort(projected))


def test_points_far_from_the_gaussian_are_more_novel(gaussian_fit):
    est, test, _ = gaussian_fit
    mean, cov = known_gaussian(4, seed=0)
    far = mean + 6 * np.sqrt(np.diag(cov))
    assert est.novelty(far[None])[0] > np.quantile(est.novelty(test), 0.99)


# -- frozen fast path (issue 16) ---------------------------------------------
def correlated(n: int, dim: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, dim)) @ rng.standard_normal((dim, dim))


def zuko_log_prob(est: FlowNovelty, vectors: np.ndarray) -> np.ndarray:
    """The reference: zuko's own log-density of the whitened vectors."""
    with torch.inference_mode():
        return est.flow_().log_prob(torch.from_numpy(est.whitener_.transform(vectors))).numpy()


@pytest.mark.parametrize(
    "params",
    [
        {},  # the defaults: 3 transforms, 2 hidden layers of 64
        {"transforms": 1, "hidden_layers": 1, "hidden_features": 16},
        {"transforms": 2, "hidden_layers": 3, "hidden_features": 8, "pca_dim": 3},
    ],
)
def test_frozen_log_prob_matches_zuko(params):
    x = correlated(400, 5, seed=0)
    est = FlowNovelty(max_steps=30, **params).fit_vectors(x, seed=0)
    assert est.frozen_ is not None
    # In- and far out-of-distribution points (large log-scales hit zuko's soft bound).
    query = np.r_[x[:50], 30 * correlated(20, 5, seed=1)]
    z = torch.from_numpy(est.whitener_.transform(query))
    with torch.inference_mode():
        fast = est.frozen_.log_prob(z).numpy()
    # Far out, log-densities reach -4e11: two float32 sums of such terms in another
    # order (another CPU's kernels) differ by about 1e-5 relative (1.2e-5 seen on an
    # AMD EPYC), so the bound is 1e-4; in-distribution values agree to 1e-5 absolute.
    reference = zuko_log_prob(est, query)
    np.testing.assert_allclose(fast, reference, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(fast[:50], reference[:50], rtol=1e-5, atol=1e-5)


def test_novelty_takes_the_frozen_path_and_agrees_with_zuko(gaussian_fit):
    est, test, _ = gaussian_fit
    fast = est.novelty(test)
    assert fast.dtype == np.float32
    np.testing.assert_allclose(fast, -zuko_log_prob(est, test), rtol=1e-5, atol=1e-5)
    frozen, est.frozen_ = est.frozen_, None  # no frozen copy: zuko's path, same scores
    try:
        np.testing.assert_allclose(est.novelty(test), fast, rtol=1e-5, atol=1e-5)
    finally:
        est.frozen_ = frozen


def test_frozen_scores_are_deterministic_and_do_not_depend_on_the_batch(gaussian_fit):
    est, test, _ = gaussian_fit
    first = est.novelty(test)
    np.testing.assert_array_equal(est.novelty(test), first)
    # A cell's 64 vectors scored alone or with other cells: the same up to rounding.
    np.testing.assert_allclose(est.novelty(test[:64]), first[:64], rtol=1e-6, atol=1e-6)


def test_frozen_weights_are_a_copy_of_the_fit():
    est = FlowNovelty(pca_dim=3, max_steps=5).fit_vectors(correlated(100, 4, seed=0), seed=0)
    before = est.novelty(correlated(10, 4, seed=1))
    with torch.no_grad():
        for p in est.flow_.parameters():
            p.add_(1.0)
    np.testing.assert_array_equal(est.novelty(correlated(10, 4, seed=1)), before)


@pytest.mark.parametrize(
    "flow",
    [
        lambda: zuko.flows.MAF(3, context=2),
        lambda: zuko.flows.MAF(3, residual=True),
        lambda: zuko.flows.NSF(3),
    ],
    ids=["context", "residual", "spline"],
)
def test_other_flows_are_not_frozen(flow):
    # The caller keeps zuko's path for whatever the fast path does not reproduce.
    assert FrozenMAF.from_flow(flow()) is None


# -- training ----------------------------------------------------------------
def test_early_stopping_keeps_the_best_validation_epoch():
    rng = np.random.default_rng(0)
    train, val = rng.standard_normal((200, 3)), rng.standard_normal((40, 3))
    config = FlowConfig(max_steps=5000, patience=3, learning_rate=3e-3, batch_size=32)
    flow, log = train_flow(train, val, config, seed=0)
    assert log.best_epoch == int(np.argmin(log.val_nll))
    # Standard-normal data is easy: it stops early, after exactly `patience` stale epochs.
    assert log.epochs == log.best_epoch + config.patience + 1
    assert log.steps < config.max_steps
    kept = mean_nll(flow, torch.from_numpy(val.astype(np.float32)))
    assert kept == pytest.approx(log.val_nll[log.best_epoch], rel=1e-5)
    assert not flow.training


def test_training_stops_at_max_steps_even_mid_epoch():
    rng = np.random.default_rng(0)
    config = FlowConfig(max_steps=10, patience=100, batch_size=16)  # 4 steps per epoch
    _, log = train_flow(rng.standard_normal((64, 2)), rng.standard_normal((16, 2)), config, seed=0)
    assert log.steps == 10 and log.epochs == 3 and len(log.val_nll) == 3


def test_fit_is_deterministic_for_a_seed_and_leaves_global_torch_state_alone():
    x = np.random.default_rng(0).standard_normal((300, 5))
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = FlowNovelty(pca_dim=3, max_steps=20).fit_vectors(x, seed=4).novelty(x[:20])
    assert torch.equal(torch.get_rng_state(), before)
    b = FlowNovelty(pca_dim=3, max_steps=20).fit_vectors(x, seed=4).novelty(x[:20])
    c = FlowNovelty(pca_dim=3, max_steps=20).fit_vectors(x, seed=5).novelty(x[:20])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_fit_on_a_pool_embeds_it_and_scores_heatmaps():
    segmenter, pool, query, _ = unseen_class_case(n_pool=4, n_query=2)
    est = FlowNovelty(pca_dim=4, max_steps=10).fit(pool, segmenter, seed=0)
    assert est.layer_ == "features" and est.whitener_.dim == 4 and est.pool_size_ == 4 * 64
    heat = est.score(query, [Cell(0, 0), Cell(0, 1)])
    assert heat.shape == (2, 8, 8) and heat.dtype == np.float32 and np.isfinite(heat).all()


def test_pool_cap_subsamples_before_the_split():
    x = np.random.default_rng(0).standard_normal((1, 10, 10, 3)).astype(np.float32)
    pool = pool_of(x, np.zeros((1, 10, 10), np.int64))
    est = FlowNovelty(max_pool=40, max_steps=2).fit(pool, IdentityEmbedder(), seed=0)
    assert est.pool_size_ == 40


def test_errors_name_what_was_expected():
    with pytest.raises(UserError, match="at least 8 embedding vectors"):
        FlowNovelty().fit_vectors(np.zeros((5, 3)), seed=0)
    with pytest.raises(RuntimeError, match="before fit"):
        FlowNovelty().score(np.zeros((1, 1, 1, 3), np.float32), [Cell(0, 0)])
    est = FlowNovelty(max_steps=1).fit_vectors(
        np.random.default_rng(0).standard_normal((20, 3)), seed=0
    )
    with pytest.raises(UserError, match=r"shape \(n, 3\)"):
        est.novelty(np.zeros((2, 4)))
    with pytest.raises(UserError, match="space must be"):
        est.log_density(np.zeros((2, 3)), space="input")
    with pytest.raises(ValueError, match="val_fraction"):
        FlowParams(val_fraction=1.0)
    with pytest.raises(ValueError, match="pca_dim"):
        FlowParams(pca_dim=1)
