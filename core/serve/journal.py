"""A session's write-ahead log of steps: ``journal.log``, one record and one fsync per step.

The planner service answers every step of a mission only once the step is
durable. Rewriting ``session.json`` and the step's arrays, each atomically,
cost three ``fsync``s, about half of a step. A step now appends one record
to the session's journal and syncs it once (``fdatasync``); ``session.json``
is a snapshot, rewritten at the other events (a mission opened or ended,
labels, a retrain), which names the last record it holds (``journal_seq``).

A record, little-endian::

    b"NMJ1" | u32 payload length | u32 CRC-32 of the payload | payload
    payload = u32 header length | header (JSON) | the arrays' bytes, C order, one after another

The header is ``{"seq": N, "arrays": [[name, dtype, shape], ...], ...}`` plus
what the caller stored (``novelmap.serve.sessions``: the step's change to its
mission). ``seq`` counts up from the snapshot's.

Reading back: records are checked in order. A last record that is incomplete
or fails its CRC is a write a kill or a power loss cut short: it was never
synced, so never answered, and is cut off (the file is truncated to the
records before it). A bad record with more after it is damage, and is refused.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.rundir.results import CRASH_ENV

MAGIC = b"NMJ1"
_FRAME = struct.Struct("<4sII")
_HEADER_LEN = struct.Struct("<I")
#: dtypes an array of a record may have: numbers only (nothing numpy would unpickle).
_KINDS = "biuf"


def _crash_point(where: str, seq: int) -> None:
    """Crash tests: ``NOVELMAP_TEST_CRASH_AT=journal-torn:N`` (half of record N written)
    or ``journal-unsynced:N`` (all of it, not synced) SIGKILLs the service there."""
    if os.environ.get(CRASH_ENV) == f"{where}:{seq}":
        os.kill(os.getpid(), signal.SIGKILL)


def _sync(fd: int) -> None:
    # fdatasync flushes the data and the size, which is all a reader needs.
    (getattr(os, "fdatasync", None) or os.fsync)(fd)


def fsync_dir(path: Path) -> None:
    """Sync a folder's entries (the names renamed or created in it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        written = os.pwrite(fd, view, offset)
        view, offset = view[written:], offset + written


def encode(seq: int, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """One record: ``header`` (JSON) with ``seq`` and the arrays' names, dtypes and shapes."""
    blobs = [np.ascontiguousarray(a) for a in arrays.values()]
    meta = {
        **header,
        "seq": seq,
        "arrays": [[n, a.dtype.str, list(a.shape)] for n, a in zip(arrays, blobs, strict=True)],
    }
    text = json.dumps(meta, sort_keys=True, allow_nan=False).encode("utf-8")
    payload = b"".join([_HEADER_LEN.pack(len(text)), text, *(a.tobytes() for a in blobs)])
    return _FRAME.pack(MAGIC, len(payload), zlib.crc32(payload)) + payload


class Journal:
    """``journal.log`` of one session: appends records, indexes the arrays they hold.

    ``damaged(problem)`` makes the error for a journal that cannot be read back.
    Not thread-safe: the session's lock serialises its use.
    """

    def __init__(self, path: Path, damaged: Callable[[str], Exception]) -> None:
        self.path, self.damaged = path, damaged
        self.seq = 0
        self.size = 0
        #: name -> (offset of its bytes in the file, dtype, shape), for ``array``.
        self.index: dict[str, tuple[int, np.dtype, tuple[int, ...]]] = {}
        self._fd: int | None = None

    # -- reading ------------------------------------------------------------------
    def load(self, after: int) -> list[dict[str, Any]]:
        """Read the file back: the headers of the records past ``after`` (the snapshot's
        ``journal_seq``), in order. A torn last record is cut off."""
        self.close()
        self.seq, self.size, self.index = after, 0, {}
        if not self.path.is_file():
            return []
        data = self.path.read_bytes()
        headers, offset, last = [], 0, 0
        while offset < len(data):
            record = self._record(data, offset)
            if record is None:  # torn: never synced, never answered
                self._open()
                os.ftruncate(self._fd, offset)
                _sync(self._fd)
                break
            header, end = record
            if header["seq"] <= last:
                raise self.damaged(f"record {header['seq']} at byte {offset} is out of order")
            if header["seq"] > after:
                headers.append(header)
            last, offset = header["seq"], end
        self.seq = max(after, last)
        self.size = offset
        return headers

    def _record(self, data: bytes, offset: int) -> tuple[dict[str, Any], int] | None:
        """The header and end of the record at ``offset``; ``None`` when it is the torn tail."""
        if len(data) - offset < _FRAME.size:
            return None
        magic, length, crc = _FRAME.unpack_from(data, offset)
        start, end = offset + _FRAME.size, offset + _FRAME.size + length
        if end > len(data):
            return None
        payload = data[start:end]
        if magic != MAGIC or zlib.crc32(payload) != crc:
            if end == len(data):
                return None  # the last write, cut short by a power loss
            raise self.damaged(f"the record at byte {offset} is damaged (bad magic or CRC)")
        try:
            (n,) = _HEADER_LEN.unpack_from(payload, 0)
            header = json.loads(payload[4 : 4 + n].decode("utf-8"))
            at = start + 4 + n
            for name, dtype, shape in header["arrays"]:
                dt, shape = np.dtype(dtype), tuple(int(s) for s in shape)
                if dt.kind not in _KINDS or dt.hasobject:
                    raise ValueError(f"dtype {dtype}")
                self.index[str(name)] = (at, dt, shape)
                at += dt.itemsize * int(np.prod(shape, dtype=np.int64))
            if at != end or not isinstance(header["seq"], int):
                raise ValueError("sizes")
        except (ValueError, KeyError, TypeError, struct.error) as exc:
            raise self.damaged(f"the record at byte {offset} does not decode ({exc})") from None
        return header, end

    def array(self, name: str) -> np.ndarray | None:
        """The array ``name`` of a record, ``None`` when no record holds it."""
        entry = self.index.get(name)
        if entry is None:
            return None
        offset, dtype, shape = entry
        self._open()
        nbytes = dtype.itemsize * int(np.prod(shape, dtype=np.int64))
        raw = os.pread(self._fd, nbytes, offset)
        if len(raw) != nbytes:
            raise self.damaged(f"{name}: {len(raw)} of its {nbytes} bytes are there")
        return np.frombuffer(raw, dtype).reshape(shape).copy()

    # -- writing ------------------------------------------------------------------
    def append(self, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> int:
        """Append one record and sync it (the one fsync of a step); its ``seq``.

        A write that fails is cut off again, so that the next record follows the
        last good one."""
        seq = self.seq + 1
        record = encode(seq, header, arrays)
        self._open()
        start = self.size
        try:
            if os.environ.get(CRASH_ENV, "").startswith("journal-torn:"):
                _pwrite_all(self._fd, record[: len(record) // 2], start)
                _crash_point("journal-torn", seq)
            _pwrite_all(self._fd, record, start)
            _crash_point("journal-unsynced", seq)
            _sync(self._fd)
        except BaseException:
            with contextlib.suppress(OSError):  # else load() cuts the torn tail off
                os.ftruncate(self._fd, start)
            raise
        self._index_new(record, start, arrays)
        self.seq, self.size = seq, start + len(record)
        return seq

    def _index_new(self, record: bytes, start: int, arrays: dict[str, np.ndarray]) -> None:
        (n,) = _HEADER_LEN.unpack_from(record, _FRAME.size)
        at = start + _FRAME.size + 4 + n
        for name, array in arrays.items():
            self.index[name] = (at, array.dtype, tuple(array.shape))
            at += array.nbytes

    def reset(self) -> None:
        """Empty the file once a snapshot and the arrays' own files hold every record."""
        self._open()
        os.ftruncate(self._fd, 0)
        _sync(self._fd)
        self.size, self.index = 0, {}

    def _open(self) -> None:
        if self._fd is not None:
            return
        new = not self.path.exists()
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        if new:  # the file's name must survive a power loss as its records do
            fsync_dir(self.path.parent)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
