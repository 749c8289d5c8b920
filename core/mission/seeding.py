"""Seeds for every random choice, derived from the run's seed.

Each (mission, purpose) pair gets its own independent seed from
``numpy.random.SeedSequence``, so a resumed run draws exactly what an
uninterrupted one would, and changing one component's randomness does not
shift another's.
"""

from __future__ import annotations

import numpy as np

PURPOSES = {
    "planner": 1,
    "segmenter": 2,
    "novelty": 3,
    "world": 4,
    "bootstrap": 5,
    "acquisition": 6,
    "value": 7,
    "embedder": 8,
    "evaluation": 9,
}


def derive_seed(seed: int, mission: int, purpose: str) -> int:
    """A 31-bit seed for ``purpose`` in ``mission`` of a run with ``seed``."""
    state = np.random.SeedSequence([seed, mission, PURPOSES[purpose]]).generate_state(1)
    return int(state[0] & 0x7FFFFFFF)


def derive_rng(seed: int, mission: int, purpose: str) -> np.random.Generator:
    return np.random.default_rng(derive_seed(seed, mission, purpose))
