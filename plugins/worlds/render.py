"""Painting a ``Scene``: reflectance x texture x light, with shading and cast shadows.

The ground's own texture (grain, clumps, mowing stripes) is drawn once per
site (``Textures``) and reused in every epoch, because the same lawn looks
the same a month later; waves, ripples, glint and sensor noise are drawn
fresh for each epoch from the generator handed in.

Epochs are painted a strip of rows at a time (``strips``) into the full
picture, and every strip gets the same bytes as a whole-map pass: the only
steps that look at neighbouring rows (hill-shading, shadows) read a halo,
and each band's sensor noise is drawn from its own place in the stream that
a whole-map pass would draw, band after band.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from novelmap_worlds.appearance import Appearance, as_array
from novelmap_worlds.masks import Box, box_of_hits, box_shape
from novelmap_worlds.noise import grain, oriented_waves, skipped, smooth_noise
from novelmap_worlds.scene import Material, Scene
from novelmap_worlds.shading import Shadows, hillshade
from novelmap_worlds.strips import STRIP_ROWS, RowBlocks, drop_above, strips

#: Texture gain per material on the (fine grain, clumps, mid-scale) fields.
TEXTURE_MIX = np.zeros((len(Material), 3), np.float32)
TEXTURE_MIX[Material.GRASS] = (0.07, 0.06, 0.07)
TEXTURE_MIX[Material.CANOPY] = (0.06, 0.16, 0.05)
TEXTURE_MIX[Material.SAND] = (0.04, 0.02, 0.03)
TEXTURE_MIX[Material.WATER] = (0.01, 0.01, 0.02)
TEXTURE_MIX[Material.ASPHALT] = (0.05, 0.02, 0.05)
TEXTURE_MIX[Material.MARKING] = (0.03, 0.0, 0.0)
TEXTURE_MIX[Material.GRAVEL] = (0.12, 0.05, 0.03)
TEXTURE_MIX[Material.SOIL] = (0.06, 0.13, 0.09)
TEXTURE_MIX[Material.ROOF] = (0.01, 0.0, 0.0)
TEXTURE_MIX[Material.VEHICLE] = (0.01, 0.0, 0.0)

SENSOR_NOISE = 0.006

#: The full-size planes of a scene a painter reads row by row only: held as
#: ``RowBlocks`` (``strips.hold_in_blocks``), ``paint`` frees them as it goes,
#: as it does the textures made ``in_blocks``.
SCENE_PLANES = ("material", "surface", "crown_id")


@dataclass
class Textures:
    """Static ground texture fields (unit std) and derived masks."""

    fine: np.ndarray  # pixel grain
    clump: np.ndarray  # 4 px clumps: tufts, leaves, clods
    mid: np.ndarray  # 10 px blotches
    dryness: np.ndarray  # 250 px: which parts of the meadow dry out first
    lawn: np.ndarray  # bool: mown lawn rather than meadow (which has flowers)
    stripe_rows: np.ndarray  # (H, 1): mowing-stripe phase contributed by each row
    stripe_cols: np.ndarray  # (1, W): ... and by each column

    def lawn_gain(self, y0: int, y1: int) -> np.ndarray:
        """Brightness factor of the mowing stripes in rows ``[y0, y1)`` (1 off the lawn)."""
        phase = self.stripe_rows[y0:y1] + self.stripe_cols
        stripe = (np.floor(phase).astype(np.int32) & 1).astype(np.float32)  # 0 / 1
        # Alternate lanes are 4.5 % brighter / darker.
        return 1.0 + np.float32(0.09) * (stripe - np.float32(0.5)) * self.lawn[y0:y1]


def make_textures(
    rng: np.random.Generator, shape: tuple[int, int], in_blocks: bool = False
) -> Textures:
    """The texture fields; ``in_blocks`` holds each as ``RowBlocks`` as soon as
    it is drawn (for ``paint`` to consume), so no two full copies coexist."""
    keep = RowBlocks if in_blocks else np.asarray
    h, w = shape
    angle = rng.uniform(0, np.pi)
    width = np.float32(rng.uniform(10, 16))
    cols = np.arange(w, dtype=np.float32)[None, :] * np.float32(np.cos(angle) / width)
    rows = np.arange(h, dtype=np.float32)[:, None] * np.float32(np.sin(angle) / width)
    lawn = keep(smooth_noise(rng, shape, 400.0) > 0.35)
    fine = keep(grain(rng, shape, 0.7))
    clump = keep(smooth_noise(rng, shape, 4.0))
    mid = keep(smooth_noise(rng, shape, 10.0))
    dryness = keep(smooth_noise(rng, shape, 250.0))
    return Textures(fine, clump, mid, dryness, lawn, rows, cols)


def _crop(plane, box: Box) -> np.ndarray:
    return plane[box[0]][:, box[1]]


def _box_of(material, value: Material, pad: int) -> Box | None:
    """``bounding_box(material == value, pad)``, scanned a strip at a time."""
    h, w = material.shape
    rows, cols = np.zeros(h, bool), np.zeros(w, bool)
    for y0, y1 in strips(h):
        hit = material[y0:y1] == value
        rows[y0:y1] = hit.any(axis=1)
        cols |= hit.any(axis=0)
    return box_of_hits(rows, cols, pad)


class _Patch:
    """Values for the pixels of one material inside ``box``, kept for those
    pixels only, in raster order (sand ripples; waves and glint on water)."""

    def __init__(self, box: Box, material: Material, local: np.ndarray) -> None:
        self.box, self.material = box, material
        self.starts = np.concatenate([[0], np.cumsum(local.sum(axis=1))])

    def find(self, m: np.ndarray, y0: int, y1: int):
        """``(window, mask, values slice)`` of the patch in the strip ``[y0, y1)``
        whose materials are ``m``; ``window`` indexes the strip. ``None`` if off it."""
        a, b = max(self.box[0].start, y0), min(self.box[0].stop, y1)
        if a >= b:
            return None
        window = slice(a - y0, b - y0), self.box[1]
        r0, r1 = a - self.box[0].start, b - self.box[0].start
        return window, m[window] == self.material, slice(self.starts[r0], self.starts[r1])


class Painter:
    """Paints ``scene`` under ``look``, a strip of rows at a time (``paint``).

    What is drawn from ``rng`` for whole regions (sand ripples, waves, glint)
    is drawn here, in the order of a whole-map pass; each band's sensor noise
    comes from a copy of ``rng`` skipped to where that band's draw begins,
    and ``rng`` is left where a whole-map pass leaves it.
    """

    def __init__(
        self, scene: Scene, look: Appearance, rng: np.random.Generator, bands: int
    ) -> None:
        self.scene, self.look, self.bands = scene, look, bands
        h, w = scene.shape
        top = max(scene.surface[y0:y1].max() for y0, y1 in strips(h))
        self.shadows = Shadows(top, look)
        self.sand, self.ripple_gain = self._ripples(rng)
        self.water, self.wave_gain, self.crest = self._waves(rng)
        self.noise = [skipped(rng, c * h * w) for c in range(bands)]
        rng.bit_generator.state = skipped(rng, bands * h * w).bit_generator.state

        self.table = np.zeros((len(Material), 4), np.float32)
        self.table[Material.SAND] = look.sand_dry
        self.table[Material.ASPHALT] = look.asphalt
        self.table[Material.MARKING] = look.marking
        self.table[Material.GRAVEL] = look.gravel
        self.table[Material.SOIL] = look.soil
        self.table[Material.CANOPY] = look.understory  # canopy gaps with no crown on top
        self.crown_colours = None
        crowns = scene.crowns
        if len(crowns):
            summer, autumn = as_array(look.species), as_array(look.autumn)
            turn = np.clip(look.autumn_progress * 1.6 - crowns.phase, 0.0, 1.0)[:, None]
            colours = (
                summer[crowns.species] + (autumn[crowns.species] - summer[crowns.species]) * turn
            )
            # Each crown its own shade: trees of one species are not identical.
            colours *= (1.0 + 0.08 * np.cos(7.0 * np.pi * crowns.phase))[:, None]
            self.crown_colours = colours.astype(np.float32)

    def _ripples(self, rng: np.random.Generator):
        """Sand patch and the texture gain of its ripples (fading on wet sand)."""
        box = _box_of(self.scene.material, Material.SAND, pad=1)
        if box is None:
            return None, None
        ripples = oriented_waves(
            rng, box_shape(box), wavelength=7.0, angle=rng.uniform(0, np.pi), warp=2.5
        )
        local = _crop(self.scene.material, box) == Material.SAND
        wet = _crop(self.scene.wet, box)[local]
        return _Patch(box, Material.SAND, local), 1.0 + 0.05 * ripples[local] * (1.0 - wet)

    def _waves(self, rng: np.random.Generator):
        """Water patch, the texture gain of its waves and where the sun glints."""
        box = _box_of(self.scene.material, Material.WATER, pad=1)
        if box is None:
            return None, None, None
        shape = box_shape(box)
        wind = rng.uniform(0, np.pi)
        waves = oriented_waves(rng, shape, 18.0, wind, warp=3.0)
        waves += 0.6 * oriented_waves(rng, shape, 9.0, wind + 0.5, warp=2.0)
        waves += 0.4 * grain(rng, shape, 1.2)
        local = _crop(self.scene.material, box) == Material.WATER
        gain = 1.0 + 0.045 * waves[local]
        sparkle = grain(rng, shape, 0.6)
        crest = (waves > 1.9) & (sparkle > 1.4) & (_crop(self.scene.water_depth, box) > 0.15)
        return _Patch(box, Material.WATER, local), gain, crest[local]

    def _windows(self, y0: int, y1: int) -> tuple[tuple[int, int], tuple[int, int]]:
        """Surface rows read for rows ``[y0, y1)``: by the gradient, by the shadows."""
        h = self.scene.shape[0]
        gradient = max(y0 - 1, 0), min(y1 + 1, h)
        return gradient, self.shadows.window(y0, y1, h) if self.shadows.any else gradient

    def first_row(self, y0: int) -> int:
        """The first input row that painting a strip from ``y0`` on reads."""
        (g0, _), (s0, _) = self._windows(y0, y0 + 1)
        return min(g0, s0)

    def _sunlight(self, y0: int, y1: int) -> np.ndarray:
        """Direct light: hill-shading times (1 - shadow)."""
        (g0, g1), (s0, s1) = self._windows(y0, y1)
        w0 = min(g0, s0)
        surface = self.scene.surface[w0 : max(g1, s1)]
        sun = hillshade(surface[g0 - w0 : g1 - w0], self.look)[y0 - g0 : y1 - g0]
        sun *= 1.0 - self.shadows.rows(surface[s0 - w0 : s1 - w0], s0, y0, y1)
        return sun

    def _texture(self, tex: Textures, m: np.ndarray, y0: int, y1: int, water) -> np.ndarray:
        """Multiplicative texture of rows ``[y0, y1)``."""
        texture = TEXTURE_MIX[:, 0][m]
        texture *= tex.fine[y0:y1]
        for k, field in ((1, tex.clump), (2, tex.mid)):
            gain = TEXTURE_MIX[:, k][m]
            gain *= field[y0:y1]
            texture += gain
        texture += np.float32(1.0)
        np.multiply(texture, tex.lawn_gain(y0, y1), out=texture, where=m == Material.GRASS)
        sand = self.sand.find(m, y0, y1) if self.sand is not None else None
        for found, gain in ((sand, self.ripple_gain), (water, self.wave_gain)):
            if found is not None:
                window, mask, values = found
                target = texture[window]
                target[mask] *= gain[values]
        return texture

    def paint(self, tex: Textures, y0: int, y1: int, out: np.ndarray) -> None:
        """Rows ``[y0, y1)`` of the picture into ``out`` ``(y1 - y0, W, bands)``.

        Per band: reflectance x texture x (skylight + sunlight x hill-shading x
        (1 - shadow)), times the camera gain, plus haze, glint and sensor noise.
        Strips must be painted top to bottom, each once.
        """
        look = self.look
        m = self.scene.material[y0:y1]
        water = self.water.find(m, y0, y1) if self.water is not None else None
        texture = self._texture(tex, m, y0, y1, water)
        sun = self._sunlight(y0, y1)
        sun *= texture
        sun *= np.float32(1.0 - look.ambient)
        sky = texture
        sky *= np.float32(look.ambient)
        reflectance = _Reflectance(self, tex, m, y0, y1)
        noise_amplitude = np.float32(SENSOR_NOISE * np.sqrt(12.0))  # uniform noise of that std
        glint = np.float32(look.glint * 0.45)
        # Two scratch planes reused for every band.
        light = np.empty(m.shape, np.float32)
        scratch = np.empty(m.shape, np.float32)
        for c in range(self.bands):
            plane = reflectance.band(c)
            np.multiply(sun, np.float32(look.gain[c]), out=light)
            np.multiply(sky, np.float32(look.sky_tint[c] * look.gain[c]), out=scratch)
            light += scratch
            plane *= light
            if water is not None:
                # Only on the water: elsewhere a whole-box pass adds 0 to planes >= +0.
                window, mask, values = water
                target = plane[window]
                target[mask] += np.where(self.crest[values], glint, np.float32(0))
            self.noise[c].random(dtype=np.float32, out=scratch)
            scratch *= noise_amplitude
            plane += scratch
            plane += np.float32(look.haze) - noise_amplitude / 2
            np.maximum(plane, 0.0, out=plane)
            np.minimum(plane, 1.0, out=out[..., c])


class _Reflectance:
    """Per-band reflectance of one strip under the painter's appearance.

    The masks and per-pixel mixing weights are found once; ``band(c)`` then
    fills one contiguous plane, which is much cheaper than working on an
    interleaved (rows, W, 4) array.
    """

    def __init__(self, painter: Painter, tex: Textures, m: np.ndarray, y0: int, y1: int) -> None:
        scene, look = painter.scene, painter.look
        self.look, self.table, self.material, self.y0 = look, painter.table, m, y0
        self.grass = m == Material.GRASS
        # Meadows dry out patch by patch: a logistic of a 250 px field.
        bias = np.float32(2.0 * look.dryness)
        self.dry = np.float32(1.0) / (
            np.float32(1.0) + np.exp(-(np.float32(1.6) * tex.dryness[y0:y1] + bias))
        )
        self.flowers = np.flatnonzero(self.grass & ~tex.lawn[y0:y1] & (tex.fine[y0:y1] > 2.7))

        crown_id = scene.crown_id[y0:y1]
        self.crown_px = np.flatnonzero((m == Material.CANOPY) & (crown_id >= 0))
        if painter.crown_colours is not None:
            # One gather for all bands, stored band-major so each band is contiguous.
            owner = crown_id.ravel()[self.crown_px]
            self.crown_bands = np.ascontiguousarray(painter.crown_colours[owner].T)
        else:
            self.crown_bands = np.zeros((4, 0), np.float32)

        self.sand_px = np.flatnonzero(m == Material.SAND)
        self.wet = scene.wet[y0:y1].ravel()[self.sand_px]
        self.water_px = np.flatnonzero(m == Material.WATER)
        self.depth = scene.water_depth[y0:y1].ravel()[self.water_px]
        self.painted = [
            obj for obj in scene.painted if obj.y0 < y1 and obj.y0 + obj.mask.shape[0] > y0
        ]

    def band(self, c: int) -> np.ndarray:
        look, y0 = self.look, self.y0
        plane = self.table[:, c][self.material]
        lush, parched = np.float32(look.grass_lush[c]), np.float32(look.grass_dry[c])
        np.copyto(plane, lush + (parched - lush) * self.dry, where=self.grass)
        flat = plane.reshape(-1)
        flat[self.flowers] = look.flowers[c]
        if self.crown_px.size:
            flat[self.crown_px] = self.crown_bands[c]
        flat[self.sand_px] = look.sand_dry[c] + (look.sand_wet[c] - look.sand_dry[c]) * self.wet
        flat[self.water_px] = (
            look.water_shallow[c] + (look.water_deep[c] - look.water_shallow[c]) * self.depth
        )
        for obj in self.painted:
            h, w = obj.mask.shape
            a, b = max(obj.y0, y0), min(obj.y0 + h, y0 + plane.shape[0])
            inside = slice(a - obj.y0, b - obj.y0)
            window = plane[a - y0 : b - y0, obj.x0 : obj.x0 + w]
            material = self.material[a - y0 : b - y0, obj.x0 : obj.x0 + w]
            here = obj.mask[inside] & (material == obj.material)
            window[here] = obj.albedo[inside, :, c][here]
        return plane


def paint(painters: list[Painter], tex: Textures, strip_rows: int = STRIP_ROWS) -> list[np.ndarray]:
    """The orthomosaics of several epochs of one site: (H, W, bands) float32 in [0, 1].

    All epochs are painted together, strip by strip, so that the scenes' and
    textures' planes held as ``RowBlocks`` lose each row as soon as every
    epoch is past it: the pictures grow as the inputs shrink. Those planes
    are consumed; plain arrays are left as they are.
    """
    h, w = painters[0].scene.shape
    outs = [np.empty((h, w, p.bands), np.float32) for p in painters]
    for y0, y1 in strips(h, strip_rows):
        for painter, out in zip(painters, outs, strict=True):
            painter.paint(tex, y0, y1, out[y0:y1])
        done = min(p.first_row(y1) for p in painters) if y1 < h else h
        drop_above(done, tex, *(p.scene for p in painters))
    return outs


def render(
    scene: Scene,
    look: Appearance,
    tex: Textures,
    rng: np.random.Generator,
    bands: int,
    strip_rows: int = STRIP_ROWS,
) -> np.ndarray:
    """The orthomosaic of one epoch (``paint`` with one painter)."""
    return paint([Painter(scene, look, rng, bands)], tex, strip_rows)[0]
