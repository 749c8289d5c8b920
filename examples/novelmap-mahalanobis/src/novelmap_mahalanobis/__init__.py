"""novelmap-mahalanobis: an example third-party novelmap plugin.

It adds the novelty estimator ``mahalanobis`` (:mod:`.estimator`), built on
the statistics in :mod:`.gaussian`, and registers it in :mod:`.plugin`.
"""

from __future__ import annotations

from novelmap_mahalanobis.estimator import MahalanobisNovelty, MahalanobisParams

__all__ = ["MahalanobisNovelty", "MahalanobisParams"]
