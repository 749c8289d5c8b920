"""Helpers of ``test_hostile_inputs.py``: the tiny config, file snapshots, hostile
rasters and a test plugin whose planners, estimators and worlds break their
interfaces' contracts.

This module is also the test plugin itself: its ``novelmap_register_*`` hooks
are registered under :data:`FAULTS_PLUGIN` from distribution
:data:`FAULTS_DIST` by :func:`fault_registry`.
"""

from __future__ import annotations

import copy
import hashlib
import os
import struct
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from novelmap import hookimpl
from novelmap.interfaces import (
    Cell,
    MapInfo,
    NoveltyEstimator,
    Planner,
    WorldInfo,
    WorldSource,
)

# -- the tiny world ---------------------------------------------------------------------

#: The smallest pipeline that still trains: 4 x 4 cells of 64 px, one epoch.
TINY: dict[str, Any] = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 0}},
    "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
    "novelty": {"name": "knn", "params": {}},
    "planner": {"name": "small_lawnmower", "params": {}},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "seed": 0,
    "threads": 1,
    "output": {"dir": "run"},
}

DELETE = object()


def tiny(changes: dict[str, Any] | None = None) -> dict[str, Any]:
    """A deep copy of :data:`TINY` with dotted-path ``changes`` (``DELETE`` removes a key)."""
    data = copy.deepcopy(TINY)
    for key, value in (changes or {}).items():
        node = data
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        if value is DELETE:
            node.pop(last, None)
        else:
            node[last] = value
    return data


def dump(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False)


# -- snapshots --------------------------------------------------------------------------


def _excluded(rel: str, skip: tuple[str, ...]) -> bool:
    return any(rel == s or rel.startswith(s.rstrip("/") + "/") for s in skip)


def snapshot(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """Every path under ``root`` (relative, '/'-separated) with its kind and bytes' hash;
    paths equal to or under an entry of ``skip`` are left out."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in sorted(dirnames + filenames):
            path = Path(dirpath) / name
            rel = path.relative_to(root).as_posix()
            if _excluded(rel, skip):
                continue
            if path.is_symlink():
                out[rel] = f"link -> {os.readlink(path)}"
            elif path.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = "file " + hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def diff(before: dict[str, str], after: dict[str, str]) -> list[str]:
    lines = [f"removed {p}" for p in sorted(before.keys() - after.keys())]
    lines += [f"created {p}" for p in sorted(after.keys() - before.keys())]
    lines += [f"changed {p}" for p in sorted(before.keys() & after.keys()) if before[p] != after[p]]
    return lines


# -- rasters ----------------------------------------------------------------------------

CLASSES = ["ground", "grass", "water"]
SIZE = 256


def image_array(bands: int = 3, size: int = SIZE, seed: int = 0) -> np.ndarray:
    """A uint8 image with content in every band (no band is constant)."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (size, size, bands), dtype=np.uint8)
    return img[..., 0] if bands == 1 else img


def label_array(size: int = SIZE, n_classes: int = len(CLASSES), seed: int = 1) -> np.ndarray:
    """Blocky class ids 0..n_classes-1 (every class present)."""
    rows = (np.arange(size)[:, None] // 32 + np.arange(size)[None, :] // 32) % n_classes
    return rows.astype(np.uint8)


def write_png(path: Path, array: np.ndarray) -> Path:
    import cv2

    assert cv2.imwrite(str(path), array), path
    return path


def write_tiff(path: Path, array: np.ndarray) -> Path:
    import tifffile

    rgb = array.ndim == 3 and array.shape[2] == 3
    tifffile.imwrite(path, array, photometric="rgb" if rgb else None)
    return path


def enormous_tiff(path: Path, side: int = 1 << 30) -> Path:
    """A valid-looking grey uint8 TIFF whose header claims ``side x side`` pixels
    (1 EiB at the default) but that holds 16 bytes of data."""
    entries = [
        (256, 4, 1, side),  # ImageWidth, LONG
        (257, 4, 1, side),  # ImageLength
        (258, 3, 1, 8),  # BitsPerSample, SHORT
        (259, 3, 1, 1),  # Compression: none
        (262, 3, 1, 1),  # Photometric: BlackIsZero
        (273, 4, 1, 0),  # StripOffsets, filled in below
        (277, 3, 1, 1),  # SamplesPerPixel
        (278, 4, 1, side),  # RowsPerStrip
        (279, 4, 1, 16),  # StripByteCounts
    ]
    ifd_size = 2 + 12 * len(entries) + 4
    data_offset = 8 + ifd_size
    blob = bytearray(b"II*\x00" + struct.pack("<I", 8))
    blob += struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        if tag == 273:
            value = data_offset
        if typ == 3:
            blob += struct.pack("<HHIHH", tag, typ, count, value, 0)
        else:
            blob += struct.pack("<HHII", tag, typ, count, value)
    blob += struct.pack("<I", 0)
    blob += bytes(16)
    path.write_bytes(bytes(blob))
    return path


def orthomosaic_params(tmp: Path, **changes: Any) -> dict[str, Any]:
    """Write a good survey pair (``img.png``, ``lab.png``) under ``tmp``; the world's params."""
    img = tmp / "img.png"
    lab = tmp / "lab.png"
    if not img.exists():
        write_png(img, image_array())
        write_png(lab, label_array())
    params: dict[str, Any] = {"image": "img.png", "labels": "lab.png", "class_names": CLASSES}
    params.update(changes)
    return {k: v for k, v in params.items() if v is not DELETE}


# -- the fault plugin -------------------------------------------------------------------

FAULTS_PLUGIN = "hostile_fakes"
FAULTS_DIST = "novelmap-hostile-fakes"


def label(kind: str, name: str) -> str:
    return f"{kind} plugin '{name}' (distribution '{FAULTS_DIST}')"


class _Walker(Planner):
    """Base of the fault planners: remembers the current cell."""

    def reset(self, spec) -> None:
        self.cell = Cell(*spec.start)


class LeavesGrid(_Walker):
    """Flies north until it is off the map."""

    def step(self, observation):
        self.cell = Cell(self.cell.row - 1, self.cell.col)
        return self.cell


class ReturnsString(_Walker):
    def step(self, observation):
        return "north"


class RaisesInStep(_Walker):
    def step(self, observation):
        raise RuntimeError("no idea where to go")


class RaisesInReset(Planner):
    def reset(self, spec) -> None:
        raise KeyError("alpha")

    def step(self, observation):  # pragma: no cover - never reached
        return None


class UnsavableState(_Walker):
    """Flies nothing (ends at home at once) and keeps a state no JSON can hold."""

    def step(self, observation):
        return None

    def state_dict(self) -> dict:
        return {"when": object()}


class _Estimator(NoveltyEstimator):
    def fit(self, pool, segmenter, *, seed):
        return self

    def heat(self, n: int) -> np.ndarray:
        return np.random.default_rng(0).random((n, 8, 8)).astype(np.float32)


class WrongShape(_Estimator):
    def score(self, images, cells):
        return np.zeros((len(images), 64), np.float32)


class ReturnsInf(_Estimator):
    def score(self, images, cells):
        heat = self.heat(len(images))
        heat[..., 0, 0] = np.inf
        return heat


class AllNaN(_Estimator):
    def score(self, images, cells):
        return np.full((len(images), 8, 8), np.nan, np.float32)


class FitRaises(_Estimator):
    def fit(self, pool, segmenter, *, seed):
        raise ZeroDivisionError("empty pool statistics")

    def score(self, images, cells):  # pragma: no cover - never reached
        return self.heat(len(images))


def _synthetic(size: int = SIZE):
    from novelmap_worlds.synthetic import SyntheticWorld

    return SyntheticWorld(height=size, width=size, seed=0)


class LoadRaises(WorldSource):
    def load(self):
        raise ValueError("raster band 7 out of range")


class DescribeLies(WorldSource):
    """Announces a 512 x 512 map, loads a 256 x 256 one."""

    def describe(self) -> WorldInfo:
        real = _synthetic().describe()
        return WorldInfo(
            MapInfo(2 * SIZE, 2 * SIZE, real.survey.bands),
            real.class_names,
            real.calibration,
            real.test,
        )

    def load(self):
        return _synthetic().load()


class DescribeReturnsDict(WorldSource):
    def describe(self):
        return {"height": SIZE, "width": SIZE}

    def load(self):  # pragma: no cover - never reached
        return _synthetic().load()


class LoadReturnsNone(WorldSource):
    def describe(self) -> WorldInfo:
        return _synthetic().describe()

    def load(self):
        return None


FAULT_PLANNERS = {
    "leaves_grid": LeavesGrid,
    "returns_string": ReturnsString,
    "raises_in_step": RaisesInStep,
    "raises_in_reset": RaisesInReset,
    "unsavable_state": UnsavableState,
}
FAULT_ESTIMATORS = {
    "wrong_shape": WrongShape,
    "returns_inf": ReturnsInf,
    "all_nan": AllNaN,
    "fit_raises": FitRaises,
}
FAULT_WORLDS = {
    "load_raises": LoadRaises,
    "describe_lies": DescribeLies,
    "describe_returns_dict": DescribeReturnsDict,
    "load_returns_none": LoadReturnsNone,
}


@hookimpl
def novelmap_register_planners(register) -> None:
    for name, cls in FAULT_PLANNERS.items():
        register(name, cls, description="hostile test planner")


@hookimpl
def novelmap_register_novelty(register) -> None:
    for name, cls in FAULT_ESTIMATORS.items():
        register(name, cls, description="hostile test estimator")


@hookimpl
def novelmap_register_worlds(register) -> None:
    for name, cls in FAULT_WORLDS.items():
        register(name, cls, description="hostile test world")


_REGISTRY = None


def fault_registry():
    """The built-in plugins plus this module's, as a ``Registry`` (built once)."""
    global _REGISTRY
    if _REGISTRY is None:
        from novelmap.registry import Registry, make_plugin_manager

        pm, provided_by = make_plugin_manager(autoload=False)
        pm.register(sys.modules[__name__], name=FAULTS_PLUGIN)
        _REGISTRY = Registry(pm, {**provided_by, FAULTS_PLUGIN: FAULTS_DIST})
    return _REGISTRY
