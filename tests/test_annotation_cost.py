"""``missions.annotation_cost``: what labelling a cell costs, what the acquisition rule
knows of it before, and what each mission's record says was spent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from support_experiments import TINY_PIPELINE

from novelmap.api import AcquisitionRule, AcquisitionTags, hookimpl
from novelmap.config import AnnotationCostConfig, load_config
from novelmap.errors import UserError
from novelmap.mission.annotation import boundary_edges, labelling_costs, prior_costs
from novelmap.mission.run import run_pipeline
from novelmap.preflight import preflight
from novelmap.registry import Registry, make_plugin_manager
from novelmap.rundir.results import RunStore

IGNORE = 255


def test_boundary_edges_worked_by_hand():
    labels = np.array([[[0, 0, 1], [0, 1, 1], [2, 2, 1]]])
    # across: one change per row (0|1, 0|1, 2|1); down: 0/2 in column 0, 0/1 and 1/2 in
    # column 1, none in column 2.
    assert boundary_edges(labels, IGNORE).tolist() == [6]
    # Ignored, the 2 at the bottom left loses its edge to the 0 above (its right
    # neighbour is a 2: no boundary there anyway).
    labels[0, 2, 0] = IGNORE
    assert boundary_edges(labels, IGNORE).tolist() == [5]


def test_a_cell_of_one_class_costs_per_cell_and_boundaries_add():
    one_class = np.zeros((1, 4, 4), dtype=np.uint8)
    halves = np.zeros((1, 4, 4), dtype=np.uint8)
    halves[0, :, 2:] = 1  # a vertical boundary 4 px long
    cost = AnnotationCostConfig(per_cell=2.0, per_boundary_px=0.5, unit="minutes")
    both = np.concatenate([one_class, halves])
    assert labelling_costs(both, IGNORE, cost).tolist() == [2.0, 4.0]
    assert labelling_costs(both, IGNORE, AnnotationCostConfig()).tolist() == [1.0, 1.0]
    assert labelling_costs(both[:0], IGNORE, cost).tolist() == []


@given(
    arrays(
        np.uint8,
        st.tuples(st.integers(1, 3), st.integers(1, 6), st.integers(1, 6)),
        elements=st.sampled_from([0, 1, 2, IGNORE]),
    )
)
def test_boundary_edges_are_symmetric_and_bounded(labels):
    edges = boundary_edges(labels, IGNORE)
    n, h, w = labels.shape
    assert ((edges >= 0) & (edges <= h * (w - 1) + w * (h - 1))).all()
    # A cell's boundary does not depend on which way it is seen.
    assert (boundary_edges(labels[:, ::-1, ::-1], IGNORE) == edges).all()
    assert (boundary_edges(np.swapaxes(labels, 1, 2), IGNORE) == edges).all()
    relabelled = np.where(labels == IGNORE, IGNORE, 2 - labels.astype(np.int64))
    assert (boundary_edges(relabelled, IGNORE) == edges).all()


def test_prior_costs_are_per_cell_and_read_only():
    costs = prior_costs(3, AnnotationCostConfig(per_cell=1.5, per_boundary_px=9.0))
    assert costs.tolist() == [1.5, 1.5, 1.5]
    with pytest.raises(ValueError):
        costs[0] = 0.0


@pytest.mark.parametrize(
    ("cost", "problem"),
    [
        ({"per_cell": 0}, "per_cell"),
        ({"per_boundary_px": -1}, "per_boundary_px"),
        ({"unit": ""}, "unit"),
        ({"unit": "min\n"}, "unit"),
        ({"per_edge": 1}, "per_edge"),
    ],
)
def test_bad_costs_are_one_line_naming_the_key(cost, problem):
    config = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "annotation_cost": cost}}
    with pytest.raises(UserError) as info:
        load_config(config)
    assert len(info.value.lines) == 1
    assert f"missions.annotation_cost.{problem}" in info.value.lines[0]


def test_the_default_cost_leaves_the_config_hash_as_it_was():
    plain = load_config(TINY_PIPELINE)
    spelt = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "annotation_cost": {}}}
    assert load_config(spelt).config_hash() == plain.config_hash()
    priced = {
        **TINY_PIPELINE,
        "missions": {**TINY_PIPELINE["missions"], "annotation_cost": {"per_boundary_px": 1}},
    }
    assert load_config(priced).config_hash() != plain.config_hash()


SEEN_COSTS: list[np.ndarray | None] = []


class CostSpy(AcquisitionRule):
    """Takes the first ``budget`` candidates, recording the costs it was shown."""

    tags = AcquisitionTags()

    def select(self, candidates, budget, *, rng):
        SEEN_COSTS.append(None if candidates.costs is None else np.array(candidates.costs))
        return list(range(budget))


class _Plugins:
    @hookimpl
    def novelmap_register_acquisition(self, register):
        register("cost_spy", CostSpy, description="test: the first candidates")


def test_the_rule_sees_the_prior_cost_and_the_records_what_was_spent(tmp_path):
    pm, provided = make_plugin_manager(autoload=False)
    pm.register(_Plugins(), name="cost-test")
    registry = Registry(pm, provided)
    cost = {"per_cell": 2.0, "per_boundary_px": 0.25, "unit": "minutes"}
    config = {
        **TINY_PIPELINE,
        "acquisition": {"name": "cost_spy"},
        "missions": {**TINY_PIPELINE["missions"], "annotation_budget": 2, "annotation_cost": cost},
    }
    SEEN_COSTS.clear()
    run = run_pipeline(config, out=tmp_path / "priced", registry=registry)
    assert SEEN_COSTS and all(c is not None and (c == 2.0).all() for c in SEEN_COSTS)
    # The record's cost is the pool's labels priced by hand.
    edges = _edges_by_cell(load_config(config, registry=registry), registry)
    store = RunStore(run.run_dir)
    pool: list[tuple[int, int]] = []
    for record in run.records:
        pool += [tuple(c) for c in store.read_path(record.mission)["collected"]]
        assert record.annotation_cost == pytest.approx(sum(2.0 + 0.25 * edges[c] for c in pool))
    assert run.records[-1].annotation_cost > 2.0 * run.records[-1].labelled_images
    # With the default cost the records carry none: they are what they were.
    plain = run_pipeline(TINY_PIPELINE, out=tmp_path / "plain")
    assert all("annotation_cost" not in r for r in plain.records)


def _edges_by_cell(config, registry) -> dict[tuple[int, int], int]:
    """Every survey cell's boundary edges, from the world loaded once."""
    plan = preflight(config, registry)
    world = plan.source.load()
    cells = list(plan.grid.cells())
    labels = plan.grid.stack_labels(world.survey, cells, world.ignore_index)
    counts = boundary_edges(labels, world.ignore_index)
    return {tuple(c): int(n) for c, n in zip(cells, counts, strict=True)}
