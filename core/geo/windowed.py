"""Lazy map arrays: rasters read window by window, for surveys larger than memory.

A world may hand the pipeline a :class:`WindowedRaster` instead of an ndarray
as ``MapData.image`` or ``MapData.labels``. It looks enough like an array for
the pipeline's uses: ``shape``, ``dtype``, ``ndim``, ``len()``, and indexing
``a[y0:y1, x0:x1]`` (integers, slices with steps, and for an image a third
index into the bands), which reads that window from the file with rasterio and
returns a plain ndarray, already decoded: bands picked, scaled to float32
``[0, 1]``, class ids looked up. ``Grid.cell_image`` and ``Grid.cell_labels``
therefore read one camera footprint at a time, and a map never has to fit in
memory.

What the array holds is decided by three pieces, each a small picklable value:

* a :class:`RasterSource`, the file and the 1-based bands to read;
* zero or more :class:`Validity` rules, which say which pixels hold data (the
  file's GDAL masks: nodata values, alpha bands, internal masks; or a nodata
  value the user gave; non-finite floats), combined with "and";
* a decoder (the world's), a callable ``decode(raw, valid, window)`` from the
  raw ``(bands, h, w)`` window and its ``(h, w)`` validity (or ``None``: all
  valid) to the decoded window. A decoder may raise ``UserError`` for bad
  content it finds in a window (say, a label id outside the class table).

Costs: each window read opens nothing new (the dataset stays open, one handle
per process) and goes through GDAL's block cache (``GDAL_CACHEMAX``, by default
5 % of the machine's memory), so neighbouring cells of a tiled GeoTIFF decode
each tile once while it stays cached. ``np.asarray(a)`` (``__array__``), the
comparisons ``a == v`` and ``a != v`` and :func:`blocks` read the whole raster
strip by strip: ``__array__`` builds the whole decoded map in memory, the
expensive path that only code which truly needs every pixel should take;
comparisons build a whole-map bool array (1 byte per pixel). :meth:`sample`
reads a decimated copy through GDAL (from the file's overviews where it has
them), for estimates and pictures.

Nothing here knows about worlds: ``novelmap_worlds`` builds these arrays.
"""

from __future__ import annotations

import math
import os
import threading
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Environment variable: the float32 size in bytes from which a world reads an
#: image window by window rather than whole (see ``windowed_min_bytes``).
WINDOWED_BYTES_ENV = "NOVELMAP_WINDOWED_BYTES"
#: Default of ``windowed_min_bytes``: 1 GiB of float32 image.
DEFAULT_WINDOWED_BYTES = 1 << 30
#: Rows per strip when a whole raster is read (``__array__``, comparisons, ``blocks``):
#: strips of about this many pixels.
_STRIP_PIXELS = 1 << 22

Window = tuple[int, int, int, int]
"""``(y0, y1, x0, x1)`` in pixels, end exclusive."""

Decoder = Callable[[np.ndarray, "np.ndarray | None", Window], np.ndarray]


def windowed_min_bytes() -> int:
    """The float32 image size from which worlds read rasters window by window.

    ``NOVELMAP_WINDOWED_BYTES`` (an integer number of bytes; 0 = every raster
    GDAL can read windowed) overrides the default of 1 GiB. Both
    ``describe()`` and ``load()`` ask, so they agree within one process.
    """
    text = os.environ.get(WINDOWED_BYTES_ENV)
    if text is None or not text.strip():
        return DEFAULT_WINDOWED_BYTES
    try:
        value = int(text)
    except ValueError:
        from novelmap.errors import UserError

        raise UserError(
            f"{WINDOWED_BYTES_ENV}: expected an integer number of bytes, got {text!r}"
        ) from None
    return max(0, value)


def is_lazy(array: Any) -> bool:
    """True for a map array that is not held in memory (not an ndarray) but can be
    indexed window by window: it has ``shape``, ``dtype``, ``ndim`` and ``__getitem__``."""
    return not isinstance(array, np.ndarray) and all(
        hasattr(array, a) for a in ("shape", "dtype", "ndim", "__getitem__")
    )


# -- opening files ------------------------------------------------------------

_handles: dict[tuple[int, str], Any] = {}
_handles_lock = threading.Lock()


def _rasterio():
    import rasterio

    return rasterio


def open_dataset(path: str):
    """The rasterio dataset of ``path``, opened once per process and kept open."""
    key = (os.getpid(), path)
    with _handles_lock:
        ds = _handles.get(key)
        if ds is None or ds.closed:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # NotGeoreferencedWarning: not our business here
                ds = _rasterio().open(path)
            _handles[key] = ds
        return ds


def close_datasets() -> None:
    """Close every dataset this process keeps open (the next read reopens them)."""
    with _handles_lock:
        for ds in _handles.values():
            ds.close()
        _handles.clear()


#: One lock per process for GDAL reads: a rasterio dataset is not thread-safe.
_read_lock = threading.RLock()


def _read(path: str, bands: tuple[int, ...], window: Window, out_shape, masks: bool) -> np.ndarray:
    from rasterio.enums import Resampling
    from rasterio.windows import Window as RioWindow

    y0, y1, x0, x1 = window
    win = RioWindow(x0, y0, x1 - x0, y1 - y0)
    shape = None if out_shape is None else (len(bands), *out_shape)
    with _read_lock:
        ds = open_dataset(path)
        if masks:
            return ds.read_masks(
                list(bands), window=win, out_shape=shape, resampling=Resampling.nearest
            )
        return ds.read(list(bands), window=win, out_shape=shape, resampling=Resampling.nearest)


@dataclass(frozen=True)
class RasterSource:
    """A file GDAL reads and the 1-based bands to take from it, in order."""

    path: str
    bands: tuple[int, ...]

    def read(self, window: Window, out_shape: tuple[int, int] | None = None) -> np.ndarray:
        """The raw ``(bands, h, w)`` window, or ``out_shape`` pixels of it (nearest)."""
        return _read(self.path, self.bands, window, out_shape, masks=False)


@dataclass(frozen=True)
class Validity:
    """Which pixels of a raster hold data.

    A pixel is valid unless **every** band of ``bands`` marks it. With
    ``nodata`` (one value per band, ``None`` for a band that marks nothing) a
    band marks the pixels that hold its value (NaN matches NaN), computed from
    the pixel values themselves; otherwise, with ``masks``, a band marks the
    pixels its GDAL mask zeroes (a nodata value, an alpha band, an internal
    mask). With ``finite``, a pixel where any band is NaN or infinite is
    invalid too.
    """

    path: str
    bands: tuple[int, ...]
    nodata: tuple[float | None, ...] | None = None
    masks: bool = True
    finite: bool = False

    def from_values(self, raw: np.ndarray) -> np.ndarray | None:
        """The rule on raw ``(bands, h, w)`` values of ``bands`` (``nodata`` and
        ``finite`` only: no masks); ``None`` when it marks nothing."""
        valid = None
        if self.nodata is not None and any(v is not None for v in self.nodata):
            marked = np.ones(raw.shape[1:], np.bool_)
            for band, value in zip(raw, self.nodata, strict=True):
                if value is None:
                    marked[:] = False
                    break
                marked &= np.isnan(band) if np.isnan(value) else band == value
            valid = ~marked
        if self.finite and np.issubdtype(raw.dtype, np.floating):
            finite = np.all(np.isfinite(raw), axis=0)
            valid = finite if valid is None else valid & finite
        return valid

    def read(
        self,
        window: Window,
        out_shape: tuple[int, int] | None = None,
        raw: np.ndarray | None = None,
    ) -> np.ndarray | None:
        """``(h, w)`` bool, True where valid; ``None`` when the rule marks nothing.
        ``raw``: the window's values of ``bands``, when the caller has read them."""
        by_values = self.nodata is not None or self.finite
        if by_values and raw is None:
            raw = _read(self.path, self.bands, window, out_shape, masks=False)
        valid = self.from_values(raw) if by_values else None
        if self.nodata is None and self.masks:
            m = _read(self.path, self.bands, window, out_shape, masks=True)
            valid = _and(valid, np.any(m != 0, axis=0))
        return valid


def sample_shape(shape: tuple[int, int], max_pixels: int) -> tuple[int, int] | None:
    """``out_shape`` of a decimated sample of at most about ``max_pixels`` pixels of
    a ``shape`` raster (one factor for both axes); ``None``: read it whole."""
    h, w = shape
    factor = max(1, math.ceil(math.sqrt(h * w / max(1, max_pixels))))
    return None if factor == 1 else (math.ceil(h / factor), math.ceil(w / factor))


def _and(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return b
    if b is None:
        return a
    return a & b


def _index(key: Any, n: int) -> tuple[slice, bool]:
    """A 1-D index (int or slice) as a slice with positive bounds, and whether it was an int."""
    if isinstance(key, int | np.integer) and not isinstance(key, bool | np.bool_):
        i = int(key)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"index {int(key)} is out of bounds for axis of size {n}")
        return slice(i, i + 1, 1), True
    if isinstance(key, slice):
        return slice(*key.indices(n)), False
    raise TypeError(
        f"a WindowedRaster is indexed by integers and slices on its first two axes, not {key!r}"
    )


class WindowedRaster:
    """A map array read from a file window by window; see the module docstring.

    ``shape`` is ``(H, W)`` or ``(H, W, C)``; ``dtype`` is what the decoder
    returns. ``a[y0:y1, x0:x1]`` is an ndarray. Pickling keeps the recipe, not
    the open file: a copy in another process opens the file again.
    """

    def __init__(
        self,
        source: RasterSource,
        shape: tuple[int, ...],
        dtype: Any,
        decode: Decoder,
        validity: tuple[Validity, ...] = (),
    ) -> None:
        if len(shape) not in (2, 3):
            raise ValueError(f"a WindowedRaster is (H, W) or (H, W, C), not {shape}")
        self.source = source
        self.shape = tuple(int(n) for n in shape)
        self.dtype = np.dtype(dtype)
        self.decode = decode
        self.validity = tuple(validity)

    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    @property
    def nbytes(self) -> int:
        """Bytes the whole decoded array would take in memory (it does not)."""
        return self.size * self.dtype.itemsize

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return (
            f"WindowedRaster({self.source.path!r}, bands={list(self.source.bands)}, "
            f"shape={self.shape}, dtype={self.dtype})"
        )

    # -- reading --------------------------------------------------------------
    def read(self, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
        """The decoded window ``[y0:y1, x0:x1]`` (inside the raster), as an ndarray."""
        h, w = self.shape[:2]
        if not (0 <= y0 <= y1 <= h and 0 <= x0 <= x1 <= w):
            raise IndexError(
                f"window rows {y0}:{y1}, cols {x0}:{x1} is outside {w} x {h} px (width x height)"
            )
        if y1 == y0 or x1 == x0:
            return np.zeros((y1 - y0, x1 - x0) + self.shape[2:], self.dtype)
        return self._decoded((y0, y1, x0, x1), None)

    def _decoded(
        self,
        window: Window,
        out_shape: tuple[int, int] | None,
        known: dict[Validity, np.ndarray | None] | None = None,
    ) -> np.ndarray:
        raw = self.source.read(window, out_shape)
        valid = None
        for rule in self.validity:
            if known is not None and rule in known:
                rule_valid = known[rule]
                if rule_valid is not None and rule_valid.shape != raw.shape[1:]:
                    rule_valid = rule.read(window, out_shape)
            else:
                same = (rule.path, rule.bands) == (self.source.path, self.source.bands)
                rule_valid = rule.read(window, out_shape, raw if same else None)
            valid = _and(valid, rule_valid)
        out = np.asarray(self.decode(raw, valid, window))
        expected = raw.shape[1:] + self.shape[2:]
        if out.shape != expected or out.dtype != self.dtype:
            raise ValueError(
                f"the decoder of {self!r} returned a {out.dtype} array of shape {out.shape} "
                f"for a window of {expected}; expected {self.dtype}"
            )
        return out

    def __getitem__(self, key: Any) -> np.ndarray:
        if not isinstance(key, tuple):
            key = (key,)
        if any(k is Ellipsis for k in key):
            raise TypeError("a WindowedRaster is not indexed with '...'")
        if len(key) > self.ndim:
            raise IndexError(f"too many indices for a WindowedRaster of shape {self.shape}")
        key = key + (slice(None),) * (2 - len(key)) if len(key) < 2 else key
        (rows, row_int), (cols, col_int) = (
            _index(key[0], self.shape[0]),
            _index(key[1], self.shape[1]),
        )
        rest = key[2:]
        if rows.step < 0 or cols.step < 0:
            raise IndexError("a WindowedRaster is not read with negative steps")
        y0, y1 = rows.start, max(rows.start, rows.stop)
        x0, x1 = cols.start, max(cols.start, cols.stop)
        if rows.step == 1:
            out = self.read(y0, y1, x0, x1)[:, :: cols.step]
        else:  # strided rows: strip by strip, so memory stays bounded
            parts = [
                self.read(y, min(y + strip, y1), x0, x1)[:: rows.step, :: cols.step]
                for y, strip in self._strided_strips(y0, y1, rows.step, x1 - x0)
            ]
            out = (
                np.concatenate(parts)
                if parts
                else np.zeros((0, len(range(x0, x1, cols.step))) + self.shape[2:], self.dtype)
            )
        index: tuple = (0 if row_int else slice(None), 0 if col_int else slice(None), *rest)
        return out[index]

    def _strided_strips(self, y0: int, y1: int, step: int, width: int) -> Iterator[tuple[int, int]]:
        """Strip starts on the row lattice ``y0 + k * step`` and their heights."""
        per = max(1, _STRIP_PIXELS // max(1, width))
        strip = max(step, (per // step) * step)
        for y in range(y0, y1, strip):
            yield y, strip

    def strips(self, rows: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """``(y0, decoded rows y0:y0+rows)`` over the whole raster, top to bottom."""
        h, w = self.shape[:2]
        rows = rows or max(1, _STRIP_PIXELS // max(1, w))
        for y in range(0, h, rows):
            yield y, self.read(y, min(y + rows, h), 0, w)

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        """The whole decoded raster in memory: expensive, for code that needs every pixel."""
        out = np.empty(self.shape, self.dtype)
        for y, strip in self.strips():
            out[y : y + len(strip)] = strip
        return out if dtype is None else out.astype(dtype, copy=False)

    def sample(
        self, max_pixels: int, known: dict[Validity, np.ndarray | None] | None = None
    ) -> np.ndarray:
        """A decimated copy of at most about ``max_pixels`` pixels (GDAL's nearest
        resampling, from the file's overviews where it has them, else from every
        block of the file): for estimates and thumbnails, not for exact values.
        The whole raster when it is smaller. ``known``: validity rules already
        read on the same sample (``sample_shape``), not read again."""
        h, w = self.shape[:2]
        return self._decoded((0, h, 0, w), sample_shape((h, w), max_pixels), known)

    # -- comparisons: whole-map bool arrays, strip by strip --------------------
    def _compare(self, other: Any, op: Callable) -> np.ndarray:
        out = np.empty(self.shape, np.bool_)
        for y, strip in self.strips():
            out[y : y + len(strip)] = op(strip, other)
        return out

    def __eq__(self, other: Any) -> np.ndarray:  # type: ignore[override]
        return self._compare(other, np.equal)

    def __ne__(self, other: Any) -> np.ndarray:  # type: ignore[override]
        return self._compare(other, np.not_equal)

    __hash__ = object.__hash__


def blocks(array: Any, rows: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """``(y0, array[y0:y0 + rows])`` over an ndarray or a lazy map array, top to
    bottom, each block an ndarray of about 4 M pixels unless ``rows`` is given."""
    h = array.shape[0]
    w = array.shape[1] if len(array.shape) > 1 else 1
    rows = rows or max(1, _STRIP_PIXELS // max(1, w))
    for y in range(0, h, rows):
        yield y, np.asarray(array[y : min(y + rows, h)])


def any_labelled(labels: Any, ignore_index: int) -> bool:
    """Whether ``labels`` (an ndarray or a lazy map array) holds a pixel that is
    not ``ignore_index``, read block by block and stopping at the first one."""
    return any(bool((block != ignore_index).any()) for _, block in blocks(labels))


def thumbnail(array: Any, step: int) -> np.ndarray:
    """Every ``step``-th pixel of a map array (``array[::step, ::step]``), exact,
    read strip by strip for a lazy one; an ndarray for both kinds."""
    return np.asarray(array[::step, ::step])
