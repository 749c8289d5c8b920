"""Hook implementations: registers the ``random`` novelty control."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_novelty_random.estimator import RandomNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "random",
        RandomNovelty,
        description="control: a fixed smooth random field over the map, blind to the images",
    )
