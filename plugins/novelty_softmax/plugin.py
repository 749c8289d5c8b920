"""Hook implementations: registers the ``softmax`` novelty estimator."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_novelty_softmax.estimator import SoftmaxNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "softmax",
        SoftmaxNovelty,
        description="1 - maximum softmax probability (or normalised entropy) of the segmenter",
    )
