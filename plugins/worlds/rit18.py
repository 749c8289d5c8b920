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
* Bands are named after the Tetracam Micro-MCA6 centres given in the paper:
  1 blue (490 nm), 2 green (550), 3 red (680), 4 red edge (720), 5 NIR
  (800), 6 NIR (900).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from novelmap.errors import UserError
from novelmap.interfaces import MapData, World, WorldSource
from novelmap_worlds.classes import IGNORE, check_label_values, merge_lookup
from novelmap_worlds.raster import Normalise, Scaling, check_bands, check_file, fit_scaling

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


def _read_v73(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            found = {k for k in f if isinstance(f[k], h5py.Dataset)}
            _check_variables(path, names, found)
            # h5py sees MATLAB's column-major arrays with their axes reversed.
            return {name: np.ascontiguousarray(f[name][()].T) for name in names}
    except UserError:
        raise
    except Exception as exc:
        raise UserError(
            f"rit18: cannot read {path} as a MATLAB v7.3 (HDF5) file ({type(exc).__name__}: {exc})"
        ) from exc


def _check_variables(path: Path, names: list[str], found: set[str]) -> None:
    missing = [n for n in names if n not in found]
    if missing:
        raise UserError(
            f"rit18: {path} has no variable {', '.join(map(repr, missing))}; "
            f"expected train_data, train_labels, val_data, val_labels, found: {', '.join(sorted(found)) or 'none'}"
        )


def read_flight(path: Path, flight: str) -> tuple[np.ndarray, np.ndarray]:
    """``(data (7, H, W), labels (H, W))`` of ``flight`` ("train" or "val"), shapes checked."""
    names = [f"{flight}_data", f"{flight}_labels"]
    arrays = _read_v73(path, names) if _is_hdf5(path) else _read_v5(path, names)
    data, labels = arrays[names[0]], arrays[names[1]]
    if data.ndim != 3 or data.shape[0] != N_BANDS:
        raise UserError(
            f"rit18: {path} variable {names[0]} has shape {data.shape}; expected ({N_BANDS}, height, width)"
        )
    if labels.shape != data.shape[1:]:
        raise UserError(
            f"rit18: {path} variable {names[1]} has shape {labels.shape}; expected {data.shape[1:]} like {names[0]}"
        )
    if not np.issubdtype(labels.dtype, np.integer):
        raise UserError(
            f"rit18: {path} variable {names[1]} is {labels.dtype}; expected integer class ids"
        )
    return data, labels


class Rit18World(WorldSource):
    """Loads RIT-18 on ``load()``; see the module docstring."""

    def __init__(
        self,
        path: str = "rit18_data.mat",
        survey: str = "train",
        calibration: bool = True,
        bands: list[int] | None = None,
        merge: str | dict[str, str | None] = "paper4",
        normalise: Normalise = "percentile",
        percentile: float = 99.5,
        max_value: float = 65535.0,
    ) -> None:
        self.path = path
        self.survey = survey
        self.calibration = calibration
        self.bands = bands
        self.merge = merge
        self.normalise = normalise
        self.percentile = percentile
        self.max_value = max_value

    def _merge_table(self) -> dict[str, str | None] | None:
        if isinstance(self.merge, str):
            if self.merge not in PRESETS:
                raise UserError(
                    f"rit18: unknown merge preset {self.merge!r}; expected one of {', '.join(PRESETS)} or a table"
                )
            return PRESETS[self.merge]
        return self.merge

    def load(self) -> World:
        lut, class_names = merge_lookup(CLASSES, self._merge_table(), "rit18")
        path = check_file(self.path, "rit18")
        bands = list(self.bands or range(1, len(BAND_NAMES) + 1))
        flights = [self.survey] + (
            [{"train": "val", "val": "train"}[self.survey]] if self.calibration else []
        )
        maps: list[MapData] = []
        scaling: Scaling | None = None
        for flight in flights:
            where = f"rit18: {path} {flight}_data"
            data, labels = read_flight(path, flight)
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
            merged = lut[labels.astype(np.uint8)]
            merged[~valid] = IGNORE
            maps.append(MapData(scaling.apply(image, valid), merged))
        return World(
            survey=maps[0],
            class_names=class_names,
            ignore_index=IGNORE,
            calibration=maps[1] if len(maps) > 1 else None,
            band_names=tuple(BAND_NAMES[b - 1] for b in bands),
            name=f"rit18-{self.survey}",
        )
