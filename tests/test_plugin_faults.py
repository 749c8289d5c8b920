"""Plugin faults are named as such: flight rules, output checks, and the CLI's exit code 3."""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np
import pytest
from support_planners import blind, small_spec

from novelmap.errors import PlannerError, PluginError, UserError
from novelmap.interfaces import Cell, MapData, Planner, World
from novelmap.mission.flight import fly_mission
from novelmap.plugin_checks import (
    check_heatmaps,
    check_proba,
    check_world,
    guard,
    plugin_label,
)
from novelmap.registry import PluginSpec

LABEL = "planner plugin 'fake' (distribution 'novelmap-fakes')"


# -- fake planners ------------------------------------------------------------------
class Returns(Planner):
    """Returns the given values in turn, then None."""

    def __init__(self, *values):
        self.values = values

    def reset(self, spec):
        self.todo = list(self.values)

    def step(self, observation):
        return self.todo.pop(0) if self.todo else None


def _raising(name: str, where: str, error: Callable[[], BaseException]) -> type[Planner]:
    """A planner class called ``name`` whose ``where`` (``reset`` or ``step``) raises ``error()``."""

    def reset(self, spec):
        if where == "reset":
            raise error()

    def step(self, observation):
        if where == "step":
            raise error()
        return None  # pragma: no cover - never reached

    return type(name, (Planner,), {"reset": reset, "step": step})


RaisesInStep = _raising("RaisesInStep", "step", lambda: ValueError("no idea where to go"))
RaisesInReset = _raising("RaisesInReset", "reset", lambda: KeyError("alpha"))
RaisesOwnPlannerError = _raising(
    "RaisesOwnPlannerError", "step", lambda: PlannerError("my own rule")
)
RaisesUserError = _raising(
    "RaisesUserError", "reset", lambda: UserError("planner.params.axis: bad axis")
)
Interrupted = _raising("Interrupted", "step", KeyboardInterrupt)


def fly(planner, name=LABEL, **kwargs):
    return fly_mission(planner, small_spec(**kwargs), blind, name=name)


# -- flight rules, with the plugin's label ----------------------------------------------
@pytest.mark.parametrize(
    ("start", "energy", "moves", "message"),
    [
        ((1, 2), 4, [(1, 3)], r"left the grid: \(1, 2\) -> \(1, 3\)"),
        ((0, 0), 4, [(-1, 0)], r"left the grid: \(0, 0\) -> \(-1, 0\)"),
        ((1, 1), 4, [(2, 2)], r"jumped: \(1, 1\) -> \(2, 2\) is not a 4-neighbour move"),
        ((1, 1), 4, [(1, 1)], r"jumped: \(1, 1\) -> \(1, 1\)"),
        ((1, 1), 4, [(1, 2), (1, 1), (1, 2), (0, 2)], r"moved to \(0, 2\) with 1 moves left"),
        ((1, 1), 1, [(1, 2)], r"moved to \(1, 2\) with 1 moves left: it could not get home"),
        ((1, 1), 4, [(1, 2)], r"ended the mission at \(1, 2\), not at home \(1, 1\)"),
    ],
)
def test_broken_rules_name_the_plugin(start, energy, moves, message):
    with pytest.raises(PlannerError, match=message) as info:
        fly(Returns(*moves), start=start, energy=energy)
    exc = info.value
    assert isinstance(exc, PluginError) and exc.plugin == LABEL
    assert str(exc).startswith(LABEL + ": ")
    assert "Returns" not in str(exc)  # the registered plugin, not the Python class


def test_without_a_name_the_class_names_the_planner():
    with pytest.raises(PlannerError, match=r"^Returns left the grid") as info:
        fly(Returns((1, 3)), name=None, start=(1, 2))
    assert info.value.plugin is None


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        ("north", r"'north' \(str\)"),
        ("ab", r"'ab' \(str\)"),
        (b"\x01\x02", r"\(bytes\)"),
        (1.5, r"1\.5 \(float\)"),
        (True, r"True \(bool\)"),
        (7, r"7 \(int\)"),
        ({"row": 1, "col": 2}, r"\(dict\)"),
        ({1, 2}, r"\(set\)"),
        ((1, 2, 3), r"\(1, 2, 3\) \(tuple of 3 items\)"),
        ([1], r"\[1\] \(list of 1 items\)"),
        ((1.5, 1), r"\(1\.5, 1\) \(tuple holding float\)"),
        ((1.0, 2.0), r"\(tuple holding float\)"),
        ((True, 1), r"\(True, 1\) \(tuple holding bool\)"),
        ((np.bool_(True), 1), r"\(tuple holding bool"),
        (("1", "2"), r"\(tuple holding str\)"),
        ((None, 2), r"\(tuple holding NoneType\)"),
        (np.array([1.0, 2.0]), r"\(ndarray holding float64\)"),
        (np.array([[1, 2]]), r"\(ndarray\)"),
    ],
)
def test_wrong_return_types_are_planner_errors(value, shown):
    with pytest.raises(PlannerError) as info:
        fly(Returns(value))
    message = info.value.message
    assert message.startswith("step() returned ")
    assert message.endswith("; expected a (row, col) cell of two integers or None")
    assert re.search(shown, message), message
    assert info.value.plugin == LABEL
    assert "invalid literal" not in str(info.value)


@pytest.mark.parametrize(
    "move",
    [
        (1, 2),
        [1, 2],
        Cell(1, 2),
        (np.int64(1), np.int32(2)),
        np.array([1, 2]),
        np.array([1, 2], dtype=np.uint8),
    ],
)
def test_integer_cells_of_any_kind_are_accepted(move):
    path = fly(Returns(move, (1, 1)))
    assert path == [(1, 1), (1, 2), (1, 1)]
    assert all(type(c) is Cell and type(c.row) is int for c in path)


def test_an_exception_in_step_becomes_a_plugin_error_chained_from_it():
    with pytest.raises(PluginError) as info:
        fly(RaisesInStep())
    exc = info.value
    assert not isinstance(exc, PlannerError)
    assert exc.message == "step() raised ValueError: no idea where to go"
    assert str(exc) == f"{LABEL}: step() raised ValueError: no idea where to go"
    assert isinstance(exc.__cause__, ValueError)


def test_an_exception_in_reset_becomes_a_plugin_error_chained_from_it():
    with pytest.raises(PluginError) as info:
        fly(RaisesInReset())
    assert info.value.message == "reset() raised KeyError: 'alpha'"
    assert info.value.plugin == LABEL
    assert isinstance(info.value.__cause__, KeyError)


def test_without_a_name_raised_exceptions_name_the_class():
    with pytest.raises(PluginError, match=r"^RaisesInStep step\(\) raised ValueError"):
        fly(RaisesInStep(), name=None)


def test_the_planners_own_errors_pass_with_the_label_added():
    with pytest.raises(PlannerError) as info:
        fly(RaisesOwnPlannerError())
    assert info.value.message == "my own rule" and info.value.plugin == LABEL
    with pytest.raises(UserError, match="bad axis"):
        fly(RaisesUserError())
    with pytest.raises(KeyboardInterrupt):
        fly(Interrupted())


def test_errors_in_observe_are_not_blamed_on_the_planner():
    def broken_observe(cell, energy):
        raise ZeroDivisionError("estimator bug")

    with pytest.raises(ZeroDivisionError):
        fly_mission(Returns((1, 2), (1, 1)), small_spec(), broken_observe, name=LABEL)


def test_a_start_outside_the_grid_is_still_refused():
    with pytest.raises(PlannerError, match=r"start cell \(3, 0\) is outside the 3 x 3 grid"):
        fly(Returns(), start=(3, 0))


# -- guard and plugin_label ------------------------------------------------------------------
def test_plugin_label_from_a_registry_spec():
    from novelmap.registry import NoParams

    spec_ = PluginSpec("planner", "ipp", object, NoParams, "", "novelmap")
    assert plugin_label(spec_) == "planner plugin 'ipp' (distribution 'novelmap')"


def test_guard_wraps_foreign_exceptions():
    with pytest.raises(PluginError) as info, guard(LABEL, "score()"):
        raise IndexError("index 9 is out of bounds\nfor axis 0")
    exc = info.value
    assert exc.plugin == LABEL
    assert exc.message == "score() raised IndexError: index 9 is out of bounds for axis 0"
    assert isinstance(exc.__cause__, IndexError)
    with (
        pytest.raises(
            PluginError,
            match=r"^novelty plugin 'x' \(distribution 'y'\): fit\(\) raised RuntimeError$",
        ),
        guard("novelty plugin 'x' (distribution 'y')", "fit()"),
    ):
        raise RuntimeError()


def test_guard_lets_novelmap_errors_and_interrupts_pass():
    user = UserError("a.yaml: bad")
    with pytest.raises(UserError) as info, guard(LABEL, "load()"):
        raise user
    assert info.value is user
    own = PluginError("said so itself", plugin="world plugin 'w' (distribution 'd')")
    with pytest.raises(PluginError) as info2, guard(LABEL, "load()"):
        raise own
    assert info2.value is own and own.plugin == "world plugin 'w' (distribution 'd')"
    bare = PluginError("no label yet")
    with pytest.raises(PluginError), guard(LABEL, "load()"):
        raise bare
    assert bare.plugin == LABEL
    with pytest.raises(KeyboardInterrupt), guard(LABEL, "load()"):
        raise KeyboardInterrupt
    with guard(LABEL, "load()"):
        pass  # nothing raised, nothing changed


# -- check_heatmaps -------------------------------------------------------------------------
WHERE = "novelty plugin 'fake' (distribution 'novelmap-fakes')"


def test_good_heatmaps_pass_unchanged():
    heat = np.random.default_rng(0).random((3, 8, 8)).astype(np.float32)
    assert check_heatmaps(heat, 3, WHERE) is heat
    heat[0, 0, 0] = np.nan  # an unknown patch
    assert check_heatmaps(heat, 3, WHERE) is heat
    assert check_heatmaps(np.zeros((2, 1, 1)), 2, WHERE).shape == (2, 1, 1)


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ([[[0.1]]], r"score\(\) returned list; expected a float ndarray \(N, h, w\)"),
        (np.zeros((3, 8, 8), np.int64), r"returned a int64 array; expected a float ndarray"),
        (
            np.zeros((3, 64), np.float32),
            r"heatmaps of shape \(3, 64\); expected \(N, h, w\) with N = 3",
        ),
        (np.zeros((2, 8, 8), np.float32), r"shape \(2, 8, 8\); expected \(N, h, w\) with N = 3"),
        (np.zeros((3, 0, 8), np.float32), r"shape \(3, 0, 8\)"),
        (np.full((3, 8, 8), np.inf, np.float32), r"an infinite novelty in heatmap 0"),
    ],
)
def test_bad_heatmaps_name_the_rule(out, message):
    with pytest.raises(PluginError, match=message) as info:
        check_heatmaps(out, 3, WHERE)
    assert info.value.plugin == WHERE


def test_inf_and_all_nan_heatmaps_are_faults():
    heat = np.zeros((4, 8, 8), np.float32)
    heat[2, 3, 3] = -np.inf
    with pytest.raises(PluginError, match="infinite novelty in heatmap 2"):
        check_heatmaps(heat, 4, WHERE)
    heat[2, 3, 3] = 0
    heat[1] = np.nan
    heat[3] = np.nan
    with pytest.raises(PluginError, match=r"NaN everywhere \(image 1, 3\).*at least one known"):
        check_heatmaps(heat, 4, WHERE)


def test_heatmaps_are_checked_block_by_block(monkeypatch):
    import novelmap.plugin_checks as pc

    monkeypatch.setattr(pc, "_BLOCK_ELEMENTS", 64)  # one heatmap per block
    heat = np.zeros((5, 8, 8), np.float32)
    heat[4, 0, 0] = np.inf
    with pytest.raises(PluginError, match="heatmap 4"):
        check_heatmaps(heat, 5, WHERE, call="score_map()")
    heat[4, 0, 0] = 0
    heat[3] = np.nan
    with pytest.raises(
        PluginError, match=r"^.*score_map\(\) returned heatmaps that are NaN everywhere \(image 3\)"
    ):
        check_heatmaps(heat, 5, WHERE, call="score_map()")


# -- check_proba ---------------------------------------------------------------------------
def softmax(n=2, h=4, w=5, k=3, seed=0):
    x = np.random.default_rng(seed).normal(size=(n, h, w, k))
    e = np.exp(x)
    return (e / e.sum(axis=-1, keepdims=True)).astype(np.float32)


def test_good_probabilities_pass_unchanged():
    p = softmax()
    assert check_proba(p, 2, 4, 5, 3, WHERE) is p


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda p: p.tolist(), r"predict_proba\(\) returned list; expected a float ndarray"),
        (lambda p: (p * 100).astype(np.uint8), r"a uint8 array; expected a float ndarray"),
        (lambda p: p[:, :, :4], r"shape \(2, 4, 4, 3\); expected \(N, H, W, K\) = \(2, 4, 5, 3\)"),
        (lambda p: p[..., :2], r"shape \(2, 4, 5, 2\)"),
        (lambda p: p[0], r"shape \(4, 5, 3\)"),
        (lambda p: np.where(p > 0.5, np.nan, p), r"returned NaN; expected probabilities"),
        (lambda p: np.where(p > 0.5, np.inf, p), r"returned infinite values"),
        (lambda p: p * 2, r"a probability of .*; expected values in \[0, 1\]"),
        (lambda p: p - 0.5, r"a probability of -"),
        (lambda p: p * 0.5, r"do not sum to 1 over the classes \(off by up to 0\.5\)"),
    ],
)
def test_bad_probabilities_name_the_rule(mutate, message):
    with pytest.raises(PluginError, match=message) as info:
        check_proba(mutate(softmax()), 2, 4, 5, 3, WHERE)
    assert info.value.plugin == WHERE


def test_probability_sums_within_the_tolerance_pass():
    p = softmax().astype(np.float64)
    p[..., 0] += 5e-4
    check_proba(p, 2, 4, 5, 3, WHERE)


# -- check_world -----------------------------------------------------------------------------
def make_world(h=16, w=12, bands=3, k=3, calibration=True, **changes):
    rng = np.random.default_rng(0)

    def map_data():
        labels = rng.integers(0, k, (h, w)).astype(np.uint8)
        labels[0, 0] = 255
        return MapData(rng.random((h, w, bands), dtype=np.float32), labels)

    fields = {
        "survey": map_data(),
        "class_names": tuple(f"c{i}" for i in range(k)),
        "calibration": map_data() if calibration is True else (calibration or None),
    }
    fields.update(changes)
    return World(**fields)


def test_a_good_world_passes_unchanged():
    world = make_world()
    assert check_world(world, "world plugin 'w' (distribution 'd')") is world
    check_world(make_world(calibration=False), None)
    labels = np.full((16, 12), 1, np.int64)
    check_world(make_world(survey=MapData(np.zeros((16, 12, 3), np.float32), labels)), None)


def _map(image=None, labels=None):
    image = np.zeros((16, 12, 3), np.float32) if image is None else image
    labels = np.zeros((16, 12), np.uint8) if labels is None else labels
    return MapData(image, labels)


@pytest.mark.parametrize(
    ("world", "message"),
    [
        ({"survey": 1}, r"load\(\) returned dict; expected a novelmap World"),
        (make_world(class_names=()), r"class_names is \(\); expected a tuple of names"),
        (make_world(class_names=["a", "b", "c"]), r"class_names is \['a', 'b', 'c'\]"),
        (make_world(ignore_index=1), r"ignore_index 1 is also a class id \(0\.\.2\)"),
        (make_world(ignore_index=255.0), r"ignore_index is 255\.0; expected an integer"),
        (make_world(survey=np.zeros((16, 12, 3))), r"survey is ndarray; expected a MapData"),
        (
            make_world(survey=_map(np.zeros((16, 12, 3), np.float64))),
            r"the survey image is a float64 array of shape \(16, 12, 3\); expected float32 \(H, W, C\)",
        ),
        (
            make_world(survey=_map(np.zeros((16, 12), np.float32))),
            r"float32 array of shape \(16, 12\); expected float32 \(H, W, C\)",
        ),
        (make_world(survey=_map(np.zeros((16, 12, 3), np.uint8))), r"a uint8 array"),
        (
            make_world(survey=_map(np.zeros((0, 12, 3), np.float32), np.zeros((0, 12), np.uint8))),
            r"it is empty",
        ),
        (
            make_world(survey=_map(labels=np.zeros((16, 11), np.uint8))),
            r"the survey labels have shape \(16, 11\); expected \(H, W\) = \(16, 12\)",
        ),
        (make_world(survey=_map(labels=[[0]])), r"the survey labels have list"),
        (
            make_world(survey=_map(labels=np.zeros((16, 12), np.float32))),
            r"the survey labels are float32; expected integer class ids",
        ),
        (
            make_world(survey=_map(image=np.full((16, 12, 3), 255, np.float32))),
            r"the survey image holds values in \[255, 255\]; expected values in \[0, 1\]",
        ),
        (
            make_world(survey=_map(image=np.full((16, 12, 3), -0.5, np.float32))),
            r"values in \[-0\.5, -0\.5\]",
        ),
        (
            make_world(survey=_map(image=np.full((16, 12, 3), np.nan, np.float32))),
            r"the survey image holds NaN",
        ),
        (
            make_world(survey=_map(labels=np.full((16, 12), 7, np.uint8))),
            r"the survey labels hold 7; expected class ids 0\.\.2 or the ignore index 255",
        ),
        (
            make_world(survey=_map(labels=np.full((16, 12), -1, np.int32))),
            r"the survey labels hold -1",
        ),
        (
            make_world(calibration=_map(np.zeros((16, 12, 4), np.float32))),
            r"the calibration image has 4 bands, the survey 3",
        ),
        (make_world(test="test.tif"), r"test is str; expected a MapData or None"),
        (make_world(test=_map(labels=np.full((16, 12), 3, np.int16))), r"the test labels hold 3"),
    ],
)
def test_bad_worlds_name_the_rule(world, message):
    with pytest.raises(PluginError, match=message) as info:
        check_world(world, "world plugin 'w' (distribution 'd')")
    assert str(info.value).startswith("world plugin 'w' (distribution 'd'): load()")


def test_a_synthetic_world_passes():
    from novelmap_worlds.synthetic import SyntheticWorld

    check_world(SyntheticWorld(height=256, width=256).load(), "world plugin 'synthetic'")


# -- the CLI -------------------------------------------------------------------------------
def raise_plugin_error(*args, **kwargs):
    try:
        raise ValueError("no idea where to go")
    except ValueError as exc:
        raise PluginError("step() raised ValueError: no idea where to go", plugin=LABEL) from exc


def test_cli_plugin_error_is_one_line_and_exit_3(cli_with_run):
    code, err = cli_with_run(raise_plugin_error)
    assert code == 3
    assert err.splitlines() == [
        f"novelmap: error: {LABEL}: step() raised ValueError: no idea where to go"
    ]
    assert "Traceback" not in err and "bug" not in err


def test_cli_names_the_log_with_the_traceback(cli_with_run):
    exc = PluginError("score() raised IndexError: 9", plugin=WHERE)
    exc.log_path = "runs/x/log.txt"
    code, err = cli_with_run(exc)
    assert code == 3
    assert err.splitlines() == [
        f"novelmap: error: {WHERE}: score() raised IndexError: 9 (traceback in runs/x/log.txt)"
    ]


def test_cli_keeps_a_multi_line_plugin_message_on_one_line(cli_with_run):
    code, err = cli_with_run(PluginError("first\nsecond\n\tthird", plugin=LABEL))
    assert code == 3
    assert err.splitlines() == [f"novelmap: error: {LABEL}: first second third"]


def test_cli_planner_error_from_a_real_flight_is_exit_3(cli_with_run):
    code, err = cli_with_run(lambda *args, **kwargs: fly(Returns("north")))
    assert code == 3
    assert err.splitlines() == [
        f"novelmap: error: {LABEL}: step() returned 'north' (str); "
        "expected a (row, col) cell of two integers or None"
    ]


def test_cli_debug_shows_the_traceback_of_plugin_errors(cli_with_run):
    code, err = cli_with_run(raise_plugin_error, "--debug", "run", "whatever.yaml")
    assert code == 3
    assert "Traceback" in err and "ValueError: no idea where to go" in err
    assert "direct cause" in err  # the plugin's own exception is chained
    assert err.splitlines()[-1] == (
        f"novelmap: error: {LABEL}: step() raised ValueError: no idea where to go"
    )
    assert "bug" not in err


def test_cli_debug_shows_the_traceback_of_user_errors(cli_with_run):
    def broken(*args, **kwargs):
        raise UserError("a.yaml: first problem", "a.yaml: second problem")

    code, err = cli_with_run(broken)
    assert code == 2
    assert "Traceback" not in err
    code, err = cli_with_run(broken, "--debug", "run", "whatever.yaml")
    assert code == 2
    assert "Traceback" in err
    assert err.splitlines()[-2:] == [
        "novelmap: error: a.yaml: first problem",
        "novelmap: error: a.yaml: second problem",
    ]


def test_cli_internal_errors_stay_exit_1(cli_with_run):
    code, err = cli_with_run(TypeError("novelmap's own bug"))
    assert code == 1
    assert "Traceback" in err and "internal error (a bug)" in err
