"""Class merge tables and label checks shared by the file-based worlds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from novelmap.errors import UserError
from novelmap_worlds.classes import IGNORE, check_label_values, merge_lookup

SOURCE = ("other", "grass", "tree", "sand", "water")


def test_no_table_is_the_identity():
    lut, names = merge_lookup(SOURCE, None, "w")
    assert names == SOURCE
    assert lut[:5].tolist() == [0, 1, 2, 3, 4]
    assert lut[IGNORE] == IGNORE


def test_table_with_wildcard_and_ignore_worked_by_hand():
    table = {"grass": "green", "tree": "green", "water": None, "*": "rest"}
    lut, names = merge_lookup(SOURCE, table, "w")
    assert names == ("green", "rest")  # order of first appearance
    assert lut[:5].tolist() == [1, 0, 0, 1, IGNORE]
    labels = np.array([[0, 1, 2], [3, 4, IGNORE]], np.uint8)
    assert lut[labels].tolist() == [[1, 0, 0], [1, IGNORE, IGNORE]]


def test_table_must_cover_every_class_without_wildcard():
    with pytest.raises(UserError) as err:
        merge_lookup(SOURCE, {"grass": "grass", "tree": "tree"}, "rit18")
    assert str(err.value) == (
        "rit18: merge table leaves out 'other', 'sand', 'water'; name every class or add '*': <name> for the rest"
    )


def test_table_with_unknown_class_name():
    with pytest.raises(UserError) as err:
        merge_lookup(SOURCE, {"gras": "grass", "*": "other"}, "rit18")
    assert str(err.value) == (
        "rit18: merge table names 'gras', which is not among the classes (other, grass, tree, sand, water)"
    )


def test_table_that_ignores_everything():
    with pytest.raises(UserError, match="sends every class to ignore"):
        merge_lookup(SOURCE, {"*": None}, "w")


def test_label_values_outside_the_table():
    check_label_values(np.array([[0, 1], [4, 255]], np.uint8), 5, "w")  # 255 is ignore by default
    labels = np.array([[0, 1], [7, 255]], np.uint8)
    with pytest.raises(UserError) as err:
        check_label_values(labels, 5, "labels.png", ignore_values=())
    assert (
        str(err.value)
        == "labels.png: label values 7, 255 are outside the class table (expected 0..4)"
    )
    with pytest.raises(UserError) as err:
        check_label_values(labels.astype(np.int32), 5, "x")
    assert (
        str(err.value)
        == "x: label values 7 are outside the class table (expected 0..4 or ignore 255)"
    )


@given(st.lists(st.sampled_from(["a", "b", "c", None]), min_size=5, max_size=5))
def test_merge_sends_each_class_to_its_target(targets):
    table = dict(zip(SOURCE, targets, strict=True))
    if all(t is None for t in targets):
        return
    lut, names = merge_lookup(SOURCE, table, "w")
    for i, t in enumerate(targets):
        assert lut[i] == (IGNORE if t is None else names.index(t))
    assert sorted(names) == sorted({t for t in targets if t is not None})


@pytest.mark.parametrize("n_classes, ok", [(254, True), (255, False)])
def test_class_count_limit_of_the_uint8_predictions(tmp_path, n_classes, ok):
    # Class ids are stored as uint8 (prediction.tif, maps.npz) with 255 for nodata,
    # so 254 classes is the most a world may have; the file-based worlds say so
    # from their metadata, before any pixel is read.
    from support_worlds import ortho_world, ramp_image, write_png

    write_png(tmp_path / "image.png", ramp_image((64, 64), 3))
    write_png(tmp_path / "labels.png", (np.arange(64 * 64) % 3).reshape(64, 64).astype(np.uint8))
    world = ortho_world(
        image=str(tmp_path / "image.png"),
        labels=str(tmp_path / "labels.png"),
        class_names=[f"c{i}" for i in range(n_classes)],
    )
    if ok:
        assert len(world.describe().class_names) == 254
        return
    with pytest.raises(UserError) as err:
        world.describe()
    assert str(err.value) == "orthomosaic: 255 classes; at most 254 fit in uint8 labels"


def test_preflight_refuses_more_classes_than_uint8_predictions_hold(monkeypatch):
    # Any world, not only the file-based ones: pre-flight reads the class names
    # from describe() and refuses before anything is written.
    import dataclasses

    from novelmap.config import PipelineConfig
    from novelmap.preflight import MAX_CLASSES, preflight
    from novelmap.registry import get_registry
    from novelmap_worlds.synthetic import SyntheticWorld

    describe = SyntheticWorld.describe
    names = tuple(f"c{i}" for i in range(MAX_CLASSES + 1))
    monkeypatch.setattr(
        SyntheticWorld,
        "describe",
        lambda self: dataclasses.replace(describe(self), class_names=names),
    )
    with pytest.raises(UserError) as err:
        preflight(PipelineConfig.model_validate({}), get_registry())
    assert str(err.value) == (
        "world: 255 classes; at most 254 are supported "
        "(predictions are stored as uint8 class ids, with 255 for nodata)"
    )
