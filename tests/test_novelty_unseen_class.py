"""Every real estimator ranks patches of a class missing from the pool above seen ones.

The pool holds soil and grass only; the query images also show water. The
fake segmenter (``support_novelty``) embeds patches by a fixed random
projection and is doubtful on water, so each estimator has its own signal:
kNN and flow see embeddings far from the pool, softmax sees split
probabilities.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from support_novelty import unseen_class_case

from novelmap.interfaces import Cell
from novelmap.mission.metrics import auroc
from novelmap_novelty_flow.estimator import FlowNovelty
from novelmap_novelty_knn.estimator import KNNNovelty
from novelmap_novelty_softmax.estimator import SoftmaxNovelty

torch.set_num_threads(1)

ESTIMATORS = {
    "knn": lambda: KNNNovelty(k=20),
    "knn_hnsw": lambda: KNNNovelty(k=20, backend="faiss_hnsw"),
    "knn_ivf": lambda: KNNNovelty(k=20, backend="faiss_ivf", nlist=8, nprobe=2),
    "flow": lambda: FlowNovelty(pca_dim=6),
    "softmax": lambda: SoftmaxNovelty(measure="max_softmax"),
    "entropy": lambda: SoftmaxNovelty(measure="entropy"),
}


@pytest.fixture(scope="module")
def case():
    return unseen_class_case(seed=0, n_pool=12, n_query=8)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_unseen_class_patches_score_higher(case, name):
    segmenter, pool, query, is_novel = case
    est = ESTIMATORS[name]().fit(pool, segmenter, seed=0)
    heat = est.score(query, [Cell(0, i) for i in range(len(query))])
    assert heat.shape == is_novel.shape
    assert auroc(heat, is_novel) > 0.95
    # And a cell's mean, what the planner sees, rises with its share of water.
    share = is_novel.mean(axis=(1, 2))
    assert np.corrcoef(heat.mean(axis=(1, 2)), share)[0, 1] > 0.8
