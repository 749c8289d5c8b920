"""Request bodies of the planner service: a cell's image, a cell's labels, a bundle of labels.

Every body is recognised by its first bytes, whatever its ``Content-Type``:

* ``.npy`` (``numpy.save``; ``b"\\x93NUMPY"``): the exact array. Images are
  ``(H, W, C)`` float (scaled to ``[0, 1]`` like the world's survey) or
  ``uint8``/``uint16`` (divided by 255 / 65535); labels ``(H, W)`` integers.
* PNG (``b"\\x89PNG"``): 8- or 16-bit, grey (1 band), RGB (3) or RGBA (4 bands
  in that order: e.g. R, G, B, NIR); labels: one grey channel of class ids.
* TIFF (``II*`` / ``MM*``): any band count, bands last or first (planar);
  float as it is, ``uint8``/``uint16`` scaled as above.
* ``.npz`` (a zip of ``.npy`` files, ``numpy.savez``; labels only): one array per
  cell, named ``ROW_COL`` (e.g. ``"3_12"``).

Pickled arrays are refused. What does not decode is an :class:`ApiError`
(400/413/415/422) with one line.

Nothing is decoded before its header says it fits (:class:`Expected`): the
``.npy`` header (shape, dtype, and so the bytes it decodes to), a PNG's IHDR
chunk (width, height, bit depth, colour type), a TIFF's first series (shape,
dtype) and, for a ``.npz``, the zip's directory (how many members, and what
each decompresses to) and then each member's ``.npy`` header. What would
decode to more than ``Limits.decoded`` bytes is refused with 413, an array of
the wrong shape or dtype with 422, before anything is allocated for it.
"""

from __future__ import annotations

import io
import math
import re
import struct
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from novelmap.serve.errors import ApiError

NPY_MAGIC = b"\x93NUMPY"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
ZIP_MAGIC = b"PK\x03\x04"
FORMATS = ".npy, PNG or TIFF"
_CELL_KEY = re.compile(r"^(\d{1,9})_(\d{1,9})(\.npy)?$")

MiB = 2**20
#: PNG colour types (IHDR) and the channels OpenCV decodes them to, at most (a
#: ``tRNS`` chunk turns RGB and palette images into 4 channels).
_PNG_COLOURS = {
    0: ("grey", 1),
    2: ("RGB", 4),
    3: ("palette", 4),
    4: ("grey+alpha", 4),
    6: ("RGBA", 4),
}
#: The most bytes one ``.npz`` directory entry of a label bundle needs (46 fixed,
#: a name ``RRR_CCC.npy``, zip64 extras); a larger directory cannot be a bundle.
_ZIP_ENTRY_BYTES = 256


@dataclass(frozen=True)
class Limits:
    """The service's size limits, in bytes (docs/serve.md, "Limits").

    ``json``: the body of any request but an image's or labels' (counted as it
    arrives); ``upload``: the body of an image or labels request; ``decoded``:
    what one body may decode to (every array of a ``.npz`` together).
    """

    json: int = 1 * MiB
    upload: int = 256 * MiB
    decoded: int = 256 * MiB

    def __post_init__(self) -> None:
        for name in ("json", "upload", "decoded"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Limits.{name}: expected a number of bytes >= 1, got {value!r}")


def size_text(n: int) -> str:
    """``n`` bytes for a message: ``"1 MiB (1048576 bytes)"`` or ``"1000 bytes"``."""
    return f"{n // MiB} MiB ({n} bytes)" if n >= MiB and n % MiB == 0 else f"{n} bytes"


@dataclass(frozen=True)
class Expected:
    """What one body must decode to, checked from its header before anything is allocated.

    ``shapes``: the array shapes accepted (``None``: any); ``sides``: the
    ``(height, width)`` a PNG may have (``None``: any); ``wrong_shape(shape)`` and
    ``wrong_dtype(dtype)``: the 422 line (without the ``what:``) for a shape not
    in ``shapes`` and for a dtype refused (``None``: accepted); ``max_bytes``:
    what the body may decode to (413 beyond); ``max_arrays``: how many arrays a
    ``.npz`` may hold.
    """

    shapes: frozenset[tuple[int, ...]] | None = None
    sides: frozenset[tuple[int, int]] | None = None
    wrong_shape: Callable[[tuple[int, ...]], str] | None = None
    wrong_dtype: Callable[[np.dtype], str | None] | None = None
    max_bytes: int = Limits().decoded
    max_arrays: int = 100_000

    def check(self, what: str, source: str, shape: tuple[int, ...], dtype: np.dtype) -> None:
        """Refuse an array that ``source`` (e.g. "the .npy header says") is ``shape`` of
        ``dtype``: 413 over ``max_bytes``, 422 for a shape or dtype not expected."""
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > self.max_bytes:
            raise ApiError(
                413,
                f"{what}: {source} {shape} {dtype}, {nbytes} bytes decoded; at most "
                f"{size_text(self.max_bytes)} are accepted",
            )
        if self.shapes is not None and shape not in self.shapes:
            line = self.wrong_shape(shape) if self.wrong_shape else f"shape {shape}"
            raise ApiError(422, f"{what}: {line}")
        line = self.wrong_dtype(dtype) if self.wrong_dtype else None
        if line:
            raise ApiError(422, f"{what}: {line}")


def _image_shape_line(found: tuple[int, ...], shape: tuple[int, int, int]) -> str:
    return (
        f"shape {found}; expected {shape}: the camera footprint of one cell "
        "(cell_size + 2 * margin px square), bands last"
    )


def _image_dtype_line(dtype: np.dtype) -> str | None:
    if dtype in (np.uint8, np.uint16) or np.issubdtype(dtype, np.floating):
        return None
    return f"dtype {dtype}; expected float32 in [0, 1], uint8 or uint16"


def _label_dtype_line(dtype: np.dtype) -> str | None:
    if np.issubdtype(dtype, np.integer) and dtype != np.bool_:
        return None
    return f"dtype {dtype}; expected integer class ids"


def _label_shapes_text(cell_size: int, margin: int) -> str:
    side = cell_size + 2 * margin
    return f"({cell_size}, {cell_size})" + (f" or ({side}, {side})" if margin else "")


def image_expected(shape: tuple[int, int, int], max_bytes: int = Limits().decoded) -> Expected:
    """A cell's image: ``shape`` ``(H, W, C)``, bands first too (a planar TIFF), ``(H, W)``
    for one band."""
    side_h, side_w, bands = shape
    shapes = {tuple(shape), (bands, side_h, side_w)}
    if bands == 1:
        shapes.add((side_h, side_w))
    return Expected(
        shapes=frozenset(shapes),
        sides=frozenset({(side_h, side_w)}),
        wrong_shape=lambda found: _image_shape_line(found, tuple(shape)),
        wrong_dtype=_image_dtype_line,
        max_bytes=max_bytes,
        max_arrays=1,
    )


def labels_expected(
    cell_size: int, margin: int, cells: int = 100_000, max_bytes: int = Limits().decoded
) -> Expected:
    """A cell's labels: the footprint ``(S + 2m, S + 2m)`` or the cell ``(S, S)``, optionally
    with a last axis of 1; a bundle holds at most ``cells`` (the grid's) of them."""
    side = cell_size + 2 * margin
    sides = {(side, side), (cell_size, cell_size)}
    expected = _label_shapes_text(cell_size, margin)
    return Expected(
        shapes=frozenset(sides | {(*s, 1) for s in sides}),
        sides=frozenset(sides),
        wrong_shape=lambda found: f"shape {found}; expected {expected} class ids of one cell",
        wrong_dtype=_label_dtype_line,
        max_bytes=max_bytes,
        max_arrays=cells,
    )


def kind_of(data: bytes) -> str:
    if data.startswith(NPY_MAGIC):
        return "npy"
    if data.startswith(PNG_MAGIC):
        return "png"
    if data.startswith(TIFF_MAGICS):
        return "tiff"
    if data.startswith(ZIP_MAGIC):
        return "npz"
    return "unknown"


def _read_npy(fp: BinaryIO, size: int, what: str, expected: Expected) -> np.ndarray:
    """The ``.npy`` in ``fp`` (``size`` bytes): its header is read and checked against
    ``expected`` first; only then is the array's memory allocated and filled."""
    from numpy.lib import format as npy

    def unreadable(reason: str) -> ApiError:
        return ApiError(400, f"{what}: not a readable .npy array ({reason})")

    try:
        version = npy.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = npy.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = npy.read_array_header_2_0(fp)
        else:
            raise unreadable(f"format version {version[0]}.{version[1]} is not supported")
    except (ValueError, OSError, EOFError, SyntaxError, zlib.error) as exc:
        raise unreadable(_short(exc)) from None
    shape = tuple(int(n) for n in shape)
    if dtype.hasobject:
        raise unreadable("it holds Python objects, which need pickle; pickle is refused")
    if dtype.itemsize == 0 or dtype.subdtype is not None:
        raise unreadable(f"dtype {dtype} holds no plain values")
    expected.check(what, "the .npy header says", shape, dtype)
    nbytes = math.prod(shape) * dtype.itemsize
    held = size - fp.tell()
    if held < nbytes:
        raise ApiError(
            400,
            f"{what}: the .npy is truncated: its header says {shape} {dtype}, {nbytes} bytes "
            f"of data, and {max(held, 0)} follow it",
        )
    buffer = bytearray(nbytes)  # the one allocation, of the size just checked
    view, got = memoryview(buffer), 0
    try:
        while got < nbytes:
            n = fp.readinto(view[got:])
            if not n:
                break
            got += n
    except (OSError, EOFError, zlib.error, zipfile.BadZipFile) as exc:
        raise unreadable(_short(exc)) from None
    if got < nbytes:
        raise ApiError(400, f"{what}: the .npy is truncated: {got} of {nbytes} bytes of data")
    array = np.frombuffer(buffer, dtype=dtype)
    return array.reshape(shape[::-1]).transpose() if fortran else array.reshape(shape)


def _load_npy(data: bytes, what: str, expected: Expected) -> np.ndarray:
    return _read_npy(io.BytesIO(data), len(data), what, expected)


def _check_png_header(data: bytes, what: str, expected: Expected) -> None:
    """Refuse a PNG whose IHDR chunk says it decodes too large or to another size."""
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise ApiError(400, f"{what}: not a readable PNG (it does not start with an IHDR chunk)")
    width, height, depth, colour = struct.unpack(">IIBB", data[16:26])
    if colour not in _PNG_COLOURS or depth not in (1, 2, 4, 8, 16):
        raise ApiError(400, f"{what}: not a readable PNG (colour type {colour}, bit depth {depth})")
    name, channels = _PNG_COLOURS[colour]
    decoded = width * height * channels * (2 if depth == 16 else 1)
    if decoded > expected.max_bytes:
        raise ApiError(
            413,
            f"{what}: the PNG's header says {width} x {height} px, {name}, {depth}-bit: up to "
            f"{decoded} bytes decoded; at most {size_text(expected.max_bytes)} are accepted",
        )
    if expected.sides is not None and (height, width) not in expected.sides:
        found = (height, width) if colour == 0 else (height, width, 3 if colour in (2, 3) else 4)
        line = expected.wrong_shape(found) if expected.wrong_shape else f"{width} x {height} px"
        raise ApiError(422, f"{what}: {line} (from the PNG's header)")


def _load_png(data: bytes, what: str, expected: Expected) -> np.ndarray:
    import cv2

    _check_png_header(data, what, expected)
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise ApiError(400, f"{what}: not a readable PNG")
    if array.ndim == 3 and array.shape[2] == 3:
        array = array[..., ::-1]  # OpenCV decodes to BGR
    elif array.ndim == 3 and array.shape[2] == 4:
        array = array[..., [2, 1, 0, 3]]  # BGRA
    return np.ascontiguousarray(array)


def _load_tiff(data: bytes, what: str, expected: Expected) -> np.ndarray:
    import tifffile

    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tif:
            if not tif.series:
                raise ApiError(400, f"{what}: not a readable TIFF (it holds no image)")
            series = tif.series[0]  # what tifffile.imread reads
            shape, dtype = tuple(series.shape), np.dtype(series.dtype)
            expected.check(what, "the TIFF's tags say", shape, dtype)
            # A compressed strip can inflate far past the size its tags declare before
            # anything checks it (a deflate bomb): only raw strips are decoded.
            packed = sorted({p.compression.name for p in series.pages if p.compression != 1})
            if packed:
                raise ApiError(
                    415,
                    f"{what}: a TIFF compressed with {', '.join(packed)}; the service decodes "
                    "only uncompressed TIFF (or send PNG or .npy)",
                )
            return tif.asarray()
    except ApiError:
        raise
    except Exception as exc:  # tifffile raises many kinds on a broken file
        raise ApiError(400, f"{what}: not a readable TIFF ({_short(exc)})") from None


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:120] or type(exc).__name__


def decode_array(data: bytes, what: str, expected: Expected | None = None) -> np.ndarray:
    """The array a ``.npy``, PNG or TIFF body holds, its header checked against ``expected``
    (by default: at most ``Limits.decoded`` bytes, any shape) before it is decoded."""
    expected = expected or Expected()
    if not data:
        raise ApiError(400, f"{what}: the request body is empty; expected a {FORMATS} file")
    kind = kind_of(data)
    if kind == "npy":
        return _load_npy(data, what, expected)
    if kind == "png":
        return _load_png(data, what, expected)
    if kind == "tiff":
        return _load_tiff(data, what, expected)
    raise ApiError(415, f"{what}: the body is not a {FORMATS} file (unrecognised first bytes)")


def decode_image(
    data: bytes, shape: tuple[int, int, int], max_bytes: int = Limits().decoded
) -> np.ndarray:
    """A cell's image as float32 ``(H, W, C)`` in ``[0, 1]``, checked against ``shape``."""
    what = "image"
    array = decode_array(data, what, image_expected(shape, max_bytes))
    side_h, side_w, bands = shape
    if array.ndim == 2:
        array = array[..., None]
    if (
        array.ndim == 3
        and array.shape[0] == bands
        and array.shape[1:] == (side_h, side_w)
        and array.shape[2] != bands
    ):
        array = np.moveaxis(array, 0, -1)  # a planar (bands-first) TIFF
    if array.shape != shape:
        raise ApiError(422, f"image: {_image_shape_line(tuple(array.shape), shape)}")
    line = _image_dtype_line(array.dtype)
    if line:
        raise ApiError(422, f"image: {line}")
    if array.dtype == np.uint8:
        image = array.astype(np.float32) / np.float32(255)
    elif array.dtype == np.uint16:
        image = array.astype(np.float32) / np.float32(65535)
    else:
        image = array.astype(np.float32, copy=False)
        low, high = float(image.min()), float(image.max())
        if not (low >= 0 and high <= 1):  # NaN fails both
            found = "NaN" if np.isnan(image).any() else f"values in [{low:.6g}, {high:.6g}]"
            raise ApiError(422, f"image: holds {found}; expected float values in [0, 1]")
    return np.ascontiguousarray(image)


def decode_labels(data: bytes, what: str, expected: Expected | None = None) -> np.ndarray:
    """One cell's labels (``.npy``, PNG or TIFF), checked against ``expected``
    (:func:`labels_expected`) from the header; :func:`check_labels` checks the values."""
    return decode_array(data, what, expected)


def check_labels(
    array: np.ndarray, cell_size: int, margin: int, n_classes: int, ignore: int, dtype, what: str
) -> np.ndarray:
    """A cell's labels as the pipeline's pool holds them: the footprint ``(S + 2m, S + 2m)``
    with the margin set to ``ignore``; ``(S, S)`` (the cell alone) is padded with it."""
    side = cell_size + 2 * margin
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.shape not in ((side, side), (cell_size, cell_size)):
        expected = _label_shapes_text(cell_size, margin)
        raise ApiError(
            422, f"{what}: shape {tuple(array.shape)}; expected {expected} class ids of one cell"
        )
    line = _label_dtype_line(array.dtype)
    if line:
        raise ApiError(422, f"{what}: {line}")
    bad = (array < 0) | ((array >= n_classes) & (array != ignore))
    if bad.any():
        shown = ", ".join(str(int(v)) for v in np.unique(array[bad])[:5])
        raise ApiError(
            422,
            f"{what}: holds {shown}; expected class ids 0..{n_classes - 1} "
            f"or the ignore index {ignore}",
        )
    if array.shape[0] == side:  # the footprint: its margin is never labelled
        array = array[margin : margin + cell_size, margin : margin + cell_size]
    out = np.full((side, side), ignore, dtype=dtype)
    out[margin : margin + cell_size, margin : margin + cell_size] = array
    return out


def _zip_directory_size(data: bytes) -> int | None:
    """The size of a zip's central directory as ``zipfile`` will read it (from the end of
    central directory record, or the zip64 one before it); ``None`` without the record."""
    at = data.rfind(b"PK\x05\x06", max(0, len(data) - 22 - 65535))
    if at < 0 or len(data) - at < 22:
        return None
    (size,) = struct.unpack_from("<I", data, at + 12)
    locator = at - 20
    if locator >= 56 and data[locator : locator + 4] == b"PK\x06\x07":
        record = data[locator - 56 : locator]
        if record[:4] == b"PK\x06\x06":
            (size,) = struct.unpack_from("<Q", record, 40)
    return size


def decode_label_bundle(
    data: bytes, expected: Expected | None = None
) -> dict[tuple[int, int], np.ndarray]:
    """The arrays of a ``.npz`` body, keyed by cell ``(row, col)`` from their names ``ROW_COL``.

    Before a member is decompressed: the zip's directory must fit ``expected.max_arrays``
    members, every name must be a cell, and what the members decompress to
    (``ZipInfo.file_size``) must fit ``expected.max_bytes`` together; then each
    member's ``.npy`` header is checked as a single body's is.
    """
    what = "labels"
    expected = expected or Expected()
    if not data:
        raise ApiError(400, f"{what}: the request body is empty; expected a .npz of ROW_COL arrays")
    if kind_of(data) != "npz":
        raise ApiError(
            415, f"{what}: the body is not a .npz file; expected arrays named ROW_COL (numpy.savez)"
        )
    directory = _zip_directory_size(data)
    if directory is None:
        raise ApiError(400, f"{what}: not a readable .npz (no end of central directory record)")
    if directory > expected.max_arrays * _ZIP_ENTRY_BYTES:
        raise ApiError(
            413,
            f"{what}: the .npz's directory is {directory} bytes, more than a bundle of at most "
            f"{expected.max_arrays} arrays (one per cell of the grid) needs",
        )
    out: dict[tuple[int, int], np.ndarray] = {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            members, total = [], 0
            for info in archive.infolist():
                match = _CELL_KEY.match(info.filename)
                if not match:
                    name = info.filename.removesuffix(".npy")
                    raise ApiError(
                        422, f"{what}: array {name[:40]!r}; expected names ROW_COL, e.g. '3_12'"
                    )
                total += info.file_size
                if total > expected.max_bytes:
                    raise ApiError(
                        413,
                        f"{what}: the .npz's member {info.filename[:40]!r} decompresses to "
                        f"{info.file_size} bytes, {total} with the members before it; at most "
                        f"{size_text(expected.max_bytes)} are accepted",
                    )
                if len(members) == expected.max_arrays:
                    raise ApiError(
                        413,
                        f"{what}: the .npz holds more than {expected.max_arrays} arrays, "
                        "one per cell of the grid",
                    )
                members.append(((int(match[1]), int(match[2])), info))
            for cell, info in members:
                with archive.open(info) as fp:
                    out[cell] = _read_npy(
                        fp, info.file_size, f"labels of cell {list(cell)}", expected
                    )
    except ApiError:
        raise
    except (
        ValueError,
        OSError,
        EOFError,
        NotImplementedError,
        RuntimeError,
        struct.error,
        zlib.error,
        zipfile.BadZipFile,
    ) as exc:
        raise ApiError(400, f"{what}: not a readable .npz ({_short(exc)})") from None
    if not out:
        raise ApiError(422, f"{what}: the .npz holds no arrays")
    return out


def npy_bytes(array: np.ndarray) -> bytes:
    """``array`` as a ``.npy`` file's bytes (what a client posts)."""
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def npz_bytes(arrays: dict[tuple[int, int], np.ndarray]) -> bytes:
    """Labels of several cells as one ``.npz`` body, arrays named ``ROW_COL``."""
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{f"{r}_{c}": a for (r, c), a in arrays.items()})
    return buffer.getvalue()
