"""Light on the surface: hill-shading and shadows cast by trees and buildings.

Both work on a strip of rows given a halo of the surface around it: one row
for the gradient of the hill-shading, and for the shadows as far as the
longest shadow reaches towards the sun, plus the upsampling and blur.
"""

from __future__ import annotations

import cv2
import numpy as np

from novelmap_worlds.appearance import Appearance

#: Full-resolution rows the shadow of a strip needs beyond the march itself:
#: the 2x upsampling (2), the blur (3) and one spare.
_SHADOW_MARGIN = 6


def sun_vector(look: Appearance) -> tuple[float, float, float]:
    """Unit vector towards the sun in (east, south, up)."""
    az, el = np.radians(look.sun_azimuth), np.radians(look.sun_elevation)
    return float(np.sin(az) * np.cos(el)), float(-np.cos(az) * np.cos(el)), float(np.sin(el))


def hillshade(surface: np.ndarray, look: Appearance) -> np.ndarray:
    """Direct light on every pixel relative to flat ground (Lambert)."""
    sx, sy, sz = sun_vector(look)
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


def _overlap(shape: tuple[int, int], dy: int, dx: int):
    """``(source, target)`` slices with ``a[target] = a[source]`` shifting ``a``
    by ``(dy, dx)`` as ``out[y, x] = a[y + dy, x + dx]``; ``None`` if nothing overlaps."""
    h, w = shape
    if abs(dy) >= h or abs(dx) >= w:
        return None
    ys, yd = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xd = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    return (ys, xs), (yd, xd)


def _shifted(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]``, zero outside."""
    out = np.zeros_like(a)
    move = _overlap(a.shape, dy, dx)
    if move is not None:
        out[move[1]] = a[move[0]]
    return out


class Shadows:
    """Soft shadow in [0, 1] cast by trees and buildings, a strip at a time.

    A pixel is in shadow when something towards the sun rises above the sun
    ray through it. The march runs at half resolution (the heights are max
    pooled so thin crowns keep their height) and the result is upsampled
    bilinearly, which also softens the shadow edge like a real penumbra.
    ``top`` is the highest surface of the whole map: it sets the march's length.
    """

    def __init__(self, top: np.float32, look: Appearance) -> None:
        self.any = bool(top > 0)
        sx, sy, sz = sun_vector(look)
        horizontal = np.hypot(sx, sy)
        ux, uy = sx / horizontal, sy / horizontal
        drop = 2.0 * sz / horizontal  # height lost per half-res px towards the sun
        steps = int(np.ceil(top / drop)) + 1 if self.any else 0
        self.moves = [
            (int(round(k * uy)), int(round(k * ux)), np.float32(k * drop))
            for k in range(1, steps + 1)
        ]
        dys = [dy for dy, _, _ in self.moves] or [0]
        # Full-res rows of surface read above and below a strip.
        self.above = 2 * max(0, -min(dys)) + _SHADOW_MARGIN
        self.below = 2 * max(0, max(dys)) + _SHADOW_MARGIN

    def window(self, y0: int, y1: int, height: int) -> tuple[int, int]:
        """Rows of surface that ``rows`` reads for the strip ``[y0, y1)``: even
        bounds (or the map's), so the window pools the same pixel pairs as the map."""
        w0 = max(y0 - self.above, 0) // 2 * 2
        w1 = min(-(-(y1 + self.below) // 2) * 2, height)
        return w0, w1

    def rows(self, window: np.ndarray, w0: int, y0: int, y1: int) -> np.ndarray:
        """Shadow of rows ``[y0, y1)`` from ``window``, the surface rows from ``w0``
        returned by ``window()``; exactly the rows a whole-map pass gives."""
        h, w = window.shape
        if not self.any:
            return np.zeros((y1 - y0, w), np.float32)
        h2, w2 = -(-h // 2), -(-w // 2)
        padded = np.zeros((h2 * 2, w2 * 2), np.float32)
        padded[:h, :w] = window
        half = padded.reshape(h2, 2, w2, 2).max(axis=(1, 3))
        del padded
        reach = np.zeros_like(half)
        for dy, dx, fall in self.moves:
            move = _overlap(half.shape, dy, dx)
            if move is not None:
                # Off the map the shifted heights are 0 and cannot raise reach (>= 0).
                target = reach[move[1]]
                np.maximum(target, half[move[0]] - fall, out=target)
        shadow = (reach > half + 0.5).astype(np.float32)
        full = cv2.resize(shadow, (w2 * 2, h2 * 2), interpolation=cv2.INTER_LINEAR)[:h, :w]
        return cv2.GaussianBlur(full, (0, 0), 0.8)[y0 - w0 : y1 - w0]


def cast_shadows(surface: np.ndarray, look: Appearance) -> np.ndarray:
    """``Shadows`` of the whole map in one pass."""
    h = surface.shape[0]
    return Shadows(surface.max(), look).rows(surface, 0, 0, h)
