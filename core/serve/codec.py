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
(400/415/422) with one line.
"""

from __future__ import annotations

import io
import re
import zipfile

import numpy as np

from novelmap.serve.errors import ApiError

NPY_MAGIC = b"\x93NUMPY"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
ZIP_MAGIC = b"PK\x03\x04"
FORMATS = ".npy, PNG or TIFF"
_CELL_KEY = re.compile(r"^(\d{1,9})_(\d{1,9})(\.npy)?$")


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


def _load_npy(data: bytes, what: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        raise ApiError(400, f"{what}: not a readable .npy array ({_short(exc)})") from None
    except (OSError, EOFError) as exc:
        raise ApiError(400, f"{what}: not a readable .npy array ({_short(exc)})") from None


def _load_png(data: bytes, what: str) -> np.ndarray:
    import cv2

    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise ApiError(400, f"{what}: not a readable PNG")
    if array.ndim == 3 and array.shape[2] == 3:
        array = array[..., ::-1]  # OpenCV decodes to BGR
    elif array.ndim == 3 and array.shape[2] == 4:
        array = array[..., [2, 1, 0, 3]]  # BGRA
    return np.ascontiguousarray(array)


def _load_tiff(data: bytes, what: str) -> np.ndarray:
    import tifffile

    try:
        return tifffile.imread(io.BytesIO(data))
    except Exception as exc:  # tifffile raises many kinds on a broken file
        raise ApiError(400, f"{what}: not a readable TIFF ({_short(exc)})") from None


def _short(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:120] or type(exc).__name__


def decode_array(data: bytes, what: str) -> np.ndarray:
    """The array a ``.npy``, PNG or TIFF body holds."""
    if not data:
        raise ApiError(400, f"{what}: the request body is empty; expected a {FORMATS} file")
    kind = kind_of(data)
    if kind == "npy":
        return _load_npy(data, what)
    if kind == "png":
        return _load_png(data, what)
    if kind == "tiff":
        return _load_tiff(data, what)
    raise ApiError(415, f"{what}: the body is not a {FORMATS} file (unrecognised first bytes)")


def decode_image(data: bytes, shape: tuple[int, int, int]) -> np.ndarray:
    """A cell's image as float32 ``(H, W, C)`` in ``[0, 1]``, checked against ``shape``."""
    what = "image"
    array = decode_array(data, what)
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
        raise ApiError(
            422,
            f"image: shape {tuple(array.shape)}; expected {shape}: the camera footprint of one "
            "cell (cell_size + 2 * margin px square), bands last",
        )
    if array.dtype == np.uint8:
        image = array.astype(np.float32) / np.float32(255)
    elif array.dtype == np.uint16:
        image = array.astype(np.float32) / np.float32(65535)
    elif np.issubdtype(array.dtype, np.floating):
        image = array.astype(np.float32, copy=False)
        low, high = float(image.min()), float(image.max())
        if not (low >= 0 and high <= 1):  # NaN fails both
            found = "NaN" if np.isnan(image).any() else f"values in [{low:.6g}, {high:.6g}]"
            raise ApiError(422, f"image: holds {found}; expected float values in [0, 1]")
    else:
        raise ApiError(
            422, f"image: dtype {array.dtype}; expected float32 in [0, 1], uint8 or uint16"
        )
    return np.ascontiguousarray(image)


def check_labels(
    array: np.ndarray, cell_size: int, margin: int, n_classes: int, ignore: int, dtype, what: str
) -> np.ndarray:
    """A cell's labels as the pipeline's pool holds them: the footprint ``(S + 2m, S + 2m)``
    with the margin set to ``ignore``; ``(S, S)`` (the cell alone) is padded with it."""
    side = cell_size + 2 * margin
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if array.shape not in ((side, side), (cell_size, cell_size)):
        expected = f"({cell_size}, {cell_size})" + (f" or ({side}, {side})" if margin else "")
        raise ApiError(
            422, f"{what}: shape {tuple(array.shape)}; expected {expected} class ids of one cell"
        )
    if not np.issubdtype(array.dtype, np.integer) or array.dtype == np.bool_:
        raise ApiError(422, f"{what}: dtype {array.dtype}; expected integer class ids")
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


def decode_label_bundle(data: bytes) -> dict[tuple[int, int], np.ndarray]:
    """The arrays of a ``.npz`` body, keyed by cell ``(row, col)`` from their names ``ROW_COL``."""
    what = "labels"
    if not data:
        raise ApiError(400, f"{what}: the request body is empty; expected a .npz of ROW_COL arrays")
    if kind_of(data) != "npz":
        raise ApiError(
            415, f"{what}: the body is not a .npz file; expected arrays named ROW_COL (numpy.savez)"
        )
    out: dict[tuple[int, int], np.ndarray] = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as bundle:
            for name in bundle.files:
                match = _CELL_KEY.match(name)
                if not match:
                    raise ApiError(
                        422, f"{what}: array {name[:40]!r}; expected names ROW_COL, e.g. '3_12'"
                    )
                out[(int(match[1]), int(match[2]))] = bundle[name]
    except ApiError:
        raise
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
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
