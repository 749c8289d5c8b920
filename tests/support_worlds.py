"""Small files for the world tests: a RIT-18-shaped .mat (v5 and v7.3) and raster pairs."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import h5py
import numpy as np
import scipy.io
import tifffile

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


@lru_cache(maxsize=8)
def synthetic(seed: int = 0, size: int = 512, **params):
    """A synthetic world, cached: several tests look at the same one."""
    return SyntheticWorld(seed=seed, height=size, width=size, **params).load()
