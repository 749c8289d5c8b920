import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.errors import UserError
from novelmap.interfaces import Cell
from novelmap.mission.starts import mission_start, spread_sequence, spread_starts


def test_spread_begins_with_the_quadrant_centres():
    assert spread_starts((24, 24)) == [Cell(6, 6), Cell(6, 18), Cell(18, 18), Cell(18, 6)]
    starts = [mission_start("spread", None, (24, 24), m) for m in range(1, 5)]
    assert starts == spread_starts((24, 24))


def test_spread_fifth_start_by_hand():
    # 5 x 5: centres (1, 1), (1, 3), (3, 3), (3, 1). The corners and the middle of
    # each border are 2 moves from the nearest centre, every other cell 0 or 1;
    # the first of them in row-major order is (0, 0), then (0, 2) (2 from (1, 1),
    # (1, 3) and (0, 0)), then (0, 4).
    assert mission_start("spread", None, (5, 5), 5) == Cell(0, 0)
    assert spread_sequence((5, 5), 7)[4:] == [Cell(0, 0), Cell(0, 2), Cell(0, 4)]
    # 24 x 24: the corner (0, 0) is 12 moves from (6, 6), as far as any cell gets.
    assert mission_start("spread", None, (24, 24), 5) == Cell(0, 0)
    assert mission_start("spread", None, (24, 24), 6) == Cell(0, 12)


def test_spread_skips_quadrant_centres_that_coincide():
    # One row: NW = SW and NE = SE; the third start is the cell between them.
    assert spread_sequence((1, 3), 3) == [Cell(0, 0), Cell(0, 2), Cell(0, 1)]
    assert spread_sequence((1, 1), 4) == [Cell(0, 0)]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9), st.integers(1, 9))
def test_spread_starts_are_distinct_on_the_grid_and_deterministic(rows, cols):
    n = rows * cols
    starts = [mission_start("spread", None, (rows, cols), m) for m in range(1, n + 1)]
    assert len(set(starts)) == n
    assert all(0 <= r < rows and 0 <= c < cols for r, c in starts)
    assert starts == spread_sequence((rows, cols), n)
    centres = list(dict.fromkeys(spread_starts((rows, cols))))  # without repeats
    assert starts[: len(centres)] == centres
    # More missions than cells: start over.
    assert mission_start("spread", None, (rows, cols), n + 1) == starts[0]


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.integers(2, 12), st.integers(5, 20))
def test_each_further_spread_start_is_a_farthest_cell(rows, cols, k):
    starts = spread_sequence((rows, cols), k)
    for i in range(4, len(starts)):

        def gap(cell, before=starts[:i]):
            return min(abs(cell[0] - s[0]) + abs(cell[1] - s[1]) for s in before)

        cells = [(r, c) for r in range(rows) for c in range(cols)]
        far = max(gap(c) for c in cells)
        assert gap(starts[i]) == far
        assert starts[i] == next(c for c in cells if gap(c) == far)  # row-major tie-break


def test_fixed_defaults_to_the_first_spread_start():
    assert mission_start("fixed", None, (8, 8), 3) == Cell(2, 2)
    assert mission_start("fixed", (1, 5), (8, 8), 3) == Cell(1, 5)


def test_explicit_list_cycles_and_is_checked():
    assert mission_start([[0, 0], [3, 3]], None, (4, 4), 3) == Cell(0, 0)
    with pytest.raises(UserError, match=r"missions.start: cell \[5, 0\] is outside the 4 x 4 grid"):
        mission_start([[5, 0]], None, (4, 4), 1)
