"""Conformance checks of acquisition rules, on toy candidates with the kit's ``ToySegmenter``.

The toy pool is ``toys.pool()`` (classes 0 and 1); the candidates are eight
other cells of the toy grid, seven mosaics of the known classes and one image
of the novel class, with novelty in threshold units (one reading missing).
A rule is held to the interface: exactly ``budget`` distinct indices for
every budget the loop may ask (``1 <= budget < len(candidates)``), the same
answer for the same rng, nothing written into what it is given, and, unless
its tags say ``needs_model``, an answer in mission 1, before any model.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from novelmap.interfaces import AcquisitionRule, AcquisitionTags, Candidates, Cell
from novelmap.mission.annotation import check_selection
from novelmap.testing import toys
from novelmap.testing._base import Check, PluginUnderTest, check_get_params, checks_of

#: Candidates on the toy grid, after the pool's six cells.
N_CANDIDATES = 8
NOVEL_AT = 5


def toy_candidates(*, with_model: bool = True, mission: int = 2) -> Candidates:
    """Eight candidates (index ``NOVEL_AT`` the novel image), the toy pool, and with
    ``with_model`` the toy segmenter fitted on it and novelty readings; every array
    handed out is read-only, so a rule that writes into one fails."""
    labelled = toys.pool()
    known = toys.pool(n=N_CANDIDATES, seed=21)
    images = known.images.copy()
    images[NOVEL_AT] = toys.novel_images(1, seed=23)[0]
    cells = tuple(
        Cell((6 + i) // toys.GRID.cols, (6 + i) % toys.GRID.cols) for i in range(N_CANDIDATES)
    )
    by_cell = {c: images[i] for i, c in enumerate(cells)}
    by_cell.update({c: labelled.images[i] for i, c in enumerate(labelled.cells)})

    def read_images(which: Sequence[Cell]) -> np.ndarray:
        out = np.stack([by_cell[Cell(int(c[0]), int(c[1]))] for c in which])
        out.flags.writeable = False
        return out

    def read_pool_labels() -> np.ndarray:
        out = labelled.labels.copy()
        out.flags.writeable = False
        return out

    novelty = None
    if with_model:
        novelty = np.linspace(-0.5, 1.5, N_CANDIDATES)
        novelty[NOVEL_AT] = 2.5
        novelty[1] = np.nan  # no finite reading this mission
        novelty.flags.writeable = False
    return Candidates(
        cells=cells,
        novelty=novelty,
        pool_cells=labelled.cells,
        segmenter=toys.fitted_toy_segmenter(labelled) if with_model else None,
        n_classes=toys.N_CLASSES,
        ignore_index=toys.IGNORE_INDEX,
        grid_shape=toys.GRID.shape,
        mission=mission if with_model else 1,
        read_images=read_images,
        read_pool_labels=read_pool_labels,
    )


def _select(rule: AcquisitionRule, candidates: Candidates, budget: int, seed: int = 0) -> list[int]:
    picked = rule.select(candidates, budget, rng=np.random.default_rng(seed))
    try:
        return check_selection(picked, len(candidates), budget, "the rule")
    except Exception as exc:  # PluginError: the loop's own words
        raise AssertionError(str(exc).removeprefix("the rule: ")) from None


def check_tags(plugin: PluginUnderTest) -> None:
    """``tags`` is an ``AcquisitionTags``: what the loop reads of the rule, in one object."""
    rule = plugin.build()
    tags = getattr(rule, "tags", None)
    assert isinstance(tags, AcquisitionTags), (
        f"tags is {type(tags).__name__}; expected novelmap.api.AcquisitionTags"
    )
    assert tags.role in (None, "control"), f"tags.role is {tags.role!r}; expected None or 'control'"


def check_selects_budget(plugin: PluginUnderTest) -> None:
    """``select`` returns exactly ``budget`` distinct integer indices of candidates for
    every budget from 1 to ``len(candidates) - 1``."""
    rule = plugin.build()
    candidates = toy_candidates()
    for budget in range(1, N_CANDIDATES):
        _select(rule, candidates, budget)


def check_same_rng_same_selection(plugin: PluginUnderTest) -> None:
    """The same candidates, budget and rng seed give the same cells, on a fresh rule too."""
    first = _select(plugin.build(), toy_candidates(), 3, seed=5)
    again = _select(plugin.build(), toy_candidates(), 3, seed=5)
    assert first == again, f"the same rng seed picked {first} and then {again}"


def check_without_model(plugin: PluginUnderTest) -> None:
    """Unless its tags say ``needs_model``, the rule answers in mission 1, where
    ``candidates.segmenter`` and ``candidates.novelty`` are ``None``."""
    rule = plugin.build()
    if rule.tags.needs_model:
        return  # the loop spreads the budget along the candidates instead
    _select(rule, toy_candidates(with_model=False), 3)


def check_does_not_write_inputs(plugin: PluginUnderTest) -> None:
    """``select`` writes into none of the arrays it is given (they are read-only here,
    so writing raises); its answer does not depend on being called before."""
    rule = plugin.build()
    candidates = toy_candidates()
    try:
        first = _select(rule, candidates, 2)
        second = _select(rule, candidates, 2)
    except ValueError as exc:
        if "read-only" in str(exc):
            raise AssertionError(f"select() wrote into a read-only input: {exc}") from None
        raise
    assert first == second, f"a second call on the same rule picked {second}, the first {first}"


def check_cell_values(plugin: PluginUnderTest) -> None:
    """A rule tagged ``cell_values`` gives one float per candidate (finite or NaN), the
    same for the same rng; a rule without the tag is not asked."""
    rule = plugin.build()
    if not rule.tags.cell_values:
        return
    values = [
        np.asarray(rule.cell_values(toy_candidates(), rng=np.random.default_rng(7)))
        for _ in range(2)
    ]
    first = values[0]
    assert first.shape == (N_CANDIDATES,), (
        f"cell_values returned shape {first.shape} for {N_CANDIDATES} candidates"
    )
    assert np.issubdtype(first.dtype, np.floating), f"cell_values returned dtype {first.dtype}"
    assert not np.isinf(first).any(), "cell_values returned an infinite value"
    assert np.array_equal(first, values[1], equal_nan=True), (
        "the same rng seed gave other cell_values"
    )


CHECKS: tuple[Check, ...] = checks_of(
    "acquisition",
    check_tags,
    check_selects_budget,
    check_same_rng_same_selection,
    check_without_model,
    check_does_not_write_inputs,
    check_cell_values,
    check_get_params,
)
