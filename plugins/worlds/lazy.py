"""Image rasters read window by window (``novelmap.geo.windowed``), for the ``orthomosaic`` world.

An image is read lazily when GDAL reads it (a TIFF or one of
``raster.GDAL_SUFFIXES``, not PNG or JPEG, which stay with OpenCV), rasterio
sees it as ``read_raster`` does (same size, bands and dtype), and its float32
size after band choice is at least ``novelmap.api.windowed_min_bytes()``
(1 GiB unless ``NOVELMAP_WINDOWED_BYTES`` says otherwise). Its labels are read
lazily too when GDAL reads them the same way; PNG or JPEG labels are decoded
whole as before.

Whole-raster checks and fits run on a **decimated sample** of about
``SAMPLE_PIXELS`` pixels (GDAL's nearest resampling over the whole raster,
from its overviews where the file has them): NaN and constant bands, the
scaling's fit (the ``percentile`` of ``normalise: percentile``, the range of a
float image for ``normalise: dtype``) and label values. What the sample misses
shows at run time: a label id outside the class table or an unknown mask
colour raises ``UserError`` naming the window it was found in; image values
outside the scaling's range are clipped to [0, 1] as always; non-finite image
values are no data (the pixel reads 0 and is unlabelled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from novelmap.api import RasterSource, Validity, Window, windowed_min_bytes
from novelmap.api import sample_shape as windowed_sample_shape
from novelmap_worlds.raster import GeoInfo, RasterHeader, Scaling

#: Pixels of the decimated sample whole-raster checks and fits look at; the
#: same budget as the eager percentile estimate's.
SAMPLE_PIXELS = 2_000_000


def float32_bytes(header: RasterHeader, bands: int) -> int:
    """Memory the raster takes once read and scaled: ``H x W x bands`` float32."""
    return header.shape[0] * header.shape[1] * bands * 4


def wants_windows(header: RasterHeader, bands: int) -> bool:
    """Whether the raster is large enough to be read window by window."""
    return float32_bytes(header, bands) >= windowed_min_bytes()


def image_validity(
    path: str, bands: tuple[int, ...], nodata: float | None, geo: GeoInfo
) -> Validity | None:
    """The rule for an image's valid pixels: the ``nodata`` parameter when given,
    else the file's own masks (compared by value where they are plain nodata
    values, GDAL's masks otherwise); non-finite floats always count as no data.
    ``None``: every pixel is valid."""
    finite = bool(np.issubdtype(geo.dtype, np.floating))
    if nodata is not None:
        return Validity(path, bands, nodata=(float(nodata),) * len(bands), finite=finite)
    return file_validity(path, bands, geo, finite=finite)


def file_validity(
    path: str, bands: tuple[int, ...], geo: GeoInfo | None, *, finite: bool = False
) -> Validity | None:
    """The rule of a file's own masks on ``bands`` (and ``finite``); ``None`` when
    it marks nothing."""
    if geo is None or not geo.masked:
        return Validity(path, bands, masks=False, finite=True) if finite else None
    if geo.nodata is not None:
        values = tuple(geo.nodata[b - 1] for b in bands)
        if all(v is None for v in values):
            return Validity(path, bands, masks=False, finite=True) if finite else None
        return Validity(path, bands, nodata=values, finite=finite)
    return Validity(path, bands, masks=True, finite=finite)


def sample_shape(shape: tuple[int, int], pixels: int | None = None) -> tuple[int, int] | None:
    """``out_shape`` of the decimated sample of a ``shape`` raster (``SAMPLE_PIXELS``
    unless ``pixels`` says otherwise); ``None``: read it whole."""
    return windowed_sample_shape(shape, pixels or SAMPLE_PIXELS)


def read_sample(
    source: RasterSource, rule: Validity | None, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray | None]:
    """The raw decimated sample ``(h, w, bands)`` of an image and its validity."""
    window = (0, shape[0], 0, shape[1])
    out_shape = sample_shape(shape)
    raw = source.read(window, out_shape)
    same = rule is not None and (rule.path, rule.bands) == (source.path, source.bands)
    valid = None if rule is None else rule.read(window, out_shape, raw if same else None)
    return np.moveaxis(raw, 0, -1), valid


@dataclass(frozen=True)
class ImageDecoder:
    """Raw ``(bands, h, w)`` windows to float32 ``(h, w, bands)`` in [0, 1]:
    ``Scaling.apply`` (divide, clip; invalid pixels 0), and NaN to 0."""

    divisor: tuple[float, ...]

    def __call__(self, raw: np.ndarray, valid: np.ndarray | None, window: Window) -> np.ndarray:
        out = Scaling(np.asarray(self.divisor, np.float64)).apply(np.moveaxis(raw, 0, -1), valid)
        if np.issubdtype(raw.dtype, np.floating):
            np.nan_to_num(out, copy=False, nan=0.0)
        return out


def window_where(path: str, window: Window, raw_shape: tuple[int, ...]) -> str:
    """``orthomosaic: <path>`` plus the window, for a window read at full resolution."""
    y0, y1, x0, x1 = window
    if tuple(raw_shape[-2:]) != (y1 - y0, x1 - x0):  # a decimated sample of the whole raster
        return f"orthomosaic: {path}"
    return f"orthomosaic: {path} (window rows {y0}..{y1 - 1}, cols {x0}..{x1 - 1})"


def window_scale(window: Window, raw_shape: tuple[int, ...]) -> tuple[float, float]:
    """Source pixels per read pixel along rows and columns (1 at full resolution)."""
    y0, y1, x0, x1 = window
    h, w = raw_shape[-2:]
    return (y1 - y0) / max(h, 1), (x1 - x0) / max(w, 1)
