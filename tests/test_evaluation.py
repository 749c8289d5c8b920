"""Whole-map prediction and evaluation (``novelmap.mission.evaluation``) and the IoU rules it relies on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_segmenters import PixelRuleSegmenter, TilePositionSegmenter, encode_labels

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import MapData
from novelmap.mission import metrics
from novelmap.mission.evaluation import evaluate_map, grid_truth, predict_map

IGNORE = 255


def coded_map(h: int, w: int, k: int, seed: int = 0, bands: int = 3) -> MapData:
    """Random labels and an image that encodes them for the fixed-rule segmenters."""
    labels = np.random.default_rng(seed).integers(0, k, (h, w))
    return MapData(encode_labels(labels, k, bands), labels)


# -- IoU and mIoU on hand-computed confusion matrices ---------------------------
def test_confusion_iou_and_accuracy_by_hand():
    truth = np.array([0, 0, 1, 1, 1, IGNORE])
    pred = np.array([0, 1, 1, 1, 0, 3])
    cm = metrics.confusion_matrix(truth, pred, 4, IGNORE)
    assert cm.tolist() == [[1, 1, 0, 0], [1, 2, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]
    iou = metrics.iou_per_class(cm)
    # class 0: TP 1, FP 1, FN 1 -> 1/3; class 1: TP 2, FP 1, FN 1 -> 1/2.
    assert iou[:2].tolist() == pytest.approx([1 / 3, 1 / 2])
    assert np.isnan(iou[2:]).all()  # absent from truth and prediction
    assert metrics.mean_iou(cm) == pytest.approx(5 / 12)  # the absent classes are left out
    assert metrics.pixel_accuracy(cm) == pytest.approx(3 / 5)


def test_a_class_only_predicted_counts_as_zero_iou():
    cm = metrics.confusion_matrix(np.array([0, 0, 0, 0]), np.array([0, 0, 0, 2]), 3)
    iou = metrics.iou_per_class(cm)
    assert iou[0] == pytest.approx(3 / 4) and iou[2] == 0.0 and np.isnan(iou[1])
    assert metrics.mean_iou(cm) == pytest.approx(3 / 8)


def test_a_class_only_in_truth_counts_as_zero_iou():
    cm = np.array([[2, 0, 0], [2, 0, 0], [0, 0, 0]])
    assert metrics.iou_per_class(cm)[:2].tolist() == [0.5, 0.0]
    assert metrics.mean_iou(cm) == pytest.approx(0.25)


def test_nothing_labelled_gives_nan():
    cm = np.zeros((3, 3), dtype=np.int64)
    assert math.isnan(metrics.mean_iou(cm)) and math.isnan(metrics.pixel_accuracy(cm))


# -- predict_map: tiling ------------------------------------------------------
@pytest.mark.parametrize("border", ["drop", "pad"])
@pytest.mark.parametrize("margin", [0, 3])
@pytest.mark.parametrize("overlap", [0, 2, 9])
def test_pixel_rule_is_reproduced_exactly(border, margin, overlap):
    data = coded_map(29, 35, k=4)
    grid = Grid.for_map(29, 35, cell_size=8, border=border, margin=margin)
    seg = PixelRuleSegmenter(4)
    out = predict_map(seg, data, grid, overlap=overlap, batch_size=3)
    assert out.shape == (grid.rows * 8, grid.cols * 8)
    h, w = min(out.shape[0], 29), min(out.shape[1], 35)
    np.testing.assert_array_equal(out[:h, :w], data.labels[:h, :w])
    # Pixels past the map (pad) are zero in the image: band 0 = 0 codes class 0.
    assert (out[h:] == 0).all() and (out[:, w:] == 0).all()


def test_batches_and_tile_sizes():
    data = coded_map(40, 24, k=2)
    grid = Grid(5, 3, 8, margin=2)
    seg = PixelRuleSegmenter(2)
    predict_map(seg, data, grid, batch_size=4)
    assert seg.calls == [(4, 12, 12, 3)] * 3 + [(3, 12, 12, 3)]  # 15 cells, margin included
    seg.calls.clear()
    predict_map(seg, data, grid, overlap=3, batch_size=2)
    # Overlap: tile rows in batches of at most 2, each tile 8 + 2 * (2 + 3) px.
    assert seg.calls == [(2, 18, 18, 3), (1, 18, 18, 3)] * 5


def reference_overlap_map(seg, data: MapData, grid: Grid, overlap: int) -> np.ndarray:
    """Brute force: every tile's probabilities added into a whole-map array, then argmax.

    Tile images are cut from the map zero-padded all round (independently of
    ``Grid.cell_image``); the tile of cell (r, c) covers map pixels
    ``[r*S - overlap, (r+1)*S + overlap)`` per axis, cut at the grid's extent.
    """
    s, m, o = grid.cell_size, grid.margin, overlap
    ext_h, ext_w = grid.rows * s, grid.cols * s
    pad = m + o + ext_h + ext_w
    padded = np.pad(data.image, ((pad, pad), (pad, pad), (0, 0)))
    total = None
    for r in range(grid.rows):
        for c in range(grid.cols):
            y0, x0 = r * s - o, c * s - o  # footprint's top-left in map pixels
            tile = padded[
                pad + y0 - m : pad + y0 + s + 2 * o + m, pad + x0 - m : pad + x0 + s + 2 * o + m
            ]
            p = seg.predict_proba(tile[None])[0, m : m + s + 2 * o, m : m + s + 2 * o]
            if total is None:
                total = np.zeros((ext_h, ext_w, p.shape[-1]))
            for i in range(p.shape[0]):
                for j in range(p.shape[1]):
                    y, x = y0 + i, x0 + j
                    if 0 <= y < ext_h and 0 <= x < ext_w:
                        total[y, x] += p[i, j]
    return total.argmax(axis=-1)


@settings(max_examples=25, deadline=None)
@given(
    cell=st.integers(3, 7),
    rows=st.integers(1, 4),
    cols=st.integers(1, 4),
    extra=st.integers(0, 6),
    margin=st.integers(0, 3),
    overlap=st.integers(1, 9),
    border=st.sampled_from(["drop", "pad"]),
    batch_size=st.integers(1, 5),
    k=st.integers(2, 4),
    seed=st.integers(0, 1000),
)
def test_overlap_averages_every_covering_tile(
    cell, rows, cols, extra, margin, overlap, border, batch_size, k, seed
):
    h, w = rows * cell + extra % cell, cols * cell + (extra * 7) % cell
    data = coded_map(h, w, k, seed)
    grid = Grid.for_map(h, w, cell_size=cell, border=border, margin=margin)
    seg = TilePositionSegmenter(k)
    out = predict_map(seg, data, grid, overlap=overlap, batch_size=batch_size)
    np.testing.assert_array_equal(out, reference_overlap_map(seg, data, grid, overlap))


def test_overlap_changes_a_position_dependent_result():
    # Guards the property test above against a rule for which averaging is moot.
    data = coded_map(24, 24, k=3)
    grid = Grid(3, 3, 8)
    seg = TilePositionSegmenter(3)
    assert (predict_map(seg, data, grid) != predict_map(seg, data, grid, overlap=3)).any()
    seg = PixelRuleSegmenter(3)
    assert (predict_map(seg, data, grid) == predict_map(seg, data, grid, overlap=3)).all()


def test_bad_arguments():
    data = coded_map(16, 16, k=2)
    grid = Grid(2, 2, 8)
    with pytest.raises(UserError, match="overlap must be an integer >= 0, got -1"):
        predict_map(PixelRuleSegmenter(2), data, grid, overlap=-1)
    with pytest.raises(UserError, match="batch_size must be an integer >= 1"):
        predict_map(PixelRuleSegmenter(2), data, grid, batch_size=0)

    class Broken(PixelRuleSegmenter):
        def predict_proba(self, images):
            return super().predict_proba(images)[:, :-1]

    with pytest.raises(ValueError, match=r"Broken.predict_proba returned shape \(2, 7, 8, 2\)"):
        predict_map(Broken(2), data, grid, batch_size=2)


# -- evaluate_map ---------------------------------------------------------------
def test_evaluate_map_counts_only_labelled_pixels_inside_cells():
    # A 2 x 2 grid of 4 px cells over a 10 x 9 map (border drop): the strip
    # outside the grid holds labels the rule would get wrong; it must not count.
    k = 3
    truth = np.zeros((10, 9), dtype=np.int64)
    truth[:4, :4] = 1
    truth[:, 8] = 2
    truth[8:, :] = 2
    image = encode_labels(truth, k)
    image[:, 8, 0] = 0.0  # the rule says class 0 in the dropped strip
    image[8:, :, 0] = 0.0
    truth[0, 0] = IGNORE
    image[4:8, 4:8, 0] = 0.99  # cell (1, 1): truth 0, predicted 2
    data = MapData(image, truth)
    grid = Grid.for_map(10, 9, cell_size=4, border="drop")
    result, prediction = evaluate_map(
        PixelRuleSegmenter(k), data, grid, n_classes=k, ignore_index=IGNORE
    )
    np.testing.assert_array_equal(prediction, predict_map(PixelRuleSegmenter(k), data, grid))
    # Cell (0, 0): 15 class-1 pixels right (one ignored); cells (0, 1) and (1, 0):
    # 32 class-0 pixels right; cell (1, 1): 16 class-0 pixels predicted 2.
    assert result["confusion"] == [[32, 0, 16], [0, 15, 0], [0, 0, 0]]
    assert result["pixels"] == 63
    assert result["iou"] == pytest.approx([32 / 48, 1.0, 0.0])
    assert result["miou"] == pytest.approx((32 / 48 + 1.0 + 0.0) / 3)
    assert result["pixel_accuracy"] == pytest.approx(47 / 63)
    json.dumps(result, allow_nan=False)


def test_evaluate_map_reports_absent_classes_as_none():
    data = coded_map(16, 16, k=2)
    result, _ = evaluate_map(
        PixelRuleSegmenter(2), data, Grid(2, 2, 8), n_classes=4, ignore_index=IGNORE
    )
    assert result["iou"][2:] == [None, None]
    assert result["miou"] == 1.0 and result["pixel_accuracy"] == 1.0
    assert json.loads(json.dumps(result, allow_nan=False)) == result


def test_padded_border_pixels_are_not_evaluated():
    data = coded_map(13, 11, k=2)
    grid = Grid.for_map(13, 11, cell_size=8, border="pad")
    truth = grid_truth(data, grid, IGNORE)
    assert (
        truth.shape == (16, 16) and (truth[13:] == IGNORE).all() and (truth[:, 11:] == IGNORE).all()
    )
    result, prediction = evaluate_map(
        PixelRuleSegmenter(2), data, grid, n_classes=2, ignore_index=IGNORE, overlap=2
    )
    assert prediction.shape == (16, 16)
    assert result["pixels"] == 13 * 11 and result["pixel_accuracy"] == 1.0


def test_evaluate_map_checks_the_map():
    data = MapData(np.zeros((8, 8, 3), np.float32), np.zeros((8, 7), np.int64))
    with pytest.raises(UserError, match="do not match the image"):
        evaluate_map(PixelRuleSegmenter(2), data, Grid(1, 1, 8), n_classes=2, ignore_index=IGNORE)
