"""The built-in model-based acquisition rules, worked by hand on small pools: entropy and
margin on given probabilities, BALD on given MC-dropout passes, k-center greedy on given
vectors, class balance on given predictions, BADGE's embeddings and seeding; and every
built-in rule through the conformance kit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.api import Candidates, Cell, Segmenter, UserError
from novelmap.registry import get_registry
from novelmap_acquisition.badge import BADGE, gradient_embeddings, kmeans_pp, patch_means
from novelmap_acquisition.bald import BALD, mean_mutual_information
from novelmap_acquisition.class_balance import (
    ClassBalance,
    balanced_pick,
    class_pixel_counts,
    predicted_counts,
)
from novelmap_acquisition.common import BATCH_CELLS
from novelmap_acquisition.coreset import CoreSet, k_center_greedy
from novelmap_acquisition.entropy import PredictiveEntropy, mean_entropy
from novelmap_acquisition.margin import SmallestMargin, mean_margin_score, pixel_margin_score

LOG2 = math.log(2)
#: Pool cells' images carry their index plus this, candidates' their index.
POOL_TAG = 1000


def h(*p: float) -> float:
    """Entropy in nats of one distribution."""
    return -sum(x * math.log(x) for x in p if x > 0)


class TableSegmenter(Segmenter):
    """Answers from tables: each image is filled with its row's key (a candidate's index,
    or ``POOL_TAG`` plus a pool cell's), and every output is looked up by that key."""

    def __init__(self, probs=None, features=None, samples=None, moments=None):
        self.probs = probs or {}
        self.features = features or {}
        self.samples = samples or {}
        if moments is not None:
            self.predict_proba_moments = moments

    @staticmethod
    def keys(images):
        return [int(round(float(im[0, 0, 0]))) for im in images]

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images):
        return np.stack([np.asarray(self.probs[k], np.float32) for k in self.keys(images)])

    def embed(self, images, layer=None):
        return np.stack([np.asarray(self.features[k], np.float32) for k in self.keys(images)])


class SampledSegmenter(TableSegmenter):
    """A table segmenter with MC-dropout passes; it notes the seed of every call."""

    def __init__(self, samples):
        super().__init__(samples=samples)
        self.seeds = []

    def predict_proba_samples(self, images, samples, *, seed):
        self.seeds.append(seed)
        passes = np.stack([np.asarray(self.samples[k], np.float32) for k in self.keys(images)])
        return passes.swapaxes(0, 1)[:samples]  # (N, S, ...) to (S, N, ...)


def candidates(
    n, segmenter, *, n_classes=2, size=(1, 2), pool=0, pool_labels=None, reads=None
) -> Candidates:
    """``n`` candidates on row 0, ``pool`` pool cells on row 1; images and labels read-only.
    ``reads`` (a list) collects how many cells each read asked for."""
    cells = tuple(Cell(0, i) for i in range(n))
    pool_cells = tuple(Cell(1, j) for j in range(pool))

    def read_images(which):
        if reads is not None:
            reads.append(len(which))
        keys = [c.col + (POOL_TAG if c.row == 1 else 0) for c in which]
        out = np.stack([np.full((*size, 1), k, np.float32) for k in keys])
        out.flags.writeable = False
        return out

    def read_pool_labels():
        out = np.array(pool_labels if pool_labels is not None else np.zeros((pool, *size)))
        out.flags.writeable = False
        return out

    return Candidates(
        cells=cells,
        novelty=None,
        pool_cells=pool_cells,
        segmenter=segmenter,
        n_classes=n_classes,
        ignore_index=255,
        grid_shape=(2, max(n, pool, 1)),
        mission=2,
        read_images=read_images,
        read_pool_labels=read_pool_labels,
    )


def pick(rule, cands, budget, seed=0):
    return rule.select(cands, budget, rng=np.random.default_rng(seed))


def cells_of(*rows):
    """Per-cell ``(1, W, K)`` probabilities from rows of pixel distributions."""
    return {i: np.asarray([row], np.float64) for i, row in enumerate(rows)}


# -- entropy and margin --------------------------------------------------------------------


def test_mean_entropy_is_the_mean_of_the_pixel_entropies():
    probs = cells_of(
        [[0.5, 0.5], [1.0, 0.0]],  # log 2 and 0: log 2 / 2
        [[0.5, 0.5], [0.5, 0.5]],  # log 2
        [[1.0, 0.0], [1.0, 0.0]],  # 0 (0 log 0 = 0)
        [[0.5, 0.5], [1.0, 0.0]],  # as cell 0: a tie
    )
    stacked = np.stack(list(probs.values()))
    assert mean_entropy(stacked) == pytest.approx([LOG2 / 2, LOG2, 0.0, LOG2 / 2], abs=1e-12)
    assert mean_entropy(np.full((1, 1, 1, 3), 1 / 3)) == pytest.approx([math.log(3)])
    rule = PredictiveEntropy()
    cands = candidates(4, TableSegmenter(probs))
    assert pick(rule, cands, 1) == [1]
    assert pick(rule, cands, 2) == [0, 1]  # cells 0 and 3 tie: the one flown first
    assert pick(rule, cands, 3) == [0, 1, 3]


def test_margin_scores_one_minus_the_gap_between_the_top_two():
    assert pixel_margin_score(np.array([[0.5, 0.3, 0.2], [0.4, 0.4, 0.2], [1.0, 0.0, 0.0]])) == (
        pytest.approx([0.8, 1.0, 0.0])
    )
    assert pixel_margin_score(np.ones((2, 1))) == pytest.approx([0.0, 0.0])  # one class
    probs = cells_of(
        [[0.5, 0.3, 0.2], [1.0, 0.0, 0.0]],  # (0.8 + 0) / 2 = 0.4
        [[0.9, 0.05, 0.05], [0.4, 0.4, 0.2]],  # (0.15 + 1) / 2 = 0.575
        [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],  # 0
    )
    assert mean_margin_score(np.stack(list(probs.values()))) == pytest.approx([0.4, 0.575, 0.0])
    cands = candidates(3, TableSegmenter(probs), n_classes=3)
    assert pick(SmallestMargin(), cands, 1) == [1]
    assert pick(SmallestMargin(), cands, 2) == [0, 1]


def test_margin_and_entropy_disagree_on_a_spread_over_three_classes():
    # [0.5, 0.25, 0.25]: entropy 1.040, margin score 0.75; [0.5, 0.5, 0]: entropy 0.693, 1.0.
    probs = cells_of([[0.5, 0.25, 0.25]] * 2, [[0.5, 0.5, 0.0]] * 2)
    stacked = np.stack(list(probs.values()))
    assert mean_entropy(stacked) == pytest.approx([h(0.5, 0.25, 0.25), LOG2])
    cands = candidates(2, TableSegmenter(probs), n_classes=3)
    assert pick(PredictiveEntropy(), cands, 1) == [0]
    assert pick(SmallestMargin(), cands, 1) == [1]


# -- BALD ----------------------------------------------------------------------------------

# Per cell: (passes, pixels, classes); two passes over two pixels.
PASSES = {
    # passes disagree completely at pixel 0 (MI log 2), agree at 50/50 at pixel 1 (MI 0)
    0: [[[1.0, 0.0], [0.5, 0.5]], [[0.0, 1.0], [0.5, 0.5]]],
    # both passes sure and agreeing: 0
    1: [[[1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [1.0, 0.0]]],
    # 0.9/0.1 against 0.1/0.9 at both pixels: log 2 - h(0.9, 0.1) = 0.368 > log 2 / 2
    2: [[[0.9, 0.1], [0.9, 0.1]], [[0.1, 0.9], [0.1, 0.9]]],
}


def _passes(*keys):
    """``(S, N, 1, W, K)`` of the cells ``keys``."""
    return np.stack([np.asarray(PASSES[k])[:, None] for k in keys], axis=1)


def test_bald_is_the_mean_mutual_information_between_prediction_and_passes():
    mi = mean_mutual_information(_passes(0, 1, 2))
    assert mi == pytest.approx([LOG2 / 2, 0.0, LOG2 - h(0.9, 0.1)], abs=1e-7)
    seg = SampledSegmenter({k: np.asarray(v)[:, None] for k, v in PASSES.items()})
    cands = candidates(3, seg)
    assert pick(BALD(samples=2), cands, 1) == [2]
    assert pick(BALD(samples=2), cands, 2) == [0, 2]


def test_bald_draws_one_seed_from_rng_for_every_batch():
    n = 20  # two samples per call: 32 // 2 = 16 cells at a time, two calls
    seg = SampledSegmenter({k: np.asarray(PASSES[k % 3])[:, None] for k in range(n)})
    pick(BALD(samples=2), candidates(n, seg), 3, seed=4)
    pick(BALD(samples=2), candidates(n, seg), 3, seed=4)
    assert len(seg.seeds) == 4 and len(set(seg.seeds)) == 1
    assert seg.seeds[0] == int(np.random.default_rng(4).integers(2**63))


def test_bald_takes_the_running_moments_where_the_segmenter_has_them():
    # MI = predictive - expected entropy, per pixel, averaged per cell.
    predictive = {0: [[0.7, 0.5]], 1: [[0.6, 0.6]], 2: [[0.2, 0.2]]}
    expected = {0: [[0.1, 0.5]], 1: [[0.0, 0.4]], 2: [[0.2, 0.2]]}  # MIs 0.3, 0.4, 0

    def moments(images, samples, *, seed):
        keys = TableSegmenter.keys(images)
        p = np.stack([np.asarray(predictive[k]) for k in keys])
        e = np.stack([np.asarray(expected[k]) for k in keys])
        return np.zeros((*p.shape, 2)), p, e

    cands = candidates(3, TableSegmenter(moments=moments))
    assert pick(BALD(), cands, 1) == [1]
    assert pick(BALD(), cands, 2) == [0, 1]


def test_bald_without_stochastic_passes_says_so_in_one_line():
    cands = candidates(3, TableSegmenter(cells_of(*[[[1.0, 0.0]]] * 3)))
    with pytest.raises(UserError, match="TableSegmenter has no stochastic forward passes") as e:
        pick(BALD(), cands, 1)
    assert "\n" not in str(e.value)


# -- core-set ------------------------------------------------------------------------------

POINTS = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [0.0, 4.0], [6.0, 0.0]])


def test_k_center_greedy_takes_the_farthest_from_the_nearest_centre():
    # From centre (0, 0): distances 0, 1, 5, 4, 6: (6, 0) first. Then (0, 4), at 4 from the
    # origin and sqrt(52) from (6, 0). Then (1, 0) and (5, 0) both lie 1 from a centre: the
    # lower index. Then (5, 0); the copy of the centre comes last.
    origin = np.zeros((1, 2))
    assert k_center_greedy(POINTS, origin, 3) == [4, 3, 1]
    assert k_center_greedy(POINTS, origin, 5) == [4, 3, 1, 2, 0]
    # No centres: the first is the point nearest the mean (2.4, 0.8), (1, 0); then (6, 0)
    # at 5 from it, then (0, 4), at sqrt(17) from (1, 0).
    assert k_center_greedy(POINTS, np.zeros((0, 2)), 3) == [1, 4, 3]


def test_k_center_greedy_cosine_compares_directions_only():
    points = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [2.0, 0.0]])
    centre = np.array([[1.0, 0.0]])
    # Euclidean: (0, 1) at sqrt 2; then (1, 1) and (2, 0) both 1 from a centre: (1, 1),
    # then (2, 0). Cosine: (0, 1) at 1, (1, 1) at 1 - 1/sqrt 2; (2, 0) points along the
    # centre (distance 0), as does index 0: the lower index.
    assert k_center_greedy(points, centre, 3, "euclidean") == [1, 2, 3]
    assert k_center_greedy(points, centre, 3, "cosine") == [1, 2, 0]


def test_coreset_pools_the_patches_and_starts_from_the_pool():
    # Each cell's two patches average to its point; the pool's one cell sits at the origin.
    offset = np.array([0.5, -2.0])
    features = {i: np.stack([p - offset, p + offset])[None] for i, p in enumerate(POINTS)}
    features[POOL_TAG] = np.stack([-offset, offset])[None]
    cands = candidates(5, TableSegmenter(features=features), pool=1)
    assert pick(CoreSet(), cands, 2) == [3, 4]
    assert pick(CoreSet(), cands, 3) == [1, 3, 4]
    empty = candidates(5, TableSegmenter(features=features))
    assert pick(CoreSet(), empty, 2) == [1, 4]


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 12),
    st.integers(0, 4),
    st.integers(0, 2**32 - 1),
    st.sampled_from(["euclidean", "cosine"]),
    st.data(),
)
def test_k_center_greedy_returns_budget_distinct_indices(n, m, seed, metric, data):
    rng = np.random.default_rng(seed)
    vectors = rng.integers(-2, 3, size=(n, 3)).astype(float)  # duplicates and zeros likely
    centres = rng.integers(-2, 3, size=(m, 3)).astype(float)
    budget = data.draw(st.integers(0, n))
    picked = k_center_greedy(vectors, centres, budget, metric)
    assert len(set(picked)) == len(picked) == budget
    assert all(0 <= i < n for i in picked)


# -- class balance -------------------------------------------------------------------------


def test_class_counts_leave_out_the_ignore_index():
    labels = np.array([[[0, 0], [0, 0]], [[0, 0], [0, 255]], [[0, 1], [1, 255]]])
    assert class_pixel_counts(labels, 3, 255).tolist() == [8, 2, 0]
    probs = np.array([[[[0.2, 0.8], [0.5, 0.5]], [[0.9, 0.1], [0.4, 0.6]]]])
    assert predicted_counts(probs).tolist() == [[2, 2]]  # a tie goes to the lower class


def test_balanced_pick_rescores_after_every_pick():
    # Pool shares 0.8, 0.2, 0; smoothing 0.1: weights 1/0.9, 1/0.3, 1/0.1. Scores: cells 0
    # and 1 (all class 2) 10, cell 2 (all class 1) 3.33, cell 3 (all class 0) 1.11. Cell 0
    # first (the tie); counts then 8, 2, 4 of 14: class 2 weighs 1/(4/14 + 0.1) = 2.59,
    # class 1 1/(2/14 + 0.1) = 4.12, so cell 2 beats the second all-class-2 cell.
    pred = np.array([[0, 0, 4], [0, 0, 4], [0, 4, 0], [4, 0, 0]])
    pool = np.array([8, 2, 0])
    assert balanced_pick(pred, pool, 2, smoothing=0.1) == [0, 2]
    assert balanced_pick(pred, pool, 4, smoothing=0.1) == [0, 2, 1, 3]
    # Shares, not counts: a cell half of class 2 beats one all of class 1.
    mixed = np.array([[2, 0, 2], [0, 4, 0], [3, 1, 0]])
    assert balanced_pick(mixed, pool, 1, smoothing=0.1) == [0]
    # An empty pool weighs every class alike: the first cell.
    assert balanced_pick(pred, np.zeros(3), 1) == [0]


def test_class_balance_counts_the_pool_labels_and_the_argmax():
    pool_labels = np.array([[[0, 0], [0, 0]], [[0, 0], [0, 255]], [[0, 1], [1, 255]]])
    predicted = [[[2, 2], [2, 2]], [[2, 2], [2, 2]], [[1, 1], [1, 1]], [[0, 0], [0, 0]]]
    probs = {i: np.where(np.eye(3)[np.asarray(p)] > 0, 0.6, 0.2) for i, p in enumerate(predicted)}
    cands = candidates(
        4, TableSegmenter(probs), n_classes=3, size=(2, 2), pool=3, pool_labels=pool_labels
    )
    assert pick(ClassBalance(smoothing=0.1), cands, 2) == [0, 2]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 10), st.integers(1, 4), st.integers(0, 2**32 - 1), st.data())
def test_balanced_pick_never_returns_a_duplicate(n, k, seed, data):
    rng = np.random.default_rng(seed)
    pred = rng.integers(0, 3, size=(n, k))  # rows of zeros, ties
    pool = rng.integers(0, 5, size=k)
    budget = data.draw(st.integers(0, n))
    picked = balanced_pick(pred, pool, budget)
    assert len(set(picked)) == len(picked) == budget


# -- BADGE ---------------------------------------------------------------------------------


def test_patch_means_average_the_pixels_of_each_patch():
    values = np.arange(16.0).reshape(1, 4, 4, 1)
    assert patch_means(values, (2, 2))[0, ..., 0].tolist() == [[2.5, 4.5], [10.5, 12.5]]
    assert patch_means(values, (1, 1))[0, 0, 0, 0] == 7.5
    assert patch_means(np.arange(3.0).reshape(1, 1, 3, 1), (1, 2))[0, 0, :, 0].tolist() == [
        0.0,
        1.5,
    ]  # edges 0, 1, 3


def test_gradient_embeddings_average_the_outer_products_of_the_patches():
    # Patch 1: p = (0.7, 0.3), argmax 0: residual (-0.3, 0.3), h = (1, 2).
    # Patch 2: p = (0.2, 0.8), argmax 1: residual (0.2, -0.2), h = (3, 0).
    p = np.array([[[[0.7, 0.3], [0.2, 0.8]]]])
    feats = np.array([[[[1.0, 2.0], [3.0, 0.0]]]])
    g = gradient_embeddings(p, feats)
    # ((-0.3, -0.6, 0.3, 0.6) + (0.6, 0, -0.6, 0)) / 2, class-major.
    assert g.shape == (1, 4)
    assert g[0].tolist() == pytest.approx([0.15, -0.3, -0.15, 0.3])
    # A sure prediction has no gradient.
    assert not gradient_embeddings(np.array([[[[1.0, 0.0]]]]), np.ones((1, 1, 1, 2))).any()


class Draws:
    """A stand-in for ``numpy.random.Generator`` whose ``random()`` gives set values."""

    def __init__(self, *values):
        self.values = list(values)

    def random(self):
        return self.values.pop(0)


def test_kmeans_pp_starts_at_the_largest_norm_then_samples_by_squared_distance():
    vectors = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 1.0]])
    # First: (10, 0). Squared distances then 100, 0, 101 of 201: a draw below 100/201
    # takes row 0, one above it row 2; row 1 (distance 0) never comes again.
    assert kmeans_pp(vectors, 2, Draws(0.4)) == [1, 0]
    assert kmeans_pp(vectors, 2, Draws(0.6)) == [1, 2]
    assert kmeans_pp(vectors, 3, Draws(0.6, 0.99)) == [1, 2, 0]
    # Every distance 0: the lowest-index unpicked row, drawing nothing.
    assert kmeans_pp(np.ones((4, 2)), 3, Draws()) == [0, 1, 2]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 10), st.integers(0, 2**32 - 1), st.data())
def test_kmeans_pp_returns_budget_distinct_indices(n, seed, data):
    vectors = np.random.default_rng(seed).integers(-1, 2, size=(n, 2)).astype(float)
    budget = data.draw(st.integers(0, n))
    picked = kmeans_pp(vectors, budget, np.random.default_rng(seed))
    assert len(set(picked)) == len(picked) == budget


def _badge_candidates(n=6):
    # Cell i: patch probabilities (1 - q, q) with q = i / 10, features (1, 1); cell 4 is
    # the most doubtful (q = 0.4: gradient norm 0.4 * 2), cell 5 (q = 0.5, argmax 0) too.
    probs = {i: np.full((2, 2, 2), [1 - i / 10, i / 10]) for i in range(n)}
    probs[5] = np.full((2, 2, 2), 0.5)
    feats = {i: np.ones((1, 1, 2)) for i in range(n)}
    return candidates(n, TableSegmenter(probs, feats), size=(2, 2))


def test_badge_picks_the_largest_gradient_first_and_is_deterministic():
    cands = _badge_candidates()
    assert pick(BADGE(), cands, 1) == [5]
    first = pick(BADGE(), cands, 3, seed=7)
    assert first == pick(BADGE(), _badge_candidates(), 3, seed=7)
    assert 5 in first and len(set(first)) == 3


# -- every rule ----------------------------------------------------------------------------

MODEL_RULES = ["entropy", "margin", "bald", "coreset", "class_balance", "badge"]
#: Small enough for the toy candidates (and the two passes of the table segmenter).
SMALL = {"bald": {"samples": 2}}


def _table_everything(n):
    probs = {k: np.full((1, 2, 2), [0.7, 0.3]) for k in [*range(n), POOL_TAG]}
    feats = {k: np.ones((1, 1, 3)) * (k % 5) for k in [*range(n), POOL_TAG]}
    seg = SampledSegmenter({k: np.stack([probs[k], probs[k][..., ::-1]]) for k in range(n)})
    seg.probs, seg.features = probs, feats
    return seg


@pytest.mark.parametrize("name", MODEL_RULES)
def test_model_rules_read_the_survey_in_batches(name):
    reads = []
    n = 2 * BATCH_CELLS + 6
    cands = candidates(n, _table_everything(n), pool=1, reads=reads)
    rule = get_registry().get("acquisition", name).factory(**SMALL.get(name, {}))
    picked = pick(rule, cands, 5)
    assert len(set(picked)) == 5 and picked == sorted(picked)
    assert all(type(i) is int for i in picked)
    assert max(reads) <= BATCH_CELLS and sum(reads) >= n


@pytest.mark.parametrize("name", MODEL_RULES)
def test_model_rules_need_a_model_and_spread_without_one(name):
    rule = get_registry().get("acquisition", name).factory()
    assert rule.tags.needs_model
    assert pick(rule, candidates(10, None), 2) == [2, 7]  # the loop's spread: 10 // 4, 30 // 4
