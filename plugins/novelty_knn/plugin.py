"""Hook implementations: registers the ``knn`` novelty estimator."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_novelty_knn.estimator import KNNNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "knn",
        KNNNovelty,
        description="mean cosine distance of each patch embedding to its k nearest labelled ones",
    )
