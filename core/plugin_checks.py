"""Checks of what plugins hand back, so that a plugin's fault is named as one.

The pipeline calls these on every plugin output it relies on. Each raises
``PluginError`` naming the rule that was broken, with ``plugin`` set to the
``where`` it was given (normally ``plugin_label(spec)``), so that the CLI can
print one line and exit with code 3 instead of a novelmap traceback.

The checks are cheap: type, dtype, ndim and shape, plus at most one pass over
an array's values (in blocks, for maps that fill a good part of the memory).

Rules, in short:

* heatmaps (``NoveltyEstimator.score``): a floating-point ndarray ``(N, h, w)``
  with ``h, w >= 1``. NaN means *unknown* for a patch (``cell_novelty`` and
  ``heatmap_gradient`` skip it) and is allowed, but every heatmap needs at
  least one known patch; +-inf is always a fault.
* probabilities (``Segmenter.predict_proba``): a floating-point ndarray
  ``(N, H, W, K)``, every value finite and in ``[0, 1]``, summing to 1 over
  ``K`` within ``1e-3``. No NaN: a segmenter always has an answer.
* world (``WorldSource.load``): a ``World`` whose survey is a ``MapData`` with
  a float32 ``(H, W, C)`` image in ``[0, 1]`` (no NaN) and integer ``(H, W)``
  labels holding class ids or the ignore index; the same for the calibration
  and test maps when present, which must have the survey's band count. An
  image or label map may be a lazy array (``novelmap.geo.windowed``): its dtype and
  shape are checked, and its values on one window of ``SAMPLE_WINDOW`` px at
  the map's centre; it is never read whole.
"""

from __future__ import annotations

import re
import reprlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from novelmap.errors import PluginError, UserError
from novelmap.geo.windowed import is_lazy
from novelmap.interfaces import MapData, World

#: How far the per-pixel probability sums may stray from 1.
PROBA_SUM_TOLERANCE = 1e-3
#: Elements per block when scanning a large array (about 16 MB of float32).
_BLOCK_ELEMENTS = 4 * 1024 * 1024
#: Side in pixels of the one window a lazy map's values are checked on.
SAMPLE_WINDOW = 256

_repr = reprlib.Repr()
_repr.maxstring = 40
_repr.maxother = 40
_repr.maxlist = _repr.maxtuple = _repr.maxdict = 4


def one_line(text: str, limit: int = 300) -> str:
    """``text`` with its whitespace runs (newlines included) made single spaces, cut to ``limit``."""
    text = re.sub(r"\s+", " ", str(text)).strip()
    return text if len(text) <= limit else text[: limit - 3] + "..."


def short_repr(value: Any) -> str:
    """A short one-line repr of a value a plugin returned, for error messages."""
    return one_line(_repr.repr(value), 80)


def plugin_label(spec: Any) -> str:
    """``"<kind> plugin '<name>' (distribution '<dist>')"`` for a registry ``PluginSpec``."""
    return f"{spec.kind} plugin '{spec.name}' (distribution '{spec.distribution}')"


@contextmanager
def guard(label: str | None, what: str) -> Iterator[None]:
    """Turn an exception a plugin raises inside the block into ``PluginError``.

    ``what`` names the call, e.g. ``"score()"``; the message becomes
    ``"score() raised ValueError: <its message>"`` with ``plugin=label``,
    chained from the original (``raise ... from exc``), so the traceback
    is kept for ``--debug`` and log files. ``UserError`` and ``PluginError``
    (a plugin may say its input is bad, or name its own fault) pass unchanged,
    except that a ``PluginError`` without a ``plugin`` gets ``label``.
    ``KeyboardInterrupt`` and ``SystemExit`` are not ``Exception`` and pass too.
    """
    try:
        yield
    except UserError:
        raise
    except PluginError as exc:
        if exc.plugin is None:
            exc.plugin = label
        raise
    except Exception as exc:
        message = one_line(str(exc))
        text = f"{what} raised {type(exc).__name__}" + (f": {message}" if message else "")
        raise PluginError(text, plugin=label) from exc


def _fault(where: str | None, message: str) -> PluginError:
    return PluginError(message, plugin=where)


def _type_name(value: Any) -> str:
    return type(value).__name__


def _blocks(array: np.ndarray) -> Iterator[np.ndarray]:
    """``array`` in blocks along its first axis, each about ``_BLOCK_ELEMENTS`` elements."""
    if array.ndim == 0 or array.shape[0] == 0:
        yield array
        return
    per_row = max(1, array.size // array.shape[0])
    step = max(1, _BLOCK_ELEMENTS // per_row)
    for start in range(0, array.shape[0], step):
        yield array[start : start + step]


def _float_array(out: Any, call: str, where: str | None, layout: str) -> np.ndarray:
    if not isinstance(out, np.ndarray):
        raise _fault(where, f"{call} returned {_type_name(out)}; expected a float ndarray {layout}")
    if not np.issubdtype(out.dtype, np.floating):
        raise _fault(
            where, f"{call} returned a {out.dtype} array; expected a float ndarray {layout}"
        )
    return out


def check_heatmaps(
    out: Any, n_images: int, where: str | None, *, call: str = "score()"
) -> np.ndarray:
    """Check an estimator's heatmaps for ``n_images`` images; return them unchanged.

    A float ndarray ``(n_images, h, w)``, ``h, w >= 1``; NaN marks an unknown
    patch and is allowed, as long as each heatmap has a known one; inf is a fault.
    """
    out = _float_array(out, call, where, "(N, h, w)")
    if out.ndim != 3 or out.shape[0] != n_images or 0 in out.shape[1:]:
        raise _fault(
            where,
            f"{call} returned heatmaps of shape {tuple(out.shape)}; expected "
            f"(N, h, w) with N = {n_images} images and h, w >= 1",
        )
    if n_images == 0:
        return out
    all_nan: list[int] = []
    for first, block in _offset_blocks(out):
        if np.isinf(block).any():
            i = first + int(np.flatnonzero(np.isinf(block).any(axis=(1, 2)))[0])
            raise _fault(
                where,
                f"{call} returned an infinite novelty in heatmap {i}; "
                "expected finite values (NaN only for unknown patches)",
            )
        nan_maps = np.isnan(block).all(axis=(1, 2))
        all_nan.extend(first + int(i) for i in np.flatnonzero(nan_maps))
    if all_nan:
        shown = ", ".join(map(str, all_nan[:5])) + (", ..." if len(all_nan) > 5 else "")
        raise _fault(
            where,
            f"{call} returned heatmaps that are NaN everywhere (image {shown}); "
            "NaN marks unknown patches, and every heatmap needs at least one known patch",
        )
    return out


def _offset_blocks(array: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    first = 0
    for block in _blocks(array):
        yield first, block
        first += len(block)


def check_proba(
    out: Any,
    n_images: int,
    height: int,
    width: int,
    n_classes: int,
    where: str | None,
    *,
    call: str = "predict_proba()",
) -> np.ndarray:
    """Check a segmenter's class probabilities; return them unchanged.

    A float ndarray ``(n_images, height, width, n_classes)``, finite (no NaN),
    in ``[0, 1]`` and summing to 1 over the classes within ``PROBA_SUM_TOLERANCE``.
    """
    out = _float_array(out, call, where, "(N, H, W, K)")
    expected = (n_images, height, width, n_classes)
    if out.shape != expected:
        raise _fault(
            where,
            f"{call} returned probabilities of shape {tuple(out.shape)}; expected "
            f"(N, H, W, K) = {expected}",
        )
    if out.size == 0:
        return out
    for block in _blocks(out):
        low, high = float(block.min()), float(block.max())
        if not (np.isfinite(low) and np.isfinite(high)):
            kind = "NaN" if np.isnan(block).any() else "infinite values"
            raise _fault(where, f"{call} returned {kind}; expected probabilities in [0, 1]")
        if low < 0 or high > 1:
            bad = low if low < 0 else high
            raise _fault(
                where, f"{call} returned a probability of {bad:.6g}; expected values in [0, 1]"
            )
        error = float(np.abs(block.sum(axis=-1, dtype=np.float64) - 1.0).max())
        if error > PROBA_SUM_TOLERANCE:
            raise _fault(
                where,
                f"{call} returned probabilities that do not sum to 1 over the classes "
                f"(off by up to {error:.3g})",
            )
    return out


def check_world(world: Any, where: str | None, *, call: str = "load()") -> World:
    """Check what a world plugin loaded; return it unchanged.

    Cheap: types, dtypes and shapes, and one blockwise pass over each image
    (its range) and each label map (its values) held in memory; a lazy one is
    checked on one window.
    """
    if not isinstance(world, World):
        raise _fault(where, f"{call} returned {_type_name(world)}; expected a novelmap World")
    names = world.class_names
    if (
        not isinstance(names, tuple)
        or not names
        or not all(isinstance(n, str) and n for n in names)
    ):
        raise _fault(
            where, f"{call}: class_names is {short_repr(names)}; expected a tuple of names"
        )
    ignore = world.ignore_index
    if not isinstance(ignore, int | np.integer) or isinstance(ignore, bool | np.bool_):
        raise _fault(where, f"{call}: ignore_index is {short_repr(ignore)}; expected an integer")
    if 0 <= int(ignore) < len(names):
        raise _fault(
            where,
            f"{call}: ignore_index {int(ignore)} is also a class id (0..{len(names) - 1})",
        )
    if not isinstance(world.survey, MapData):
        raise _fault(where, f"{call}: survey is {_type_name(world.survey)}; expected a MapData")
    bands = _check_map(world.survey, "survey", len(names), int(ignore), call, where, None)
    for role in ("calibration", "test"):
        data = getattr(world, role)
        if data is None:
            continue
        if not isinstance(data, MapData):
            raise _fault(where, f"{call}: {role} is {_type_name(data)}; expected a MapData or None")
        _check_map(data, role, len(names), int(ignore), call, where, bands)
    return world


def _describe_array(array: Any) -> str:
    if isinstance(array, np.ndarray) or is_lazy(array):
        kind = "array" if isinstance(array, np.ndarray) else f"lazy {_type_name(array)}"
        return f"a {array.dtype} {kind} of shape {tuple(array.shape)}"
    return _type_name(array)


def _sample_window(shape: tuple[int, ...]) -> tuple[slice, slice]:
    """The window a lazy map is checked on: ``SAMPLE_WINDOW`` px square at its centre."""
    h, w = shape[:2]
    y0, x0 = max(0, (h - SAMPLE_WINDOW) // 2), max(0, (w - SAMPLE_WINDOW) // 2)
    return slice(y0, min(h, y0 + SAMPLE_WINDOW)), slice(x0, min(w, x0 + SAMPLE_WINDOW))


def _read_sample(array: Any, role: str, what: str, call: str, where: str | None) -> np.ndarray:
    rows, cols = _sample_window(array.shape)
    with guard(where, f"reading a window of the {role} {what}"):
        out = array[rows, cols]
    expected = (rows.stop - rows.start, cols.stop - cols.start) + tuple(array.shape[2:])
    if not isinstance(out, np.ndarray) or out.shape != expected or out.dtype != array.dtype:
        raise _fault(
            where,
            f"{call}: a window of the lazy {role} {what} is {_describe_array(out)}; "
            f"expected a {array.dtype} ndarray of shape {expected}",
        )
    return out


def _check_map(
    data: MapData,
    role: str,
    n_classes: int,
    ignore: int,
    call: str,
    where: str | None,
    bands: int | None,
) -> int:
    image, labels = data.image, data.labels
    arrays = (isinstance(image, np.ndarray) or is_lazy(image)) and (
        isinstance(labels, np.ndarray) or is_lazy(labels)
    )
    if (
        not (isinstance(image, np.ndarray) or is_lazy(image))
        or len(image.shape) != 3
        or image.dtype != np.float32
    ):
        raise _fault(
            where,
            f"{call}: the {role} image is {_describe_array(image)}; expected float32 (H, W, C)",
        )
    if 0 in image.shape:
        raise _fault(where, f"{call}: the {role} image has shape {tuple(image.shape)}; it is empty")
    if bands is not None and image.shape[2] != bands:
        raise _fault(
            where,
            f"{call}: the {role} image has {image.shape[2]} bands, the survey {bands}",
        )
    if not arrays or tuple(labels.shape) != tuple(image.shape[:2]):
        got = f"shape {tuple(labels.shape)}" if arrays else _type_name(labels)
        raise _fault(
            where,
            f"{call}: the {role} labels have {got}; expected (H, W) = {tuple(image.shape[:2])}",
        )
    if not np.issubdtype(labels.dtype, np.integer):
        raise _fault(
            where, f"{call}: the {role} labels are {labels.dtype}; expected integer class ids"
        )
    # A lazy map is checked on one window, not read whole.
    image_values = (
        image if isinstance(image, np.ndarray) else _read_sample(image, role, "image", call, where)
    )
    for block in _blocks(image_values):
        low, high = float(block.min()), float(block.max())
        if not (low >= 0 and high <= 1):  # NaN fails both comparisons
            what = "NaN" if np.isnan(block).any() else f"values in [{low:.6g}, {high:.6g}]"
            raise _fault(where, f"{call}: the {role} image holds {what}; expected values in [0, 1]")
    label_values = (
        labels
        if isinstance(labels, np.ndarray)
        else _read_sample(labels, role, "labels", call, where)
    )
    _check_label_values(label_values, n_classes, ignore, role, call, where)
    return int(image.shape[2])


def _check_label_values(
    labels: np.ndarray, n_classes: int, ignore: int, role: str, call: str, where: str | None
) -> None:
    bad: set[int] = set()
    for block in _blocks(labels):
        if block.dtype == np.uint8:
            counts = np.bincount(block.ravel(), minlength=256)
            values = np.flatnonzero(counts)
            bad.update(int(v) for v in values if v >= n_classes and v != ignore)
        else:
            mask = (block < 0) | ((block >= n_classes) & (block != ignore))
            if mask.any():
                bad.update(int(v) for v in np.unique(block[mask])[:8])
        if len(bad) >= 8:
            break
    if bad:
        shown = ", ".join(map(str, sorted(bad)[:8]))
        raise _fault(
            where,
            f"{call}: the {role} labels hold {shown}; expected class ids 0..{n_classes - 1} "
            f"or the ignore index {ignore}",
        )
