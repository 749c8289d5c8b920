"""Painting a ``Scene``: reflectance x texture x light, with shading and cast shadows.

The ground's own texture (grain, clumps, mowing stripes) is drawn once per
site (``Textures``) and reused in every epoch, because the same lawn looks
the same a month later; waves, ripples, glint and sensor noise are drawn
fresh for each epoch from the generator handed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from novelmap_worlds.appearance import Appearance, as_array
from novelmap_worlds.masks import bounding_box, box_shape
from novelmap_worlds.noise import grain, oriented_waves, smooth_noise
from novelmap_worlds.scene import Material, Scene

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


@dataclass(frozen=True)
class Textures:
    """Static ground texture fields (unit std) and derived masks."""

    fine: np.ndarray  # pixel grain
    clump: np.ndarray  # 4 px clumps: tufts, leaves, clods
    mid: np.ndarray  # 10 px blotches
    dryness: np.ndarray  # 250 px: which parts of the meadow dry out first
    lawn: np.ndarray  # bool: mown lawn rather than meadow (which has flowers)
    lawn_gain: np.ndarray  # brightness factor of the mowing stripes (1 off the lawn)


def make_textures(rng: np.random.Generator, shape: tuple[int, int]) -> Textures:
    h, w = shape
    angle = rng.uniform(0, np.pi)
    width = np.float32(rng.uniform(10, 16))
    cols = np.arange(w, dtype=np.float32)[None, :] * np.float32(np.cos(angle) / width)
    rows = np.arange(h, dtype=np.float32)[:, None] * np.float32(np.sin(angle) / width)
    stripe = (np.floor(rows + cols).astype(np.int32) & 1).astype(np.float32)  # 0 / 1
    lawn = smooth_noise(rng, shape, 400.0) > 0.35
    # Mowing stripes: alternate lanes are 4.5 % brighter / darker.
    lawn_gain = 1.0 + np.float32(0.09) * (stripe - np.float32(0.5)) * lawn
    return Textures(
        fine=grain(rng, shape, 0.7),
        clump=smooth_noise(rng, shape, 4.0),
        mid=smooth_noise(rng, shape, 10.0),
        dryness=smooth_noise(rng, shape, 250.0),
        lawn=lawn,
        lawn_gain=lawn_gain.astype(np.float32),
    )


def _sun(look: Appearance) -> tuple[float, float, float]:
    """Unit vector towards the sun in (east, south, up)."""
    az, el = np.radians(look.sun_azimuth), np.radians(look.sun_elevation)
    return float(np.sin(az) * np.cos(el)), float(-np.cos(az) * np.cos(el)), float(np.sin(el))


def hillshade(surface: np.ndarray, look: Appearance) -> np.ndarray:
    """Direct light on every pixel relative to flat ground (Lambert)."""
    sx, sy, sz = _sun(look)
    gy, gx = np.gradient(surface)
    norm = gx * gx
    norm += gy * gy
    norm += np.float32(1.0)
    np.sqrt(norm, out=norm)
    gx *= np.float32(-sx / sz)
    gy *= np.float32(-sy / sz)
    gx += gy
    gx += np.float32(1.0)
    gx /= norm
    # Faces turned away from the sun get no direct light; the cap keeps
    # steep sun-facing edges (walls, crown rims) from flaring.
    np.maximum(gx, 0.0, out=gx)
    return np.minimum(gx, np.float32(1.8), out=gx)


def _shifted(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]``, zero outside."""
    h, w = a.shape
    out = np.zeros_like(a)
    if abs(dy) >= h or abs(dx) >= w:
        return out
    ys, yd = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xd = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    out[yd, xd] = a[ys, xs]
    return out


def cast_shadows(surface: np.ndarray, look: Appearance) -> np.ndarray:
    """Soft shadow in [0, 1] cast by trees and buildings.

    A pixel is in shadow when something towards the sun rises above the sun
    ray through it. The march runs at half resolution (the heights are max
    pooled so thin crowns keep their height) and the result is upsampled
    bilinearly, which also softens the shadow edge like a real penumbra.
    """
    h, w = surface.shape
    if surface.max() <= 0:
        return np.zeros(surface.shape, np.float32)
    h2, w2 = -(-h // 2), -(-w // 2)
    padded = np.zeros((h2 * 2, w2 * 2), np.float32)
    padded[:h, :w] = surface
    half = padded.reshape(h2, 2, w2, 2).max(axis=(1, 3))
    sx, sy, sz = _sun(look)
    horizontal = np.hypot(sx, sy)
    ux, uy = sx / horizontal, sy / horizontal
    drop = 2.0 * sz / horizontal  # height lost per half-res px towards the sun
    steps = int(np.ceil(half.max() / drop)) + 1
    reach = np.zeros_like(half)
    for k in range(1, steps + 1):
        ahead = _shifted(half, int(round(k * uy)), int(round(k * ux)))
        np.maximum(reach, ahead - np.float32(k * drop), out=reach)
    shadow = (reach > half + 0.5).astype(np.float32)
    full = cv2.resize(shadow, (w2 * 2, h2 * 2), interpolation=cv2.INTER_LINEAR)[:h, :w]
    return cv2.GaussianBlur(full, (0, 0), 0.8)


class _Reflectance:
    """Per-band reflectance of a scene under one appearance.

    The masks and per-pixel mixing weights are found once; ``band(c)`` then
    fills one contiguous (H, W) plane, which is much cheaper than working on
    an interleaved (H, W, 4) array.
    """

    def __init__(self, scene: Scene, look: Appearance, tex: Textures) -> None:
        m = scene.material
        self.scene, self.look, self.material = scene, look, m
        self.table = np.zeros((len(Material), 4), np.float32)
        self.table[Material.SAND] = look.sand_dry
        self.table[Material.ASPHALT] = look.asphalt
        self.table[Material.MARKING] = look.marking
        self.table[Material.GRAVEL] = look.gravel
        self.table[Material.SOIL] = look.soil
        self.table[Material.CANOPY] = look.understory  # canopy gaps with no crown on top

        self.grass = m == Material.GRASS
        # Meadows dry out patch by patch: a logistic of a 250 px field.
        bias = np.float32(2.0 * look.dryness)
        self.dry = np.float32(1.0) / (
            np.float32(1.0) + np.exp(-(np.float32(1.6) * tex.dryness + bias))
        )
        self.flowers = np.flatnonzero(self.grass & ~tex.lawn & (tex.fine > 2.7))

        crowns = scene.crowns
        self.crown_px = np.flatnonzero((m == Material.CANOPY) & (scene.crown_id >= 0))
        if len(crowns):
            summer, autumn = as_array(look.species), as_array(look.autumn)
            turn = np.clip(look.autumn_progress * 1.6 - crowns.phase, 0.0, 1.0)[:, None]
            colours = (
                summer[crowns.species] + (autumn[crowns.species] - summer[crowns.species]) * turn
            )
            # Each crown its own shade: trees of one species are not identical.
            colours *= (1.0 + 0.08 * np.cos(7.0 * np.pi * crowns.phase))[:, None]
            # One gather for all bands, stored band-major so each band is contiguous.
            owner = scene.crown_id.ravel()[self.crown_px]
            self.crown_bands = np.ascontiguousarray(colours.astype(np.float32)[owner].T)
        else:
            self.crown_bands = np.zeros((4, 0), np.float32)

        self.sand_px = np.flatnonzero(m == Material.SAND)
        self.wet = scene.wet.ravel()[self.sand_px]
        self.water_px = np.flatnonzero(m == Material.WATER)
        self.depth = scene.water_depth.ravel()[self.water_px]

    def band(self, c: int) -> np.ndarray:
        look, scene = self.look, self.scene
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
        for obj in scene.painted:
            h, w = obj.mask.shape
            window = plane[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w]
            here = obj.mask & (
                self.material[obj.y0 : obj.y0 + h, obj.x0 : obj.x0 + w] == obj.material
            )
            window[here] = obj.albedo[..., c][here]
        return plane


def _texture(scene: Scene, tex: Textures, rng: np.random.Generator, look: Appearance):
    """Multiplicative texture (H, W), and additive glint with the box it covers
    (the lake's, or ``None`` without water)."""
    m = scene.material
    texture = TEXTURE_MIX[:, 0][m]
    texture *= tex.fine
    for k, field in ((1, tex.clump), (2, tex.mid)):
        gain = TEXTURE_MIX[:, k][m]
        gain *= field
        texture += gain
    texture += np.float32(1.0)
    np.multiply(texture, tex.lawn_gain, out=texture, where=m == Material.GRASS)
    glint, glint_box = None, None

    sand = m == Material.SAND
    box = bounding_box(sand, pad=1)
    if box is not None:
        ripples = oriented_waves(
            rng, box_shape(box), wavelength=7.0, angle=rng.uniform(0, np.pi), warp=2.5
        )
        local = sand[box]
        texture[box][local] *= 1.0 + 0.05 * ripples[local] * (1.0 - scene.wet[box][local])

    water = m == Material.WATER
    box = bounding_box(water, pad=1)
    if box is not None:
        shape = box_shape(box)
        wind = rng.uniform(0, np.pi)
        waves = oriented_waves(rng, shape, 18.0, wind, warp=3.0)
        waves += 0.6 * oriented_waves(rng, shape, 9.0, wind + 0.5, warp=2.0)
        waves += 0.4 * grain(rng, shape, 1.2)
        local = water[box]
        texture[box][local] *= 1.0 + 0.045 * waves[local]
        sparkle = grain(rng, shape, 0.6)
        crest = local & (waves > 1.9) & (sparkle > 1.4) & (scene.water_depth[box] > 0.15)
        glint = np.where(crest, np.float32(look.glint * 0.45), np.float32(0))
        glint_box = box
    return texture, glint, glint_box


def render(
    scene: Scene, look: Appearance, tex: Textures, rng: np.random.Generator, bands: int
) -> np.ndarray:
    """The orthomosaic of ``scene`` under ``look``: (H, W, bands) float32 in [0, 1].

    Per band: reflectance x texture x (skylight + sunlight x hill-shading x
    (1 - shadow)), times the camera gain, plus haze, glint and sensor noise.
    """
    texture, glint, glint_box = _texture(scene, tex, rng, look)
    sun = hillshade(scene.surface, look)
    sun *= 1.0 - cast_shadows(scene.surface, look)
    sun *= texture
    sun *= np.float32(1.0 - look.ambient)
    sky = texture
    sky *= np.float32(look.ambient)
    reflectance = _Reflectance(scene, look, tex)
    noise_amplitude = np.float32(SENSOR_NOISE * np.sqrt(12.0))  # uniform noise of that std
    out = np.empty(scene.shape + (bands,), np.float32)
    # Two scratch planes reused for every band: fresh full-size arrays are
    # expensive to fault in, more so than the arithmetic done on them.
    light = np.empty(scene.shape, np.float32)
    scratch = np.empty(scene.shape, np.float32)
    for c in range(bands):
        plane = reflectance.band(c)
        np.multiply(sun, np.float32(look.gain[c]), out=light)
        np.multiply(sky, np.float32(look.sky_tint[c] * look.gain[c]), out=scratch)
        light += scratch
        plane *= light
        if glint_box is not None:
            plane[glint_box] += glint
        rng.random(dtype=np.float32, out=scratch)
        scratch *= noise_amplitude
        plane += scratch
        plane += np.float32(look.haze) - noise_amplitude / 2
        np.maximum(plane, 0.0, out=plane)
        np.minimum(plane, 1.0, out=out[..., c])
    return out
