"""Hook implementations: what novelmap finds through the ``novelmap`` entry point."""

from __future__ import annotations

from novelmap.api import hookimpl

from novelmap_kcenter.rule import RankedKCenter


@hookimpl
def novelmap_register_acquisition(register) -> None:
    register(
        "ranked_kcenter",
        RankedKCenter,
        description="ranked batch: k-center greedy on cell embeddings traded against "
        "least confidence",
    )
