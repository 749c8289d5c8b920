"""Painting in row strips gives the bytes of a whole-map pass, at any strip height."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from novelmap_worlds.appearance import AUTUMN, SURVEY
from novelmap_worlds.noise import skipped
from novelmap_worlds.render import SCENE_PLANES, Painter, make_textures, paint, render
from novelmap_worlds.shading import Shadows, cast_shadows
from novelmap_worlds.site import build_site, make_changes, rasterise
from novelmap_worlds.strips import BoxedPlane, RowBlocks, hold_in_blocks
from novelmap_worlds.synthetic import STREAMS

SHAPE = (203, 170)  # rows: not a multiple of any strip height below


def _site(seed: int = 3, shape=SHAPE):
    seeds = np.random.SeedSequence(seed).spawn(len(STREAMS))
    rngs = {name: np.random.default_rng(s) for name, s in zip(STREAMS, seeds, strict=True)}
    return build_site(rngs, shape, 0.05, 0.22), rngs


@pytest.fixture(scope="module")
def layout():
    site, rngs = _site()
    changes = make_changes(rngs["changes"], site, -0.3, 0.02)
    return site, changes


#: Suns from the south (the epochs'), and from the north-east and north-west,
#: low, so that shadows are long and fall both up and down the rows.
LOOKS = (
    SURVEY,
    AUTUMN,
    dataclasses.replace(SURVEY, sun_azimuth=40.0, sun_elevation=22.0),
    dataclasses.replace(AUTUMN, sun_azimuth=300.0, sun_elevation=18.0),
)


@pytest.mark.parametrize("look", LOOKS, ids=["survey", "autumn", "north-east", "north-west"])
def test_strips_paint_the_bytes_of_one_whole_map_pass(layout, look):
    site, changes = layout
    scene = rasterise(site, changes)
    tex = make_textures(np.random.default_rng(5), SHAPE)
    rng = np.random.default_rng(9)
    whole = render(scene, look, tex, rng, 4, strip_rows=SHAPE[0])
    next_draw = rng.random()
    # 1 and 7 rows: strips far shorter than the shadows' halo; 64: a last partial strip.
    for rows in (1, 7, 64):
        rng = np.random.default_rng(9)
        striped = render(scene, look, tex, rng, 4, strip_rows=rows)
        assert striped.tobytes() == whole.tobytes(), f"strips of {rows} rows"
        assert rng.random() == next_draw  # left where the whole-map pass leaves it


def test_epochs_painted_together_from_row_blocks_match_one_by_one(layout):
    site, changes = layout
    looks = (SURVEY, AUTUMN)

    def scenes():
        return [rasterise(site), rasterise(site, changes)]

    tex = make_textures(np.random.default_rng(5), SHAPE)
    alone = [
        render(scene, look, tex, np.random.default_rng(i), 3, strip_rows=SHAPE[0])
        for i, (scene, look) in enumerate(zip(scenes(), looks, strict=True))
    ]
    held = scenes()
    for scene in held:
        hold_in_blocks(scene, SCENE_PLANES, rows=16)
    painters = [
        Painter(scene, look, np.random.default_rng(i), 3)
        for i, (scene, look) in enumerate(zip(held, looks, strict=True))
    ]
    blocks = make_textures(np.random.default_rng(5), SHAPE, in_blocks=True)
    together = paint(painters, blocks, strip_rows=24)
    for a, b in zip(alone, together, strict=True):
        assert a.tobytes() == b.tobytes()
    # Painting consumed the row blocks.
    with pytest.raises(IndexError, match="dropped"):
        blocks.fine[0:1]
    with pytest.raises(IndexError, match="dropped"):
        held[0].surface[SHAPE[0] - 1 : SHAPE[0]]


@pytest.mark.parametrize("height", [9, 50, 51])
def test_shadow_strips_match_the_whole_map(height):
    rng = np.random.default_rng(height)
    surface = np.zeros((height, 37), np.float32)
    for _ in range(6):  # tall towers: shadows longer than the map
        y, x = rng.integers(0, height), rng.integers(0, 37)
        surface[y : y + 3, x : x + 2] = rng.uniform(5, 60)
    for look in LOOKS:
        whole = cast_shadows(surface, look)
        shadows = Shadows(surface.max(), look)
        for rows in (1, 4, 16):
            parts = []
            for y0 in range(0, height, rows):
                y1 = min(y0 + rows, height)
                w0, w1 = shadows.window(y0, y1, height)
                parts.append(shadows.rows(surface[w0:w1], w0, y0, y1))
            assert np.concatenate(parts).tobytes() == whole.tobytes()


@pytest.mark.parametrize("drawn", [0, 1, 2, 3])
def test_skipped_generator_continues_the_float32_stream(drawn):
    rng = np.random.default_rng(11)
    rng.random(drawn, dtype=np.float32)  # odd counts leave half a step kept
    rng.uniform()
    reference = np.random.Generator(type(rng.bit_generator)())
    reference.bit_generator.state = rng.bit_generator.state
    stream = reference.random(1001, dtype=np.float32)
    for n in (0, 1, 2, 3, 500, 999, 1000):
        assert np.array_equal(skipped(rng, n).random(1001 - n, dtype=np.float32), stream[n:])
    assert skipped(rng, 1001).random() == reference.random()
    with pytest.raises(TypeError, match="PCG64"):
        skipped(np.random.Generator(np.random.MT19937(0)), 1)


def test_row_blocks_read_like_the_array_and_drop_rows():
    rng = np.random.default_rng(0)
    crown_id = rng.integers(-1, 40_000, (37, 11)).astype(np.int32)
    surface = rng.random((37, 11), dtype=np.float32)
    for array in (crown_id, surface):
        blocks = RowBlocks(array, rows=5)
        for y0, y1 in ((0, 37), (3, 4), (4, 16), (35, 37), (9, 9)):
            got = blocks[y0:y1]
            assert got.dtype == array.dtype and np.array_equal(got, array[y0:y1])
        blocks.drop_above(12)  # blocks 0 and 1 (rows 0..9)
        assert np.array_equal(blocks[10:20], array[10:20])
        with pytest.raises(IndexError, match="dropped"):
            blocks[9:11]
    assert RowBlocks(crown_id)._blocks[0].dtype == np.uint16  # ids -1 .. 39999 fit 16 bits


def test_boxed_plane_reads_like_the_dense_array():
    dense = np.zeros((20, 9), np.float32)
    dense[5:8, 2:4] = [[1, 2], [3, 0], [4, 5]]
    plane = BoxedPlane(dense.shape, (slice(5, 8), slice(2, 4)), dense[5:8, 2:4].copy())
    for y0, y1 in ((0, 20), (0, 5), (6, 7), (7, 19)):
        assert np.array_equal(plane[y0:y1], dense[y0:y1])
    assert not BoxedPlane((4, 3), None, np.zeros((0, 0), np.float32))[0:4].any()
