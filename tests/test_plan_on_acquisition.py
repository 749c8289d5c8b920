"""``missions.plan_on: acquisition``: a planner that sees the whole map plans on the
acquisition rule's value of every cell not yet annotated, instead of on novelty."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, hookimpl
from novelmap.errors import UserError
from novelmap.mission.run import run_pipeline
from novelmap.registry import Registry, make_plugin_manager
from novelmap_planners.oracle import OraclePlanner

SEEN: list[tuple[int, np.ndarray]] = []


class MapSpy(OraclePlanner):
    """The oracle, recording the map it is given each mission."""

    def _begin(self, spec):
        SEEN.append((spec.mission, np.array(spec.cell_novelty, dtype=np.float64)))
        super()._begin(spec)


class ByPosition(AcquisitionRule):
    """Worth ``100 * row + col``; one cell's value is infinite (treated as unknown)."""

    tags = AcquisitionTags(needs_model=True, cell_values=True)

    def select(self, candidates, budget, *, rng):
        values = self.cell_values(candidates, rng=rng)
        return sorted(np.argsort(-np.nan_to_num(values, posinf=-1.0))[:budget].tolist())

    def cell_values(self, candidates: Candidates, *, rng):
        assert candidates.segmenter is not None and len(candidates.novelty) == len(candidates)
        values = np.array([100.0 * r + c for r, c in candidates.cells])
        values[[i for i, c in enumerate(candidates.cells) if c == (0, 0)]] = np.inf
        return values


class _Plugins:
    @hookimpl
    def novelmap_register_planners(self, register):
        register("map_spy", MapSpy, description="test: the oracle, recording its map")

    @hookimpl
    def novelmap_register_acquisition(self, register):
        register("by_position", ByPosition, description="test: worth 100 row + col")


@pytest.fixture
def registry():
    pm, provided = make_plugin_manager(autoload=False)
    pm.register(_Plugins(), name="plan-on-test")
    return Registry(pm, provided)


def _config(**missions):
    return {
        **TINY_PIPELINE,
        "planner": {"name": "map_spy"},
        "acquisition": {"name": "by_position"},
        "missions": {
            **TINY_PIPELINE["missions"],
            "count": 3,
            "annotation_budget": 2,
            "plan_on": "acquisition",
            **missions,
        },
    }


def test_the_planner_gets_the_rules_value_with_the_pool_worth_nothing(registry, tmp_path):
    SEEN.clear()
    run = run_pipeline(_config(), out=tmp_path / "run", registry=registry).run_dir
    assert [m for m, _ in SEEN] == [2, 3]  # mission 1 flies the bootstrap lawnmower
    pool: set[tuple[int, int]] = set()
    for mission, seen in SEEN:
        for earlier in range(1, mission):
            path = json.loads((run / "missions" / f"{earlier:03d}" / "path.json").read_text())
            pool |= {tuple(c) for c in path["collected"]}
        rows, cols = np.indices(seen.shape)
        expected = (100.0 * rows + cols).astype(np.float64)
        for cell in pool:
            expected[cell] = np.nan
        expected[0, 0] = np.nan  # infinite: unknown
        assert pool and np.array_equal(seen, expected, equal_nan=True), mission


def test_plan_on_novelty_gives_the_novelty_map(registry, tmp_path):
    SEEN.clear()
    config = {**_config(plan_on="novelty"), "output": {"save_maps": True}}
    run = run_pipeline(config, out=tmp_path / "run", registry=registry).run_dir
    assert [m for m, _ in SEEN] == [2, 3]
    for mission, seen in SEEN:  # the map the mission before left
        with np.load(run / "missions" / f"{mission - 1:03d}" / "maps.npz") as maps:
            assert np.array_equal(seen, maps["cell_novelty"].astype(np.float64)), mission


def test_a_rule_without_cell_values_and_a_local_planner_are_one_line_each(registry, tmp_path):
    config = _config()
    config["planner"] = {"name": "ipp"}
    config["acquisition"] = {"name": "coreset"}
    with pytest.raises(UserError) as info:
        run_pipeline(config, out=tmp_path / "run", registry=registry)
    first, second = info.value.lines
    assert "rule 'coreset' values a batch" in first and first.startswith("missions.plan_on")
    assert "planner 'ipp' plans on what it observes" in second
    assert not (tmp_path / "run" / "metrics.jsonl").exists()
