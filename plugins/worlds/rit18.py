"""The ``rit18`` world: the RIT-18 multispectral orthomosaics (Kemker et al., 2018).

``rit18_data.mat`` holds ``train_data`` (7 x 9393 x 5642, uint16) and
``val_data`` (7 x 8833 x 6918) with six VNIR bands and, as band 7, the
orthomosaic mask; ``train_labels`` and ``val_labels`` (uint8, 19 classes).
One of the two flights is the survey and the other the calibration map.

* Only the variables needed are read (``variable_names=``), and MATLAB v7.3
  files (HDF5) are read band by band through h5py, whose axes are the
  reverse of MATLAB's.
* Pixels outside the mask (band 7 == 0) get the ignore label. Label 0
  "other class / image border" *inside* the mask stays a class: it is the
  paper's "other"; a merge table can send it to ``null`` (ignore) instead.
* ``describe`` (and the start of ``load``) reads only the variables'
  headers: both flights' shapes and the labels' type are checked before any
  band is read or scaled. The two flights differ in size (train 9393 x 5642,
  val 8833 x 6918); the calibration flight is kept at its own size.
* Bands are named after the Tetracam Micro-MCA6 centres given in the paper:
  1 blue (490 nm), 2 green (550), 3 red (680), 4 red edge (720), 5 NIR
  (800), 6 NIR (900).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from novelmap.api import Configurable, MapData, MapInfo, UserError, World, WorldInfo, WorldSource
from novelmap_worlds.classes import IGNORE, check_label_values, merge_lookup
from novelmap_worlds.raster import (
    Normalise,
    Scaling,
    check_bands,
    check_file,
    check_scaling_params,
    fit_scaling,
)

CLASSES: tuple[str, ...] = (
    "other",
    "road markings",
    "tree",
    "building",
    "vehicle",
    "person",
    "lifeguard chair",
    "picnic table",
    "black wood panel",
    "white wood panel",
    "orange landing pad",
    "water buoy",
    "rocks",
    "other vegetation",
    "grass",
    "sand",
    "water (lake)",
    "water (pond)",
    "asphalt",
)
BAND_NAMES = ("blue", "green", "red", "red_edge", "nir", "nir2")
N_BANDS = 7  # six spectral bands and the mask
MASK_BAND = 7

#: The paper's four classes: grass, tree, beach (sand) and everything else.
PAPER4 = {"grass": "grass", "tree": "tree", "sand": "beach", "*": "other"}
#: Six coarser classes for a harder but still learnable map.
SIX = {
    "other": "other",
    "road markings": "road",
    "vehicle": "road",
    "asphalt": "road",
    "tree": "vegetation",
    "other vegetation": "vegetation",
    "grass": "vegetation",
    "building": "building",
    "rocks": "rocks_sand",
    "sand": "rocks_sand",
    "water (lake)": "water",
    "water (pond)": "water",
    "*": "other",
}
PRESETS: dict[str, dict[str, str | None] | None] = {"paper4": PAPER4, "six": SIX, "none": None}

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


class Rit18Params(BaseModel):
    """Parameters of the ``rit18`` world."""

    model_config = ConfigDict(extra="forbid")

    path: str = Field("rit18_data.mat", description="Path to rit18_data.mat (MATLAB v5 or v7.3).")
    survey: Literal["train", "val"] = Field(
        "train", description="Flight flown by the missions; the other is the calibration map."
    )
    calibration: bool = Field(
        True, description="Also load the other flight as the calibration map."
    )
    bands: list[int] = Field(
        [1, 2, 3, 4, 5, 6],
        min_length=1,
        description="1-based spectral bands to keep (1 blue .. 6 NIR); [3, 2, 1] is RGB.",
    )
    merge: str | dict[str, str | None] = Field(
        "paper4",
        description="Class merge: 'paper4', 'six', 'none', or a table {RIT-18 class: merged name or null}.",
    )
    normalise: Normalise = Field(
        "percentile",
        description="Scaling to [0, 1]: 'percentile' per band, 'dtype' (/65535) or 'fixed' (/max_value).",
    )
    percentile: float = Field(
        99.5,
        gt=0.0,
        le=100.0,
        description="Percentile of the survey's valid pixels that maps to 1.",
    )
    max_value: float = Field(65535.0, gt=0.0, description="Divisor for normalise 'fixed'.")

    @field_validator("bands")
    @classmethod
    def _bands_in_range(cls, bands: list[int]) -> list[int]:
        return check_band_numbers(bands)


def check_band_numbers(bands: list[int]) -> list[int]:
    """``bands`` if each is a spectral band (1..6) and none repeats, else ``ValueError``."""
    bad = [b for b in bands if not 1 <= b <= len(BAND_NAMES)]
    if bad:
        raise ValueError(
            f"bands {bad} do not exist; RIT-18 has spectral bands 1..{len(BAND_NAMES)}"
        )
    if len(set(bands)) != len(bands):
        raise ValueError(f"bands {bands} repeat a band")
    return bands


def _is_hdf5(path: Path) -> bool:
    """MATLAB v7.3 files are HDF5 with a 512-byte header block in front; HDF5
    looks for its signature at 0, 512, 1024, ... and so do we (only the first few)."""
    with path.open("rb") as f:
        head = f.read(4096)
    return any(head[o : o + 8] == _HDF5_SIGNATURE for o in range(0, len(head) - 7, 512))


def _read_v5(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    import scipy.io

    try:
        found = {name for name, _, _ in scipy.io.whosmat(str(path))}
    except Exception as exc:
        raise UserError(
            f"rit18: cannot read {path} as a MATLAB file ({type(exc).__name__}: {exc})"
        ) from exc
    _check_variables(path, names, found)
    try:
        data = scipy.io.loadmat(str(path), variable_names=names)
    except Exception as exc:
        raise UserError(
            f"rit18: cannot read {path} as a MATLAB file ({type(exc).__name__}: {exc})"
        ) from exc
    return {name: data[name] for name in names}


@contextmanager
def _hdf5_errors(path: Path) -> Iterator[None]:
    """Whatever h5py raises on a broken file becomes one line naming it."""
    try:
        yield
    except UserError:
        raise
    except Exception as exc:
        raise UserError(
            f"rit18: cannot read {path} as a MATLAB v7.3 (HDF5) file ({type(exc).__name__}: {exc})"
        ) from exc


def _read_v73(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    import h5py

    with _hdf5_errors(path), h5py.File(path, "r") as f:
        found = {k for k in f if isinstance(f[k], h5py.Dataset)}
        _check_variables(path, names, found)
        # h5py sees MATLAB's column-major arrays with their axes reversed.
        return {name: np.ascontiguousarray(f[name][()].T) for name in names}


#: MATLAB classes as ``scipy.io.whosmat`` names them -> the dtype ``loadmat`` returns.
_MATLAB_DTYPES = {
    "double": "float64",
    "single": "float32",
    "logical": "bool",
    **{t: t for t in ("int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64")},
}


def _headers_v5(path: Path, names: list[str]) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shapes and dtypes of ``names`` from the variables' headers (``whosmat``
    reads each header and seeks past the data, compressed or not)."""
    import scipy.io

    try:
        found = {
            name: (tuple(int(n) for n in shape), np.dtype(_MATLAB_DTYPES.get(kind, "object")))
            for name, shape, kind in scipy.io.whosmat(str(path))
        }
    except Exception as exc:
        raise UserError(
            f"rit18: cannot read {path} as a MATLAB file ({type(exc).__name__}: {exc})"
        ) from exc
    _check_variables(path, names, set(found))
    return {name: found[name] for name in names}


def _headers_v73(path: Path, names: list[str]) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shapes (MATLAB's axis order) and dtypes of the HDF5 datasets ``names``."""
    import h5py

    with _hdf5_errors(path), h5py.File(path, "r") as f:
        found = {k for k in f if isinstance(f[k], h5py.Dataset)}
        _check_variables(path, names, found)
        return {name: (tuple(int(n) for n in f[name].shape[::-1]), f[name].dtype) for name in names}


def _check_variables(path: Path, names: list[str], found: set[str]) -> None:
    missing = [n for n in names if n not in found]
    if missing:
        raise UserError(
            f"rit18: {path} has no variable {', '.join(map(repr, missing))}; "
            f"expected train_data, train_labels, val_data, val_labels, found: {', '.join(sorted(found)) or 'none'}"
        )


def _check_flight(
    path: Path,
    names: list[str],
    data_shape: tuple[int, ...],
    labels_shape: tuple[int, ...],
    labels_dtype: np.dtype,
) -> None:
    if len(data_shape) != 3 or data_shape[0] != N_BANDS:
        raise UserError(
            f"rit18: {path} variable {names[0]} has shape {data_shape}; expected ({N_BANDS}, height, width)"
        )
    if labels_shape != data_shape[1:]:
        raise UserError(
            f"rit18: {path} variable {names[1]} has shape {labels_shape}; expected {data_shape[1:]} like {names[0]}"
        )
    if not np.issubdtype(labels_dtype, np.integer):
        raise UserError(
            f"rit18: {path} variable {names[1]} is {labels_dtype}; expected integer class ids"
        )


def flight_header(path: Path, flight: str) -> tuple[int, int]:
    """``(height, width)`` of ``flight`` from the file's variable headers, its
    variables' shapes and label dtype checked as ``read_flight`` checks them."""
    names = [f"{flight}_data", f"{flight}_labels"]
    headers = _headers_v73(path, names) if _is_hdf5(path) else _headers_v5(path, names)
    (data_shape, _), (labels_shape, labels_dtype) = headers[names[0]], headers[names[1]]
    _check_flight(path, names, data_shape, labels_shape, labels_dtype)
    return data_shape[1], data_shape[2]


def read_flight(path: Path, flight: str) -> tuple[np.ndarray, np.ndarray]:
    """``(data (7, H, W), labels (H, W))`` of ``flight`` ("train" or "val"), shapes checked."""
    names = [f"{flight}_data", f"{flight}_labels"]
    arrays = _read_v73(path, names) if _is_hdf5(path) else _read_v5(path, names)
    data, labels = arrays[names[0]], arrays[names[1]]
    _check_flight(path, names, data.shape, labels.shape, labels.dtype)
    return data, labels


class Rit18World(Configurable, WorldSource):
    """Loads RIT-18 on ``load()``; see the module docstring. Parameters as in
    ``Rit18Params``, validated at construction."""

    Params = Rit18Params

    def _merge_table(self) -> dict[str, str | None] | None:
        if isinstance(self.merge, str):
            if self.merge not in PRESETS:
                raise UserError(
                    f"rit18: unknown merge preset {self.merge!r}; expected one of {', '.join(PRESETS)} or a table"
                )
            return PRESETS[self.merge]
        return self.merge

    def _bands(self) -> list[int]:
        bands = list(self.bands or range(1, len(BAND_NAMES) + 1))
        try:
            return check_band_numbers(bands)
        except ValueError as exc:
            raise UserError(f"rit18: {exc}") from None

    def _flights(self) -> list[str]:
        other = {"train": "val", "val": "train"}
        if self.survey not in other:
            raise UserError(f"rit18: survey must be 'train' or 'val', got {self.survey!r}")
        return [self.survey] + ([other[self.survey]] if self.calibration else [])

    def _inspect(self) -> tuple[WorldInfo, np.ndarray, Path, list[int], list[str]]:
        """Everything ``load`` would reject that the parameters and the .mat
        file's variable headers decide, before any pixel is read."""
        lut, class_names = merge_lookup(CLASSES, self._merge_table(), "rit18")
        bands = self._bands()
        flights = self._flights()
        check_scaling_params(self.normalise, "rit18", self.max_value)
        path = check_file(self.path, "rit18")
        # Both flights' headers first: a bad calibration flight is reported
        # before the survey is read or scaled. Sizes may differ (RIT-18's do).
        maps = [MapInfo(*flight_header(path, flight), len(bands)) for flight in flights]
        info = WorldInfo(maps[0], class_names, maps[1] if len(maps) > 1 else None)
        return info, lut, path, bands, flights

    def describe(self) -> WorldInfo:
        """Sizes from the variables' headers (``whosmat`` for v5, dataset shapes
        for v7.3); no data is read. Label values and empty bands are left to ``load``."""
        return self._inspect()[0]

    def load(self) -> World:
        info, lut, path, bands, flights = self._inspect()
        expected = [info.survey, info.calibration]
        maps: list[MapData] = []
        scaling: Scaling | None = None
        for flight, want in zip(flights, expected, strict=False):
            where = f"rit18: {path} {flight}_data"
            data, labels = read_flight(path, flight)
            if data.shape[1:] != want.shape:
                raise UserError(
                    f"{where} has shape {data.shape} but its header said ({N_BANDS}, {want.height}, "
                    f"{want.width}); the file may be damaged or have changed"
                )
            check_label_values(
                labels, len(CLASSES), f"rit18: {path} {flight}_labels", ignore_values=()
            )
            valid = data[MASK_BAND - 1] != 0
            # Band-last view of the chosen bands; a copy, but only of those bands.
            image = np.stack([data[b - 1] for b in bands], axis=-1)
            del data
            check_bands(image, valid, where, band_numbers=bands)
            if scaling is None:  # fitted on the survey, reused for the calibration flight
                scaling = fit_scaling(
                    image, self.normalise, where, self.percentile, self.max_value, valid
                )
            # Both flights keep the same bands, so the survey's divisors fit.
            merged = lut[labels.astype(np.uint8)]
            merged[~valid] = IGNORE
            maps.append(MapData(scaling.apply(image, valid), merged))
        return World(
            survey=maps[0],
            class_names=info.class_names,
            ignore_index=IGNORE,
            calibration=maps[1] if len(maps) > 1 else None,
            band_names=tuple(BAND_NAMES[b - 1] for b in bands),
            name=f"rit18-{self.survey}",
        )
