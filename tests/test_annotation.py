"""Which new cells a mission annotates under a budget: hand-worked cases of the default
acquisition rule (``novelty_diversity``) through the loop's selection, and of the loop's
own part (``novelmap.mission.annotation``): no budget, spreading without a model, checking answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.errors import PluginError
from novelmap.geo.grid import manhattan
from novelmap.interfaces import AcquisitionRule, AcquisitionTags, Candidates, Cell
from novelmap.mission import annotation
from novelmap.mission.annotation import check_selection, spread_along_path
from novelmap_acquisition.novelty_diversity import (
    NoveltyDiversity,
    novel_and_diverse,
    redundancy,
)

ROW = [Cell(0, c) for c in range(5)]


def _candidates(cells, novelty=None, model=None) -> Candidates:
    return Candidates(
        cells=tuple(cells),
        novelty=None if novelty is None else np.asarray(novelty, dtype=np.float64),
        pool_cells=(),
        segmenter=model,
        n_classes=2,
        ignore_index=255,
        grid_shape=(16, 16),
        mission=2,
        read_images=lambda which: np.zeros((len(which), 8, 8, 3), np.float32),
        read_pool_labels=lambda: np.zeros((0, 8, 8), np.int64),
    )


def select_for_annotation(cells, budget, novelty=None, *, weight=1.0, radius=2):
    """The loop's selection with the default rule, as the pipeline calls it."""
    rule = NoveltyDiversity(weight=weight, radius=radius)
    return annotation.select_for_annotation(
        rule, _candidates(cells, novelty), budget, np.random.default_rng(0), "rule"
    )


def test_no_budget_or_a_large_one_annotates_every_new_cell():
    assert select_for_annotation(ROW, None, [0.0] * 5) == ROW
    assert select_for_annotation(ROW, 5, [0.0] * 5) == ROW
    assert select_for_annotation(ROW, 9) == ROW


def test_redundancy_falls_with_the_distance():
    assert [redundancy(d, 2) for d in (1, 2, 3, 4)] == [1.0, 0.5, 0.0, 0.0]
    assert [redundancy(d, radius=1) for d in (1, 2)] == [1.0, 0.0]
    assert redundancy(1, radius=0) == 0.0


def test_without_a_model_the_cells_are_spread_along_the_path():
    ten = [Cell(0, c) for c in range(10)]
    # The middle of each of 3 equal stretches of 10: indices 10 // 6, 30 // 6, 50 // 6.
    assert spread_along_path(ten, 3) == [Cell(0, 1), Cell(0, 5), Cell(0, 8)]
    assert spread_along_path(ten, 1) == [Cell(0, 5)]
    assert spread_along_path(ten, 10) == ten
    assert select_for_annotation(ten, 2) == [Cell(0, 2), Cell(0, 7)]  # 10 // 4, 30 // 4


def test_the_second_pick_leaves_the_first_ones_neighbour():
    # Pick 1: (0, 1), z = 3. Gains then: (0, 0) 1 - 1, (0, 2) 2.9 - 1, (0, 3) 0 - 0.5,
    # (0, 4) 2 - 0: the far cell beats the more novel neighbour.
    z = [1.0, 3.0, 2.9, 0.0, 2.0]
    assert select_for_annotation(ROW, 2, z) == [Cell(0, 1), Cell(0, 4)]
    # Without the penalty: the two most novel, neighbours.
    assert select_for_annotation(ROW, 2, z, weight=0.0) == [Cell(0, 1), Cell(0, 2)]
    # A neighbour that is more novel than the far cell by more than the penalty is taken.
    assert select_for_annotation(ROW, 2, [1.0, 3.0, 3.1, 0.0, 2.0]) == [Cell(0, 1), Cell(0, 2)]


def test_two_moves_away_pays_half_and_penalties_add_up():
    # A plus around (1, 1); flown order: centre, N, E, S, W, then (1, 3).
    cells = [Cell(1, 1), Cell(0, 1), Cell(1, 2), Cell(2, 1), Cell(1, 0), Cell(1, 3)]
    z = [4.0, 2.0, 2.6, 1.0, 2.0, 2.4]
    # Pick 1: the centre. Gains: N 1.0, E 1.6, S 0.0, W 1.0, (1, 3) 2.4 - 0.5 = 1.9.
    # Pick 2: (1, 3). E now 2.6 - 1 - 1 = 0.6; N, W 1.0 (ties: N, flown first).
    assert select_for_annotation(cells, 3, z) == [Cell(1, 1), Cell(0, 1), Cell(1, 3)]


def test_ties_go_to_the_cell_flown_first_and_unknown_novelty_comes_last():
    cells = [Cell(0, 0), Cell(0, 5), Cell(0, 10)]
    assert select_for_annotation(cells, 2, [1.0, 1.0, 1.0]) == [Cell(0, 0), Cell(0, 5)]
    assert select_for_annotation(cells, 1, [math.nan, 0.5, -3.0]) == [Cell(0, 5)]
    assert select_for_annotation(cells, 2, [math.nan, -3.0, math.nan]) == [Cell(0, 0), Cell(0, 5)]


def test_the_picks_come_back_in_flown_order():
    cells = [Cell(0, 0), Cell(0, 4), Cell(0, 8)]
    assert select_for_annotation(cells, 2, [0.0, 1.0, 2.0]) == [Cell(0, 4), Cell(0, 8)]


def _greedy_by_scan(cells, budget, z, weight=1.0, radius=2):
    """The rule of the module docstring, a full scan per pick."""
    z = [v if math.isfinite(v) else -math.inf for v in z]
    picked: list[int] = []
    for _ in range(budget):
        best, best_gain = None, None
        for i, c in enumerate(cells):
            if i in picked:
                continue
            pen = sum(redundancy(manhattan(c, cells[j]), radius) for j in picked)
            gain = z[i] - weight * pen if z[i] != -math.inf else -math.inf
            if best is None or gain > best_gain:
                best, best_gain = i, gain
        picked.append(best)
    return [cells[i] for i in sorted(picked)]


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(1, 30),
    budget=st.integers(1, 30),
    seed=st.integers(0, 2**16),
    weight=st.sampled_from([0.0, 0.5, 1.0, 3.0]),
    radius=st.integers(0, 3),
)
def test_the_lazy_greedy_picks_what_a_full_scan_picks(n, budget, seed, weight, radius):
    rng = np.random.default_rng(seed)
    flat = rng.permutation(64)[:n]
    cells = [Cell(int(i) // 8, int(i) % 8) for i in flat]
    z = rng.choice([-1.0, 0.0, 0.5, 1.0, 2.0, math.nan], size=n).tolist()  # many ties
    budget = min(budget, n)
    got = [cells[i] for i in novel_and_diverse(cells, budget, z, weight=weight, radius=radius)]
    assert got == _greedy_by_scan(cells, budget, z, weight, radius)
    assert len(got) == budget == len(set(got))


class _Fixed(AcquisitionRule):
    """Answers what it is told to; counts its calls."""

    def __init__(self, answer, needs_model=False):
        self.answer, self.calls = answer, 0
        self.tags = AcquisitionTags(needs_model=needs_model)

    def select(self, candidates, budget, *, rng):
        self.calls += 1
        return self.answer


def test_a_rule_that_needs_a_model_is_not_asked_before_one_exists():
    ten = [Cell(0, c) for c in range(10)]
    rule = _Fixed([0, 1], needs_model=True)
    rng = np.random.default_rng(0)
    got = annotation.select_for_annotation(rule, _candidates(ten), 2, rng, "rule")
    assert got == spread_along_path(ten, 2) and rule.calls == 0
    got = annotation.select_for_annotation(rule, _candidates(ten, model=object()), 2, rng, "r")
    assert got == [Cell(0, 0), Cell(0, 1)] and rule.calls == 1


def test_the_rules_answer_comes_back_in_candidates_order():
    rule = _Fixed([4, 0, 2])
    got = annotation.select_for_annotation(rule, _candidates(ROW), 3, None, "rule")
    assert got == [Cell(0, 0), Cell(0, 2), Cell(0, 4)]


@pytest.mark.parametrize(
    ("answer", "words"),
    [
        ([0, 1], "returned 2 indices (2 distinct); expected exactly 3 distinct ones"),
        ([0, 0, 1], "returned 3 indices (2 distinct)"),
        ([0, 1, 5], "returned index 5, outside the 5 candidates"),
        ([0, 1, -1], "returned index -1, outside the 5 candidates"),
        ([0.0, 1.0, 2.0], "expected 3 integer indices into the 5 candidates"),
        ("abc", "expected 3 integer indices into the 5 candidates"),
        (None, "expected 3 integer indices into the 5 candidates"),
    ],
)
def test_a_wrong_answer_is_the_rules_error(answer, words):
    with pytest.raises(PluginError, match="rule 'x'") as info:
        check_selection(answer, 5, 3, "rule 'x'")
    assert words in str(info.value)
