"""Hook implementations: what novelmap finds through the ``novelmap`` entry point.

novelmap imports this module (named in ``pyproject.toml`` under
``[project.entry-points.novelmap]``) and calls every ``@hookimpl`` function
in it whose name is one of the hooks in ``novelmap.hookspecs``.
"""

from __future__ import annotations

from novelmap.api import hookimpl

from novelmap_mahalanobis.estimator import MahalanobisNovelty


@hookimpl
def novelmap_register_novelty(register) -> None:
    register(
        "mahalanobis",
        MahalanobisNovelty,
        description="Mahalanobis distance of patch embeddings from a Gaussian of the labelled ones",
    )
