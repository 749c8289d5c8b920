"""Conformance checks of planner plugins: the host's flight rules on random missions.

Each check flies hypothesis-drawn missions (small grids and energies, see
``flights.missions``) with fresh planners from the plugin's factory, the way
the pipeline would: the spec carries ``cell_novelty`` only for planners with
``uses_map_novelty``, the memory is read-only, and ``step()`` is no longer
called once a move has spent the last unit of energy. The path rules are
checked one by one on an unenforced flight (``flights.record_flight``), so a
failure names the rule; ``accepted_by_host`` then flies under
``novelmap.mission.flight`` itself.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from novelmap.errors import PlannerError
from novelmap.geo.grid import manhattan
from novelmap.interfaces import Cell, MissionSpec, Observation, Planner, plugin_tags
from novelmap.mission.flight import fly_mission
from novelmap.testing._base import Check, PluginUnderTest, checks_of
from novelmap.testing.flights import (
    Mission,
    Trace,
    check_path,
    make_observe,
    make_spec,
    missions,
    record_flight,
)

#: Hypothesis examples per check; every example flies one to three short missions.
MAX_EXAMPLES = 25
#: Largest grid side and energy the checks draw.
MAX_SIDE, MAX_ENERGY = 7, 24


def _given(strategy: st.SearchStrategy, test: Callable[..., None]) -> None:
    """Run ``test`` on ``MAX_EXAMPLES`` drawn examples, reproducibly (derandomised)."""
    run = settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        report_multiple_bugs=False,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )(given(strategy)(test))
    run()


def spec_for(
    planner: Planner, mission: Mission, *, mission_number: int = 2, seed: int | None = None
) -> MissionSpec:
    """The spec the pipeline would hand ``planner`` for ``mission``."""
    return make_spec(
        mission.grid_shape,
        mission.start,
        mission.energy,
        mission.field,
        mission.seed if seed is None else seed,
        mission_number,
        mission.annotated,
        map_novelty=bool(plugin_tags(planner).uses_map_novelty),
        readonly=True,
    )


def _record(plugin: PluginUnderTest, mission: Mission) -> Trace:
    planner = plugin.build()
    return record_flight(planner, spec_for(planner, mission), make_observe(mission.field))


def _host_flight(planner: Planner, spec: MissionSpec, field: np.ndarray | None) -> list[Cell]:
    try:
        path = fly_mission(planner, spec, make_observe(field))
    except PlannerError as exc:
        rows, cols = spec.grid_shape
        raise AssertionError(
            f"the host refused the flight on a {rows} x {cols} grid from home "
            f"{tuple(spec.start)} with energy {spec.energy}: {exc}"
        ) from exc
    try:
        check_path(path, spec.grid_shape, spec.start, spec.energy)
    except AssertionError as exc:
        raise AssertionError(f"{exc}: path {[tuple(c) for c in path]}") from exc
    return path


# -- the path rules, one by one ---------------------------------------------------------


def check_stays_on_grid(plugin: PluginUnderTest) -> None:
    """Every cell ``step()`` returns is a ``(row, col)`` inside the grid."""

    def test(mission: Mission) -> None:
        trace = _record(plugin, mission)
        assert trace.stopped is None, f"{trace.stopped}, {trace.where()}"

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


def check_moves_to_neighbours(plugin: PluginUnderTest) -> None:
    """Every move is to one of the four neighbours (N, E, S, W), never a jump or a stay."""

    def test(mission: Mission) -> None:
        trace = _record(plugin, mission)
        for a, b in trace.moves:
            assert manhattan(a, b) == 1, (
                f"{tuple(a)} -> {tuple(b)} is not a 4-neighbour move, {trace.where()}"
            )

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


def check_returns_home(plugin: PluginUnderTest) -> None:
    """The mission ends at home: ``None`` only there, and the last unit of energy spent there."""

    def test(mission: Mission) -> None:
        trace = _record(plugin, mission)
        if trace.stopped:
            return  # stays_on_grid names it
        end = trace.path[-1]
        how = "step() returned None" if trace.ended else "the energy ran out"
        assert end == trace.home, (
            f"{how} at {tuple(end)}, not at home {tuple(trace.home)}, {trace.where()}"
        )

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


def check_respects_energy(plugin: PluginUnderTest) -> None:
    """No move without energy, and none after which home is out of reach.

    The host calls ``step()`` with ``energy_left`` 0 only at home at the start
    of a mission with energy 0; it stops calling once a move spent the last unit.
    """

    def test(mission: Mission) -> None:
        trace = _record(plugin, mission)
        for (a, b), left in zip(trace.moves, trace.energy_before, strict=True):
            assert left >= 1, f"moved {tuple(a)} -> {tuple(b)} with 0 energy left, {trace.where()}"
            assert manhattan(b, trace.home) <= left - 1, (
                f"moved {tuple(a)} -> {tuple(b)} with {left} energy left: home "
                f"{tuple(trace.home)} is then {manhattan(b, trace.home)} moves away, "
                f"{trace.where()}"
            )

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


def check_accepted_by_host(plugin: PluginUnderTest) -> None:
    """``novelmap.mission.flight.fly_mission``, the pipeline's own rules, accepts every mission."""

    def test(mission: Mission) -> None:
        planner = plugin.build()
        _host_flight(planner, spec_for(planner, mission), mission.field)

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


# -- the contract around the path --------------------------------------------------------


def check_tags(plugin: PluginUnderTest) -> None:
    """``tags`` is a ``PlannerTags`` (what the loop reads of the planner, in one object):
    ``requires_novelty`` and ``uses_map_novelty`` are bools, ``role`` is ``None``,
    ``"baseline"`` or ``"oracle"``."""
    tags = plugin_tags(plugin.build())
    for flag in ("requires_novelty", "uses_map_novelty"):
        value = getattr(tags, flag)
        assert isinstance(value, bool), f"tags.{flag} is {value!r}; expected True or False"
    assert tags.role in (None, "baseline", "oracle"), (
        f"tags.role is {tags.role!r}; expected None, 'baseline' or 'oracle'"
    )


def check_deterministic(plugin: PluginUnderTest) -> None:
    """Two fresh planners fly the same path for the same spec and ``spec.rng`` seed."""

    def test(mission: Mission) -> None:
        paths = []
        for _ in range(2):
            planner = plugin.build()
            paths.append(_host_flight(planner, spec_for(planner, mission), mission.field))
        assert paths[0] == paths[1], (
            f"two fresh planners flew {[tuple(c) for c in paths[0]]} and "
            f"{[tuple(c) for c in paths[1]]} for the same mission and seed "
            "(randomness must come from spec.rng only)"
        )

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


@st.composite
def _mission_pairs(draw: st.DrawFn) -> tuple[Mission, Mission]:
    """Two missions over the same site (grid, field and memory), as consecutive missions are."""
    first = draw(missions(MAX_SIDE, MAX_ENERGY))
    rows, cols = first.grid_shape
    start = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    second = first._replace(
        start=start, energy=draw(st.integers(0, MAX_ENERGY)), seed=draw(st.integers(0, 2**16))
    )
    return first, second


def check_reset_step_contract(plugin: PluginUnderTest) -> None:
    """``step()`` before any ``reset()`` raises, and one planner flies consecutive missions,
    each under the rules: ``reset()`` starts every mission afresh."""
    planner = plugin.build()
    try:
        returned = planner.step(Observation(cell=Cell(0, 0), energy_left=3))
    except Exception:
        pass
    else:
        raise AssertionError(
            f"step() before reset() returned {returned!r}; expected an exception "
            "(there is no mission yet)"
        )

    def test(pair: tuple[Mission, Mission]) -> None:
        planner = plugin.build()
        for number, mission in enumerate((*pair, pair[0]), start=2):
            spec = spec_for(planner, mission, mission_number=number)
            _host_flight(planner, spec, mission.field)

    _given(_mission_pairs(), test)


def _json_round_trip(state: object, who: str) -> dict:
    assert isinstance(state, dict), f"{who} returned {type(state).__name__}; expected a dict"
    try:
        text = json.dumps(state)
    except (TypeError, ValueError) as exc:
        raise AssertionError(f"{who} is not JSON-able ({exc}): {state!r}") from None
    return json.loads(text)


def check_state_dict_round_trip(plugin: PluginUnderTest) -> None:
    """``state_dict()`` is JSON-able, and a fresh planner given it by ``load_state_dict``
    flies the next mission exactly like the planner it came from (a resumed run)."""
    fresh = plugin.build()
    fresh.load_state_dict(_json_round_trip(fresh.state_dict(), "state_dict() of a fresh planner"))

    def test(pair: tuple[Mission, Mission]) -> None:
        first, second = pair
        planner = plugin.build()
        _host_flight(planner, spec_for(planner, first), first.field)
        state = _json_round_trip(planner.state_dict(), "state_dict() after a mission")
        resumed = plugin.build()
        resumed.load_state_dict(state)
        again = _json_round_trip(resumed.state_dict(), "state_dict() after load_state_dict()")
        assert again == state, f"load_state_dict({state!r}) then state_dict() gave {again!r}"
        paths = [
            _host_flight(p, spec_for(p, second, mission_number=3), second.field)
            for p in (planner, resumed)
        ]
        assert paths[0] == paths[1], (
            f"after load_state_dict({state!r}) the next mission flew "
            f"{[tuple(c) for c in paths[1]]}, the original planner {[tuple(c) for c in paths[0]]}"
        )

    _given(_mission_pairs(), test)


def check_flies_without_novelty(plugin: PluginUnderTest) -> None:
    """With ``requires_novelty`` False the planner flies missions without a model: no
    heatmap, novelty, gradient, thresholds or ``cell_novelty`` (the first mission)."""
    if plugin_tags(plugin.build()).requires_novelty:
        return  # the pipeline flies the bootstrap planner until a model exists

    def test(mission: Mission) -> None:
        planner = plugin.build()
        _host_flight(planner, spec_for(planner, mission, mission_number=1), None)

    _given(missions(MAX_SIDE, MAX_ENERGY, novelty=False), test)


def check_memory_read_only(plugin: PluginUnderTest) -> None:
    """The planner only reads ``spec.memory``: handed read-only arrays, as the pipeline
    hands them, it flies, and leaves every array as it was."""

    def test(mission: Mission) -> None:
        rows, cols = mission.grid_shape
        annotated = np.random.default_rng(mission.seed).random((rows, cols)) < 0.4
        mission = mission._replace(annotated=annotated)
        planner = plugin.build()
        spec = spec_for(planner, mission)
        assert spec.memory is not None
        before = {k: np.array(v) for k, v in spec.memory.arrays().items()}
        _host_flight(planner, spec, mission.field)
        for name, array in spec.memory.arrays().items():
            assert np.array_equal(array, before[name], equal_nan=True), (
                f"the planner changed memory.{name}"
            )

    _given(missions(MAX_SIDE, MAX_ENERGY), test)


CHECKS: tuple[Check, ...] = checks_of(
    "planner",
    check_tags,
    check_stays_on_grid,
    check_moves_to_neighbours,
    check_returns_home,
    check_respects_energy,
    check_accepted_by_host,
    check_deterministic,
    check_reset_step_contract,
    check_state_dict_round_trip,
    check_flies_without_novelty,
    check_memory_read_only,
)
