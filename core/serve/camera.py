"""A simulated drone camera and annotator over a pipeline config's world (docs/serve.md).

``novelmap serve`` takes the image the drone took at a cell and, after a
mission, the labels of the cells it collected. Without a drone, a
:class:`Camera` plays both parts from the config's world, in the format the
service expects::

    from novelmap.serve import Camera

    camera = Camera("my-pipeline.yaml")
    camera.image_body((12, 12))           # the .npy bytes to post for cell (12, 12)
    camera.labels_body([(12, 12), ...])   # the .npz bytes of those cells' labels

``image`` is exactly what ``novelmap run`` sees at that cell (the camera
footprint, ``cell_size + 2 * margin`` px square, float32 in ``[0, 1]``, bands
last) and ``labels`` the world's labels of it (the margin is ``ignore_index``),
so a client flying with it flies what ``novelmap run`` flies for the same
config and seed. ``novelmap world CONFIG --cells DIR`` writes every cell's
image and labels as files (:meth:`Camera.write`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import Cell
from novelmap.rundir.dirlock import current_umask

__all__ = ["Camera"]


def check_target(directory: str | Path) -> Path:
    """``directory`` if it is new or empty; else a ``UserError`` (``Camera.write``'s check)."""
    root = Path(directory)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        what = "not a directory" if not root.is_dir() else "not empty"
        raise UserError(f"--cells {root}: {what}; give a new or empty directory")
    return root


class Camera:
    """The images and labels of a pipeline config's world, cell by cell.

    ``config``: a pipeline config (a path, a mapping), checked as ``novelmap
    run`` checks it, with ``overrides`` (``KEY=VALUE``); a mistake is a
    ``UserError`` (one line), a broken world plugin a ``PluginError``.
    """

    def __init__(
        self, config: Any, overrides: list[str] | tuple[str, ...] = (), registry: Any = None
    ) -> None:
        from novelmap.config import load_config
        from novelmap.mission.build import load_world
        from novelmap.preflight import preflight
        from novelmap.registry import get_registry

        registry = registry or get_registry()
        cfg = load_config(config, list(overrides), registry)
        plan = preflight(cfg, registry)
        self.world = load_world(cfg, registry, plan)
        self.grid = plan.grid
        side = self.grid.cell_size + 2 * self.grid.margin
        #: The shape of one image, ``(H, W, C)``: what the service's ``image_shape`` says.
        self.image_shape = (side, side, self.world.survey.bands)
        self.class_names = tuple(self.world.class_names)
        self.ignore_index = int(self.world.ignore_index)

    @property
    def shape(self) -> tuple[int, int]:
        """The grid, ``(rows, cols)``."""
        return self.grid.rows, self.grid.cols

    def _cell(self, cell: Iterable[int]) -> Cell:
        row, col = (int(v) for v in cell)
        if not self.grid.contains((row, col)):
            rows, cols = self.shape
            raise UserError(f"cell {[row, col]} is outside the {rows} x {cols} grid (rows x cols)")
        return Cell(row, col)

    def cells(self) -> Iterator[Cell]:
        """Every cell of the grid, row by row from the north-west corner."""
        return self.grid.cells()

    def image(self, cell: Iterable[int]) -> np.ndarray:
        """The image the drone takes at ``cell`` (row, col): ``image_shape``, float32 in [0, 1]."""
        return self.grid.cell_image(self.world.survey, self._cell(cell)).astype(np.float32)

    def labels(self, cell: Iterable[int]) -> np.ndarray:
        """The labels of ``cell``'s image, class ids; the margin is ``ignore_index``."""
        return self.grid.cell_labels(self.world.survey, self._cell(cell), self.ignore_index)

    def image_body(self, cell: Iterable[int]) -> bytes:
        """``image(cell)`` as the body of ``POST .../images`` (a ``.npy`` file)."""
        from novelmap.serve.codec import npy_bytes

        return npy_bytes(self.image(cell))

    def labels_body(self, cells: Iterable[Iterable[int]]) -> bytes:
        """The labels of ``cells`` as the body of ``POST /sessions/{id}/labels`` (a ``.npz``)."""
        from novelmap.serve.codec import npz_bytes

        return npz_bytes({tuple(self._cell(c)): self.labels(c) for c in cells})

    def write(self, directory: str | Path) -> int:
        """Write ``images/R_C.npy`` and ``labels/R_C.npy`` of every cell, and ``world.json``
        (grid, image shape, classes), into ``directory``, which must be new or empty.

        Returns how many cells were written. A directory that holds anything is
        refused (``UserError``) before anything is written. The files are written
        into a hidden folder beside it, renamed into place once all are there, so
        an interrupted write leaves ``directory`` as it was.
        """
        root = check_target(directory)
        root.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(
            tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".partial", dir=root.parent)
        )
        try:
            n = self._write_into(staging)
            os.replace(staging, root)  # onto an empty directory too
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return n

    def _write_into(self, root: Path) -> int:
        for sub in ("images", "labels"):
            (root / sub).mkdir()
        n = 0
        for cell in self.cells():
            name = f"{cell.row}_{cell.col}.npy"
            np.save(root / "images" / name, self.image(cell), allow_pickle=False)
            np.save(root / "labels" / name, self.labels(cell), allow_pickle=False)
            n += 1
        info = {
            "grid": list(self.shape),
            "cell_size": self.grid.cell_size,
            "margin": self.grid.margin,
            "image_shape": list(self.image_shape),
            "class_names": list(self.class_names),
            "ignore_index": self.ignore_index,
            "files": "images/ROW_COL.npy (float32, bands last), labels/ROW_COL.npy (class ids)",
        }
        (root / "world.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        os.chmod(root, 0o777 & ~current_umask())  # mkdtemp made it private
        return n
