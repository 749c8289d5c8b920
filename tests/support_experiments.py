"""Fixtures for the experiment tests: a registry of toy plugins, hand-made run
directories and a fast fake run function that writes what a real run writes; and
for the real pipeline's tests, its tiny config and runs interrupted after a mission.

The toy plugins carry the built-in names the config defaults refer to
(``synthetic``, ``fcn``, ``knn``, ``ipp``, ``small_lawnmower``, ...), so a
matrix validates against them without torch or the real plugins.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pluggy
from pydantic import BaseModel, ConfigDict, Field

import novelmap
from novelmap import hookspecs
from novelmap.errors import UserError
from novelmap.geo.grid import straight_path
from novelmap.interfaces import MapData, World, WorldSource
from novelmap.mission.starts import mission_start
from novelmap.registry import Registry
from novelmap.rundir.results import RunStore

CLASSES = ("water", "grass", "tree")


class ToyWorldParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    height: int = Field(64, ge=8, description="map height in px")
    width: int = Field(64, ge=8, description="map width in px")
    seed: int = Field(0, ge=0, description="terrain seed")


class ToyWorld(WorldSource):
    """Three vertical bands of classes with seeded noise in the image."""

    def __init__(self, height: int = 64, width: int = 64, seed: int = 0) -> None:
        self.height, self.width, self.seed = height, width, seed

    def load(self) -> World:
        rng = np.random.default_rng(self.seed)
        labels = np.zeros((self.height, self.width), dtype=np.uint8)
        labels[:, self.width // 3 :] = 1
        labels[:, 2 * self.width // 3 :] = 2
        base = np.array([[0.1, 0.3, 0.8], [0.4, 0.8, 0.3], [0.1, 0.4, 0.1]], dtype=np.float32)
        image = base[labels] + rng.normal(0, 0.03, (self.height, self.width, 3)).astype(np.float32)
        survey = MapData(np.clip(image, 0, 1), labels)
        return World(survey=survey, class_names=CLASSES, name="toy")


class AnyParams(BaseModel):
    """Params of the toy segmenter, estimators and planners: one knob, for configs to vary."""

    model_config = ConfigDict(extra="forbid")
    gain: float = Field(1.0, gt=0, description="a parameter that changes nothing here")


class _ToyPlugins:
    @novelmap.hookimpl
    def novelmap_register_worlds(self, register):
        register("synthetic", ToyWorld, params=ToyWorldParams, description="toy world")

    @novelmap.hookimpl
    def novelmap_register_segmenters(self, register):
        register("fcn", dict, params=AnyParams, description="not built in these tests")

    @novelmap.hookimpl
    def novelmap_register_novelty(self, register):
        for name in ("knn", "flow", "softmax", "random"):
            register(name, dict, params=AnyParams, description="not built in these tests")

    @novelmap.hookimpl
    def novelmap_register_planners(self, register):
        for name in ("ipp", "small_lawnmower", "big_lawnmower", "oracle"):
            register(name, dict, params=AnyParams, description="not built in these tests")

    @novelmap.hookimpl
    def novelmap_register_acquisition(self, register):
        for name in ("novelty_diversity", "random"):
            register(name, dict, params=AnyParams, description="not built in these tests")


def toy_registry() -> Registry:
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(_ToyPlugins(), name="toy")
    return Registry(pm, {"toy": "tests"})


TINY_BASE = {
    "world": {"name": "synthetic", "params": {"height": 64, "width": 64}},
    "missions": {"count": 3, "energy": 6, "cell_size": 16},
}


# -- hand-made run directories -----------------------------------------------------------


def write_run(
    run_dir: Path,
    config: dict[str, Any],
    records: Sequence[dict[str, Any]],
    collected: Sequence[Sequence[Sequence[int]]] | None = None,
    cell_novelty: Sequence[np.ndarray] | None = None,
    complete: bool = True,
    roles: dict[str, str | None] | None = None,
) -> Path:
    """A run directory as ``run_pipeline`` leaves it, from hand-made records.

    ``collected[k]`` are mission k+1's annotated cells; ``cell_novelty[k]``
    its stored novelty map.
    """
    store = RunStore(run_dir)
    store.claim()
    store.begin(config, _digest(config), "test", roles)
    for k, record in enumerate(records):
        cells = [list(c) for c in (collected[k] if collected else [])]
        maps = None
        if cell_novelty is not None:
            maps = {"cell_novelty": np.asarray(cell_novelty[k], dtype=np.float32)}
        store.commit_mission(dict(record), cells, cells, maps, _no_state)
    if complete:
        store.finish()
    return Path(run_dir)


def record(
    mission: int,
    miou: float,
    labelled: int,
    beta: float = 0.5,
    pixels: dict | None = None,
    planner: str = "ipp",
) -> dict[str, Any]:
    return {
        "mission": mission,
        "planner": planner,
        "miou": miou,
        "labelled_images": labelled,
        "alpha": 0.0,
        "beta": beta,
        "pool_class_pixels": pixels or {"water": 1, "grass": 1, "tree": 2},
        "seconds": {"fly": 0.1, "train": 1.0},
    }


def write_matrix(
    directory: Path, runs: Sequence[tuple[str, dict[str, Any]]], description: str = ""
) -> None:
    """``matrix.json`` listing ``(name, assignment)`` runs."""
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "matrix.json").write_text(
        json.dumps(
            {
                "description": description,
                "runs": [
                    {"name": n, "assignment": a, "config_hash": "x", "status": "?"} for n, a in runs
                ],
            }
        )
    )


def _no_state(directory: Path) -> None:
    """Hand-made and fake runs keep no resume state."""


def _digest(config: dict[str, Any]) -> str:
    data = {k: v for k, v in config.items() if k != "output"}
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:10]


# -- a fake run function ------------------------------------------------------------------


#: ``fake_run`` fails at run time for this energy.
UNLUCKY_ENERGY = 13

PLANNER_SKILL = {"ipp": 0.1, "oracle": 0.15, "small_lawnmower": 0.0, "big_lawnmower": -0.05}


def fake_run(config: dict[str, Any], run_dir: str) -> None:
    """Stands in for ``run_pipeline``: same files, metrics a pure function of the config.

    It claims and locks the directory and resumes after the missions already
    stored, like the real one, leaves a line in ``calls.txt`` per call, prints
    a line and warns (for the log), and raises a ``UserError`` at run time
    for ``missions.energy: 13`` (what pre-flight checks cannot catch).
    """
    store = RunStore(run_dir)
    store.claim()  # like run_pipeline: the marker before anything else
    with open(Path(run_dir) / "calls.txt", "a") as fh:
        fh.write("call\n")
    if store.is_complete:
        return
    with store.locked():
        _fake_missions(store, config)


def _fake_missions(store: RunStore, config: dict[str, Any]) -> None:
    import warnings

    store.begin(config, _digest(config), "test")
    if config["missions"].get("energy") == UNLUCKY_ENERGY:
        raise UserError(f"fake failure at run time (energy {UNLUCKY_ENERGY})")
    world = config["world"]["params"]
    m = config["missions"]
    grid = (world["height"] // m["cell_size"], world["width"] // m["cell_size"])
    planner, seed = config["planner"]["name"], config["seed"]
    print(f"fake run of {planner} with seed {seed}")
    warnings.warn("a warning the log should hold", UserWarning, stacklevel=1)
    pool: list[tuple[int, int]] = [
        tuple(c) for r in store.records() for c in store.read_path(r["mission"])["collected"]
    ]
    for mission in range(len(store.records()) + 1, m["count"] + 1):
        start = mission_start(m["start"], m["fixed_start"], grid, mission)
        rng = np.random.default_rng([seed, mission])
        goal = (int(rng.integers(grid[0])), int(rng.integers(grid[1])))
        out = straight_path(start, goal)
        path = out + out[-2::-1]
        new = [tuple(c) for c in dict.fromkeys(path) if tuple(c) not in set(pool)]
        pool.extend(new)
        # A patch field of 4 x 4 patches per cell; a cell's novelty is its block's mean.
        patches = rng.random((grid[0] * 4, grid[1] * 4))
        novelty = patches.reshape(grid[0], 4, grid[1], 4).mean(axis=(1, 3))
        rec = {
            "mission": mission,
            "planner": planner,
            "start": list(start),
            "labelled_images": len(pool),
            "miou": round(0.3 + PLANNER_SKILL.get(planner, 0) + 0.1 * mission + 0.01 * seed, 6),
            "alpha": float(np.quantile(novelty, 0.25)),
            "beta": float(np.quantile(novelty, 0.75)),
            "pool_class_pixels": {
                "water": len(pool) * 10,
                "grass": len(pool) * 5,
                "tree": 5 + mission,
            },
            "seconds": {"fly": 0.01 * mission},
        }
        maps = {
            "prediction": (
                np.arange(world["height"] * world["width"]).reshape(world["height"], -1) // 7 % 3
            ).astype(np.uint8),
            "cell_novelty": novelty.astype(np.float32),
            "patch_novelty": patches.astype(np.float16),
        }
        store.commit_mission(rec, [list(c) for c in path], [list(c) for c in new], maps, _no_state)
    store.finish()


def calls(run_dir: Path) -> int:
    path = Path(run_dir) / "calls.txt"
    return len(path.read_text().splitlines()) if path.is_file() else 0


def metrics_without_times(run_dir: Path) -> list[dict[str, Any]]:
    """A run's records without wall-clock times: what two executors must agree on."""
    return without_times(RunStore(run_dir).records())


# -- real tiny runs ---------------------------------------------------------------------------

#: The smallest real pipeline of the built-in plugins: a synthetic 256 x 256 px world
#: (4 x 4 cells of 64 px), an fcn of width 0.0625 trained one epoch, two missions of
#: 6 moves, one thread.
TINY_PIPELINE: dict[str, Any] = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
    "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "threads": 1,
}


def without_times(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Records without their wall-clock times: what two runs of one config agree on."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


class _Interrupt:
    """Interrupts the run right after mission ``after`` is stored, like a Ctrl-C would."""

    def __init__(self, after: int):
        self.after = after

    @novelmap.hookimpl
    def novelmap_mission_finished(self, record):
        if record["mission"] == self.after:
            raise KeyboardInterrupt


def interrupted_run(
    config: dict[str, Any], out: Path, after: int = 1, registry: Registry | None = None
) -> None:
    """Run ``config`` into ``out``, interrupted right after mission ``after`` is stored;
    ``registry`` (novelmap's by default) is left as it was."""
    import pytest

    from novelmap.mission.run import run_pipeline
    from novelmap.registry import get_registry

    registry = registry or get_registry()
    interrupt = _Interrupt(after)
    registry.pm.register(interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_pipeline(config, out=out, registry=registry)
    finally:
        registry.pm.unregister(interrupt)
