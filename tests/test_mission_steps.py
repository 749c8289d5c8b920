"""The mission as steps over a frozen state (``novelmap.mission``): the shape the
architecture promises, and the state's own rules worked by hand."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from novelmap.interfaces import Cell, MissionMemory, Observation
from novelmap.mission.base import MissionState

MISSION = Path(__file__).resolve().parents[1] / "core" / "mission"

#: docs/architecture.md's promise for whatever holds the steps.
MAX_METHODS, MAX_LINES = 10, 60


def _step_modules():
    """The modules that hold steps: those of the folder that use the mission state (the
    rest are what the steps compute with, e.g. the flight rules)."""
    for path in sorted(MISSION.glob("*.py")):
        text = path.read_text(encoding="utf-8")
        if path.name == "base.py" or "novelmap.mission.base import" in text:
            yield path, text


def test_the_steps_are_the_ones_the_architecture_names():
    names = {path.stem for path, _ in _step_modules()}
    steps = {
        "overview",
        "plan",
        "fly",
        "select",
        "learn",
        "calibrate",
        "evaluate",
        "commit",
        "restore",
    }
    assert names == steps | {"base", "build", "run"}


def _definitions():
    for path, text in _step_modules():
        tree = ast.parse(text)
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                yield path.name, node


def test_no_class_has_more_than_ten_methods_and_no_function_more_than_sixty_lines():
    too_big = []
    for name, node in _definitions():
        if isinstance(node, ast.ClassDef):
            methods = [n for n in node.body if isinstance(n, ast.FunctionDef)]
            if len(methods) > MAX_METHODS:
                too_big.append(f"{name}: class {node.name} has {len(methods)} methods")
        else:
            lines = node.end_lineno - node.lineno + 1
            if lines > MAX_LINES:
                too_big.append(f"{name}: {node.name}() has {lines} lines")
    assert too_big == []


def test_the_steps_keep_nothing_on_an_object():
    # No step assigns to an attribute: state flows through arguments and return values.
    assigned = []
    for name, node in _definitions():
        if isinstance(node, ast.FunctionDef):
            for sub in ast.walk(node):
                targets = sub.targets if isinstance(sub, ast.Assign) else []
                if isinstance(sub, ast.AugAssign | ast.AnnAssign):
                    targets = [sub.target]
                assigned += [
                    f"{name}: {node.name}() sets .{t.attr}"
                    for t in targets
                    # an array's own flag (read-only copies) is no state of the loop
                    if isinstance(t, ast.Attribute)
                    and not _is_array_flag(t)
                    and t.attr not in ALLOWED
                ]
    assert assigned == []


def _is_array_flag(target: ast.Attribute) -> bool:
    return isinstance(target.value, ast.Attribute) and target.value.attr == "flags"


#: Attributes a step may set, each for its reason: where a failed run's traceback was
#: logged, set on the error as it leaves the run (the CLI prints it).
ALLOWED = {"log_path"}


def _state(shape=(2, 3)) -> MissionState:
    return MissionState(memory=MissionMemory.empty(shape))


def test_the_state_is_frozen_and_replacing_it_leaves_the_old_one_as_it_was():
    state = _state()
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.thresholds = (0.0, 1.0)  # type: ignore[misc]
    grown = state.with_pool([(0, 1), Cell(1, 2)])
    assert state.pool_cells == ()
    assert grown.pool_cells == (Cell(0, 1), Cell(1, 2))
    assert grown.annotated().tolist() == [[False, True, False], [False, False, True]]
    # What planners get: the pool as annotated, read-only; the memory itself keeps none.
    given = grown.mission_memory()
    assert given.annotated.tolist() == grown.annotated().tolist()
    assert not given.novelty.flags.writeable
    assert not grown.memory.annotated.any()


def _seen(cell, novelty, gradient=(0.5, -0.5)) -> Observation:
    heat = np.full((2, 2), novelty, dtype=np.float32)
    return Observation(Cell(*cell), 10, heat, novelty, gradient)


def test_remembering_converts_to_threshold_units_and_the_latest_observation_wins():
    state = _state()
    # alpha 1, beta 3: D = 2 is 0.5 threshold units, D = 5 is 2.0, D = 0 is -0.5.
    after = state.remember(
        4, (1.0, 3.0), [_seen((0, 0), 2.0), _seen((1, 1), 0.0), _seen((0, 0), 5.0, (1.0, 2.0))]
    )
    assert after.memory.novelty[0, 0] == pytest.approx(2.0)
    assert after.memory.novelty[1, 1] == pytest.approx(-0.5)
    assert after.memory.gradient[0, 0].tolist() == [1.0, 2.0]
    assert after.memory.mission.tolist() == [[4, 0, 0], [0, 4, 0]]
    # The state remembered from is unchanged.
    assert np.isnan(state.memory.novelty).all() and not state.memory.mission.any()


def test_without_a_model_or_a_finite_novelty_nothing_is_remembered():
    state = _state().remember(1, (0.0, 1.0), [_seen((0, 2), 0.25)])
    unscored = state.remember(2, None, [_seen((0, 2), 0.75)])
    assert unscored is state
    for bad in (np.nan, np.inf, -np.inf):
        kept = state.remember(3, (0.0, 1.0), [_seen((0, 2), bad)])
        assert kept.memory.novelty[0, 2] == pytest.approx(0.25)
        assert kept.memory.mission[0, 2] == 1
    blank = Observation(Cell(0, 0), 3)  # no heatmap at all
    assert state.remember(3, (0.0, 1.0), [blank]) is state
