"""``ranked_kcenter`` on small cases whose picks are worked out by hand."""

import numpy as np
import pytest
from novelmap.api import Candidates, Cell, Segmenter, UserError

from novelmap_kcenter import RankedKCenter, ranked_k_center


def test_alpha_one_is_k_center_greedy():
    # Labelled centre at the origin. The farthest candidate, (4, 0) at distance 4,
    # comes first; then (0, 2), 2 from the origin and sqrt(20) from (4, 0); then
    # (1, 0) and (3, 0) are both 1 from a centre and the lower index wins.
    vectors = np.array([[1.0, 0.0], [3.0, 0.0], [4.0, 0.0], [0.0, 2.0]])
    picks = ranked_k_center(vectors, np.zeros((1, 2)), np.zeros(4), 3, alpha=1.0)
    assert picks == [2, 3, 0]


class _Lookup(Segmenter):
    """An image of value ``x`` (every pixel) embeds as the 1-D vector ``x``, and its
    pixels are ``(0.5 + x / 10, 0.5 - x / 10)``: least confidence ``0.5 - x / 10``."""

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images):
        x = np.asarray(images, dtype=np.float64)[..., :1] / 10
        return np.concatenate([0.5 + x, 0.5 - x], axis=-1).astype(np.float32)

    def embed(self, images, layer=None):
        return np.asarray(images, dtype=np.float32)[:, ::2, ::2, :1]


def test_select_trades_coverage_against_least_confidence():
    # The pool's cell has value 0, the candidates 1 (least confidence 0.4) and 4 (0.1).
    cells = (Cell(0, 1), Cell(0, 2))
    value = {Cell(0, 0): 0.0, Cell(0, 1): 1.0, Cell(0, 2): 4.0}
    candidates = Candidates(
        cells=cells,
        novelty=None,
        pool_cells=(Cell(0, 0),),
        segmenter=_Lookup(),
        n_classes=2,
        ignore_index=255,
        grid_shape=(1, 3),
        mission=2,
        read_images=lambda which: np.stack([np.full((4, 4, 3), value[c]) for c in which]),
        read_pool_labels=lambda: np.zeros((1, 4, 4), np.uint8),
    )
    rng = np.random.default_rng(0)
    # Coverage only: 4 is farther from the pool's 0 than 1 is.
    assert RankedKCenter(alpha=1.0).select(candidates, 1, rng=rng) == [1]
    # Uncertainty only: 1 is the less confident.
    assert RankedKCenter(alpha=0.0).select(candidates, 1, rng=rng) == [0]
    # Cardoso's alpha = |U| / (|U| + |L|) = 2 / 3: 2/3 * 4/5 + 1/3 * 0.1 = 0.567 for 4
    # beats 2/3 * 1/2 + 1/3 * 0.4 = 0.467 for 1.
    assert RankedKCenter().select(candidates, 1, rng=rng) == [1]


def test_bad_params_are_one_line():
    with pytest.raises(UserError) as err:
        RankedKCenter(alpha=1.5)
    assert str(err.value) == "RankedKCenter.alpha: expected a number >= 0 and <= 1, got 1.5"
