"""The service's state directory: ownership, the lock, one commit point per event.

::

    STATE_DIR/
      .novelmap-serve              marker: novelmap created this directory (written first)
      .lock                        held (flock) by the running service; names its pid and host
      config.yaml                  the resolved config the sessions belong to
      service.json                 its config hash and the novelmap version
      sessions/<id>/session.json   the session's snapshot: missions, steps, pool, model, retrain
      sessions/<id>/journal.log    the steps since the snapshot, one record each (serve/journal.py)
      sessions/<id>/images/R_C.npy the first image the drone took at cell (R, C)
      sessions/<id>/labels/R_C.npy the labels uploaded for that cell
      sessions/<id>/missions/NNN/heat/KKKK.npy  the novelty heatmap of step KKKK (replay)
      sessions/<id>/models/KKKK/segmenter.pt    the segmenter of retrain KKKK (last two kept)

Commit points. A step (an image observed) appends one record to
``journal.log`` and syncs it once (``novelmap.serve.journal``): the record
holds the step's change to its mission, its answer, its heatmap and, the
first time a cell is seen, its image. Every other event (a session or
mission opened, a mission ended, labels uploaded, a retrain finished) writes
its files first, each atomically (``novelmap.rundir.results.atomic_write``: a
temporary name, then a rename), and rewrites ``session.json`` last: that
rename is its commit. The snapshot names the last journal record it holds
(``journal_seq``); reading a session back is the snapshot plus the records
after it. Compaction: once the journal passes ``COMPACT_BYTES``, and when
the service opens the directory, the arrays of its records are written to
their own files and the journal is emptied, after a snapshot that holds
every record, so each step's data is in one of the two places at every
moment. Files an interrupted event left behind are not referenced by
``session.json`` and are overwritten or removed later; temporary files are
removed when the service opens the directory.

Ownership, as for run directories: novelmap writes only into a directory that
is new, empty or carries this marker; the lock is an ``flock`` the kernel
releases when the service dies, so a second service on the same directory is
refused and a killed one is simply taken over.
"""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from novelmap.errors import DamagedRunError, UserError
from novelmap.rundir.dirlock import LOCK
from novelmap.rundir.results import (
    OwnedDirectory,
    atomic_write,
    json_safe,
    temp_target,
    write_json,
    write_text,
)
from novelmap.serve.journal import Journal, fsync_dir

MARKER = ".novelmap-serve"
CONFIG = "config.yaml"
SERVICE = "service.json"
SESSIONS = "sessions"
SESSION = "session.json"
JOURNAL = "journal.log"
#: The snapshot's key naming the last journal record it holds.
JOURNAL_SEQ = "journal_seq"
#: A journal longer than this is compacted at the next snapshot (about 340 default images).
COMPACT_BYTES = 64 * 2**20
SESSION_ID = re.compile(r"^[a-z0-9]{1,32}$")
#: The arrays a session writes: ``images/R_C.npy``, ``labels/R_C.npy``, ``heat/KKKK.npy``.
CELL_ARRAY = re.compile(r"^\d+_\d+\.npy$")
STEP_ARRAY = re.compile(r"^\d{4,}\.npy$")
#: The names a journal record's arrays may have: files of the layout above.
JOURNALED = re.compile(r"^(images/\d+_\d+|missions/\d{3}/heat/\d{4,})\.npy$")


def _is_folder(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink()


def _remove_temps(directory: Path, owned: Callable[[str], object]) -> None:
    """Remove ``atomic_write``'s temporary files of names ``owned`` accepts in ``directory``."""
    if not _is_folder(directory):
        return
    for entry in directory.iterdir():
        target = temp_target(entry.name)
        if target is not None and owned(target) and entry.is_file() and not entry.is_symlink():
            entry.unlink(missing_ok=True)


class StateStore(OwnedDirectory):
    """Reads and writes one service state directory; the only code that knows its layout.

    The claim and the lock are ``OwnedDirectory``'s, as for run directories."""

    MARKER = MARKER
    NOUN = "service state directory"
    NOUNS = "service state directories"
    OPTION = "--state"
    LOCK_REMEDY = "stop that service, or use another --state"

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self._journals: dict[str, Journal] = {}
        self._journals_lock = threading.Lock()

    def damaged(self, name: str | Path, problem: str) -> DamagedRunError:
        return DamagedRunError(
            f"{self.root / name}: {problem}; the service state cannot be read back: "
            f"move or delete {self.root}, or serve with another --state"
        )

    @property
    def is_state(self) -> bool:
        return self.is_owned

    def unclaim(self) -> None:
        """Remove a directory ``claim`` created when the service stops before writing anything."""
        if self.is_state and {p.name for p in self.root.iterdir()} <= {MARKER, LOCK}:
            shutil.rmtree(self.root)

    # -- the config ---------------------------------------------------------------
    def stored_hash(self) -> str | None:
        path = self.root / SERVICE
        if not path.is_file():
            return None
        data = self._read_json(Path(SERVICE))
        if not isinstance(data.get("config_hash"), str):
            raise self.damaged(SERVICE, "has no config_hash")
        return data["config_hash"]

    def begin(self, config: dict[str, Any], config_hash: str, version: str) -> None:
        """Record the config; refuse a directory holding another config's sessions."""
        old = self.stored_hash()
        if old is not None and old != config_hash:
            raise UserError(
                f"{self.root}: holds sessions of another config (hash {old}, this one "
                f"{config_hash}); serve that config, or use another --state"
            )
        self.tidy()
        write_text(self.root / CONFIG, yaml.safe_dump(config, sort_keys=False))
        write_json(self.root / SERVICE, {"config_hash": config_hash, "novelmap_version": version})

    def tidy(self) -> None:
        """Remove temporary files an interrupted write left behind.

        Only in the folders of the layout above, only temporary names of files
        novelmap writes there (``atomic_write``'s), and never through a link:
        anything else, a user's ``.notes.tmp`` included, stays.
        """
        _remove_temps(self.root, lambda name: name in (MARKER, CONFIG, SERVICE))
        sessions = self.root / SESSIONS
        if not _is_folder(sessions):
            return
        for session in sessions.iterdir():
            if not (SESSION_ID.match(session.name) and _is_folder(session)):
                continue
            _remove_temps(session, lambda name: name == SESSION)
            for sub in ("images", "labels"):
                _remove_temps(session / sub, CELL_ARRAY.match)
            missions = session / "missions"
            for mission in missions.iterdir() if _is_folder(missions) else ():
                if re.fullmatch(r"\d{3}", mission.name) and _is_folder(mission):
                    _remove_temps(mission / "heat", STEP_ARRAY.match)

    # -- sessions -------------------------------------------------------------------
    def session_dir(self, sid: str) -> Path:
        if not SESSION_ID.match(sid):
            raise ValueError(f"not a session id: {sid!r}")
        return self.root / SESSIONS / sid

    def session_ids(self) -> list[str]:
        base = self.root / SESSIONS
        if not base.is_dir():
            return []
        return sorted(
            d.name for d in base.iterdir() if SESSION_ID.match(d.name) and (d / SESSION).is_file()
        )

    def read_session(self, sid: str) -> dict[str, Any]:
        """The session's snapshot (``session.json``); :meth:`read_steps` has the rest."""
        return self._read_json(Path(SESSIONS) / sid / SESSION)

    def read_steps(self, sid: str, snapshot: dict[str, Any]) -> list[dict[str, Any]]:
        """The headers of the journal's records after ``snapshot`` (read by
        :meth:`read_session`), in order; a torn last record is cut off."""
        seq = snapshot.get(JOURNAL_SEQ, 0)  # 0: a snapshot from before the journal
        if not isinstance(seq, int) or seq < 0:
            raise self.damaged(Path(SESSIONS) / sid / SESSION, f"{JOURNAL_SEQ} is not a count")
        return self._journal(sid).load(seq)

    def commit_session(self, sid: str, data: dict[str, Any], compact: bool = False) -> None:
        """Rewrite ``session.json`` atomically (the commit point of every event but a
        step), naming the last journal record it holds; then compact the journal
        when it is long (or ``compact``)."""
        journal = self._journal(sid)
        write_json(self.session_dir(sid) / SESSION, json_safe({**data, JOURNAL_SEQ: journal.seq}))
        if journal.size and (compact or journal.size >= COMPACT_BYTES):
            # The snapshot holds every record now: their arrays go to their own files.
            # Their folders' entries, the snapshot's included, are synced before the
            # journal is emptied, so that a power loss cannot undo one and not the other.
            folders = {self.session_dir(sid)}
            for name in list(journal.index):
                self.write_array(sid, name, journal.array(name))
                folders.add((self.session_dir(sid) / name).parent)
            for folder in sorted(folders):
                fsync_dir(folder)
            journal.reset()

    def commit_step(self, sid: str, step: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Append a step (its change, as JSON, and its arrays, by file name) to the
        session's journal, with one fsync: the commit point of a step."""
        for name in arrays:
            if not JOURNALED.match(name):
                raise ValueError(f"not an array a journal holds: {name!r}")
        self._journal(sid).append(json_safe(step), arrays)

    def changed(self, sid: str) -> int:
        """When the session last committed (ns since the epoch; 0 if never)."""
        times = []
        for name in (SESSION, JOURNAL):
            with contextlib.suppress(OSError):  # not written yet
                times.append((self.session_dir(sid) / name).stat().st_mtime_ns)
        return max(times, default=0)

    def settle(self, sid: str, data: dict[str, Any]) -> None:
        """When the service opens the directory: a session whose journal holds records
        gets a snapshot of ``data`` (its committed state) and an empty journal."""
        if self._journal(sid).size:
            self.commit_session(sid, data, compact=True)

    def unlock(self) -> None:
        with self._journals_lock:  # the service stops: close the journals' files
            for journal in self._journals.values():
                journal.close()
        super().unlock()

    def _journal(self, sid: str) -> Journal:
        with self._journals_lock:
            journal = self._journals.get(sid)
            if journal is None:
                journal = self._journals[sid] = Journal(
                    self.session_dir(sid) / JOURNAL,
                    lambda problem: self.damaged(Path(SESSIONS) / sid / JOURNAL, problem),
                )
            return journal

    def write_array(self, sid: str, name: str, array: np.ndarray) -> None:
        atomic_write(
            self.session_dir(sid) / name,
            lambda fh: np.save(fh, array, allow_pickle=False),
            mode="wb",
        )

    def read_array(self, sid: str, name: str) -> np.ndarray:
        """An array of the session: from its journal record while it has one, else its file."""
        journaled = self._journal(sid).array(name)
        if journaled is not None:
            return journaled
        rel = Path(SESSIONS) / sid / name
        try:
            return np.load(self.root / rel, allow_pickle=False)
        except FileNotFoundError:
            raise self.damaged(rel, "missing") from None
        except (ValueError, OSError, EOFError) as exc:
            raise self.damaged(rel, f"not a readable .npy ({str(exc)[:80]})") from None

    def path(self, sid: str, name: str) -> Path:
        return self.session_dir(sid) / name

    def remove(self, sid: str, name: str) -> None:
        target = self.session_dir(sid) / name
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target, ignore_errors=True)
        else:
            target.unlink(missing_ok=True)

    def _read_json(self, rel: Path) -> dict[str, Any]:
        try:
            data = json.loads((self.root / rel).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise self.damaged(rel, "missing") from None
        except (ValueError, UnicodeDecodeError):
            raise self.damaged(rel, "not valid JSON") from None
        except OSError as exc:
            raise self.damaged(rel, f"not readable ({exc.strerror})") from None
        if not isinstance(data, dict):
            raise self.damaged(rel, "expected a JSON object")
        return data
