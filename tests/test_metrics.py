import numpy as np
import pytest

from novelmap.mission.metrics import (
    aupr,
    auroc,
    confusion_matrix,
    fpr_at_tpr,
    iou_per_class,
    mean_iou,
    pixel_accuracy,
)


def test_confusion_matrix_skips_ignored_pixels():
    truth = np.array([[0, 0, 1], [1, 2, 255]])
    pred = np.array([[0, 1, 1], [1, 2, 0]])
    cm = confusion_matrix(truth, pred, n_classes=3, ignore_index=255)
    assert cm.tolist() == [[1, 1, 0], [0, 2, 0], [0, 0, 1]]


def test_iou_by_hand():
    # class 0: TP 1, FP 0, FN 1 -> 1/2; class 1: TP 2, FP 1, FN 0 -> 2/3; class 2: 1
    cm = np.array([[1, 1, 0], [0, 2, 0], [0, 0, 1]])
    assert iou_per_class(cm) == pytest.approx([0.5, 2 / 3, 1.0])
    assert mean_iou(cm) == pytest.approx((0.5 + 2 / 3 + 1.0) / 3)
    assert pixel_accuracy(cm) == pytest.approx(4 / 5)


def test_class_absent_from_truth_and_prediction_is_left_out_of_the_mean():
    cm = np.array([[3, 1, 0], [1, 3, 0], [0, 0, 0]])
    iou = iou_per_class(cm)
    assert np.isnan(iou[2])
    assert mean_iou(cm) == pytest.approx(0.6)


def test_class_only_predicted_counts_as_zero():
    cm = np.array([[3, 1], [0, 0]])  # class 1 never true, predicted once: IoU 0
    assert iou_per_class(cm) == pytest.approx([0.75, 0.0])
    assert mean_iou(cm) == pytest.approx(0.375)


def test_auroc_perfect_random_and_ties():
    y = np.array([0, 0, 1, 1], dtype=bool)
    assert auroc([0.1, 0.2, 0.8, 0.9], y) == 1.0
    assert auroc([0.9, 0.8, 0.2, 0.1], y) == 0.0
    assert auroc([0.5, 0.5, 0.5, 0.5], y) == 0.5
    # one of four (novel, seen) pairs is misordered
    assert auroc([0.1, 0.6, 0.5, 0.9], y) == 0.75


def test_aupr_by_hand():
    # ranking: novel, seen, novel -> precision at recalls 0.5 and 1.0 is 1 and 2/3
    assert aupr([0.9, 0.8, 0.7], np.array([1, 0, 1], bool)) == pytest.approx(0.5 * 1 + 0.5 * 2 / 3)


def test_fpr_at_95_tpr():
    scores = np.r_[np.linspace(0.5, 1.0, 20), np.linspace(0.0, 0.6, 10)]
    novel = np.r_[np.ones(20, bool), np.zeros(10, bool)]
    # 95 % of 20 novel = 19 -> threshold at the 19th highest novel score (0.5263..)
    t = np.sort(scores[:20])[::-1][18]
    assert fpr_at_tpr(scores, novel) == pytest.approx(np.mean(scores[20:] >= t))


def test_metrics_need_both_classes():
    with pytest.raises(ValueError, match="both novel and seen"):
        auroc([0.1, 0.2], np.array([1, 1], bool))
