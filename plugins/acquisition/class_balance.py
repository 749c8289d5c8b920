"""Class balance: the cells predicted to show the classes the labelled pool lacks.

A segmenter trained on an imbalanced pool learns the rare classes last, and
uncertainty or novelty alone keeps picking the common ones; class-balanced
acquisition steers the labels towards the rare classes instead (Bengar, van
de Weijer, Lopez Fuentes & Raducanu, 2022, "Class-Balanced Active Learning
for Image Classification", WACV, as a balance term in an optimisation; for
segmentation, Cai, Xu, Liew & Foo, 2021, "Revisiting Superpixels for Active
Learning in Semantic Segmentation with Realistic Annotation Costs", CVPR,
weight each region by the inverse pool frequency of its predicted class).
This rule is the greedy form of that idea, with no uncertainty term.

Per candidate, the segmenter's predicted class of each pixel (argmax of
``predict_proba``, ties to the lower class id) is counted per class; the
cell's predicted share of class ``k`` is that count over the cell's pixels
(so a cell is judged by the proportions it is predicted to hold, whatever
its size). The pool's share ``pool_k`` is class ``k``'s labelled pixels over
all labelled pixels, the ignore index left out. Greedily,

    score(c) = sum_k share_k(c) * w_k,   w_k = 1 / (pool_k + smoothing)

the best cell (ties: the one flown first) is picked, its predicted pixels
are added to the pool's counts as if its labels were already known, and the
rest are rescored, so one batch does not fill up on one rare class. The
inverse (not a log) makes a class absent from the pool weigh ``1 /
smoothing``: with the default 0.01 a cell predicted 5% of an unseen class
beats one predicted wholly of a class that is half the pool.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, Configurable, UserError
from novelmap_acquisition.common import checked_proba, per_cell, without_model


def class_pixel_counts(labels: np.ndarray, n_classes: int, ignore_index: int) -> np.ndarray:
    """``(n_classes,)`` int64 pixel count of each class in ``labels``; the ignore index and
    ids outside ``0 .. n_classes - 1`` are not counted."""
    flat = np.asarray(labels).ravel()
    valid = flat[(flat != ignore_index) & (flat >= 0) & (flat < n_classes)]
    return np.bincount(valid.astype(np.int64), minlength=n_classes)[:n_classes]


def predicted_counts(probs: np.ndarray) -> np.ndarray:
    """``(N, K)`` int64 pixels per predicted class (argmax, ties to the lower id) of
    ``(N, H, W, K)`` probabilities."""
    p = np.asarray(probs)
    n, k = len(p), p.shape[-1]
    predicted = p.argmax(axis=-1).reshape(n, -1)
    offsets = (np.arange(n) * k)[:, None]
    return np.bincount((predicted + offsets).ravel(), minlength=n * k).reshape(n, k)


def balance_weights(pool_counts: np.ndarray, smoothing: float) -> np.ndarray:
    """``w_k = 1 / (pool_share_k + smoothing)``; an empty pool has share 0 everywhere."""
    counts = np.asarray(pool_counts, dtype=np.float64)
    total = counts.sum()
    shares = counts / total if total > 0 else np.zeros_like(counts)
    return 1.0 / (shares + smoothing)


def balanced_pick(
    pred_counts: np.ndarray, pool_counts: np.ndarray, budget: int, smoothing: float = 0.01
) -> list[int]:
    """Indices of ``budget`` distinct rows of ``pred_counts`` ``(n, K)`` in the order the
    greedy of the module docstring picks them, from the pool's class counts ``(K,)``."""
    pred = np.asarray(pred_counts, dtype=np.float64)
    if not 0 <= budget <= len(pred):
        raise ValueError(f"budget must be in 0..{len(pred)}, got {budget}")
    if smoothing <= 0:
        raise ValueError(f"smoothing must be > 0, got {smoothing}")
    sizes = pred.sum(axis=1, keepdims=True)
    shares = np.divide(pred, sizes, out=np.zeros_like(pred), where=sizes > 0)
    counts = np.asarray(pool_counts, dtype=np.float64).copy()
    picked: list[int] = []
    taken = np.zeros(len(pred), dtype=bool)
    while len(picked) < budget:
        scores = np.where(taken, -np.inf, shares @ balance_weights(counts, smoothing))
        i = int(np.argmax(scores))
        picked.append(i)
        taken[i] = True
        counts += pred[i]
    return picked


class ClassBalanceParams(BaseModel):
    """Parameters of the class-balance rule."""

    model_config = ConfigDict(extra="forbid")

    smoothing: float = Field(
        0.01,
        gt=0,
        le=1,
        description="added to each pool class share before inverting it: a class absent "
        "from the pool weighs 1 / smoothing",
    )


class ClassBalance(Configurable, AcquisitionRule):
    """Greedy picks of the cells predicted to hold the pool's rarest classes (module docstring)."""

    Params = ClassBalanceParams
    tags = AcquisitionTags(needs_model=True, cell_values=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        pred, pool = self._counts(candidates)
        return sorted(balanced_pick(pred, pool, budget, self.smoothing))

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's score before any pick: ``sum_k share_k(c) * w_k`` on the pool
        as it is (the greedy's first step, module docstring)."""
        pred, pool = self._counts(candidates)
        pred = pred.astype(np.float64)
        sizes = pred.sum(axis=1, keepdims=True)
        shares = np.divide(pred, sizes, out=np.zeros_like(pred), where=sizes > 0)
        return shares @ balance_weights(pool, self.smoothing)

    def _counts(self, candidates: Candidates) -> tuple[np.ndarray, np.ndarray]:
        """The candidates' predicted pixels per class ``(n, K)`` and the pool's ``(K,)``."""
        segmenter = candidates.segmenter

        def counts(images: np.ndarray) -> np.ndarray:
            probs = checked_proba(
                segmenter.predict_proba(images), images, "class_balance acquisition"
            )
            if probs.shape[-1] != candidates.n_classes:
                raise UserError(
                    f"class_balance acquisition: the segmenter predicts {probs.shape[-1]} "
                    f"classes, the world has {candidates.n_classes}"
                )
            return predicted_counts(probs)

        pred = per_cell(candidates.read_images, candidates.cells, counts)
        pred = pred.reshape(len(candidates), candidates.n_classes)
        pool = np.zeros(candidates.n_classes, dtype=np.int64)
        if candidates.pool_cells:
            pool = class_pixel_counts(
                candidates.pool_labels(), candidates.n_classes, candidates.ignore_index
            )
        return pred, pool
