"""Small files for the world tests: a RIT-18-shaped .mat (v5 and v7.3), raster pairs,
PNGs of every colour type written byte by byte, and files whose headers claim huge maps;
label maps of three classes in vertical thirds, and the orthomosaic world of some params."""

from __future__ import annotations

import struct
import zlib
from functools import lru_cache
from pathlib import Path

import cv2
import h5py
import numpy as np
import scipy.io
import tifffile

from novelmap_worlds.orthomosaic import OrthomosaicParams, OrthomosaicWorld
from novelmap_worlds.synthetic import SyntheticWorld

RIT18_SHAPE = (300, 260)  # rows, cols of the small train flight
RIT18_VAL_SHAPE = (280, 240)


def rit18_arrays(shape: tuple[int, int], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(data (7, H, W) uint16, labels (H, W) uint8)`` like RIT-18's.

    Band ``b`` (1-based) of pixel ``(y, x)`` is ``1000 * b + (y + x) % 500``
    inside the mask, so tests can check band order and scaling by hand;
    the mask (band 7) is 0 on the left 20 columns, like the border of the
    real orthomosaics. Labels cycle through all 19 classes in vertical strips.
    """
    h, w = shape
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    data = np.zeros((7, h, w), np.uint16)
    for b in range(6):
        data[b] = 1000 * (b + 1) + (yy + xx) % 500
    data[6] = 1
    data[6, :, :20] = 0
    data[:6, :, :20] = 0
    labels = ((xx // 10) % 19).astype(np.uint8)
    labels[rng.random((h, w)) < 0.01] = 14  # a little grass everywhere
    return data, labels


def write_rit18_v5(path: Path, seed: int = 0) -> dict[str, np.ndarray]:
    """A MATLAB v5 file with RIT-18's variable names, dtypes and axis order."""
    train_data, train_labels = rit18_arrays(RIT18_SHAPE, seed)
    val_data, val_labels = rit18_arrays(RIT18_VAL_SHAPE, seed + 1)
    val_data[:6] = val_data[:6] // 2  # the other flight is darker
    val_data[:6, :, :20] = 0
    arrays = {
        "train_data": train_data,
        "train_labels": train_labels,
        "val_data": val_data,
        "val_labels": val_labels,
        "band_centers": np.array([490, 550, 680, 720, 800, 900], np.float64),
        "sensor": np.array(["Tetracam Micro-MCA6"]),
    }
    scipy.io.savemat(str(path), arrays)
    return arrays


def write_rit18_v73(path: Path, seed: int = 0) -> dict[str, np.ndarray]:
    """A MATLAB v7.3 file: HDF5 behind a 512-byte MATLAB header, axes reversed."""
    train_data, train_labels = rit18_arrays(RIT18_SHAPE, seed)
    val_data, val_labels = rit18_arrays(RIT18_VAL_SHAPE, seed + 1)
    arrays = {
        "train_data": train_data,
        "train_labels": train_labels,
        "val_data": val_data,
        "val_labels": val_labels,
    }
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, a in arrays.items():
            f.create_dataset(name, data=a.T)  # MATLAB is column-major
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: test HDF5 schema 1.00 ."
    with open(path, "r+b") as f:
        f.write(header.ljust(512, b" "))
    return arrays


def write_png(path: Path, array: np.ndarray) -> None:
    """Write an RGB(A) or single-band array as PNG (OpenCV wants BGR)."""
    if array.ndim == 3 and array.shape[2] == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    elif array.ndim == 3 and array.shape[2] == 4:
        array = cv2.cvtColor(array, cv2.COLOR_RGBA2BGRA)
    assert cv2.imwrite(str(path), array)


def write_tiff(path: Path, array: np.ndarray, planar: bool = False) -> None:
    """Write a TIFF, bands last (contig) or first (``planar``)."""
    if planar:
        tifffile.imwrite(
            path, np.moveaxis(array, -1, 0), photometric="minisblack", planarconfig="separate"
        )
    else:
        tifffile.imwrite(
            path,
            array,
            photometric="rgb" if array.ndim == 3 and array.shape[2] == 3 else "minisblack",
        )


def ramp_image(shape: tuple[int, int], bands: int, dtype=np.uint8) -> np.ndarray:
    """Band ``b`` holds ``(x + 3 * b) % 200 + y % 50`` (never constant), as ``dtype``."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([((xx + 3 * b) % 200 + yy % 50) for b in range(bands)], axis=-1).astype(dtype)


#: The classes of :func:`class_thirds` (ids 0, 1, 2).
THIRDS_NAMES = ["other", "grass", "water"]


def class_thirds(shape: tuple[int, int], unlabelled_row: int | None = None) -> np.ndarray:
    """Class ids 0 / 1 / 2 in vertical thirds (uint8); 255 (unlabelled) in ``unlabelled_row``."""
    ids = np.zeros(shape, np.uint8)
    ids[:, shape[1] // 3 :] = 1
    ids[:, 2 * shape[1] // 3 :] = 2
    if unlabelled_row is not None:
        ids[unlabelled_row] = 255
    return ids


def ortho_world(**params) -> OrthomosaicWorld:
    """The orthomosaic world of ``params``, checked as a config's params are."""
    return OrthomosaicWorld(**OrthomosaicParams(**params).model_dump())


@lru_cache(maxsize=8)
def synthetic(seed: int = 0, size: int = 512, **params):
    """A synthetic world, cached: several tests look at the same one."""
    return SyntheticWorld(seed=seed, height=size, width=size, **params).load()


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def write_png_raw(
    path: Path,
    pixels: np.ndarray,
    colour_type: int,
    depth: int = 8,
    trns: bytes | None = None,
    palette: bytes | None = None,
) -> None:
    """A PNG written chunk by chunk, for colour types and chunks OpenCV cannot
    write: ``pixels`` ``(H, W)`` or ``(H, W, C)`` of samples (bit depth 1, 8 or
    16), an optional PLTE (``palette``, RGB triples) and tRNS (``trns``)."""
    h, w = pixels.shape[:2]
    samples = pixels.reshape(h, w, -1)
    if depth == 16:
        rows = samples.astype(">u2").reshape(h, -1).view(np.uint8).reshape(h, -1)
    elif depth == 8:
        rows = samples.astype(np.uint8).reshape(h, -1)
    else:
        assert depth == 1 and samples.shape[2] == 1
        rows = np.packbits(samples.reshape(h, w).astype(bool), axis=1)
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)  # filter 0 per row
    out = b"\x89PNG\r\n\x1a\n" + _png_chunk(
        b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour_type, 0, 0, 0)
    )
    if palette is not None:
        out += _png_chunk(b"PLTE", palette)
    if trns is not None:
        out += _png_chunk(b"tRNS", trns)
    out += _png_chunk(b"IDAT", zlib.compress(raw)) + _png_chunk(b"IEND", b"")
    Path(path).write_bytes(out)


def write_png_header(path: Path, height: int, width: int, colour_type: int = 2) -> None:
    """A PNG whose IHDR claims ``height`` x ``width`` px, with almost no image data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour_type, 0, 0, 0)
    body = _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", zlib.compress(b"\x00" * 16))
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + body + _png_chunk(b"IEND", b""))


def write_huge_tiff(path: Path, height: int, width: int, bands: int = 3, dtype=np.uint8) -> None:
    """A TIFF whose tags claim ``height`` x ``width`` px in one strip; the file
    holds 8 x 8 px. Reading its pixels would need height * width * bands bytes."""
    tiny = np.zeros((8, 8, bands) if bands > 1 else (8, 8), dtype)
    photometric = "rgb" if bands == 3 else "minisblack"
    tifffile.imwrite(path, tiny, photometric=photometric, metadata=None)
    with tifffile.TiffFile(path) as tif:
        tags, order = tif.pages[0].tags, tif.byteorder
        patches = [
            (tags[name].valueoffset, value)
            for name, value in (
                ("ImageWidth", width),
                ("ImageLength", height),
                ("RowsPerStrip", height),
            )
        ]
        assert all(tags[name].dtype == 4 for name in ("ImageWidth", "ImageLength", "RowsPerStrip"))
    with open(path, "r+b") as f:
        for offset, value in patches:
            f.seek(offset)
            f.write(struct.pack(order + "I", value))


#: The georeferencing of the GeoTIFFs the tests write: UTM zone 40N (Dubai), 5 cm pixels.
GEO_CRS = "EPSG:32640"
GEO_TRANSFORM = (0.05, 0.0, 326_000.0, 0.0, -0.05, 2_786_000.0)


def write_geotiff(
    path: Path,
    array: np.ndarray,
    *,
    nodata: float | None = None,
    crs: str | None = GEO_CRS,
    transform: tuple[float, ...] | None = GEO_TRANSFORM,
    block: int = 64,
    colormap: dict[int, tuple[int, int, int]] | None = None,
    driver: str = "GTiff",
) -> Path:
    """Write ``array`` (``(H, W)`` or ``(H, W, C)``, bands last) with rasterio:
    tiled, deflate-compressed, with a CRS, an affine transform and a nodata value."""
    import rasterio
    from affine import Affine

    data = array[None] if array.ndim == 2 else np.moveaxis(array, -1, 0)
    profile = {
        "driver": driver,
        "height": data.shape[1],
        "width": data.shape[2],
        "count": data.shape[0],
        "dtype": data.dtype.name,
        "nodata": nodata,
    }
    if crs is not None:
        profile["crs"] = crs
    if transform is not None:
        profile["transform"] = Affine(*transform)
    if driver == "GTiff":
        profile.update(tiled=True, blockxsize=block, blockysize=block, compress="deflate")
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(data)
        if colormap is not None:
            dst.write_colormap(1, {k: (*v, 255) for k, v in colormap.items()})
    return path
