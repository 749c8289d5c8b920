"""The run directory: ownership, the lock, atomic writes, one commit point per mission.

::

    RUN_DIR/
      .novelmap-run            marker: novelmap created this directory (written first)
      .lock                    held (flock) by the process running it; names its pid and host
      config.yaml              the resolved config (every default filled in)
      run.json                 config hash, novelmap version, status
      metrics.jsonl            one JSON record per committed mission
      log.txt                  what the run printed; tracebacks of plugin faults
      missions/001/path.json   the flown path and the cells annotated
      missions/001/maps.npz    prediction (H x W), cell novelty (rows x cols), patch novelty
      missions/001/state/      what resuming after mission 1 needs (segmenter, planners,
                               the mission memory ``memory.npz``); kept for the last two
                               committed missions
      COMPLETE                 the run is finished (written before run.json says so)

Ownership: novelmap writes only into a directory that is new, empty or
carries its marker, and deletes (``--fresh``) only the entries it writes, so
no file of the user's is ever touched. :class:`OwnedDirectory` is that claim
and the lock, for run directories and the planner service's state directory
alike.

Commit point: a mission writes everything under ``missions/NNN/`` first, then
rewrites ``metrics.jsonl`` whole and atomically with its record. The rename
of ``metrics.jsonl`` is the commit: before it the mission does not exist
(resume removes its folder and redoes it), after it the mission is finished
and its state is the one resume loads. Every file is written to a temporary
name in its directory and renamed into place; temporary files a kill left
behind are removed the next time the run is opened.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, Self, TextIO

import numpy as np
import yaml

from novelmap.errors import DamagedRunError, UserError
from novelmap.rundir.dirlock import LOCK, DirectoryLock, current_umask
from novelmap.rundir.records import MissionRecord
from novelmap.version import __version__

MARKER = ".novelmap-run"
CONFIG = "config.yaml"
RUN_JSON = "run.json"
METRICS = "metrics.jsonl"
COMPLETE = "COMPLETE"
LOG = "log.txt"
FAILED = "FAILED"
MISSIONS = "missions"
STATE = "state"
#: The files of a mission's ``state/``: what resuming after it needs.
SEGMENTER_STATE = "segmenter.pt"
PLANNER_STATE = "planners.json"
MEMORY_STATE = "memory.npz"
#: The files novelmap writes into ``missions/NNN/`` (the geodata's names are
#: ``novelmap.geo.geo_output``'s) and into its ``state/``: resume removes these
#: names and no others.
#: The geodata ``novelmap.geo.geo_output`` writes, in the order it writes them.
GEODATA_FILES = (
    "prediction.tif",
    "prediction.qml",
    "novelty.tif",
    "path.geojson",
    "path.wgs84.geojson",
    "path.plan",
)
MISSION_FILES = ("path.json", "maps.npz", SEGMENTER_STATE, *GEODATA_FILES)
STATE_FILES = (SEGMENTER_STATE, PLANNER_STATE, MEMORY_STATE)
#: The top-level files novelmap writes through temporary names.
TOP_FILES = (MARKER, CONFIG, RUN_JSON, METRICS, COMPLETE, FAILED)
#: Every top-level entry novelmap writes into a run directory; ``--fresh``
#: removes these and nothing else.
OWNED = (COMPLETE, RUN_JSON, METRICS, CONFIG, FAILED, LOG, MISSIONS)
#: Environment variable for crash tests: ``before-commit:N`` or ``after-commit:N``
#: makes the process SIGKILL itself at that point of mission N.
CRASH_ENV = "NOVELMAP_TEST_CRASH_AT"


def atomic_write(path: Path, write: Callable[[Any], None], mode: str = "w") -> None:
    """Call ``write(file)`` on a temporary file next to ``path``, then rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates the file private (0600); give it the usual mode.
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def temp_target(entry: str) -> str | None:
    """The name whose temporary file :func:`atomic_write` calls ``entry``
    (``.<name>.<8 random characters>.tmp``, as ``tempfile.mkstemp`` draws
    them), or ``None`` when ``entry`` is not such a name."""
    if not (entry.startswith(".") and entry.endswith(".tmp")):
        return None
    stem, _, random_part = entry[1:-4].rpartition(".")
    if not stem or len(random_part) != 8 or not random_part.replace("_", "").isalnum():
        return None
    return stem


def is_temp_of(entry: str, names: tuple[str, ...]) -> bool:
    """Whether ``entry`` is a temporary file :func:`atomic_write` made for one of ``names``."""
    return temp_target(entry) in names


def remove_owned_temps(directory: Path, names: tuple[str, ...]) -> None:
    """Remove the temporary files of ``names`` an interrupted write left in ``directory``."""
    if directory.is_symlink() or not directory.is_dir():
        return
    for entry in directory.iterdir():
        if is_temp_of(entry.name, names) and entry.is_file() and not entry.is_symlink():
            entry.unlink(missing_ok=True)


def remove_owned(directory: Path, names: tuple[str, ...]) -> None:
    """Remove ``names`` (files, or links at those names, never their targets) and their
    temporary files from ``directory``; anything else in it stays."""
    if directory.is_symlink() or not directory.is_dir():
        return
    remove_owned_temps(directory, names)
    for name in names:
        path = directory / name
        if path.is_symlink() or path.is_file():
            path.unlink(missing_ok=True)


def remove_empty(directory: Path) -> None:
    """Remove ``directory`` if it is an empty folder (not a link); otherwise leave it."""
    if directory.is_dir() and not directory.is_symlink() and not any(directory.iterdir()):
        directory.rmdir()


def write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text))


def write_json(path: Path, data: Any) -> None:
    write_text(path, json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n")


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    atomic_write(path, lambda fh: np.savez_compressed(fh, **arrays), mode="wb")


def json_safe(value: Any) -> Any:
    """NaN and infinities become ``None`` (JSON has no NaN); numpy scalars become Python ones."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _crash_point(where: str, mission: int) -> None:
    if os.environ.get(CRASH_ENV) == f"{where}:{mission}":
        import signal

        os.killpg(os.getpgrp(), signal.SIGKILL)


class OwnedDirectory:
    """A directory novelmap writes into only if it is new, empty or marked as its own,
    held by one process at a time (``novelmap.rundir.dirlock``).

    A kind of directory sets the class attributes: ``MARKER`` (the file written
    first, that makes the directory novelmap's), ``NOUN`` and ``NOUNS`` (what it is
    called in messages), ``OPTION`` (the command-line option that chooses another) and
    ``LOCK_REMEDY`` (what to do when another process holds it).
    """

    MARKER: str = MARKER
    NOUN: str = "run directory"
    NOUNS: str = "run directories"
    OPTION: str = "--out"
    LOCK_REMEDY: str = "wait for it to finish, or use another --out"

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._lock = DirectoryLock(self.root, self.LOCK_REMEDY)

    @property
    def is_owned(self) -> bool:
        """Whether novelmap created this directory (its marker is there)."""
        return (self.root / self.MARKER).is_file()

    def check_claimable(self) -> None:
        """Refuse, before anything is written, a path novelmap may not write into."""
        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"{self.root}: exists and is not a directory")
        if self.root.is_dir() and not self.is_owned and any(self.root.iterdir()):
            raise UserError(
                f"{self.root}: not a novelmap {self.NOUN} (no {self.MARKER} marker) and not "
                f"empty; novelmap writes only into new, empty or its own {self.NOUNS}: choose "
                f"another {self.OPTION}"
            )

    def claim(self) -> None:
        """Create the directory (or adopt an empty one) and write the marker first."""
        self.check_claimable()
        self.root.mkdir(parents=True, exist_ok=True)
        if not self.is_owned:
            write_json(self.root / self.MARKER, {"novelmap_version": __version__})

    def lock(self) -> None:
        """Hold the directory for this process; a second one is refused in one line
        (see ``novelmap.rundir.dirlock``: a killed holder's lock is taken over)."""
        self._lock.acquire()

    def unlock(self) -> None:
        self._lock.release()

    @contextlib.contextmanager
    def locked(self) -> Iterator[Self]:
        self.lock()
        try:
            yield self
        finally:
            self.unlock()


class RunStore(OwnedDirectory):
    """Reads and writes one run directory; the only code that knows its layout."""

    def damaged(self, name: str | Path, problem: str) -> DamagedRunError:
        """The error for a file ``name`` of this run that does not read back."""
        return DamagedRunError(
            f"{self.root / name}: {problem}; the run cannot be read back: "
            f"run again with --fresh to start it over, or delete {self.root}"
        )

    def linked(self, name: str | Path) -> UserError:
        """The error for a link at ``name``, where novelmap keeps its own folders."""
        return UserError(
            f"{self.root / name}: a symbolic link where novelmap keeps its missions; novelmap "
            "never writes or deletes through links: remove the link, or choose another --out"
        )

    @property
    def is_run(self) -> bool:
        """Whether novelmap created this run directory (its marker is there)."""
        return self.is_owned

    # -- status -----------------------------------------------------------------
    @property
    def is_complete(self) -> bool:
        return (self.root / COMPLETE).is_file()

    def run_info(self) -> dict[str, Any] | None:
        """``run.json`` as a dict, ``None`` if absent; a damaged one is a ``DamagedRunError``."""
        path = self.root / RUN_JSON
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise self.damaged(RUN_JSON, f"not valid JSON ({str(exc)[:80]})") from None
        if not isinstance(data, dict) or not isinstance(data.get("config_hash"), str):
            raise self.damaged(RUN_JSON, "has no config_hash")
        return data

    def stored_hash(self) -> str | None:
        info = self.run_info()
        return None if info is None else info["config_hash"]

    def begin(
        self,
        config: dict[str, Any],
        config_hash: str,
        version: str,
        roles: dict[str, str | None] | None = None,
        threads: int | None = None,
        platform: dict[str, Any] | None = None,
    ) -> None:
        """Record the config this run directory holds; the caller holds the lock.

        ``roles`` (the planner's and the estimator's ``role``) go into run.json,
        where summaries read them; so does ``threads``, torch's thread count the
        run computes with (sums are ordered by it, so reproducing a run's numbers
        needs it; with ``threads: null`` it is not in the config). ``platform``
        (``novelmap.threads.compute_platform()``) is the CPU it computes on; a run
        resumed on other kernels keeps the earlier ones in ``platform_earlier``,
        since its first missions came from them.
        """
        earlier = self.run_info()
        info: dict[str, Any] = {
            "config_hash": config_hash,
            "novelmap_version": version,
            "status": "running",
        }
        if roles is not None:
            info["roles"] = roles
        if threads is not None:
            info["torch_threads"] = threads
        if platform is not None:
            info["platform"] = platform
            before = (earlier or {}).get("platform_earlier") or (earlier or {}).get("platform")
            if before is not None and before != platform:
                info["platform_earlier"] = before
        (self.root / COMPLETE).unlink(missing_ok=True)
        write_text(self.root / CONFIG, yaml.safe_dump(config, sort_keys=False))
        write_json(self.root / RUN_JSON, info)

    def clear(self) -> None:
        """Remove what novelmap wrote here (``--fresh``); the user's own files stay, and
        a link at one of novelmap's names goes without what it points to."""
        if not self.is_run:
            raise UserError(
                f"{self.root}: not a novelmap run directory; --fresh deletes only those"
            )
        # A link at a name novelmap writes is removed itself, never followed: what it
        # points to is the user's.
        missions = self.root / MISSIONS
        if missions.is_symlink():
            missions.unlink()
        elif missions.is_dir():
            for d in sorted(missions.iterdir()):
                if not (len(d.name) == 3 and d.name.isdigit()):
                    continue
                if d.is_symlink():
                    d.unlink()
                    continue
                if (d / STATE).is_symlink():
                    (d / STATE).unlink()
                remove_owned(d / STATE, STATE_FILES)
                remove_owned(d, MISSION_FILES)
                remove_empty(d / STATE)
                remove_empty(d)
            remove_empty(missions)
        remove_owned(self.root, tuple(name for name in OWNED if name != MISSIONS))

    def finish(self, status: str = "complete") -> None:
        """Mark the run finished (or failed): the marker first, so run.json is never ahead."""
        if status == "complete":
            write_text(self.root / COMPLETE, "")
        try:
            run = self.run_info() or {}
        except DamagedRunError:
            run = {}
        run["status"] = status
        write_json(self.root / RUN_JSON, run)

    def tidy(self, committed: int) -> None:
        """After a kill: remove temp files, uncommitted missions and superseded state.

        Only names novelmap writes are removed (:data:`MISSION_FILES`,
        :data:`STATE_FILES`, the top-level files and their temporary names), a
        folder only once it is empty, and nothing through a link: a user's own
        files, and numbered folders novelmap never wrote into, stay as they are.
        A link where novelmap writes its missions is refused before anything
        is removed or written.
        """
        mission_dirs = self._mission_dirs()
        remove_owned_temps(self.root, TOP_FILES)
        for n, d in mission_dirs:
            state = d / STATE
            if n > committed:
                remove_owned(state, STATE_FILES)
                remove_owned(d, MISSION_FILES)
                remove_empty(state)
                remove_empty(d)
                continue
            remove_owned_temps(d, MISSION_FILES)
            if n < committed - 1:
                remove_owned(state, STATE_FILES)
                remove_empty(state)
            else:
                remove_owned_temps(state, STATE_FILES)

    def _mission_dirs(self) -> list[tuple[int, Path]]:
        """The numbered folders under ``missions/`` (``NNN``); a link there, or at
        ``missions/`` itself or a ``state/``, is refused (:meth:`linked`)."""
        missions = self.root / MISSIONS
        if missions.is_symlink():
            raise self.linked(MISSIONS)
        if not missions.is_dir():
            return []
        found = []
        for d in sorted(missions.iterdir()):
            if not (len(d.name) == 3 and d.name.isdigit()):
                continue
            rel = Path(MISSIONS) / d.name
            if d.is_symlink() or (d / STATE).is_symlink():
                raise self.linked(rel if d.is_symlink() else rel / STATE)
            if d.is_dir():
                found.append((int(d.name), d))
        return found

    def open_log(self) -> TextIO:
        """``log.txt`` opened for appending, line-buffered.

        A link planted at that name is removed, never followed: what the run
        logs must not land in a file outside the run directory.
        """
        path = self.root / LOG
        if path.is_symlink():
            path.unlink()
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        return open(fd, "a", encoding="utf-8", buffering=1)

    def append_log(self, text: str) -> Path:
        with self.open_log() as fh:
            fh.write(text if text.endswith("\n") else text + "\n")
        return self.root / LOG

    # -- missions ---------------------------------------------------------------
    def records(self) -> list[dict[str, Any]]:
        """The committed missions' records, in order.

        A last line cut short (no newline, not JSON) is dropped: that mission
        is redone. Anything else that does not read back is a ``DamagedRunError``.
        """
        path = self.root / METRICS
        if not path.is_file():
            return []
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise self.damaged(METRICS, "not a text file") from None
        lines = text.split("\n")
        tail = lines.pop()  # text after the last newline: empty unless the file was cut
        records: list[dict[str, Any]] = []
        for i, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except ValueError:
                raise self.damaged(f"{METRICS}:{i}", "not a JSON record") from None
            if not isinstance(record, dict) or record.get("mission") != len(records) + 1:
                raise self.damaged(
                    f"{METRICS}:{i}", f"expected the record of mission {len(records) + 1}"
                )
            records.append(record)
        if tail.strip():
            with contextlib.suppress(ValueError):
                record = json.loads(tail)
                if isinstance(record, dict) and record.get("mission") == len(records) + 1:
                    records.append(record)
        return records

    def mission_records(self) -> list[MissionRecord]:
        """:meth:`records` as typed ``MissionRecord`` objects; a record that does not
        parse is a ``DamagedRunError`` naming its line."""
        out = []
        for i, data in enumerate(self.records(), 1):
            try:
                out.append(MissionRecord.from_json(data))
            except ValueError as exc:
                raise self.damaged(f"{METRICS}:{i}", f"record {exc}") from None
        return out

    def mission_dir(self, mission: int) -> Path:
        return self.root / MISSIONS / f"{mission:03d}"

    def state_dir(self, mission: int) -> Path:
        return self.mission_dir(mission) / STATE

    def commit_mission(
        self,
        record: MissionRecord | Mapping[str, Any],
        path: list,
        collected: list,
        maps: dict[str, np.ndarray] | None,
        write_state: Callable[[Path], None],
    ) -> None:
        """Store one finished mission and commit it: its record goes into ``metrics.jsonl`` last.

        ``write_state(directory)`` writes what resuming after this mission needs.
        """
        if isinstance(record, MissionRecord):
            record = record.to_json()
        mission = record["mission"]
        mdir = self.mission_dir(mission)
        write_json(mdir / "path.json", {"path": json_safe(path), "collected": json_safe(collected)})
        if maps:
            write_npz(mdir / "maps.npz", **maps)
        (mdir / STATE).mkdir(parents=True, exist_ok=True)
        write_state(mdir / STATE)
        _crash_point("before-commit", mission)
        records = [r for r in self.records() if r["mission"] < mission]
        records.append(json_safe(record))
        text = "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in records)
        write_text(self.root / METRICS, text)  # the commit
        _crash_point("after-commit", mission)
        # The previous mission's state stays: a record cut short is redone from it.
        if mission > 2:
            remove_owned(self.state_dir(mission - 2), STATE_FILES)
            remove_empty(self.state_dir(mission - 2))

    def read_path(self, mission: int) -> dict[str, list]:
        name = Path(MISSIONS) / f"{mission:03d}" / "path.json"
        try:
            data = json.loads((self.root / name).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise self.damaged(name, "missing") from None
        except (ValueError, UnicodeDecodeError):
            raise self.damaged(name, "not valid JSON") from None
        except OSError as exc:  # a folder in its place, or a file where its folder should be
            raise self.damaged(name, f"not readable ({exc.strerror})") from None
        if not isinstance(data, dict) or not all(
            isinstance(data.get(k), list) for k in ("path", "collected")
        ):
            raise self.damaged(name, "expected lists 'path' and 'collected'")
        return data

    def has_maps(self, mission: int) -> bool:
        return (self.mission_dir(mission) / "maps.npz").is_file()

    def read_maps(self, mission: int) -> dict[str, np.ndarray]:
        name = Path(MISSIONS) / f"{mission:03d}" / "maps.npz"
        if not (self.root / name).is_file():
            raise self.damaged(name, "missing")
        return self._read_npz(name)

    def _read_npz(self, name: Path) -> dict[str, np.ndarray]:
        """The arrays of the ``.npz`` at ``name`` (relative to the run); what does not
        read back (not an archive, cut short, corrupt) is a ``DamagedRunError``."""
        path = self.root / name
        if not zipfile.is_zipfile(path):
            raise self.damaged(name, "not a .npz archive")
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise self.damaged(name, f"not a readable .npz ({str(exc)[:80]})") from None

    def unclaim(self) -> None:
        """Remove a directory ``claim`` created when the run stops before writing anything."""
        if self.is_run and {p.name for p in self.root.iterdir()} <= {MARKER, LOCK}:
            shutil.rmtree(self.root)

    def state_file(self, mission: int, name: str) -> Path:
        """A state file of a committed mission; missing is a ``DamagedRunError``."""
        path = self.state_dir(mission) / name
        if not path.is_file():
            raise self.damaged(path.relative_to(self.root), "missing")
        return path

    def read_state_npz(self, mission: int, name: str) -> dict[str, np.ndarray]:
        """The arrays of a state ``.npz`` of a committed mission; what does not read back
        (missing, not an archive, cut short) is a ``DamagedRunError``."""
        return self._read_npz(self.state_file(mission, name).relative_to(self.root))

    def read_state_json(self, mission: int, name: str) -> dict[str, Any]:
        path = self.state_file(mission, name)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError):
            raise self.damaged(path.relative_to(self.root), "not valid JSON") from None
        if not isinstance(data, dict):
            raise self.damaged(path.relative_to(self.root), "expected a JSON object")
        return data
