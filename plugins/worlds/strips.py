"""Painting a map a strip of rows at a time, and planes stored for that.

A whole-map pass needs a dozen full-size working planes; a strip of
``STRIP_ROWS`` rows needs them for that strip only. ``RowBlocks`` holds an
input plane as blocks of rows, each in its own anonymous memory mapping, so
that the rows every painter is past can be handed back to the OS at once
(malloc often keeps freed heap memory for itself). ``BoxedPlane`` holds a
plane that is zero outside one box (the lake's) as that box only. Both are
read like arrays, by row ranges: ``plane[y0:y1]``.
"""

from __future__ import annotations

import mmap
from collections.abc import Iterator

import numpy as np

from novelmap_worlds.masks import Box

#: Rows painted at a time; any height gives the same bytes.
STRIP_ROWS = 128


def strips(height: int, rows: int = STRIP_ROWS) -> Iterator[tuple[int, int]]:
    """``(y0, y1)`` of consecutive strips of ``rows`` rows covering ``height``."""
    for y0 in range(0, height, rows):
        yield y0, min(y0 + rows, height)


def _mapped_copy(a: np.ndarray, dtype, base) -> np.ndarray:
    """``a`` (less ``base`` unless ``None``) as ``dtype`` in its own memory mapping."""
    buffer = mmap.mmap(-1, max(a.size * np.dtype(dtype).itemsize, 1))
    out = np.frombuffer(buffer, dtype, a.size).reshape(a.shape)
    if base is None:
        out[...] = a
    else:
        np.subtract(a, base, out=out, casting="unsafe")
    return out


class RowBlocks:
    """A 2-D array held as blocks of ``rows`` rows; ``blocks[y0:y1]`` reads rows
    like an array does (a view inside one block, a copy across blocks) and
    ``drop_above(y)`` frees every block that lies wholly above row ``y``.

    Integers are stored less their minimum in the narrowest unsigned type
    that holds their range (crown ids: -1 .. some 10^4 fit 16 bits) and
    handed back in their own type.
    """

    def __init__(self, array: np.ndarray, rows: int = STRIP_ROWS) -> None:
        self.shape, self.dtype, self.rows = array.shape, array.dtype, rows
        self.base = None
        stored = array.dtype
        if array.dtype.kind in "iu" and array.size:
            lo, hi = int(array.min()), int(array.max())
            narrower = [
                t for t in (np.uint8, np.uint16, np.uint32) if t().itemsize < stored.itemsize
            ]
            stored = next((np.dtype(t) for t in narrower if hi - lo <= np.iinfo(t).max), stored)
            if stored != array.dtype:
                self.base = array.dtype.type(lo)
        self._blocks: list[np.ndarray | None] = [
            _mapped_copy(array[y0:y1], stored, self.base) for y0, y1 in strips(array.shape[0], rows)
        ]

    def __getitem__(self, rows: slice) -> np.ndarray:
        start, stop, step = rows.indices(self.shape[0])
        if step != 1:
            raise IndexError("RowBlocks reads contiguous row ranges only")
        if start >= stop:
            return np.empty((0,) + self.shape[1:], self.dtype)
        first, last = start // self.rows, (stop - 1) // self.rows
        parts = []
        for i in range(first, last + 1):
            block = self._blocks[i]
            if block is None:
                raise IndexError(f"rows {i * self.rows}.. were dropped")
            lo = max(start - i * self.rows, 0)
            parts.append(block[lo : stop - i * self.rows])
        out = parts[0] if len(parts) == 1 else np.concatenate(parts)
        if self.base is not None:
            out = out.astype(self.dtype)
            out += self.base
        return out

    def drop_above(self, y: int) -> None:
        done = len(self._blocks) if y >= self.shape[0] else y // self.rows
        for i in range(done):
            self._blocks[i] = None


class BoxedPlane:
    """A 2-D plane that is zero outside ``box`` (``None``: zero everywhere),
    holding only ``values`` inside it; ``plane[y0:y1]`` gives full rows."""

    def __init__(self, shape: tuple[int, int], box: Box | None, values: np.ndarray) -> None:
        self.shape, self.box, self.values, self.dtype = shape, box, values, values.dtype

    def __getitem__(self, rows: slice) -> np.ndarray:
        start, stop, step = rows.indices(self.shape[0])
        if step != 1:
            raise IndexError("BoxedPlane reads contiguous row ranges only")
        out = np.zeros((max(stop - start, 0), self.shape[1]), self.dtype)
        if self.box is not None:
            a, b = max(start, self.box[0].start), min(stop, self.box[0].stop)
            if a < b:
                r0 = self.box[0].start
                out[a - start : b - start, self.box[1]] = self.values[a - r0 : b - r0]
        return out


def hold_in_blocks(obj, names: tuple[str, ...], rows: int = STRIP_ROWS) -> None:
    """Replace the arrays ``obj.<name>`` by ``RowBlocks``, one at a time, so
    that each full array can be freed before the next is copied."""
    for name in names:
        setattr(obj, name, RowBlocks(getattr(obj, name), rows))


def drop_above(y: int, *objs) -> None:
    """Drop the rows above ``y`` of every ``RowBlocks`` attribute of ``objs``."""
    for obj in objs:
        for value in vars(obj).values():
            if isinstance(value, RowBlocks):
                value.drop_above(y)
