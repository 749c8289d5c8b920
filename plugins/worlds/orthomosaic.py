"""The ``orthomosaic`` world: any image raster with a label raster.

Images: TIFF / GeoTIFF, PNG or JPEG, any band count, uint8 / uint16 / float
(see ``novelmap_worlds.raster`` for reading and scaling). Labels: either
integer class ids (a single-band raster; ids listed in ``ignore_values`` mean
"unlabelled") or an RGB colour-coded mask with a ``colours`` table from class
name to colour. An optional calibration pair (image + labels) of the same
site at another time, and an optional test pair, are read the same way and
scaled with the survey's scaling. They may differ in size from the survey (each
is kept as it is) but must have as many bands as the survey.

``describe`` and the start of ``load`` check everything the rasters' headers
decide (files, formats, sizes, band choice, label layout, matching bands)
before any pixel is read, so that no map is scaled or decoded in vain.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.errors import UserError
from novelmap.interfaces import MapData, MapInfo, World, WorldInfo, WorldSource
from novelmap_worlds.classes import IGNORE, check_label_values, merge_lookup
from novelmap_worlds.raster import (
    Normalise,
    Scaling,
    as_bands,
    check_band_choice,
    check_bands,
    check_scaling_params,
    fit_scaling,
    raster_header,
    read_raster,
    select_bands,
)

Colour = str | tuple[int, int, int]


class OrthomosaicParams(BaseModel):
    """Parameters of the ``orthomosaic`` world."""

    model_config = ConfigDict(extra="forbid")

    image: str | None = Field(
        None, description="Survey image raster (.tif, .tiff, .png, .jpg, .jpeg); required."
    )
    labels: str | None = Field(
        None, description="Survey label raster: class ids, or an RGB mask with `colours`; required."
    )
    class_names: list[str] = Field(
        [], description="Class names in id order (id 0 first); required."
    )
    colours: dict[str, Colour] | None = Field(
        None,
        description="RGB mask colours per class name, '#rrggbb' or [r, g, b]; labels are then read as a colour mask.",
    )
    ignore_colours: list[Colour] = Field(
        [], description="Mask colours that mean unlabelled (ignore)."
    )
    ignore_values: list[int] = Field([255], description="Label ids that mean unlabelled (ignore).")
    merge: dict[str, str | None] | None = Field(
        None, description="Class merge table {class: merged name or null}; '*' stands for the rest."
    )
    bands: list[int] | None = Field(
        None, description="1-based bands to keep, in order (default: all)."
    )
    band_names: list[str] | None = Field(
        None, description="Names of the kept bands (default: red, green, blue for 3 bands)."
    )
    normalise: Normalise = Field(
        "dtype",
        description="Scaling to [0, 1]: 'dtype' (by type max), 'percentile' per band or 'fixed'.",
    )
    percentile: float = Field(
        99.5, gt=0.0, le=100.0, description="Percentile of the survey's pixels that maps to 1."
    )
    max_value: float | None = Field(None, gt=0.0, description="Divisor for normalise 'fixed'.")
    nodata: float | None = Field(
        None,
        description="Image value (in every band) that marks no data; those pixels are ignored.",
    )
    calibration_image: str | None = Field(
        None, description="Calibration image (same site, another time); optional."
    )
    calibration_labels: str | None = Field(
        None, description="Calibration labels; required with calibration_image."
    )
    test_image: str | None = Field(None, description="Held-out test image; optional.")
    test_labels: str | None = Field(None, description="Test labels; required with test_image.")
    name: str | None = Field(None, description="World name (default: the image file's stem).")


def parse_colour(colour: Colour, where: str) -> tuple[int, int, int]:
    """``'#rrggbb'`` or ``[r, g, b]`` (0..255) to a tuple."""
    if isinstance(colour, str):
        text = colour.strip().lstrip("#")
        if len(text) != 6:
            raise UserError(f"{where}: colour {colour!r} is not '#rrggbb'")
        try:
            return int(text[0:2], 16), int(text[2:4], 16), int(text[4:6], 16)
        except ValueError:
            raise UserError(f"{where}: colour {colour!r} is not '#rrggbb'") from None
    rgb = tuple(int(c) for c in colour)
    if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
        raise UserError(f"{where}: colour {list(colour)} is not three values in 0..255")
    return rgb  # type: ignore[return-value]


def _pack(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 colours to one int32 key each."""
    rgb = rgb.astype(np.int32)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def colour_table(
    class_names: list[str],
    colours: dict[str, Colour],
    ignore_colours: list[Colour],
    where: str,
) -> dict[tuple[int, int, int], int]:
    """``{(r, g, b): class id or IGNORE}``; colours naming unknown classes or
    malformed colours are errors."""
    unknown_names = [n for n in colours if n not in class_names]
    if unknown_names:
        raise UserError(
            f"{where}: colours name {', '.join(map(repr, unknown_names))}, not among class_names ({', '.join(class_names)})"
        )
    table = {parse_colour(c, where): class_names.index(n) for n, c in colours.items()}
    for c in ignore_colours:
        table[parse_colour(c, where)] = IGNORE
    return table


def check_colour_mask_layout(shape: tuple[int, ...], dtype: np.dtype, where: str) -> None:
    """A colour mask is ``(H, W, 3 or 4)`` uint8 (checked on a header or an array)."""
    if len(shape) != 3 or shape[2] not in (3, 4):
        raise UserError(f"{where}: a colour mask needs 3 or 4 channels, found shape {shape}")
    if dtype != np.uint8:
        raise UserError(f"{where}: a colour mask needs 8-bit channels, found {dtype}")


def check_class_id_layout(shape: tuple[int, ...], dtype: np.dtype, where: str) -> None:
    """Class ids are one band of integers or integral floats (header or array)."""
    if len(shape) == 3 and shape[2] == 1:
        shape = shape[:2]
    if len(shape) != 2:
        raise UserError(
            f"{where}: labels have shape {shape}; expected one band of class ids, "
            "or give a colours table to read an RGB colour mask"
        )
    if not (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
        raise UserError(f"{where}: labels are {dtype}; expected integer class ids")


def decode_colour_mask(
    mask: np.ndarray,
    class_names: list[str],
    colours: dict[str, Colour],
    ignore_colours: list[Colour],
    where: str,
) -> np.ndarray:
    """Class ids (uint8) of an RGB(A) colour mask; an unlisted colour is an error."""
    table = colour_table(class_names, colours, ignore_colours, where)
    check_colour_mask_layout(mask.shape, mask.dtype, where)
    keys = np.array([(r << 16) | (g << 8) | b for r, g, b in table], np.int32)
    values = np.array(list(table.values()), np.uint8)
    order = np.argsort(keys)
    keys, values = keys[order], values[order]
    packed = _pack(mask[..., :3])
    idx = np.clip(np.searchsorted(keys, packed), 0, len(keys) - 1)
    known = keys[idx] == packed
    if not known.all():
        rows, cols = np.nonzero(~known)
        r, g, b = (int(v) for v in mask[rows[0], cols[0], :3])
        raise UserError(
            f"{where}: colour ({r}, {g}, {b}) (#{r:02x}{g:02x}{b:02x}) at row {rows[0]}, col {cols[0]} "
            f"is not in the colour table ({rows.size} pixels with unknown colours); "
            f"expected one of: {', '.join(f'{n}={c}' for n, c in colours.items())}"
        )
    return values[idx]


def read_class_ids(labels: np.ndarray, where: str) -> np.ndarray:
    """A single-band label raster as integer ids (integral floats are accepted)."""
    check_class_id_layout(labels.shape, labels.dtype, where)
    if labels.ndim == 3:
        labels = labels[..., 0]
    if np.issubdtype(labels.dtype, np.integer):
        return labels
    if not np.all(np.isfinite(labels)) or not np.all(labels == np.round(labels)):
        raise UserError(
            f"{where}: {labels.dtype} labels hold non-integer values; expected integer class ids"
        )
    return labels.astype(np.int64)


class OrthomosaicWorld(WorldSource):
    """Reads an image and label raster pair (and optional calibration / test pairs)."""

    def __init__(
        self,
        image: str | None = None,
        labels: str | None = None,
        class_names: list[str] | None = None,
        colours: dict[str, Colour] | None = None,
        ignore_colours: list[Colour] | None = None,
        ignore_values: list[int] | None = None,
        merge: dict[str, str | None] | None = None,
        bands: list[int] | None = None,
        band_names: list[str] | None = None,
        normalise: Normalise = "dtype",
        percentile: float = 99.5,
        max_value: float | None = None,
        nodata: float | None = None,
        calibration_image: str | None = None,
        calibration_labels: str | None = None,
        test_image: str | None = None,
        test_labels: str | None = None,
        name: str | None = None,
    ) -> None:
        self.image = image
        self.labels = labels
        self.class_names = class_names
        self.colours = colours
        self.ignore_colours = ignore_colours
        self.ignore_values = [255] if ignore_values is None else ignore_values
        self.merge = merge
        self.bands = bands
        self.band_names = band_names
        self.normalise = normalise
        self.percentile = percentile
        self.max_value = max_value
        self.nodata = nodata
        self.calibration_image = calibration_image
        self.calibration_labels = calibration_labels
        self.test_image = test_image
        self.test_labels = test_labels
        self.name = name

    def _check_params(self) -> None:
        missing = [p for p in ("image", "labels") if not getattr(self, p)]
        if missing:
            raise UserError(
                f"orthomosaic: params {' and '.join(missing)} required (paths to the survey rasters)"
            )
        if not self.class_names:
            raise UserError("orthomosaic: params class_names required (class names in id order)")
        if len(set(self.class_names)) != len(self.class_names):
            raise UserError(f"orthomosaic: class_names repeat a name: {self.class_names}")
        if len(self.class_names) >= IGNORE:
            raise UserError(
                f"orthomosaic: {len(self.class_names)} classes; at most {IGNORE - 1} fit in uint8 labels"
            )
        for kind in ("calibration", "test"):
            img, lab = getattr(self, f"{kind}_image"), getattr(self, f"{kind}_labels")
            if bool(img) != bool(lab):
                raise UserError(
                    f"orthomosaic: {kind}_image and {kind}_labels go together; got only one of them"
                )

    def _valid(self, image: np.ndarray) -> np.ndarray | None:
        if self.nodata is None:
            return None
        if np.isnan(self.nodata):
            return ~np.all(np.isnan(image), axis=2)
        return ~np.all(image == self.nodata, axis=2)

    def _inspect_pair(self, image_path: str, labels_path: str) -> MapInfo:
        """The checks of ``_read_pair`` that the rasters' headers decide."""
        image = raster_header(image_path, "orthomosaic image")
        bands = check_band_choice(image.bands, self.bands, f"orthomosaic: {image_path}")
        labels = raster_header(labels_path, "orthomosaic labels")
        _check_same_size(image_path, image.shape, labels_path, labels.shape)
        where = f"orthomosaic: {labels_path}"
        if self.colours:
            colour_table(self.class_names, self.colours, self.ignore_colours or [], where)
            check_colour_mask_layout(labels.shape, labels.dtype, where)
        else:
            check_class_id_layout(labels.shape, labels.dtype, where)
        return MapInfo(image.shape[0], image.shape[1], bands)

    def _inspect(self) -> tuple[WorldInfo, np.ndarray]:
        """Everything ``load`` would reject that parameters and headers decide,
        before any pixel is read; the world's info and the class look-up table."""
        self._check_params()
        lut, class_names = merge_lookup(self.class_names, self.merge, "orthomosaic")
        survey = self._inspect_pair(self.image, self.labels)
        others: dict[str, MapInfo | None] = {"calibration": None, "test": None}
        for kind in others:
            image_path = getattr(self, f"{kind}_image")
            if image_path:
                info = self._inspect_pair(image_path, getattr(self, f"{kind}_labels"))
                self._check_band_count(kind, image_path, info.bands, survey.bands)
                others[kind] = info
        check_scaling_params(self.normalise, f"orthomosaic: {self.image}", self.max_value)
        self._band_names(survey.bands)
        return WorldInfo(survey, class_names, others["calibration"], others["test"]), lut

    def _check_band_count(self, kind: str, image_path: str, found: int, survey: int) -> None:
        if found != survey:
            raise UserError(
                f"orthomosaic: {kind} image {image_path} has {found} band{'s' if found != 1 else ''} "
                f"but the survey image {self.image} has {survey}; expected the same bands "
                "(pick them with the bands parameter)"
            )

    def _read_pair(
        self,
        kind: str,
        image_path: str,
        labels_path: str,
        lut: np.ndarray,
        scaling: Scaling | None,
        expected: MapInfo,
    ) -> tuple[MapData, Scaling]:
        image = select_bands(
            as_bands(read_raster(image_path, "orthomosaic image")),
            self.bands,
            f"orthomosaic: {image_path}",
        )
        if image.shape != expected.shape + (expected.bands,):
            raise UserError(
                f"orthomosaic: {image_path} decodes to {' x '.join(map(str, image.shape))} "
                f"(rows x cols x bands) but its header says {expected.height} x {expected.width} x "
                f"{expected.bands}; the file may be damaged"
            )
        if scaling is not None:  # the survey's scaling, one divisor per survey band
            self._check_band_count(kind, image_path, image.shape[2], len(scaling.divisor))
        raw = read_raster(labels_path, "orthomosaic labels")
        _check_same_size(image_path, image.shape, labels_path, raw.shape)
        where = f"orthomosaic: {labels_path}"
        if self.colours:
            ids = decode_colour_mask(
                raw, self.class_names, self.colours, self.ignore_colours or [], where
            )
        else:
            ids = read_class_ids(raw, where)
            check_label_values(ids, len(self.class_names), where, self.ignore_values)
            ignored = np.isin(ids, self.ignore_values)
            ids = np.where(ignored, IGNORE, ids).astype(np.uint8)
        valid = self._valid(image)
        check_bands(image, valid, f"orthomosaic: {image_path}", self.bands)
        if scaling is None:
            scaling = fit_scaling(
                image,
                self.normalise,
                f"orthomosaic: {image_path}",
                self.percentile,
                self.max_value,
                valid,
            )
        labels = lut[ids]
        if valid is not None:
            labels[~valid] = IGNORE
        return MapData(scaling.apply(image, valid), labels), scaling

    def _band_names(self, n: int) -> tuple[str, ...]:
        if self.band_names is not None:
            if len(self.band_names) != n:
                raise UserError(
                    f"orthomosaic: {len(self.band_names)} band_names for {n} bands; expected one name per band"
                )
            return tuple(self.band_names)
        if n == 3 and self.bands is None:
            return ("red", "green", "blue")
        return tuple(f"band_{b}" for b in (self.bands or range(1, n + 1)))

    def describe(self) -> WorldInfo:
        """Sizes and bands from the rasters' headers (TIFF tags, PNG IHDR, JPEG
        SOF); no pixel is read. Label values, NaN or constant bands and the
        scaling's fit need the pixels and are left to ``load``."""
        return self._inspect()[0]

    def load(self) -> World:
        info, lut = self._inspect()
        survey, scaling = self._read_pair("survey", self.image, self.labels, lut, None, info.survey)
        if not (survey.labels != IGNORE).any():
            raise UserError(
                f"orthomosaic: {self.labels}: no pixel is labelled (every value means ignore "
                "or no data); the survey needs labels to train on"
            )
        maps: dict[str, MapData | None] = {"calibration": None, "test": None}
        for kind in maps:
            expected = getattr(info, kind)
            if expected is not None:
                maps[kind], _ = self._read_pair(
                    kind,
                    getattr(self, f"{kind}_image"),
                    getattr(self, f"{kind}_labels"),
                    lut,
                    scaling,
                    expected,
                )
        return World(
            survey=survey,
            class_names=info.class_names,
            ignore_index=IGNORE,
            calibration=maps["calibration"],
            test=maps["test"],
            band_names=self._band_names(survey.bands),
            name=self.name or Path(self.image).stem,
        )


def _check_same_size(
    image_path: str, image_shape: tuple[int, ...], labels_path: str, labels_shape: tuple[int, ...]
) -> None:
    if tuple(labels_shape[:2]) != tuple(image_shape[:2]):
        raise UserError(
            f"orthomosaic: image {image_path} is {image_shape[0]} x {image_shape[1]} px but labels "
            f"{labels_path} are {labels_shape[0]} x {labels_shape[1]} px; expected the same size"
        )
