"""Hook implementations: registers the ``mc_dropout`` novelty estimator."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_novelty_mc_dropout.estimator import MCDropoutNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "mc_dropout",
        MCDropoutNovelty,
        description="Monte-Carlo dropout: BALD mutual information (or predictive entropy) "
        "over the segmenter's stochastic passes",
    )
