"""Hook implementations: registers the built-in acquisition rules."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_acquisition.badge import BADGE
from novelmap_acquisition.bald import BALD
from novelmap_acquisition.class_balance import ClassBalance
from novelmap_acquisition.coreset import CoreSet
from novelmap_acquisition.entropy import PredictiveEntropy
from novelmap_acquisition.margin import SmallestMargin
from novelmap_acquisition.novelty_diversity import NoveltyDiversity
from novelmap_acquisition.random_rule import RandomSelection


@hookimpl
def novelmap_register_acquisition(register) -> None:
    register(
        "novelty_diversity",
        NoveltyDiversity,
        description="the most novel flown cells under a spatial diversity penalty (default)",
    )
    register(
        "random",
        RandomSelection,
        description="control: candidates drawn uniformly at random",
    )
    register(
        "entropy",
        PredictiveEntropy,
        description="uncertainty sampling: highest mean pixel entropy of the segmenter",
    )
    register(
        "margin",
        SmallestMargin,
        description="margin sampling: smallest mean gap between the two likeliest classes",
    )
    register(
        "bald",
        BALD,
        description="BALD: highest mean mutual information over MC-dropout passes",
    )
    register(
        "coreset",
        CoreSet,
        description="core-set: k-center greedy on cell embeddings, from the labelled pool",
    )
    register(
        "class_balance",
        ClassBalance,
        description="cells predicted to hold the classes rarest in the labelled pool",
    )
    register(
        "badge",
        BADGE,
        description="BADGE: k-means++ seeding on per-patch gradient embeddings",
    )
