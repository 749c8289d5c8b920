"""Ranked k-center greedy: farthest-first selection traded against uncertainty.

Pure numpy, no novelmap: the selection can be tested on plain vectors.

k-center greedy (Sener & Savarese, "Active Learning for Convolutional Neural
Networks: A Core-Set Approach", ICLR 2018) starts from the labelled vectors
as centres and repeatedly picks the unlabelled vector farthest from its
nearest centre, which then becomes a centre: the batch covers what the
labelled set does not. Ranked batch-mode active learning (Cardoso, Carvalho
& Rocha, "Ranked batch-mode active learning", Information Sciences 379,
2017; as implemented by modAL's ``ranked_batch``) scores each remaining
vector ``i`` at every pick by::

    score_i = alpha * (1 - 1 / (1 + d_i)) + (1 - alpha) * u_i

where ``d_i`` is the distance to the nearest labelled-or-picked vector and
``u_i`` the model's uncertainty in ``[0, 1]``. Cardoso et al. set
``alpha = |U| / (|U| + |L|)``, the share of the vectors still unpicked
(``U``) among those and the labelled-or-picked ones (``L``), recomputed at
every pick: while the labelled set is small, coverage leads; as it grows,
uncertainty does. ``1 - 1 / (1 + d)`` grows with ``d``, so ``alpha = 1`` is k-center
greedy, and ``alpha = 0`` ranks by uncertainty alone.

Distances are Euclidean (the core-set paper's). Ties go to the lowest index,
so the selection is deterministic.
"""

from __future__ import annotations

import numpy as np

#: Elements of the ``(n, chunk, D)`` difference array at a time (32 MB as float64).
BLOCK = 1 << 22


def nearest_distances(vectors: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """``(n,)`` Euclidean distance of each row of ``vectors`` ``(n, D)`` to its nearest
    row of ``centres`` ``(m, D)``; ``inf`` where ``m == 0``."""
    v = np.asarray(vectors, dtype=np.float64)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, v.shape[1])
    out = np.full(len(v), np.inf)
    chunk = max(1, BLOCK // max(1, v.size))
    for start in range(0, len(c), chunk):
        # Direct differences, not |a|^2 + |b|^2 - 2ab: a vector's distance to itself is 0.
        diff = v[:, None, :] - c[None, start : start + chunk, :]
        np.minimum(out, np.sqrt((diff**2).sum(axis=-1)).min(axis=1), out=out)
    return out


def medoid(vectors: np.ndarray) -> int:
    """Index of the row of least mean Euclidean distance to all rows (ties: the lowest)."""
    v = np.asarray(vectors, dtype=np.float64)
    totals = np.zeros(len(v))
    chunk = max(1, BLOCK // max(1, v.size))
    for start in range(0, len(v), chunk):
        diff = v[:, None, :] - v[None, start : start + chunk, :]
        totals += np.sqrt((diff**2).sum(axis=-1)).sum(axis=1)
    return int(np.argmin(totals))


def ranked_k_center(
    vectors: np.ndarray,
    centres: np.ndarray,
    uncertainty: np.ndarray,
    budget: int,
    alpha: float | None = None,
) -> list[int]:
    """Indices of ``budget`` distinct rows of ``vectors`` ``(n, D)``, in the order they
    are picked, starting from the labelled rows ``centres`` ``(m, D)``.

    Each pick is the unpicked row of highest ``score_i`` (module docstring) with
    ``uncertainty`` ``(n,)`` in ``[0, 1]``, and becomes a centre. ``alpha`` in
    ``[0, 1]`` is fixed; ``None`` is Cardoso et al.'s ``|U| / (|U| + |L|)`` with
    ``|L| = m + picks so far``. Without centres (``m == 0``) the first pick is the
    medoid of ``vectors``, as modAL starts a ranked batch without labelled data.
    """
    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"expected vectors of shape (n, D), got shape {v.shape}")
    c = np.asarray(centres, dtype=np.float64).reshape(-1, v.shape[1])
    u = np.asarray(uncertainty, dtype=np.float64)
    if u.shape != (len(v),):
        raise ValueError(f"expected {len(v)} uncertainties, got shape {u.shape}")
    if not 0 <= budget <= len(v):
        raise ValueError(f"budget must be in 0..{len(v)}, got {budget}")
    if alpha is not None and not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    labelled_before = len(c)
    picked: list[int] = []
    if budget == 0:
        return picked
    if labelled_before == 0:
        picked.append(medoid(v))
        c = v[picked]
    nearest = nearest_distances(v, c)
    while len(picked) < budget:
        unpicked, labelled = len(v) - len(picked), labelled_before + len(picked)
        a = unpicked / (unpicked + labelled) if alpha is None else alpha
        # 1 - 1 / (1 + d), written so that it stays exact for d = 0.
        scores = a * (nearest / (1.0 + nearest)) + (1.0 - a) * u
        scores[picked] = -np.inf
        i = int(np.argmax(scores))
        picked.append(i)
        np.minimum(nearest, nearest_distances(v, v[i : i + 1]), out=nearest)
    return picked
