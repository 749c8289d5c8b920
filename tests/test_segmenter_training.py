"""Training helpers of the fcn segmenter: augmentation, class weights, splits, padding."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.errors import UserError
from novelmap_segmenter_fcn.training import (
    augment_batch,
    band_statistics,
    cell_class_pixels,
    check_images,
    inverse_frequency_weights,
    pad_labels,
    pad_to_multiple,
    split_validation,
    split_validation_by_class,
    to_network_input,
)

torch.set_num_threads(1)


def labelled_batch(n: int, h: int, w: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Labels, and an image whose two bands are the labels and their negative:
    any transform applied to both keeps ``x[:, 0] == y == -x[:, 1]``."""
    g = torch.Generator().manual_seed(seed)
    y = torch.randint(0, 100, (n, h, w), generator=g)
    x = torch.stack([y.float(), -y.float()], dim=1)
    return x, y


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(1, 6),
    h=st.integers(1, 7),
    w=st.integers(1, 7),
    seed=st.integers(0, 2**31 - 1),
)
def test_augmentation_moves_image_and_labels_together(n, h, w, seed):
    x, y = labelled_batch(n, h, w, seed)
    xa, ya = augment_batch(x, y, torch.Generator().manual_seed(seed))
    assert xa.shape == x.shape and ya.shape == y.shape
    assert torch.equal(xa[:, 0], ya.float()) and torch.equal(xa[:, 1], -ya.float())
    # Each sample is a symmetry of its original: same multiset of values.
    for a, b in zip(ya, y, strict=True):
        assert torch.equal(a.flatten().sort().values, b.flatten().sort().values)


def test_augmentation_uses_all_eight_symmetries_of_a_square():
    y = torch.arange(9).reshape(1, 3, 3).repeat(200, 1, 1)
    x = y[:, None].float()
    _, ya = augment_batch(x, y, torch.Generator().manual_seed(0))
    seen = {tuple(s.flatten().tolist()) for s in ya}
    square = y[0]
    expected = set()
    for k in range(4):
        r = torch.rot90(square, k)
        expected |= {tuple(r.flatten().tolist()), tuple(r.flip(-1).flatten().tolist())}
    assert seen == expected and len(seen) == 8


def test_augmentation_of_non_square_cells_keeps_their_shape():
    y = torch.arange(6).reshape(1, 2, 3).repeat(100, 1, 1)
    _, ya = augment_batch(y[:, None].float(), y, torch.Generator().manual_seed(0))
    seen = {tuple(s.flatten().tolist()) for s in ya}
    base = y[0]
    assert seen == {
        tuple(t.flatten().tolist())
        for t in (base, base.flip(-1), base.flip(-2), base.flip((-2, -1)))
    }


def test_augmentation_is_seeded():
    x, y = labelled_batch(8, 4, 4)
    a = augment_batch(x, y, torch.Generator().manual_seed(1))
    b = augment_batch(x, y, torch.Generator().manual_seed(1))
    assert torch.equal(a[1], b[1])


def test_inverse_frequency_weights_by_hand():
    # Counts: class 0 six pixels, class 1 two, class 2 none, plus two ignored.
    labels = np.array([[0, 0, 0, 0, 0, 0, 1, 1, 255, 255]])
    w = inverse_frequency_weights(labels, 3, 255)
    # total 8 over 2 present classes: 8 / (2 * 6) and 8 / (2 * 2).
    np.testing.assert_allclose(w, [2 / 3, 2.0, 0.0])
    counts = np.array([6, 2, 0])
    assert (w * counts)[:2].tolist() == pytest.approx([4.0, 4.0])  # equal total weight


def test_square_root_weights_by_hand():
    labels = np.array([[0, 0, 0, 0, 0, 0, 1, 1, 255, 255]])
    w = inverse_frequency_weights(labels, 3, 255, power=0.5)
    np.testing.assert_allclose(w, [np.sqrt(2 / 3), np.sqrt(2.0), 0.0], rtol=1e-6)


def test_cell_class_pixels_by_hand():
    labels = np.array([[[0, 0], [1, 255]], [[2, 2], [2, 1]]])
    assert cell_class_pixels(labels, 3, 255).tolist() == [[2, 1, 0], [0, 1, 3]]


def test_split_by_class_keeps_a_one_cell_class_in_training():
    # 20 cells of class 0; class 1 only in cell 7. A random 10 % split holds
    # out cell 7 for some seeds; the class-aware one never does.
    pixels = np.zeros((20, 2), dtype=np.int64)
    pixels[:, 0] = 100
    pixels[7] = [60, 40]
    random_held = set()
    for seed in range(60):
        g = torch.Generator().manual_seed(seed)
        train, val = split_validation_by_class(pixels, 0.1, g)
        assert 7 in train and 7 not in val
        assert len(val) == 2  # class 0 is everywhere: 2 of 20 cells is its 10 %
        random_held |= set(split_validation(20, 0.1, torch.Generator().manual_seed(seed))[1])
    assert 7 in random_held


@settings(max_examples=40, deadline=None)
@given(
    pixels=st.lists(st.lists(st.integers(0, 50), min_size=3, max_size=3), min_size=1, max_size=30),
    fraction=st.floats(0, 0.5),
    seed=st.integers(0, 1000),
)
def test_split_by_class_caps_every_class(pixels, fraction, seed):
    counts = np.array(pixels, dtype=np.int64)
    train, val = split_validation_by_class(counts, fraction, torch.Generator().manual_seed(seed))
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(len(counts)))
    assert len(val) <= min(int(len(counts) * fraction), len(counts) - 1)
    assert len(train) >= 1
    held = counts[val].sum(axis=0)
    assert np.all(held <= 2 * fraction * counts.sum(axis=0) + 1e-9)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 50), fraction=st.floats(0, 0.99), seed=st.integers(0, 1000))
def test_validation_split_partitions_the_pool(n, fraction, seed):
    train, val = split_validation(n, fraction, torch.Generator().manual_seed(seed))
    assert len(val) == min(int(n * fraction), n - 1)
    assert len(train) >= 1
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(n))


def test_band_statistics_and_normalised_input():
    images = np.random.default_rng(0).random((3, 4, 5, 2), dtype=np.float32)
    mean, std = band_statistics(images)
    x = to_network_input(images, mean, std)
    assert x.shape == (3, 2, 4, 5)
    np.testing.assert_allclose(x.mean(dim=(0, 2, 3)), 0, atol=1e-5)
    np.testing.assert_allclose(x.std(dim=(0, 2, 3), unbiased=False), 1, atol=1e-4)


def test_padding_to_a_multiple():
    x = torch.arange(6.0).reshape(1, 1, 2, 3)
    padded = pad_to_multiple(x, 4)
    assert padded.shape == (1, 1, 4, 4)
    assert padded[0, 0].tolist() == [[0, 1, 2, 2], [3, 4, 5, 5], [3, 4, 5, 5], [3, 4, 5, 5]]
    y = pad_labels(torch.zeros(1, 2, 3, dtype=torch.int64), 4, 255)
    assert y[0].tolist() == [[0, 0, 0, 255], [0, 0, 0, 255], [255] * 4, [255] * 4]
    assert pad_to_multiple(torch.zeros(1, 1, 4, 8), 4).shape == (1, 1, 4, 8)


def test_image_checks():
    assert check_images(np.zeros((1, 2, 2, 1), np.float64), "here").dtype == np.float32
    with pytest.raises(UserError, match="here: expected at least one non-empty image"):
        check_images(np.zeros((0, 2, 2, 1), np.float32), "here")
