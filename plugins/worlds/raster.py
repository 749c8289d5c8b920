"""Reading image rasters from disk and scaling them to [0, 1].

Formats: TIFF / GeoTIFF through ``tifffile`` (any band count, band axis first
or last), PNG and JPEG through OpenCV (whose BGR order is turned into RGB).
Arrays come back as stored, ``(H, W)`` or ``(H, W, C)``, dtype unchanged.

Scaling (``normalise``):

* ``dtype``: integers are divided by their type's maximum (255 for uint8,
  65535 for uint16); floats must already lie in [0, 1].
* ``percentile``: each band is divided by its ``percentile``-th value over
  the valid pixels (then clipped to 1), for sensors that use a small part of
  their range, like RIT-18's uint16 bands.
* ``fixed``: every band is divided by ``max_value``.

The scaling is fitted on the survey map and applied unchanged to the
calibration map, so a brighter or darker epoch stays brighter or darker.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from novelmap.errors import UserError

Normalise = Literal["dtype", "percentile", "fixed"]

READERS = {".tif": "tiff", ".tiff": "tiff", ".png": "opencv", ".jpg": "opencv", ".jpeg": "opencv"}
#: Axes of a TIFF series that hold bands rather than pixels.
_BAND_AXES = set("SCIQZT")
#: Percentiles are estimated on at most about this many pixels per band.
_PERCENTILE_SAMPLE = 2_000_000


def check_file(path: str | Path, what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise UserError(f"{what}: file {p} not found")
    if not p.is_file():
        raise UserError(f"{what}: {p} is not a file")
    return p


def read_raster(path: str | Path, what: str) -> np.ndarray:
    """The raster at ``path`` as ``(H, W)`` or ``(H, W, C)``; ``what`` names it in errors."""
    p = check_file(path, what)
    reader = READERS.get(p.suffix.lower())
    if reader is None:
        found = f"'{p.suffix}'" if p.suffix else "no suffix"
        raise UserError(
            f"{what}: {p} has an unreadable format ({found}); expected one of "
            + ", ".join(sorted(READERS))
        )
    return _read_tiff(p, what) if reader == "tiff" else _read_opencv(p, what)


def _read_tiff(p: Path, what: str) -> np.ndarray:
    import tifffile

    try:
        with tifffile.TiffFile(p) as tif:
            series = tif.series[0]
            axes, data = series.axes, series.asarray()
    except Exception as exc:  # tifffile raises many types for broken files
        raise UserError(f"{what}: cannot read {p} as TIFF ({type(exc).__name__}: {exc})") from exc
    if "Y" not in axes or "X" not in axes:
        raise UserError(f"{what}: {p} has axes {axes!r}; expected an image with Y and X axes")
    # Drop axes of length 1, then allow at most one band axis, moved last.
    keep = [i for i, a in enumerate(axes) if a in "YX" or data.shape[i] > 1]
    data = data.reshape([data.shape[i] for i in keep])
    axes = "".join(axes[i] for i in keep)
    extra = [a for a in axes if a not in "YX"]
    if len(extra) > 1 or (extra and extra[0] not in _BAND_AXES):
        raise UserError(
            f"{what}: {p} has axes {axes!r} with shape {data.shape}; expected Y, X and at most one band axis"
        )
    order = [axes.index("Y"), axes.index("X")] + ([axes.index(extra[0])] if extra else [])
    return np.ascontiguousarray(np.transpose(data, order))


def _read_opencv(p: Path, what: str) -> np.ndarray:
    data = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if data is None:
        raise UserError(
            f"{what}: cannot read {p}: OpenCV could not decode it as {p.suffix.lower()[1:].upper()}"
        )
    if data.ndim == 3 and data.shape[2] == 3:
        data = cv2.cvtColor(data, cv2.COLOR_BGR2RGB)
    elif data.ndim == 3 and data.shape[2] == 4:
        data = cv2.cvtColor(data, cv2.COLOR_BGRA2RGBA)
    return data


def as_bands(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` -> ``(H, W, 1)``; ``(H, W, C)`` unchanged."""
    return image[..., None] if image.ndim == 2 else image


def select_bands(image: np.ndarray, bands: list[int] | None, where: str) -> np.ndarray:
    """The 1-based ``bands`` of ``image`` ``(H, W, C)``, in that order (all if ``None``)."""
    if bands is None:
        return image
    n = image.shape[2]
    bad = [b for b in bands if not 1 <= b <= n]
    if bad:
        raise UserError(
            f"{where}: bands {bad} do not exist; the image has {n} band{'s' if n != 1 else ''} (1..{n})"
        )
    return image[..., [b - 1 for b in bands]]


def check_bands(
    image: np.ndarray, valid: np.ndarray | None, where: str, band_numbers: list[int] | None = None
) -> None:
    """Reject NaN or infinite values and constant (empty) bands among the valid
    pixels. ``band_numbers`` are the 1-based numbers the user knows the bands by
    (the file's, before ``bands`` picked some); default 1, 2, ..."""
    numbers = band_numbers or list(range(1, image.shape[2] + 1))
    for b in range(image.shape[2]):
        band = image[..., b] if valid is None else image[..., b][valid]
        if band.size == 0:
            raise UserError(f"{where}: no valid pixels; every pixel is masked or no-data")
        if np.issubdtype(band.dtype, np.floating):
            bad = int(np.count_nonzero(~np.isfinite(band)))
            if bad:
                raise UserError(
                    f"{where}: band {numbers[b]} has {bad} NaN or infinite pixels; expected finite values"
                )
        lo, hi = band.min(), band.max()
        if lo == hi:
            raise UserError(
                f"{where}: band {numbers[b]} is constant ({lo.item()!r} everywhere); "
                "expected an image band with content (drop empty bands with the bands parameter)"
            )


@dataclass(frozen=True)
class Scaling:
    """Per-band divisors that map raw values to [0, 1]."""

    divisor: np.ndarray

    def apply(self, image: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Float32 ``image / divisor`` clipped to [0, 1]; invalid pixels become 0."""
        out = np.empty(image.shape, np.float32)
        for b in range(image.shape[2]):
            plane = out[..., b]
            np.divide(image[..., b], np.float32(self.divisor[b]), out=plane, casting="unsafe")
            np.clip(plane, 0.0, 1.0, out=plane)
        if valid is not None:
            out[~valid] = 0.0
        return out


def fit_scaling(
    image: np.ndarray,
    mode: Normalise,
    where: str,
    percentile: float = 99.5,
    max_value: float | None = None,
    valid: np.ndarray | None = None,
) -> Scaling:
    """Fit the scaling of ``mode`` (module docstring) on ``image`` ``(H, W, C)``."""
    n = image.shape[2]
    if mode == "fixed":
        if max_value is None or not max_value > 0:
            raise UserError(f"{where}: normalise 'fixed' needs max_value > 0, got {max_value}")
        return Scaling(np.full(n, float(max_value)))
    if mode == "dtype":
        if np.issubdtype(image.dtype, np.integer):
            if np.issubdtype(image.dtype, np.signedinteger) and image.min() < 0:
                raise UserError(
                    f"{where}: signed {image.dtype} image with negative values; "
                    "expected non-negative values for normalise 'dtype' (use 'percentile')"
                )
            return Scaling(np.full(n, float(np.iinfo(image.dtype).max)))
        if image.dtype == np.bool_:
            return Scaling(np.ones(n))
        vals = image if valid is None else image[valid]
        lo, hi = float(vals.min()), float(vals.max())
        if lo < 0 or hi > 1:
            raise UserError(
                f"{where}: {image.dtype} image has values in [{lo:.4g}, {hi:.4g}]; "
                "expected [0, 1] for normalise 'dtype' (use 'percentile' or 'fixed')"
            )
        return Scaling(np.ones(n))
    if mode == "percentile":
        divisor = np.empty(n)
        for b in range(n):
            band = image[..., b] if valid is None else image[..., b][valid]
            step = max(1, band.size // _PERCENTILE_SAMPLE)
            divisor[b] = float(np.percentile(band.ravel()[::step], percentile))
            if not divisor[b] > 0:
                raise UserError(
                    f"{where}: band {b + 1} has its {percentile} th percentile at {divisor[b]:.4g}; "
                    "expected a positive value to divide by"
                )
        return Scaling(divisor)
    raise UserError(f"{where}: normalise must be dtype, percentile or fixed, got {mode!r}")
