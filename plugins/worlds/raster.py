"""Reading image rasters from disk and scaling them to [0, 1].

Formats: TIFF / GeoTIFF through ``tifffile`` (any band count, band axis first
or last), PNG and JPEG through OpenCV (whose BGR order is turned into RGB),
and the other raster formats of ``GDAL_SUFFIXES`` (VRT, ERDAS Imagine, JPEG
2000, ...) through rasterio, where this GDAL build has their driver. Arrays
come back as stored, ``(H, W)`` or ``(H, W, C)``, dtype unchanged.

``gdal_info`` reads what rasterio knows of a file (any format GDAL opens, TIFF
and PNG included): its size, bands and dtype, its georeferencing (CRS and
affine transform) and whether its bands carry masks (nodata values, alpha,
internal masks). The ``orthomosaic`` world uses it for georeferencing, for
nodata from the file's metadata, and to read large rasters window by window
(``novelmap.geo.windowed``).

``alignment_problem`` compares a companion raster's georeferencing (a label
raster's) with its image's: the same CRS (rasterio's CRS equality), the same
pixel grid (every corner of the image within ``ALIGN_TOLERANCE_PX`` of a pixel
under both transforms); a raster without a geotransform is taken by position.

``raster_header`` tells the shape and dtype ``read_raster`` will return without
reading pixels: the TIFF's first series from its tags, a PNG's IHDR (and
whether a tRNS chunk adds alpha, as OpenCV does), a JPEG's SOF marker. Files
whose content the header parser does not know (a BMP renamed .png, a 12-bit
JPEG) are decoded whole, so the answer is always OpenCV's own.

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

import functools
import math
import os
import re
import shlex
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from novelmap.api import UserError

Normalise = Literal["dtype", "percentile", "fixed"]

READERS = {".tif": "tiff", ".tiff": "tiff", ".png": "opencv", ".jpg": "opencv", ".jpeg": "opencv"}
#: Further suffixes read through rasterio, with the GDAL driver each needs;
#: those whose driver this GDAL build lacks are unreadable (``readers``).
GDAL_SUFFIXES = {
    ".vrt": "VRT",
    ".img": "HFA",
    ".jp2": "JP2OpenJPEG",
    ".j2k": "JP2OpenJPEG",
    ".ecw": "ECW",
    ".sid": "MrSID",
    ".ntf": "NITF",
    ".mrf": "MRF",
    ".pix": "PCIDSK",
    ".ers": "ERS",
}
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


@dataclass(frozen=True)
class RasterHeader:
    """What ``read_raster`` will return, known from the file's header alone."""

    shape: tuple[int, ...]  # (H, W) or (H, W, C), as read_raster returns it
    dtype: np.dtype

    @property
    def bands(self) -> int:
        """Band count once ``as_bands`` has made the raster ``(H, W, C)``."""
        return 1 if len(self.shape) == 2 else self.shape[2]


@functools.cache
def readers() -> dict[str, str]:
    """Suffix -> reader (``tiff``, ``opencv`` or ``gdal``) of every readable format."""
    out = dict(READERS)
    try:
        import rasterio
        import rasterio.drivers

        with rasterio.Env() as env:
            drivers = set(env.drivers())
    except Exception:  # no usable GDAL: the fixed readers only
        drivers = set()
    out.update({s: "gdal" for s, driver in GDAL_SUFFIXES.items() if driver in drivers})
    return out


def _reader(path: str | Path, what: str) -> tuple[Path, str]:
    p = check_file(path, what)
    reader = READERS.get(p.suffix.lower())  # the fixed readers need no GDAL
    if reader is None:
        known = readers()
        reader = known.get(p.suffix.lower())
    if reader is None:
        found = f"'{p.suffix}'" if p.suffix else "no suffix"
        raise UserError(
            f"{what}: {p} has an unreadable format ({found}); expected one of "
            + ", ".join(sorted(known))
        )
    return p, reader


def reader_of(path: str | Path, what: str) -> str:
    """``tiff``, ``opencv`` or ``gdal``: how ``read_raster`` reads ``path``."""
    return _reader(path, what)[1]


def read_raster(path: str | Path, what: str) -> np.ndarray:
    """The raster at ``path`` as ``(H, W)`` or ``(H, W, C)``; ``what`` names it in errors."""
    p, reader = _reader(path, what)
    if reader == "gdal":
        return _read_gdal(p, what)
    return _read_tiff(p, what) if reader == "tiff" else _read_opencv(p, what)


def raster_header(path: str | Path, what: str) -> RasterHeader:
    """Shape and dtype of the raster at ``path`` as ``read_raster`` would return
    them, from the header only (see the module docstring); the same errors for
    missing files, unknown suffixes and unreadable headers."""
    p, reader = _reader(path, what)
    if reader == "tiff":
        return _tiff_header(p, what)
    if reader == "gdal":
        geo = _open_info(p, what)
        h, w, c = geo.shape
        return RasterHeader((h, w) if c == 1 else (h, w, c), geo.dtype)
    with p.open("rb") as f:
        head = f.read(8)
        f.seek(0)
        kind = "PNG" if head == _PNG_SIGNATURE else "JPEG" if head[:2] == b"\xff\xd8" else None
        try:
            header = {"PNG": _png_header, "JPEG": _jpeg_header}[kind](f) if kind else None
        except struct.error:  # the file ends inside its header
            raise UserError(f"{what}: {p} is cut short: its {kind} header is incomplete") from None
    if header is None:  # content the parsers do not know: let OpenCV decide
        data = _read_opencv(p, what)
        return RasterHeader(tuple(data.shape), data.dtype)
    _check_opencv_size(p, what, header.shape)
    return header


def _tiff_layout(
    shape: tuple[int, ...], axes: str, p: Path, what: str
) -> tuple[list[int], list[int]]:
    """Which axes of a TIFF series stay (axes of length 1 go, Y and X stay) and
    their order as ``(H, W)`` or ``(H, W, C)``: at most one band axis, moved last."""
    if "Y" not in axes or "X" not in axes:
        raise UserError(f"{what}: {p} has axes {axes!r}; expected an image with Y and X axes")
    keep = [i for i, a in enumerate(axes) if a in "YX" or shape[i] > 1]
    kept = "".join(axes[i] for i in keep)
    extra = [a for a in kept if a not in "YX"]
    if len(extra) > 1 or (extra and extra[0] not in _BAND_AXES):
        raise UserError(
            f"{what}: {p} has axes {kept!r} with shape {tuple(shape[i] for i in keep)}; "
            "expected Y, X and at most one band axis"
        )
    order = [kept.index("Y"), kept.index("X")] + ([kept.index(extra[0])] if extra else [])
    return keep, order


def _tiff_header(p: Path, what: str) -> RasterHeader:
    import tifffile

    try:
        with tifffile.TiffFile(p) as tif:
            series = tif.series[0]
            shape, axes, dtype = tuple(int(n) for n in series.shape), series.axes, series.dtype
    except Exception as exc:  # tifffile raises many types for broken files
        raise UserError(f"{what}: cannot read {p} as TIFF ({type(exc).__name__}: {exc})") from exc
    if dtype is None:
        raise UserError(f"{what}: cannot read {p} as TIFF (its samples have no numpy type)")
    keep, order = _tiff_layout(shape, axes, p, what)
    kept = [shape[i] for i in keep]
    return RasterHeader(tuple(kept[i] for i in order), np.dtype(dtype))


def _read_tiff(p: Path, what: str) -> np.ndarray:
    import tifffile

    try:
        with tifffile.TiffFile(p) as tif:
            series = tif.series[0]
            axes, data = series.axes, series.asarray()
    except Exception as exc:  # tifffile raises many types for broken files
        raise UserError(f"{what}: cannot read {p} as TIFF ({type(exc).__name__}: {exc})") from exc
    keep, order = _tiff_layout(data.shape, axes, p, what)
    data = data.reshape([data.shape[i] for i in keep])
    return np.ascontiguousarray(np.transpose(data, order))


@dataclass(frozen=True)
class GeoInfo:
    """What rasterio knows of a raster file without reading its pixels."""

    shape: tuple[int, int, int]  # rows, cols, bands
    dtype: np.dtype
    #: ``EPSG:n`` where the CRS is an EPSG code, else its WKT; ``None`` without one.
    crs: str | None
    #: ``(a, b, c, d, e, f)``; ``None`` when the file has no geotransform.
    transform: tuple[float, float, float, float, float, float] | None
    #: Whether some band carries a mask (a nodata value, an alpha band, an internal mask).
    masked: bool
    #: Band 1's colour table ``{value: (r, g, b)}``, if it has one.
    colormap: dict[int, tuple[int, int, int]] | None
    #: Each band's nodata value where its mask is just that value (or it has no
    #: mask: ``None``); ``None`` as a whole when some band's mask is more (an
    #: alpha band, an internal mask), which only GDAL's masks tell.
    nodata: tuple[float | None, ...] | None = None

    def agrees(self, header: RasterHeader) -> bool:
        """Whether rasterio sees the raster as ``read_raster`` does (size, bands, dtype)."""
        return (header.shape[0], header.shape[1], header.bands) == self.shape and np.dtype(
            header.dtype
        ) == self.dtype


def _crs_string(crs) -> str | None:
    if crs is None:
        return None
    try:
        if crs.is_epsg_code:
            return f"EPSG:{crs.to_epsg()}"
    except Exception:  # an odd CRS: its WKT says it all
        pass
    return crs.to_wkt()


#: A companion raster lies on its image's pixel grid when each corner of the
#: image, mapped through both transforms, lands within this share of an image
#: pixel of itself (float noise passes; a half-pixel or any real shift does not).
ALIGN_TOLERANCE_PX = 0.01

_UNITS = {"metre": " m", "meter": " m", "degree": "°", "foot": " ft", "US survey foot": " US ft"}


def _crs(text: str):
    """``text`` as a rasterio ``CRS``; ``None`` where it does not parse."""
    try:
        from rasterio.crs import CRS

        return CRS.from_user_input(text)
    except Exception:  # no rasterio, or a CRS PROJ does not know
        return None


def same_crs(a: str, b: str) -> bool:
    """Whether two CRS strings (``GeoInfo.crs``) are one CRS, by rasterio's CRS
    equality (an EPSG code equals its own WKT); their text where one does not parse."""
    if a == b:
        return True
    ca, cb = _crs(a), _crs(b)
    return ca == cb if ca is not None and cb is not None else False


def crs_label(crs: str) -> str:
    """A CRS for a message: ``EPSG:n``, or the name its WKT gives it."""
    if crs.startswith("EPSG:"):
        return crs
    m = re.match(r'\s*[A-Z_]+\s*\[\s*"([^"]*)"', crs)
    return f"'{m.group(1)}'" if m else repr(crs[:60])


def _unit(crs: str | None) -> str:
    """The suffix of a distance in ``crs``'s units: `` m``, ``°``, `` map units``."""
    c = None if crs is None else _crs(crs)
    try:
        name = c.units_factor[0] if c is not None else None
    except Exception:  # a CRS without units
        name = None
    return _UNITS.get(name, f" {name}") if name and name != "unknown" else " map units"


def _num(v: float) -> str:
    """``v`` to 6 significant digits, large values without an exponent."""
    text = f"{v:.6g}"
    if "e+" in text:
        text = f"{v:.0f}"
    return "0" if text == "-0" else text


def _apply(t: tuple[float, ...], col: float, row: float) -> tuple[float, float]:
    a, b, c, d, e, f = t[:6]
    return a * col + b * row + c, d * col + e * row + f


def _pixel_size(t: tuple[float, ...]) -> tuple[float, float]:
    """Width and height of a pixel on the ground (length of each pixel axis)."""
    a, b, _, d, e, _ = t[:6]
    return math.hypot(a, d), math.hypot(b, e)


def _warp_hint(path: str, image_path: str, image: GeoInfo, size: tuple[int, int]) -> str:
    """How to put ``path`` onto the grid of the image at ``image_path``, as one
    clause: ``rio warp --like`` (rasterio's CLI, installed with novelmap) copies
    its CRS, transform and size; ``gdalwarp`` where they fit on its command line."""
    src, like = shlex.quote(path), shlex.quote(image_path)
    out = shlex.quote(str(Path(path).with_name(Path(path).stem + "_aligned.tif")))
    rio = f"rio warp {src} {out} --like {like} --resampling nearest"
    a, b, c, d, e, f = image.transform  # type: ignore[misc]
    north_up = not b and not d and a > 0 and e < 0  # what gdalwarp -te describes
    if not north_up or (image.crs is not None and not image.crs.startswith("EPSG:")):
        return f"warp them onto it with {rio}"
    h, w = size
    srs = "" if image.crs is None else f"-t_srs {image.crs} "
    te = " ".join(f"{v:.12g}" for v in (c, f + e * h, c + a * w, f))
    return (
        f"warp them onto it with gdalwarp {srs}-te {te} -ts {w} {h} -r near {src} {out} (or {rio})"
    )


def alignment_problem(
    path: str,
    geo: GeoInfo | None,
    image_path: str,
    image_geo: GeoInfo | None,
    size: tuple[int, int],
    noun: str = "labels",
) -> str | None:
    """What keeps the raster at ``path`` off the pixel grid of the image at
    ``image_path`` (``size``: its rows, cols), as one line; ``None`` when they
    agree or either lacks a geotransform (then they are paired by position).

    CRSs are compared where both rasters have one (a world file without a
    ``.prj`` gives a transform alone, compared in the image's units); transforms
    by where each corner of the image lands under both (``ALIGN_TOLERANCE_PX``)."""
    if geo is None or image_geo is None or geo.transform is None or image_geo.transform is None:
        return None
    t, ti = geo.transform, image_geo.transform
    pw, ph = _pixel_size(ti)
    if not (pw > 0 and ph > 0):  # a degenerate image transform: nothing to compare with
        return None
    remedy = (
        f"{noun} must cover the same pixels as their image (novelmap does not resample "
        f"{noun}): {_warp_hint(path, image_path, image_geo, size)}"
    )
    if geo.crs is not None and image_geo.crs is not None and not same_crs(geo.crs, image_geo.crs):
        theirs, ours = crs_label(geo.crs), crs_label(image_geo.crs)
        if theirs == ours:
            theirs, ours = f"{theirs} (one definition)", f"{ours} (another)"
        return f"{path}: CRS {theirs}, not {image_path}'s {ours}; {remedy}"
    h, w = size
    corners = [(0, 0), (w, 0), (0, h), (w, h)]
    pixel = math.sqrt(pw * ph)

    def drift(col: float, row: float, origin: bool = True) -> float:
        """Distance, in image pixels, between where the two transforms put a corner
        (``origin=False``: their linear parts alone)."""
        (x, y), (xi, yi) = _apply(t, col, row), _apply(ti, col, row)
        if not origin:
            x, y, xi, yi = x - t[2], y - t[5], xi - ti[2], yi - ti[5]
        return math.hypot(x - xi, y - yi) / pixel

    if max(drift(c, r) for c, r in corners) <= ALIGN_TOLERANCE_PX:
        return None
    unit = _unit(image_geo.crs)
    dx, dy = t[2] - ti[2], t[5] - ti[5]
    # each direction that is off by more than the tolerance (both, where only together they are)
    big = [v > ALIGN_TOLERANCE_PX for v in (abs(dx) / pw, abs(dy) / ph)]
    if not any(big) and math.hypot(dx / pw, dy / ph) > ALIGN_TOLERANCE_PX:
        big = [dx != 0, dy != 0]
    parts = []
    if big[0]:
        parts.append(
            f"{_num(abs(dx))}{unit} ({_num(abs(dx) / pw)} px) {'east' if dx > 0 else 'west'}"
        )
    if big[1]:
        parts.append(
            f"{_num(abs(dy))}{unit} ({_num(abs(dy) / ph)} px) {'north' if dy > 0 else 'south'}"
        )
    shift = f"origin {' and '.join(parts)} of {image_path}'s" if parts else ""
    if max(drift(c, r, origin=False) for c, r in corners) <= ALIGN_TOLERANCE_PX:
        return f"{path}: {shift}; {remedy}"
    lw, lh = _pixel_size(t)
    if abs(lw - pw) * w <= ALIGN_TOLERANCE_PX * pw and abs(lh - ph) * h <= ALIGN_TOLERANCE_PX * ph:
        axes = ", ".join(_num(v) for v in (t[0], t[1], t[3], t[4]))
        image_axes = ", ".join(_num(v) for v in (ti[0], ti[1], ti[3], ti[4]))
        what = f"pixel axes (a, b, d, e) ({axes}), not {image_path}'s ({image_axes}): rotated or flipped"
    else:
        ratio = lw / pw
        times = f", {_num(ratio)} times" if abs(ratio - lh / ph) < 1e-6 else ","
        what = (
            f"pixel size {_num(lw)} x {_num(lh)}{unit}{times} {image_path}'s "
            f"{_num(pw)} x {_num(ph)}{unit}"
        )
    return f"{path}: {what}{'; ' + shift if shift else ''}; {remedy}"


def _open_info(p: Path, what: str) -> GeoInfo:
    """``GeoInfo`` of ``p``, or the one-line ``UserError`` of a file GDAL cannot open."""
    try:
        import rasterio
        from rasterio.enums import MaskFlags

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # NotGeoreferencedWarning and friends
            with rasterio.open(p) as src:
                dtypes = set(src.dtypes)
                if len(dtypes) != 1:
                    raise UserError(
                        f"{what}: {p} has bands of several types ({', '.join(sorted(dtypes))}); "
                        "expected one type for every band"
                    )
                transform = None if src.transform.is_identity else tuple(src.transform)[:6]
                flags = [list(f) for f in src.mask_flag_enums]
                masked = any(f != [MaskFlags.all_valid] for f in flags)
                by_value = all(f in ([MaskFlags.all_valid], [MaskFlags.nodata]) for f in flags)
                nodata = (
                    tuple(
                        None if f == [MaskFlags.all_valid] else float(v)
                        for f, v in zip(flags, src.nodatavals, strict=True)
                    )
                    if by_value
                    else None
                )
                try:
                    cmap = src.colormap(1)
                    colormap = {int(k): tuple(int(c) for c in v[:3]) for k, v in cmap.items()}
                except ValueError:
                    colormap = None
                return GeoInfo(
                    (int(src.height), int(src.width), int(src.count)),
                    np.dtype(dtypes.pop()),
                    _crs_string(src.crs),
                    transform,
                    masked,
                    colormap,
                    nodata,
                )
    except UserError:
        raise
    except Exception as exc:  # rasterio raises RasterioIOError and CPLE_* for broken files
        message = " ".join(str(exc).split()) or type(exc).__name__
        raise UserError(f"{what}: cannot read {p} with GDAL ({message})") from exc


def gdal_info(path: str | Path, what: str = "raster") -> GeoInfo | None:
    """``GeoInfo`` of ``path``, or ``None`` when GDAL cannot open it."""
    try:
        return _open_info(Path(path), what)
    except UserError:
        return None


def _read_gdal(p: Path, what: str) -> np.ndarray:
    import rasterio

    _open_info(p, what)  # its one-line errors first
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with rasterio.open(p) as src:
                data = src.read()
    except Exception as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        raise UserError(f"{what}: cannot read {p} with GDAL ({message})") from exc
    return data[0] if data.shape[0] == 1 else np.ascontiguousarray(np.moveaxis(data, 0, -1))


def read_masks(path: str | Path, bands: list[int], what: str) -> np.ndarray:
    """``(H, W)`` bool of a GDAL-readable file: True unless every band of ``bands``
    (1-based) is masked there (nodata value, alpha band, internal mask)."""
    import rasterio

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with rasterio.open(path) as src:
                return np.any(src.read_masks(bands) != 0, axis=0)
    except Exception as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        raise UserError(f"{what}: cannot read the masks of {path} with GDAL ({message})") from exc


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: Colour type -> channels as OpenCV's IMREAD_UNCHANGED returns them:
#: grey, RGB, palette (expanded to RGB), grey + alpha (to RGBA), RGBA.
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 4, 6: 4}


def _png_header(f) -> RasterHeader | None:
    """IHDR of a PNG, and a tRNS chunk before the image data: OpenCV adds an
    alpha channel for it to RGB and palette images (not to grey ones)."""
    f.seek(8)
    length, kind = struct.unpack(">I4s", f.read(8))
    if kind != b"IHDR" or length != 13:
        return None
    width, height, depth, colour, *_ = struct.unpack(">IIBBBBB", f.read(13))
    if colour not in _PNG_CHANNELS or depth not in (1, 2, 4, 8, 16) or not width or not height:
        return None
    f.seek(4, 1)  # IHDR's CRC
    transparent = False
    while colour in (2, 3):
        head = f.read(8)
        if len(head) < 8:
            return None  # truncated before the image data: OpenCV decides
        length, kind = struct.unpack(">I4s", head)
        if kind in (b"IDAT", b"IEND"):
            break
        if kind == b"tRNS":
            transparent = True
            break
        f.seek(length + 4, 1)
    channels = 4 if transparent else _PNG_CHANNELS[colour]
    shape = (height, width) if channels == 1 else (height, width, channels)
    return RasterHeader(shape, np.dtype(np.uint16 if depth == 16 else np.uint8))


#: Start-of-frame markers: baseline, extended, progressive, lossless, ... (not
#: DHT 0xC4, JPG 0xC8 or DAC 0xCC, which share the range).
_JPEG_SOF = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_header(f) -> RasterHeader | None:
    """Size and components from a JPEG's SOF segment. OpenCV reads grey JPEGs
    as one band and colour ones (YCbCr, and CMYK / YCCK converted) as RGB."""
    f.seek(2)
    while True:
        byte = f.read(1)
        if not byte:
            return None
        if byte != b"\xff":
            return None
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes
            marker = f.read(1)
        if not marker:
            return None
        code = marker[0]
        if code == 0x01 or 0xD0 <= code <= 0xD7:  # markers without a length
            continue
        if code in (0xD9, 0xDA):  # end of image or start of scan before any frame
            return None
        raw = f.read(2)
        if len(raw) < 2:
            return None
        (length,) = struct.unpack(">H", raw)
        if code in _JPEG_SOF:
            segment = f.read(6)
            if len(segment) < 6:
                return None
            precision, height, width, components = struct.unpack(">BHHB", segment)
            if precision != 8 or not height or not width or components not in (1, 3, 4):
                return None  # 12-bit, DNL-sized or unusual: OpenCV decides
            shape = (height, width) if components == 1 else (height, width, 3)
            return RasterHeader(shape, np.dtype(np.uint8))
        f.seek(length - 2, 1)


def _opencv_limit(name: str, default: int) -> int:
    try:
        return int(os.environ.get(name, default))
    except ValueError:
        return default


def _check_opencv_size(p: Path, what: str, shape: tuple[int, ...]) -> None:
    """OpenCV refuses images beyond its size limits (env ``OPENCV_IO_MAX_IMAGE_*``)."""
    height, width = shape[:2]
    limits = (
        ("OPENCV_IO_MAX_IMAGE_WIDTH", 1 << 20, width, "width"),
        ("OPENCV_IO_MAX_IMAGE_HEIGHT", 1 << 20, height, "height"),
        ("OPENCV_IO_MAX_IMAGE_PIXELS", 1 << 30, width * height, "pixel count"),
    )
    for env, default, value, noun in limits:
        limit = _opencv_limit(env, default)
        if value > limit:
            raise UserError(
                f"{what}: cannot read {p}: it is {width} x {height} px (width x height) and its {noun} {value} is over "
                f"OpenCV's limit {limit} (raise {env}, or store it as TIFF)"
            )


def _read_opencv(p: Path, what: str) -> np.ndarray:
    try:
        data = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # OpenCV 5 raises for images over its size limits
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise UserError(
            f"{what}: cannot read {p}: OpenCV could not decode it as "
            f"{p.suffix.lower()[1:].upper()} ({reason})"
        ) from exc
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
    check_band_choice(image.shape[2], bands, where)
    return image[..., [b - 1 for b in bands]]


def check_band_choice(n: int, bands: list[int] | None, where: str) -> int:
    """Raise if a 1-based band in ``bands`` is not among ``n``; the count kept."""
    if bands is None:
        return n
    bad = [b for b in bands if not 1 <= b <= n]
    if bad:
        raise UserError(
            f"{where}: bands {bad} do not exist; the image has {n} band{'s' if n != 1 else ''} (1..{n})"
        )
    return len(bands)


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


def check_scaling_params(mode: str, where: str, max_value: float | None = None) -> None:
    """The errors of ``fit_scaling`` that its parameters alone decide."""
    if mode not in ("dtype", "percentile", "fixed"):
        raise UserError(f"{where}: normalise must be dtype, percentile or fixed, got {mode!r}")
    if mode == "fixed" and (max_value is None or not max_value > 0):
        raise UserError(f"{where}: normalise 'fixed' needs max_value > 0, got {max_value}")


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
