"""Class colours that a person can tell apart, the same in every figure and file.

``class_palette(class_names, class_colours)`` gives one 0-255 RGB colour per
class, in class order. Three sources, in this order of precedence:

1. the user's colours (``World.class_colours``, e.g. an RGB mask's colour
   table), taken exactly as given;
2. fixed colours for the usual names (``FIXED_COLOURS``: water is blue,
   trees are dark green in every world), unless that colour is too close to
   one already taken;
3. for every other class the first colour of a qualitative palette
   (Okabe-Ito, then matplotlib's tab10 and tab20) that differs from every
   colour taken so far, the ignore colour included, by at least
   ``MIN_DELTA_E``; when the palette runs out, the colour of a fine sRGB grid
   farthest from all of them.

Differences are CIEDE2000 (``delta_e``), the CIE's measure of how different
two colours look: about 1 is just noticeable, 10 is clearly different, and
two medium blues such as matplotlib's ``#1f77b4`` and novelmap's water blue
differ by only about 9 (CIE76 puts them 27 apart, which is why it is not
used: it overstates differences among blues). Everything depends only on the
names and the user's colours, so a class keeps its colour from figure to
figure and in the GeoTIFF colour table (``novelmap.geo.geo_output``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache

import numpy as np

from novelmap.errors import UserError

RGB = tuple[int, int, int]

#: Pixels with the ignore index (or no class) are drawn in this colour.
IGNORE_COLOUR: RGB = (0, 0, 0)
#: Two colours the palette picks for different classes differ by at least this (CIEDE2000).
MIN_DELTA_E = 20.0

#: Colours for common class names (compared lower-case, with ``_``/``-`` as spaces).
FIXED_COLOURS: dict[str, RGB] = {
    "water": (30, 100, 200),
    "water (lake)": (30, 100, 200),
    "lake": (30, 100, 200),
    "water (pond)": (90, 200, 235),
    "pond": (90, 200, 235),
    "tree": (20, 95, 35),
    "trees": (20, 95, 35),
    "forest": (20, 95, 35),
    "grass": (145, 210, 95),
    "vegetation": (0, 160, 120),
    "other vegetation": (160, 130, 40),
    "sand": (235, 205, 140),
    "beach": (235, 205, 140),
    "rocks sand": (200, 170, 110),
    "rocks": (140, 120, 160),
    "other": (160, 160, 160),
    "road": (75, 75, 80),
    "asphalt": (75, 75, 80),
    "road markings": (255, 255, 255),
    "building": (200, 40, 40),
    "buildings": (200, 40, 40),
    "vehicle": (240, 135, 30),
    "person": (230, 60, 180),
    "bare ground": (145, 105, 65),
    "soil": (145, 105, 65),
}

# Okabe & Ito (2008), the palette for colour-blind readers, without its black
# (the ignore colour); then matplotlib's tab10 and the light half of tab20.
QUALITATIVE: tuple[RGB, ...] = (
    (230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178),
    (213, 94, 0), (204, 121, 167), (31, 119, 180), (255, 127, 14), (44, 160, 44),
    (214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127),
    (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120), (152, 223, 138),
    (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210), (199, 199, 199),
    (219, 219, 141), (158, 218, 229),
)  # fmt: skip


def _key(name: str) -> str:
    return " ".join(name.lower().replace("_", " ").replace("-", " ").split())


# -- colour difference ---------------------------------------------------------------


def rgb_to_lab(rgb) -> np.ndarray:
    """CIE L*a*b* (D65) of 0-255 sRGB colours, shape ``(..., 3)``."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    c = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array(
        [
            [0.4124564, 0.3575761, 0.1804375],
            [0.2126729, 0.7151522, 0.0721750],
            [0.0193339, 0.1191920, 0.9503041],
        ]
    )
    xyz = c @ m.T / np.array([0.95047, 1.0, 1.08883])
    eps = (6 / 29) ** 3
    f = np.where(xyz > eps, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack(
        [116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])],
        axis=-1,
    )


def delta_e_lab(lab1, lab2) -> np.ndarray:
    """CIEDE2000 difference of L*a*b* colours (broadcasting), after Sharma et al. (2005)."""
    lab1, lab2 = np.asarray(lab1, dtype=np.float64), np.asarray(lab2, dtype=np.float64)
    l1, a1, b1 = lab1[..., 0], lab1[..., 1], lab1[..., 2]
    l2, a2, b2 = lab2[..., 0], lab2[..., 1], lab2[..., 2]
    c_bar = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2
    g = 0.5 * (1 - np.sqrt(c_bar**7 / (c_bar**7 + 25.0**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360
    dlp, dcp = l2 - l1, c2p - c1p
    dh = h2p - h1p
    dh = np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    dhp = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2))
    lbp, cbp = (l1 + l2) / 2, (c1p + c2p) / 2
    hsum = h1p + h2p
    hbp = np.where(
        np.abs(h1p - h2p) <= 180, hsum / 2, np.where(hsum < 360, (hsum + 360) / 2, (hsum - 360) / 2)
    )
    hbp = np.where(c1p * c2p == 0, hsum, hbp)
    t = (
        1
        - 0.17 * np.cos(np.radians(hbp - 30))
        + 0.24 * np.cos(np.radians(2 * hbp))
        + 0.32 * np.cos(np.radians(3 * hbp + 6))
        - 0.20 * np.cos(np.radians(4 * hbp - 63))
    )
    d_theta = 30 * np.exp(-(((hbp - 275) / 25) ** 2))
    r_c = 2 * np.sqrt(cbp**7 / (cbp**7 + 25.0**7))
    s_l = 1 + 0.015 * (lbp - 50) ** 2 / np.sqrt(20 + (lbp - 50) ** 2)
    s_c = 1 + 0.045 * cbp
    s_h = 1 + 0.015 * cbp * t
    r_t = -np.sin(np.radians(2 * d_theta)) * r_c
    return np.sqrt(
        (dlp / s_l) ** 2 + (dcp / s_c) ** 2 + (dhp / s_h) ** 2 + r_t * (dcp / s_c) * (dhp / s_h)
    )


def delta_e(rgb1, rgb2) -> float | np.ndarray:
    """CIEDE2000 difference of 0-255 sRGB colours; a float for two single colours."""
    out = delta_e_lab(rgb_to_lab(rgb1), rgb_to_lab(rgb2))
    return float(out) if np.ndim(out) == 0 else out


@lru_cache(maxsize=1)
def _grid() -> tuple[np.ndarray, np.ndarray]:
    """A 16-level sRGB grid and its L*a*b*: the fallback when the palette runs out."""
    levels = np.linspace(0, 255, 16).round().astype(int)
    rgb = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1).reshape(-1, 3)
    return rgb, rgb_to_lab(rgb)


# -- the palette -------------------------------------------------------------------------


def _user_colour(value, name: str) -> RGB | None:
    if value is None:
        return None
    try:
        rgb = tuple(int(v) for v in value)
        ok = (
            len(rgb) == 3
            and all(0 <= v <= 255 for v in rgb)
            and all(float(v) == int(v) for v in value)
        )
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise UserError(
            f"class colour of {name!r}: expected three integers 0-255 (R, G, B), got {value!r}"
        )
    return rgb  # type: ignore[return-value]


def _user_colours(class_names: Sequence[str], class_colours) -> list[RGB | None]:
    n = len(class_names)
    if class_colours is None:
        return [None] * n
    if isinstance(class_colours, Mapping):
        unknown = [k for k in class_colours if k not in class_names]
        if unknown:
            raise UserError(
                f"class colours: {', '.join(map(repr, unknown))} not among the classes "
                f"({', '.join(class_names)})"
            )
        return [_user_colour(class_colours.get(name), name) for name in class_names]
    given = list(class_colours)
    if len(given) > n:
        raise UserError(f"class colours: {len(given)} colours for {n} classes")
    given += [None] * (n - len(given))
    return [_user_colour(v, name) for v, name in zip(given, class_names, strict=True)]


def class_palette(
    class_names: Sequence[str],
    class_colours: Sequence[Sequence[int] | None] | Mapping[str, Sequence[int]] | None = None,
    *,
    min_delta_e: float = MIN_DELTA_E,
) -> list[RGB]:
    """One 0-255 RGB colour per class, in class order (see the module docstring).

    ``class_colours`` is ``World.class_colours``: one colour per class (a
    shorter sequence, or ``None`` entries, leave the rest to the palette), or
    a mapping from class name to colour. User colours are kept as given;
    every other class gets a colour at least ``min_delta_e`` (CIEDE2000) from
    all the colours before it and from ``IGNORE_COLOUR``, as long as the
    palette and then the sRGB grid allow it (up to about 24 classes).
    """
    user = tuple(_user_colours(class_names, class_colours))
    return list(_palette(tuple(class_names), user, float(min_delta_e)))


@lru_cache(maxsize=64)
def _palette(
    class_names: tuple[str, ...], user: tuple[RGB | None, ...], min_delta_e: float
) -> tuple[RGB, ...]:
    out: list[RGB | None] = list(user)
    taken: list[RGB] = [IGNORE_COLOUR] + [c for c in out if c is not None]

    def far_enough(rgb: RGB) -> bool:
        return bool(np.all(delta_e(np.asarray(taken), np.asarray(rgb)) >= min_delta_e))

    for i, name in enumerate(class_names):
        fixed = FIXED_COLOURS.get(_key(name))
        # A fixed colour already taken ("lake" and "water" in one world) or too
        # close to one is left to the palette, so no two classes look alike.
        if out[i] is None and fixed is not None and far_enough(fixed):
            out[i] = fixed
            taken.append(fixed)
    for i in range(len(class_names)):
        if out[i] is not None:
            continue
        choice = next((c for c in QUALITATIVE if c not in taken and far_enough(c)), None)
        if choice is None:
            grid_rgb, grid_lab = _grid()
            dist = delta_e_lab(grid_lab[:, None, :], rgb_to_lab(np.asarray(taken))[None, :, :])
            choice = tuple(int(v) for v in grid_rgb[int(np.argmax(dist.min(axis=1)))])
        out[i] = choice  # type: ignore[assignment]
        taken.append(choice)  # type: ignore[arg-type]
    return tuple(out)  # type: ignore[arg-type]


def ignore_colour(palette: Sequence[Sequence[int]]) -> RGB:
    """``IGNORE_COLOUR``, or, when a class colour is too close to it (a user's
    black class), the one of black, white, magenta and grey farthest from all."""
    if not len(palette) or np.min(delta_e(np.asarray(palette), IGNORE_COLOUR)) >= MIN_DELTA_E / 2:
        return IGNORE_COLOUR
    options: tuple[RGB, ...] = (IGNORE_COLOUR, (255, 255, 255), (255, 0, 255), (128, 128, 128))
    gaps = [float(np.min(delta_e(np.asarray(palette), o))) for o in options]
    return options[int(np.argmax(gaps))]


def colour_lookup(
    palette: Sequence[Sequence[int]], ignore: Sequence[int] | None = None
) -> np.ndarray:
    """A ``(256, 3)`` uint8 table: class id -> colour; ids without a class in the ignore colour."""
    lut = np.empty((256, 3), dtype=np.uint8)
    lut[:] = ignore_colour(palette) if ignore is None else ignore
    for i, rgb in enumerate(list(palette)[:255]):
        lut[i] = rgb
    return lut
