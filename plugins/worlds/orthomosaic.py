"""The ``orthomosaic`` world: any image raster with a label raster.

Images: TIFF / GeoTIFF, PNG or JPEG, or another format GDAL reads (VRT,
ERDAS Imagine, JPEG 2000, ...), any band count, uint8 / uint16 / float (see
``novelmap_worlds.raster`` for reading and scaling). Large GDAL-read rasters
are read window by window as the pipeline needs them (``novelmap_worlds.lazy``);
smaller ones, and every PNG and JPEG, are read whole. Labels: either
integer class ids (a single-band raster; ids listed in ``ignore_values`` mean
"unlabelled") or an RGB colour-coded mask with a ``colours`` table from class
name to colour. An optional calibration pair (image + labels) of the same
site at another time, and an optional test pair, are read the same way and
scaled with the survey's scaling. They may differ in size from the survey (each
is kept as it is) but must have as many bands as the survey.

``describe`` and the start of ``load`` check everything the rasters' headers
decide (files, formats, sizes, band choice, label layout, matching bands)
before any pixel is read, so that no map is scaled or decoded in vain.

No data: the ``nodata`` parameter, or else the image file's own masks (GDAL's
nodata values, alpha bands, internal masks); a label raster's own masks mark
unlabelled pixels. The survey image's georeferencing (CRS, transform) goes on
the ``World``; the calibration and test maps keep theirs in their files.

Alignment: where a map's image and its labels both carry a geotransform (GDAL
reads it: GeoTIFF tags, a VRT's, a world file beside a PNG or JPEG), the
labels must lie on the image's pixel grid: the same CRS where both name one,
the same transform to ``raster.ALIGN_TOLERANCE_PX`` of a pixel, then the same
size. Otherwise ``describe`` and ``load`` refuse, in one line naming the file,
what differs and by how much (``raster.alignment_problem``); labels are never
resampled. A raster without a geotransform (a plain PNG) is paired by position,
as before. The calibration and test images are not compared with the survey's
(another flight, another extent).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    Configurable,
    MapData,
    MapInfo,
    RasterSource,
    UserError,
    Validity,
    Window,
    WindowedRaster,
    World,
    WorldInfo,
    WorldSource,
    any_labelled,
)
from novelmap_worlds.classes import IGNORE, check_label_values, merge_lookup
from novelmap_worlds.lazy import (
    ImageDecoder,
    file_validity,
    image_validity,
    read_sample,
    wants_windows,
    window_scale,
    window_where,
)
from novelmap_worlds.raster import (
    GeoInfo,
    Normalise,
    RasterHeader,
    Scaling,
    alignment_problem,
    as_bands,
    check_band_choice,
    check_bands,
    check_scaling_params,
    fit_scaling,
    gdal_info,
    raster_header,
    read_masks,
    read_raster,
    reader_of,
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
    *,
    valid: np.ndarray | None = None,
    origin: tuple[int, int] = (0, 0),
    scale: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Class ids (uint8) of an RGB(A) colour mask; an unlisted colour is an error.

    Pixels where ``valid`` is False are not checked and get ``IGNORE``. Errors
    name a pixel as ``origin + (row, col) * scale`` (a window of a larger raster,
    or a decimated sample of it: then "near" that pixel)."""
    table = colour_table(class_names, colours, ignore_colours, where)
    check_colour_mask_layout(mask.shape, mask.dtype, where)
    keys = np.array([(r << 16) | (g << 8) | b for r, g, b in table], np.int32)
    values = np.array(list(table.values()), np.uint8)
    order = np.argsort(keys)
    keys, values = keys[order], values[order]
    packed = _pack(mask[..., :3])
    idx = np.clip(np.searchsorted(keys, packed), 0, len(keys) - 1)
    known = keys[idx] == packed
    if valid is not None:
        known |= ~valid
    if not known.all():
        rows, cols = np.nonzero(~known)
        r, g, b = (int(v) for v in mask[rows[0], cols[0], :3])
        exact = scale == (1.0, 1.0)
        row = origin[0] + int(rows[0] * scale[0])
        col = origin[1] + int(cols[0] * scale[1])
        where_pixel = f"at row {row}, col {col}" if exact else f"near row {row}, col {col}"
        counted = "pixels" if exact else "sampled pixels"
        raise UserError(
            f"{where}: colour ({r}, {g}, {b}) (#{r:02x}{g:02x}{b:02x}) {where_pixel} "
            f"is not in the colour table ({rows.size} {counted} with unknown colours); "
            f"expected one of: {', '.join(f'{n}={c}' for n, c in colours.items())}"
        )
    ids = values[idx]
    if valid is not None:
        ids[~valid] = IGNORE
    return ids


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


class OrthomosaicWorld(Configurable, WorldSource):
    """Reads an image and label raster pair (and optional calibration / test pairs).

    Parameters as in ``OrthomosaicParams``, validated at construction; the rasters
    are first looked at by ``describe`` or ``load``."""

    Params = OrthomosaicParams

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

    def _valid(self, image: np.ndarray, pair: _Pair | None = None) -> np.ndarray | None:
        """Valid pixels of an eager image: not ``nodata`` in every band, or else
        (``pair`` given) where the file's own masks say so; ``None``: all valid."""
        if self.nodata is None:
            if pair is None:
                return None
            rule = file_validity(pair.image_path, pair.bands, pair.image_geo)
            return _file_valid(rule, image, "orthomosaic image")
        if np.isnan(self.nodata):
            return ~np.all(np.isnan(image), axis=2)
        return ~np.all(image == self.nodata, axis=2)

    def _inspect_pair(self, image_path: str, labels_path: str, *, geo: bool = False) -> _Pair:
        """The checks of ``_read_pair`` that the rasters' headers decide, and how
        each raster will be read. ``geo``: also ask GDAL about small rasters (for
        their masks and georeferencing; ``describe`` needs it only for large ones,
        which may be read window by window)."""
        image = raster_header(image_path, "orthomosaic image")
        bands = check_band_choice(image.bands, self.bands, f"orthomosaic: {image_path}")
        labels = raster_header(labels_path, "orthomosaic labels")
        image_info = _georeferenced(image_path, image)
        labels_info = _georeferenced(labels_path, labels)
        problem = alignment_problem(
            labels_path, labels_info, image_path, image_info, image.shape[:2]
        )
        if problem:
            raise UserError(f"orthomosaic: {problem}")
        _check_same_size(image_path, image.shape, labels_path, labels.shape)
        where = f"orthomosaic: {labels_path}"
        if self.colours:
            colour_table(self.class_names, self.colours, self.ignore_colours or [], where)
            check_colour_mask_layout(labels.shape, labels.dtype, where)
        else:
            check_class_id_layout(labels.shape, labels.dtype, where)
        big = wants_windows(image, bands)
        image_geo = _geo(image_path, image, image_info) if big or geo else None
        windowed = big and image_geo is not None
        labels_geo = _geo(labels_path, labels, labels_info) if windowed or geo else None
        info = MapInfo(
            image.shape[0],
            image.shape[1],
            bands,
            image_in_memory=not windowed,
            labels_in_memory=not (windowed and labels_geo is not None),
        )
        chosen = tuple(self.bands or range(1, image.bands + 1))
        return _Pair(info, image_path, labels_path, image, labels, chosen, image_geo, labels_geo)

    def _inspect(self, *, geo: bool = False) -> tuple[WorldInfo, np.ndarray, dict[str, _Pair]]:
        """Everything ``load`` would reject that parameters and headers decide,
        before any pixel is read; the world's info, the class look-up table and
        each map's plan."""
        self._check_params()
        lut, class_names = merge_lookup(self.class_names, self.merge, "orthomosaic")
        pairs = {"survey": self._inspect_pair(self.image, self.labels, geo=geo)}
        survey = pairs["survey"].info
        others: dict[str, MapInfo | None] = {"calibration": None, "test": None}
        for kind in others:
            image_path = getattr(self, f"{kind}_image")
            if image_path:
                pair = self._inspect_pair(image_path, getattr(self, f"{kind}_labels"), geo=geo)
                self._check_band_count(kind, image_path, pair.info.bands, survey.bands)
                others[kind], pairs[kind] = pair.info, pair
        check_scaling_params(self.normalise, f"orthomosaic: {self.image}", self.max_value)
        self._band_names(survey.bands)
        info = WorldInfo(survey, class_names, others["calibration"], others["test"])
        return info, lut, pairs

    def _check_band_count(self, kind: str, image_path: str, found: int, survey: int) -> None:
        if found != survey:
            raise UserError(
                f"orthomosaic: {kind} image {image_path} has {found} band{'s' if found != 1 else ''} "
                f"but the survey image {self.image} has {survey}; expected the same bands "
                "(pick them with the bands parameter)"
            )

    def _labels_decoder(self, labels_path: str, lut: np.ndarray):
        if self.colours:
            return _ColourWindows(
                labels_path,
                tuple(self.class_names),
                dict(self.colours),
                tuple(self.ignore_colours or ()),
                lut,
            )
        return _ClassIdWindows(labels_path, len(self.class_names), tuple(self.ignore_values), lut)

    def _labels_bands(self) -> tuple[int, ...]:
        return (1, 2, 3) if self.colours else (1,)

    def _eager_labels(self, pair: _Pair, lut: np.ndarray) -> np.ndarray:
        """The label raster read whole: ids looked up, its own no-data unlabelled."""
        raw = read_raster(pair.labels_path, "orthomosaic labels")
        _check_same_size(pair.image_path, pair.image.shape, pair.labels_path, raw.shape)
        where = f"orthomosaic: {pair.labels_path}"
        bands = self._labels_bands()
        rule = file_validity(pair.labels_path, bands, pair.labels_geo)
        own = _file_valid(rule, as_bands(raw)[..., : len(bands)], "orthomosaic labels")
        if self.colours:
            ids = decode_colour_mask(
                raw, self.class_names, self.colours, self.ignore_colours or [], where, valid=own
            )
        else:
            ids = read_class_ids(raw if own is None else _fill_invalid(raw, own), where)
            check_label_values(ids, len(self.class_names), where, self.ignore_values)
            ignored = np.isin(ids, self.ignore_values)
            ids = np.where(ignored, IGNORE, ids).astype(np.uint8)
        labels = lut[ids]
        if own is not None:
            labels[~own] = IGNORE
        return labels

    def _read_pair(
        self,
        kind: str,
        pair: _Pair,
        lut: np.ndarray,
        scaling: Scaling | None,
    ) -> tuple[MapData, Scaling]:
        if not pair.info.image_in_memory:
            return self._read_windowed_pair(kind, pair, lut, scaling)
        image_path, expected = pair.image_path, pair.info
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
        labels = self._eager_labels(pair, lut)
        valid = self._valid(image, pair)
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
        if valid is not None:
            labels[~valid] = IGNORE
        return MapData(scaling.apply(image, valid), labels), scaling

    def _read_windowed_pair(
        self, kind: str, pair: _Pair, lut: np.ndarray, scaling: Scaling | None
    ) -> tuple[MapData, Scaling]:
        """A map read window by window: checks and the scaling's fit on a decimated
        sample (``novelmap_worlds.lazy``), then lazy arrays for image and labels."""
        info, geo = pair.info, pair.image_geo
        assert geo is not None
        where = f"orthomosaic: {pair.image_path}"
        if scaling is not None:
            self._check_band_count(kind, pair.image_path, info.bands, len(scaling.divisor))
        source = RasterSource(pair.image_path, pair.bands)
        rule = image_validity(pair.image_path, pair.bands, self.nodata, geo)
        sample, valid = read_sample(source, rule, info.shape)
        known = {} if rule is None else {rule: valid}
        check_bands(sample, valid, where, self.bands)
        if scaling is None:
            scaling = fit_scaling(
                sample, self.normalise, where, self.percentile, self.max_value, valid
            )
        rules = () if rule is None else (rule,)
        decoder = ImageDecoder(tuple(float(d) for d in scaling.divisor))
        image = WindowedRaster(source, info.shape + (info.bands,), np.float32, decoder, rules)
        if info.labels_in_memory:
            labels = self._eager_labels(pair, lut)
            if rule is not None:  # the image's no-data, strip by strip
                for y0, strip in _strips(rule, info.shape):
                    labels[y0 : y0 + len(strip)][~strip] = IGNORE
        else:
            bands = self._labels_bands()
            own = file_validity(pair.labels_path, bands, pair.labels_geo)
            labels = WindowedRaster(
                RasterSource(pair.labels_path, bands),
                info.shape,
                np.uint8,
                self._labels_decoder(pair.labels_path, lut),
                tuple(r for r in (rule, own) if r is not None),
            )
            # label values and colours of the sample, checked; and is anything labelled?
            if not (labels.sample(SAMPLE_LABELS, known) != IGNORE).any():
                self._check_labelled(kind, labels)
        return MapData(image, labels), scaling

    def _check_labelled(self, kind: str, labels) -> None:
        """The survey needs a labelled pixel (read block by block up to the first)."""
        if kind == "survey" and not any_labelled(labels, IGNORE):
            raise UserError(
                f"orthomosaic: {self.labels}: no pixel is labelled (every value means ignore "
                "or no data); the survey needs labels to train on"
            )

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
        SOF; rasterio's profile for large rasters and other GDAL formats); no
        pixel is read. Label values, NaN or constant bands and the scaling's fit
        need the pixels and are left to ``load``."""
        return self._inspect()[0]

    def _class_colours(
        self, lut: np.ndarray, n_classes: int, labels_geo: GeoInfo | None
    ) -> tuple[tuple[int, int, int], ...] | None:
        """Each world class's colour: the colour table's (or else the label raster's
        palette's) colour of the first source class merged into it; ``None``
        unless every class has one."""
        if self.colours:
            table = {n: parse_colour(c, "orthomosaic") for n, c in self.colours.items()}
            source = [table.get(n) for n in self.class_names]
        elif labels_geo is not None and labels_geo.colormap:
            source = [labels_geo.colormap.get(i) for i in range(len(self.class_names))]
        else:
            return None
        out: list[tuple[int, int, int] | None] = [None] * n_classes
        for i, colour in enumerate(source):
            k = int(lut[i])
            if k < n_classes and out[k] is None:
                out[k] = colour
        if any(c is None for c in out):
            return None
        return tuple(out)  # type: ignore[arg-type]

    def load(self) -> World:
        info, lut, pairs = self._inspect(geo=True)
        survey, scaling = self._read_pair("survey", pairs["survey"], lut, None)
        if isinstance(survey.labels, np.ndarray):  # windowed labels: checked on their sample
            self._check_labelled("survey", survey.labels)
        maps: dict[str, MapData | None] = {"calibration": None, "test": None}
        for kind in maps:
            if kind in pairs:
                maps[kind], _ = self._read_pair(kind, pairs[kind], lut, scaling)
        s = pairs["survey"]
        geo = s.image_geo or gdal_info(s.image_path)  # PNG / JPEG: a world file, if any
        return World(
            survey=survey,
            class_names=info.class_names,
            ignore_index=IGNORE,
            calibration=maps["calibration"],
            test=maps["test"],
            band_names=self._band_names(survey.bands),
            name=self.name or Path(self.image).stem,
            crs=None if geo is None else geo.crs,
            transform=None if geo is None else geo.transform,
            class_colours=self._class_colours(lut, len(info.class_names), s.labels_geo),
        )


#: Pixels of the decimated sample of a windowed label raster that ``load`` checks.
SAMPLE_LABELS = 2_000_000


@dataclass(frozen=True)
class _Pair:
    """One map's image and label rasters: what ``describe`` tells and how ``load`` reads them.

    ``image_geo`` / ``labels_geo`` are GDAL's view of a file where it agrees with
    the header and was asked (large rasters always; ``load`` asks for all but
    PNG and JPEG); ``None`` otherwise."""

    info: MapInfo
    image_path: str
    labels_path: str
    image: RasterHeader
    labels: RasterHeader
    bands: tuple[int, ...]  # 1-based bands of the image file that are kept
    image_geo: GeoInfo | None
    labels_geo: GeoInfo | None


def _georeferenced(path: str, header: RasterHeader) -> GeoInfo | None:
    """GDAL's view of any raster it opens (PNG and JPEG too: a world file, an
    ``.aux.xml``) where it sees the pixels ``read_raster`` does (the same rows
    and columns), for its georeferencing; ``None`` otherwise."""
    info = gdal_info(path)
    if info is None or info.shape[:2] != tuple(header.shape[:2]):
        return None
    return info


def _geo(path: str, header: RasterHeader, info: GeoInfo | None) -> GeoInfo | None:
    """``info`` (``_georeferenced``) of a raster that GDAL reads here (not PNG or
    JPEG, which OpenCV decodes) and sees as ``read_raster`` does (size, bands,
    dtype): for its masks and windows; ``None`` otherwise."""
    if reader_of(path, "orthomosaic raster") == "opencv":
        return None
    return info if info is not None and info.agrees(header) else None


def _file_valid(rule: Validity | None, raw: np.ndarray, what: str) -> np.ndarray | None:
    """A file's own validity rule on its raster read whole (``(H, W, C)``, the
    rule's bands): from the values where it is plain nodata, else GDAL's masks."""
    if rule is None:
        return None
    if rule.nodata is not None:
        return rule.from_values(np.moveaxis(raw, -1, 0))
    return read_masks(rule.path, list(rule.bands), what)


def _fill_invalid(raw: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Class-id raster with its no-data pixels set to 0, a value every check passes
    (they become ``IGNORE`` afterwards)."""
    raw = raw[..., 0] if raw.ndim == 3 else raw
    return np.where(valid, raw, np.zeros((), raw.dtype))


def _strips(rule: Validity, shape: tuple[int, int], rows: int = 1024):
    h, w = shape
    for y0 in range(0, h, rows):
        valid = rule.read((y0, min(y0 + rows, h), 0, w))
        if valid is not None:
            yield y0, valid


@dataclass(frozen=True, eq=False)
class _ClassIdWindows:
    """Decoder of class-id label windows (``novelmap.geo.windowed``): the checks and
    look-ups of the eager path, window by window; no-data pixels unlabelled."""

    path: str
    n_classes: int
    ignore_values: tuple[int, ...]
    lut: np.ndarray

    def __call__(self, raw: np.ndarray, valid: np.ndarray | None, window: Window) -> np.ndarray:
        where = window_where(self.path, window, raw.shape)
        band = raw[0] if valid is None else _fill_invalid(raw[0], valid)
        ids = read_class_ids(band, where)
        check_label_values(ids, self.n_classes, where, self.ignore_values)
        ids = np.where(np.isin(ids, self.ignore_values), IGNORE, ids).astype(np.uint8)
        labels = self.lut[ids]
        if valid is not None:
            labels[~valid] = IGNORE
        return labels


@dataclass(frozen=True, eq=False)
class _ColourWindows:
    """Decoder of colour-mask label windows (bands 1 to 3 of the mask)."""

    path: str
    class_names: tuple[str, ...]
    colours: dict[str, Colour]
    ignore_colours: tuple[Colour, ...]
    lut: np.ndarray

    def __call__(self, raw: np.ndarray, valid: np.ndarray | None, window: Window) -> np.ndarray:
        ids = decode_colour_mask(
            np.moveaxis(raw, 0, -1),
            list(self.class_names),
            self.colours,
            list(self.ignore_colours),
            f"orthomosaic: {self.path}",
            valid=valid,
            origin=(window[0], window[2]),
            scale=window_scale(window, raw.shape),
        )
        return self.lut[ids]


def _check_same_size(
    image_path: str, image_shape: tuple[int, ...], labels_path: str, labels_shape: tuple[int, ...]
) -> None:
    if tuple(labels_shape[:2]) != tuple(image_shape[:2]):
        raise UserError(
            f"orthomosaic: image {image_path} is {image_shape[1]} x {image_shape[0]} px but labels "
            f"{labels_path} are {labels_shape[1]} x {labels_shape[0]} px (width x height); "
            "expected the same size"
        )
