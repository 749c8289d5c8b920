"""Segmentation and novelty-detection metrics.

Segmentation: a confusion matrix over labelled pixels (rows = ground truth,
columns = prediction), per-class IoU = TP / (TP + FP + FN), and mIoU as the
mean over the classes that occur in the ground truth or the prediction.
A class absent from both has no defined IoU and is left out of the mean
(its IoU is reported as NaN).

Novelty detection: novel (unseen-class) samples are the **positive** class
and higher scores mean more novel, so AUROC = P(score_novel > score_seen).
"""

from __future__ import annotations

import numpy as np


def confusion_matrix(
    truth: np.ndarray, pred: np.ndarray, n_classes: int, ignore_index: int | None = None
) -> np.ndarray:
    """``(n_classes, n_classes)`` int64 counts; pixels with ``ignore_index`` in ``truth`` are skipped."""
    truth = np.asarray(truth).ravel()
    pred = np.asarray(pred).ravel()
    if truth.shape != pred.shape:
        raise ValueError(f"truth has {truth.size} pixels, prediction {pred.size}")
    keep = (truth >= 0) & (truth < n_classes)
    if ignore_index is not None:
        keep &= truth != ignore_index
    t = truth[keep].astype(np.int64)
    p = pred[keep].astype(np.int64)
    if p.size and (p.min() < 0 or p.max() >= n_classes):
        raise ValueError(f"prediction holds class ids outside 0..{n_classes - 1}")
    return np.bincount(t * n_classes + p, minlength=n_classes * n_classes).reshape(
        n_classes, n_classes
    )


def iou_per_class(confusion: np.ndarray) -> np.ndarray:
    """IoU of each class; NaN where the class is absent from truth and prediction."""
    cm = np.asarray(confusion, dtype=np.float64)
    tp = np.diag(cm)
    union = cm.sum(axis=0) + cm.sum(axis=1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def mean_iou(confusion: np.ndarray) -> float:
    """Mean IoU over the classes present in truth or prediction (see module docstring)."""
    iou = iou_per_class(confusion)
    return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")


def miou_standard_error(per_cell: np.ndarray) -> float:
    """Jackknife standard error of the mIoU of ``per_cell.sum(0)``, ``per_cell`` being
    ``(n, K, K)`` confusion matrices of the ``n`` sampled cells (each left out in turn).
    NaN with fewer than 2 cells."""
    cm = np.asarray(per_cell, dtype=np.float64)
    n = len(cm)
    if n < 2:
        return float("nan")
    rest = cm.sum(axis=0)[None] - cm
    tp = np.diagonal(rest, axis1=1, axis2=2)
    union = rest.sum(axis=1) + rest.sum(axis=2) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, tp / union, np.nan)
    present = np.isfinite(iou).any(axis=1)
    if not present.all():
        return float("nan")
    with np.errstate(invalid="ignore"):
        theta = np.nanmean(iou, axis=1)
    return float(np.sqrt((n - 1) / n * np.sum((theta - theta.mean()) ** 2)))


def pixel_accuracy(confusion: np.ndarray) -> float:
    cm = np.asarray(confusion, dtype=np.float64)
    total = cm.sum()
    return float(np.trace(cm) / total) if total else float("nan")


def _check_binary(scores: np.ndarray, is_novel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=np.float64).ravel()
    y = np.asarray(is_novel, dtype=bool).ravel()
    if s.shape != y.shape:
        raise ValueError(f"{s.size} scores but {y.size} labels")
    if y.all() or not y.any():
        raise ValueError("novelty metrics need both novel and seen samples")
    return s, y


def auroc(scores: np.ndarray, is_novel: np.ndarray) -> float:
    """Area under the ROC curve, novel = positive; ties count one half (Mann-Whitney U)."""
    s, y = _check_binary(scores, is_novel)
    from scipy.stats import rankdata

    ranks = rankdata(s)  # average ranks handle ties
    n_pos, n_neg = y.sum(), (~y).sum()
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2
    return float(u / (n_pos * n_neg))


def aupr(scores: np.ndarray, is_novel: np.ndarray) -> float:
    """Average precision with novel as the positive class (step-wise, no interpolation)."""
    s, y = _check_binary(scores, is_novel)
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    # Group tied scores so that their order does not change the result.
    last_of_group = np.r_[np.diff(s) != 0, True]
    tp = np.cumsum(y)[last_of_group]
    fp = np.cumsum(~y)[last_of_group]
    precision = tp / (tp + fp)
    recall = tp / y.sum()
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def fpr_at_tpr(scores: np.ndarray, is_novel: np.ndarray, tpr: float = 0.95) -> float:
    """False-positive rate at the smallest threshold that reaches ``tpr`` of the novel samples."""
    s, y = _check_binary(scores, is_novel)
    pos = np.sort(s[y])[::-1]
    k = int(np.ceil(tpr * pos.size)) - 1
    threshold = pos[max(k, 0)]
    return float(np.mean(s[~y] >= threshold))
