"""novelmap-kcenter: an example third-party novelmap acquisition rule.

It adds the acquisition rule ``ranked_kcenter`` (:mod:`.rule`), built on the
selection in :mod:`.greedy`, and registers it in :mod:`.plugin`.
"""

from __future__ import annotations

from novelmap_kcenter.greedy import ranked_k_center
from novelmap_kcenter.rule import RankedKCenter, RankedKCenterParams

__all__ = ["RankedKCenter", "RankedKCenterParams", "ranked_k_center"]
