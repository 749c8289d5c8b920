"""The run directory: layout, atomic writes and the completion marker.

::

    RUN_DIR/
      config.yaml             the resolved config (every default filled in)
      run.json                config hash, novelmap version, status
      metrics.jsonl           one JSON record per finished mission
      missions/001/path.json  the flown path and the cells annotated
      missions/001/maps.npz   prediction (H x W), cell novelty (rows x cols), patch novelty
      state/                  what resuming needs: segmenter checkpoint, planner state
      COMPLETE                written last, atomically: the run is finished

Every file is written to a temporary name in the same directory and renamed
into place, so a killed run never leaves a half-written file. A mission counts
as finished when its record is in ``metrics.jsonl``; that file is rewritten
whole (atomically) after the mission's other files are in place.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from novelmap.errors import UserError

COMPLETE = "COMPLETE"
_UMASK = os.umask(0)
os.umask(_UMASK)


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
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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


class RunStore:
    """Reads and writes one run directory."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    # -- status -------------------------------------------------------------
    @property
    def is_complete(self) -> bool:
        return (self.root / COMPLETE).is_file()

    def stored_hash(self) -> str | None:
        path = self.root / "run.json"
        if not path.is_file():
            return None
        return json.loads(path.read_text()).get("config_hash")

    def begin(self, config: dict[str, Any], config_hash: str, version: str, fresh: bool) -> None:
        """Claim the directory for this config; refuse one that holds another config's run."""
        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"{self.root}: exists and is not a directory")
        old = self.stored_hash()
        if old is not None and old != config_hash and not fresh:
            raise UserError(
                f"{self.root}: holds a run of another config (hash {old}, this one {config_hash}); "
                "choose another --out or pass --fresh to replace it"
            )
        if fresh and self.root.exists():
            self._clear()
        self.root.mkdir(parents=True, exist_ok=True)
        write_text(self.root / "config.yaml", yaml.safe_dump(config, sort_keys=False))
        write_json(
            self.root / "run.json",
            {"config_hash": config_hash, "novelmap_version": version, "status": "running"},
        )

    def _clear(self) -> None:
        (self.root / COMPLETE).unlink(missing_ok=True)
        for name in ("metrics.jsonl", "run.json"):
            (self.root / name).unlink(missing_ok=True)
        for sub in ("missions", "state", "maps"):
            shutil.rmtree(self.root / sub, ignore_errors=True)

    def finish(self, status: str = "complete") -> None:
        run = json.loads((self.root / "run.json").read_text())
        run["status"] = status
        write_json(self.root / "run.json", run)
        if status == "complete":
            write_text(self.root / COMPLETE, "")

    # -- missions -----------------------------------------------------------
    def records(self) -> list[dict[str, Any]]:
        path = self.root / "metrics.jsonl"
        if not path.is_file():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]

    def mission_dir(self, mission: int) -> Path:
        return self.root / "missions" / f"{mission:03d}"

    def write_mission(
        self,
        record: dict[str, Any],
        path: list,
        collected: list,
        maps: dict[str, np.ndarray] | None,
    ) -> None:
        """Store one finished mission; its record goes into ``metrics.jsonl`` last."""
        mdir = self.mission_dir(record["mission"])
        write_json(mdir / "path.json", {"path": json_safe(path), "collected": json_safe(collected)})
        if maps:
            write_npz(mdir / "maps.npz", **maps)
        records = [r for r in self.records() if r["mission"] < record["mission"]]
        records.append(json_safe(record))
        text = "".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in records)
        write_text(self.root / "metrics.jsonl", text)

    def read_path(self, mission: int) -> dict[str, list]:
        return json.loads((self.mission_dir(mission) / "path.json").read_text())

    def read_maps(self, mission: int) -> dict[str, np.ndarray]:
        with np.load(self.mission_dir(mission) / "maps.npz") as data:
            return {k: data[k] for k in data.files}

    def state_path(self, name: str) -> Path:
        (self.root / "state").mkdir(parents=True, exist_ok=True)
        return self.root / "state" / name
