"""One tags object per plugin kind: what the loop reads of a plugin, and the attributes
the tags replaced, still read for one release with a DeprecationWarning."""

from __future__ import annotations

import warnings

import pytest

from novelmap.api import (
    AcquisitionTags,
    NoveltyTags,
    PlannerTags,
    SegmenterTags,
    plugin_tags,
)
from novelmap.registry import get_registry
from novelmap.testing.toys import ToySegmenter
from novelmap_planners.random_walk import RandomWalkPlanner as RandomWalk


@pytest.mark.parametrize(
    ("kind", "name", "expected"),
    [
        ("planner", "ipp", PlannerTags(requires_novelty=True)),
        ("planner", "oracle", PlannerTags(True, True, "oracle")),
        ("planner", "small_lawnmower", PlannerTags(role="baseline")),
        ("planner", "big_lawnmower", PlannerTags(role="baseline")),
        ("planner", "random_walk", PlannerTags()),
        ("novelty", "random", NoveltyTags(role="control")),
        ("novelty", "knn", NoveltyTags()),
        ("segmenter", "fcn", SegmenterTags()),
        ("acquisition", "random", AcquisitionTags(role="control")),
    ],
)
def test_the_built_ins_tags_without_a_warning(kind, name, expected):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plugin_tags(get_registry().build(kind, name, {})) == expected


def test_the_fcn_tags_follow_its_pretraining_parameters(tmp_path):
    import cv2
    import numpy as np

    build = get_registry().build
    fcn = build("segmenter", "fcn", {"pretrain_objective": "contrastive"})
    assert plugin_tags(fcn) == SegmenterTags(pretrain_on="calibration")
    upper = {"pretrain_objective": "contrastive", "pretrain_source": "survey_upper_bound"}
    assert plugin_tags(build("segmenter", "fcn", upper)).pretrain_on == "survey"
    tile = tmp_path / "tile.png"
    cv2.imwrite(str(tile), np.zeros((64, 64, 3), np.uint8))
    own = {"pretrain_objective": "contrastive", "pretrain_source": str(tile)}
    assert plugin_tags(build("segmenter", "fcn", own)).pretrain_on == "own"


def test_the_old_attribute_reads_the_tags():
    ipp = get_registry().build("planner", "ipp", {})
    assert ipp.requires_novelty is True and ipp.uses_map_novelty is False and ipp.role is None


class LegacyPlanner(RandomWalk):
    requires_novelty = True
    role = "baseline"


class LegacySegmenter(ToySegmenter):
    def __init__(self):
        super().__init__()
        self.pretrain_on = "own"  # as segmenters set it before the tags


def test_a_plugin_setting_the_old_attributes_still_works_with_a_warning():
    with pytest.warns(DeprecationWarning, match=r"LegacyPlanner sets requires_novelty, role"):
        tags = plugin_tags(LegacyPlanner())
    assert tags == PlannerTags(requires_novelty=True, role="baseline")
    segmenter = LegacySegmenter()
    assert segmenter.pretrain_on == "own"
    with pytest.warns(DeprecationWarning, match=r"set tags = SegmenterTags\(\.\.\.\)"):
        assert plugin_tags(segmenter) == SegmenterTags(pretrain_on="own")


class WrongTags(RandomWalk):
    tags = NoveltyTags()


def test_tags_of_another_kind_are_refused():
    with pytest.raises(TypeError, match=r"tags is NoveltyTags; expected novelmap.api.PlannerTags"):
        plugin_tags(WrongTags())
    with pytest.raises(TypeError, match="implements none of the plugin interfaces"):
        plugin_tags(object())
