"""The control: candidates drawn uniformly at random, blind to every signal.

Over flown cells it isolates the planner's contribution from the rule's; with
``missions.candidates: survey`` it is ``random_pool``, the passive learning
curve the active-learning literature measures every rule against (Settles,
2009, "Active Learning Literature Survey", section 1).
"""

from __future__ import annotations

import numpy as np

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, Configurable


class RandomSelection(Configurable, AcquisitionRule):
    """``budget`` candidates drawn uniformly without replacement from the run's rng."""

    tags = AcquisitionTags(role="control")

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        picked = rng.choice(len(candidates), size=budget, replace=False)
        return sorted(int(i) for i in picked)
