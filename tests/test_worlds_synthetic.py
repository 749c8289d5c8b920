"""The synthetic world: shapes, classes, layout, two aligned epochs, determinism."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from scipy import ndimage
from support_worlds import synthetic

from novelmap.geo.grid import Grid
from novelmap_worlds.scene import CLASS_NAMES, GRASS, OTHER, SAND, TREE, WATER
from novelmap_worlds.synthetic import SyntheticParams, SyntheticWorld
from novelmap_worlds.terrain import shore_distance


def digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def fractions(labels: np.ndarray) -> np.ndarray:
    return np.bincount(labels.ravel(), minlength=len(CLASS_NAMES)) / labels.size


@pytest.fixture(scope="module")
def default_world():
    """The default map, 3072 x 3072 px: generated once for this module (a few seconds)."""
    return SyntheticWorld().load()


def test_world_fields_shapes_and_ranges():
    world = synthetic(0, 512)
    for data in (world.survey, world.calibration):
        assert data.image.shape == (512, 512, 3)
        assert data.image.dtype == np.float32
        assert data.labels.shape == (512, 512)
        assert data.labels.dtype == np.uint8
        assert data.image.min() >= 0.0 and data.image.max() <= 1.0
        assert np.isfinite(data.image).all()
        assert data.labels.max() < len(CLASS_NAMES)
    assert world.class_names == ("other", "grass", "tree", "sand", "water")
    assert world.ignore_index == 255
    assert world.band_names == ("red", "green", "blue")
    assert world.test is None
    assert world.name == "synthetic-0"
    assert Grid.for_map(*world.survey.shape).shape == (4, 4)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("size", [256, 512])
def test_every_class_in_small_maps(seed, size):
    world = synthetic(seed, size)
    for data in (world.survey, world.calibration):
        present = set(np.unique(data.labels))
        assert present == set(range(len(CLASS_NAMES))), f"seed {seed}, {size} px: {present}"


def test_default_map_class_fractions(default_world):
    # The stated ranges (survey epoch): grass dominates, trees a quarter,
    # water a few percent in one lake, sand a thin beach, other in between.
    f = fractions(default_world.survey.labels)
    assert default_world.survey.shape == (3072, 3072)
    assert 0.45 <= f[GRASS] <= 0.75
    assert 0.15 <= f[TREE] <= 0.35
    assert 0.04 <= f[OTHER] <= 0.15
    assert 0.025 <= f[WATER] <= 0.08
    assert 0.008 <= f[SAND] <= 0.06
    assert Grid.for_map(*default_world.survey.shape).shape == (24, 24)


def test_default_map_water_is_one_compact_lake(default_world):
    water = default_world.survey.labels == WATER
    _, n_lakes = ndimage.label(water, structure=np.ones((3, 3)))
    assert n_lakes == 1
    rows, cols = np.nonzero(water)
    box = (np.ptp(rows) + 1) * (np.ptp(cols) + 1)
    assert box < 0.25 * water.size  # a few % of the map in a box of at most a quarter of it
    # The beach hugs the lake: every sand pixel is close to the water.
    sand = default_world.survey.labels == SAND
    assert shore_distance(water)[sand].max() < 200


def test_default_map_epochs_aligned_with_some_change(default_world):
    survey, later = default_world.survey, default_world.calibration
    assert later.image.shape == survey.image.shape
    same = survey.labels == later.labels
    assert 0.85 < same.mean() < 0.995
    # The lake shrank by about the default 30 % and the dry bed became sand.
    ratio = (later.labels == WATER).sum() / (survey.labels == WATER).sum()
    assert 0.5 < ratio < 0.9
    assert np.all(later.labels[(survey.labels == WATER) & (later.labels != WATER)] == SAND)
    # Some meadow became bare ground (other).
    assert ((survey.labels == GRASS) & (later.labels == OTHER)).mean() > 0.005


def test_calibration_light_differs_from_survey():
    world = synthetic(0, 512)
    # Autumn afternoon: warmer light (blue falls against red) and dry
    # meadows and turning crowns (green falls against red).
    s, c = world.survey.image.mean(axis=(0, 1)), world.calibration.image.mean(axis=(0, 1))
    assert c[2] / c[0] < 0.9 * s[2] / s[0]
    assert c[1] / c[0] < 0.9 * s[1] / s[0]
    assert np.abs(world.survey.image - world.calibration.image).mean() > 0.03


def test_no_season_shift_and_no_changes_keeps_water_and_light():
    world = synthetic(0, 512, season_shift=0.0, lake_change=0.0, bare_change=0.0)
    s, c = world.survey, world.calibration
    assert np.array_equal(s.labels == WATER, c.labels == WATER)
    assert np.abs(s.image.mean(axis=(0, 1)) - c.image.mean(axis=(0, 1))).max() < 0.01
    # What still changes: a share of the solitary trees is felled (tree -> grass only).
    changed = s.labels != c.labels
    assert np.all(s.labels[changed] == TREE) and np.all(c.labels[changed] == GRASS)


def test_lake_can_grow():
    world = synthetic(1, 512, lake_change=0.5)
    ratio = (world.calibration.labels == WATER).sum() / (world.survey.labels == WATER).sum()
    assert 1.2 < ratio < 1.8


def test_same_seed_same_bytes_other_seed_other_map():
    a = SyntheticWorld(seed=7, height=320, width=384).load()
    b = SyntheticWorld(seed=7, height=320, width=384).load()
    c = SyntheticWorld(seed=8, height=320, width=384).load()
    da = digest(a.survey.image, a.survey.labels, a.calibration.image, a.calibration.labels)
    db = digest(b.survey.image, b.survey.labels, b.calibration.image, b.calibration.labels)
    dc = digest(c.survey.image, c.survey.labels, c.calibration.image, c.calibration.labels)
    assert da == db
    assert da != dc


def test_generation_leaves_global_random_state_alone():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    SyntheticWorld(seed=0, height=128, width=128).load()
    assert np.array_equal(np.random.get_state()[1], before)


def test_near_infrared_band_sees_vegetation_and_water():
    world = synthetic(2, 512, bands=4)
    image, labels = world.survey.image, world.survey.labels
    assert image.shape[2] == 4 and world.band_names == ("red", "green", "blue", "nir")
    red, nir = image[..., 0], image[..., 3]
    vegetation = (labels == GRASS) | (labels == TREE)
    assert nir[vegetation].mean() > 1.5 * red[vegetation].mean()
    assert nir[labels == WATER].mean() < 0.1
    # The RGB bands are the same map as the 3-band world's layout.
    assert np.array_equal(labels, synthetic(2, 512).survey.labels)


def test_colour_alone_does_not_separate_the_classes():
    # A nearest-mean classifier on RGB must stay well below perfect: classes
    # overlap in colour (shaded grass vs trees, sand vs paths and soil).
    world = synthetic(3, 512)
    pixels = world.survey.image.reshape(-1, 3)
    labels = world.survey.labels.ravel()
    means = np.stack([pixels[labels == c].mean(axis=0) for c in range(len(CLASS_NAMES))])
    predicted = ((pixels[:, None, :] - means[None]) ** 2).sum(axis=-1).argmin(axis=1)
    assert (predicted == labels).mean() < 0.88


def test_without_calibration():
    world = SyntheticWorld(seed=0, height=128, width=128, calibration=False).load()
    assert world.calibration is None


def test_params_defaults_and_constraints():
    p = SyntheticParams()
    assert (p.height, p.width, p.bands, p.seed) == (3072, 3072, 3, 0)
    for field in SyntheticParams.model_fields.values():
        assert field.description and "\n" not in field.description
    with pytest.raises(ValidationError):
        SyntheticParams(height=32)
    with pytest.raises(ValidationError):
        SyntheticParams(bands=5)
    with pytest.raises(ValidationError):
        SyntheticParams(colour="red")  # extra keys are refused
    world = SyntheticWorld(**SyntheticParams(height=96, width=160).model_dump()).load()
    assert world.survey.shape == (96, 160)


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    height=st.integers(64, 300),
    width=st.integers(64, 300),
    bands=st.sampled_from([3, 4]),
)
@example(seed=1, height=64, width=211, bands=3)  # shadows longer than the map once broke this
@example(seed=6414, height=64, width=64, bands=3)  # meadow for new bare ground, none on its lattice
def test_any_size_gives_a_valid_world(seed, height, width, bands):
    world = SyntheticWorld(seed=seed, height=height, width=width, bands=bands).load()
    for data in (world.survey, world.calibration):
        assert data.image.shape == (height, width, bands)
        assert data.labels.shape == (height, width)
        assert np.isfinite(data.image).all()
        assert data.image.min() >= 0.0 and data.image.max() <= 1.0
        assert data.labels.max() < len(CLASS_NAMES)
    # Grass and some other class are always there, even on the smallest maps.
    assert {GRASS, OTHER} <= set(np.unique(world.survey.labels))
