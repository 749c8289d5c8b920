"""Hook implementations: registers the ``flow`` novelty estimator."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_novelty_flow.estimator import FlowNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "flow",
        FlowNovelty,
        description="negative log-density of a masked autoregressive flow on PCA-whitened embeddings",
    )
