"""The rit18 world on small .mat files with RIT-18's variables, shapes and dtypes."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from pydantic import ValidationError
from support_worlds import RIT18_SHAPE, RIT18_VAL_SHAPE, write_rit18_v5, write_rit18_v73

from novelmap.errors import UserError
from novelmap_worlds.rit18 import CLASSES, PAPER4, SIX, Rit18Params, Rit18World


@pytest.fixture(scope="module")
def mat_v5(tmp_path_factory):
    path = tmp_path_factory.mktemp("rit18") / "rit18_data.mat"
    return path, write_rit18_v5(path)


@pytest.fixture(scope="module")
def mat_v73(tmp_path_factory):
    path = tmp_path_factory.mktemp("rit18") / "rit18_v73.mat"
    return path, write_rit18_v73(path)


def load(path, **params):
    return Rit18World(**Rit18Params(path=str(path), **params).model_dump()).load()


def test_paper4_merge_mask_and_shapes(mat_v5):
    path, arrays = mat_v5
    world = load(path)
    assert world.class_names == ("grass", "tree", "beach", "other")
    assert world.survey.image.shape == RIT18_SHAPE + (6,)
    assert world.survey.image.dtype == np.float32 and world.survey.labels.dtype == np.uint8
    assert world.calibration.image.shape == RIT18_VAL_SHAPE + (6,)
    assert world.band_names == ("blue", "green", "red", "red_edge", "nir", "nir2")
    assert world.name == "rit18-train" and world.ignore_index == 255
    src, merged = arrays["train_labels"], world.survey.labels
    inside = arrays["train_data"][6] != 0
    # Outside the orthomosaic mask: ignore, and a black image.
    assert np.all(merged[~inside] == 255) and np.all(world.survey.image[~inside] == 0)
    # Inside: grass 14 -> 0, tree 2 -> 1, sand 15 -> 2, every other class (0 included) -> 3.
    expected = np.full(src.shape, 3, np.uint8)
    expected[src == 14], expected[src == 2], expected[src == 15] = 0, 1, 2
    assert np.array_equal(merged[inside], expected[inside])


def test_six_and_none_presets(mat_v5):
    path, arrays = mat_v5
    six = load(path, merge="six", calibration=False)
    assert six.class_names == ("other", "road", "vegetation", "building", "rocks_sand", "water")
    src, inside = arrays["train_labels"], arrays["train_data"][6] != 0
    for source_id, target in [(0, "other"), (1, "road"), (4, "road"), (18, "road"), (13, "vegetation"),
                              (3, "building"), (12, "rocks_sand"), (16, "water"), (17, "water"), (9, "other")]:  # fmt: skip
        pick = inside & (src == source_id)
        assert pick.any()
        assert np.all(six.survey.labels[pick] == six.class_names.index(target))
    none = load(path, merge="none", calibration=False)
    assert none.class_names == CLASSES and len(CLASSES) == 19
    assert np.array_equal(none.survey.labels[inside], src[inside])
    assert set(PAPER4.values()) == {"grass", "tree", "beach", "other"}
    assert set(SIX) - {"*"} <= set(CLASSES)


def test_explicit_merge_table_with_ignore(mat_v5):
    path, arrays = mat_v5
    world = load(
        path, merge={"water (lake)": "water", "other": None, "*": "land"}, calibration=False
    )
    assert world.class_names == ("water", "land")
    src, inside = arrays["train_labels"], arrays["train_data"][6] != 0
    assert np.all(world.survey.labels[inside & (src == 0)] == 255)
    assert np.all(world.survey.labels[inside & (src == 16)] == 0)
    assert np.all(world.survey.labels[inside & (src == 5)] == 1)


def test_band_choice_and_percentile_scaling_worked_by_hand(mat_v5):
    path, arrays = mat_v5
    world = load(path, bands=[3, 2, 1], normalise="percentile", percentile=100.0)
    assert world.band_names == ("red", "green", "blue")
    data, inside = arrays["train_data"], arrays["train_data"][6] != 0
    for k, band in enumerate([3, 2, 1]):
        raw = data[band - 1].astype(np.float64)
        top = raw[inside].max()  # the 100th percentile of the survey's valid pixels
        assert np.allclose(world.survey.image[..., k][inside], raw[inside] / top, atol=1e-6)
        # The calibration flight is scaled by the *survey's* divisor: it stays darker.
        val = arrays["val_data"][band - 1].astype(np.float64)
        val_inside = arrays["val_data"][6] != 0
        assert np.allclose(
            world.calibration.image[..., k][val_inside],
            np.minimum(val[val_inside] / top, 1),
            atol=1e-6,
        )


def test_fixed_and_dtype_scaling(mat_v5):
    path, arrays = mat_v5
    inside = arrays["train_data"][6] != 0
    fixed = load(path, bands=[1], normalise="fixed", max_value=2000.0, calibration=False)
    raw = arrays["train_data"][0][inside].astype(np.float64)
    assert np.allclose(fixed.survey.image[..., 0][inside], np.minimum(raw / 2000.0, 1.0), atol=1e-6)
    dtype = load(path, bands=[1], normalise="dtype", calibration=False)
    assert np.allclose(dtype.survey.image[..., 0][inside], raw / 65535.0, atol=1e-6)


def test_val_as_survey(mat_v5):
    path, _ = mat_v5
    world = load(path, survey="val")
    assert world.survey.shape == RIT18_VAL_SHAPE and world.calibration.shape == RIT18_SHAPE
    assert world.name == "rit18-val"


def test_v73_file_reads_the_same_as_v5(mat_v5, mat_v73):
    a, b = load(mat_v5[0], merge="none"), load(mat_v73[0], merge="none")
    inside = mat_v73[1]["train_data"][6] != 0
    assert np.array_equal(b.survey.labels[inside], mat_v73[1]["train_labels"][inside])
    assert b.survey.image.shape == a.survey.image.shape
    assert np.array_equal(a.survey.image, b.survey.image)  # same generator, same seed


def test_missing_file(tmp_path):
    with pytest.raises(UserError) as err:
        load(tmp_path / "nope.mat")
    assert str(err.value) == f"rit18: file {tmp_path / 'nope.mat'} not found"


def test_missing_variable(tmp_path):
    path = tmp_path / "partial.mat"
    scipy.io.savemat(str(path), {"train_data": np.zeros((7, 4, 4), np.uint16)})
    with pytest.raises(UserError) as err:
        load(path)
    assert str(err.value) == (
        f"rit18: {path} has no variable 'train_labels'; expected train_data, train_labels, "
        "val_data, val_labels, found: train_data"
    )


def test_not_a_mat_file(tmp_path):
    path = tmp_path / "rit18_data.mat"
    path.write_bytes(b"this is not MATLAB" * 20)
    with pytest.raises(UserError, match=r"^rit18: cannot read .*rit18_data.mat as a MATLAB file"):
        load(path)


def _ramp() -> np.ndarray:
    """Seven bands of 4 x 5 px, every value different (no band is constant)."""
    return np.arange(140, dtype=np.uint16).reshape(7, 4, 5) + 1


def _with(array: np.ndarray, index, value) -> np.ndarray:
    changed = array.copy()
    changed[index] = value
    return changed


@pytest.mark.parametrize(
    ("data", "labels", "problem"),
    [
        pytest.param(
            np.ones((6, 4, 5), np.uint16),
            np.zeros((4, 5), np.uint8),
            "variable train_data has shape (6, 4, 5); expected (7, height, width)",
            id="wrong-band-count",
        ),
        pytest.param(
            np.ones((7, 4, 5), np.uint16),
            np.zeros((5, 4), np.uint8),
            "variable train_labels has shape (5, 4); expected (4, 5) like train_data",
            id="labels-of-another-size",
        ),
        pytest.param(
            _ramp(),
            _with(np.zeros((4, 5), np.uint8), (1, 1), 19),
            "train_labels: label values 19 are outside the class table (expected 0..18)",
            id="label-outside-the-class-table",
        ),
        pytest.param(
            _with(_ramp(), 2, 500),
            np.zeros((4, 5), np.uint8),
            "train_data: band 3 is constant (500 everywhere); expected an image band "
            "with content (drop empty bands with the bands parameter)",
            id="constant-band",
        ),
    ],
)
def test_bad_survey_variables_are_one_line(tmp_path, data, labels, problem):
    path = tmp_path / "bad.mat"
    scipy.io.savemat(str(path), {"train_data": data, "train_labels": labels})
    with pytest.raises(UserError) as err:
        load(path, calibration=False)
    assert str(err.value) == f"rit18: {path} {problem}"


def test_params_validation():
    with pytest.raises(ValidationError, match="bands \\[7\\] do not exist"):
        Rit18Params(bands=[1, 7])
    with pytest.raises(ValidationError):
        Rit18Params(survey="test")
    with pytest.raises(ValidationError):
        Rit18Params(scale=3)  # extra keys are refused
    for field in Rit18Params.model_fields.values():
        assert field.description
    with pytest.raises(UserError, match="unknown merge preset 'paper5'"):
        Rit18World(merge="paper5").load()
