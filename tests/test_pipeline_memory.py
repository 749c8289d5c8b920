"""The mission memory in the pipeline: what planners are handed, revisited cells counted by hand,
the annotation budget, resuming, and the planner service seeing the same memory."""

from __future__ import annotations

import contextlib
import json
import time

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE, interrupted_run, without_times
from support_segmenters import NearestMeanPlugin

from novelmap import hookimpl
from novelmap.interfaces import Cell, MissionMemory, Planner
from novelmap.mission.annotation import spread_along_path
from novelmap.mission.run import run_pipeline
from novelmap.registry import Registry, make_plugin_manager
from novelmap.serve import prepare
from novelmap.serve.codec import npy_bytes
from novelmap_acquisition.novelty_diversity import novel_and_diverse

#: The tiny pipeline (4 x 4 cells of 64 px) with a segmenter without a network, so
#: that three missions take seconds.
TINY = {
    **TINY_PIPELINE,
    "segmenter": {"name": "nearest_mean"},
    "novelty": {"name": "knn"},
    "missions": {**TINY_PIPELINE["missions"], "count": 3},
}

#: Routes of the scripted planner from home (1, 1), one per mission (energy 4).
ROUTES = {
    1: [(1, 1), (1, 2), (1, 3), (1, 2), (1, 1)],
    2: [(1, 1), (2, 1), (2, 2), (1, 2), (1, 1)],
    3: [(1, 1), (0, 1), (0, 2), (1, 2), (1, 1)],
}


class Scripted(Planner):
    """Flies ``ROUTES[mission]`` and keeps the memory each mission was handed (as handed:
    a snapshot, so what the drone observes later must not show in it)."""

    handed: list[MissionMemory] = []

    def reset(self, spec):
        self.route, self.i = [Cell(*c) for c in ROUTES[spec.mission]], 0
        Scripted.handed.append(spec.memory)

    def step(self, observation):
        self.i += 1
        return self.route[self.i] if self.i < len(self.route) else None


class _Plugins:
    @hookimpl
    def novelmap_register_planners(self, register):
        register("scripted", Scripted, description="test: fixed routes")


def registry() -> Registry:
    pm, provided = make_plugin_manager(autoload=False)
    pm.register(NearestMeanPlugin(), name="nearest-mean")
    pm.register(_Plugins(), name="scripted-test")
    return Registry(pm, provided)


def scripted(**missions):
    return {
        **TINY,
        "planner": {"name": "scripted"},
        "missions": {**TINY["missions"], "energy": 4, "start": [[1, 1]], **missions},
    }


def cells(mask):
    return {Cell(int(r), int(c)) for r, c in zip(*np.nonzero(mask), strict=True)}


def memory_npz(run_dir, mission):
    with np.load(run_dir / "missions" / f"{mission:03d}" / "state" / "memory.npz") as data:
        return {k: data[k] for k in data.files}


def collected(run_dir, mission):
    path = json.loads((run_dir / "missions" / f"{mission:03d}" / "path.json").read_text())
    return [Cell(*c) for c in path["collected"]]


def test_revisited_cells_and_the_memory_handed_in_by_hand(tmp_path):
    Scripted.handed.clear()
    result = run_pipeline(scripted(), out=tmp_path / "run", registry=registry())
    r1, r2, r3 = result.records
    # Mission 1 annotates (1,1), (1,2), (1,3); mission 2 flies (1,1), (1,2) again and
    # adds (2,1), (2,2); mission 3 flies (1,1), (1,2) again and adds (0,1), (0,2).
    assert [r["revisited_cells"] for r in result.records] == [0, 2, 2]
    assert [r["new_images"] for r in result.records] == [3, 2, 2]
    assert [r["cells_visited"] for r in result.records] == [3, 4, 4]
    m1, m2, m3 = Scripted.handed
    assert not m1.annotated.any() and not m1.mission.any() and np.isnan(m1.novelty).all()
    assert cells(m2.annotated) == {Cell(1, 1), Cell(1, 2), Cell(1, 3)}
    assert not m2.mission.any()  # mission 1 had no model: nothing observed
    assert cells(m3.annotated) == cells(m2.annotated) | {Cell(2, 1), Cell(2, 2)}
    assert cells(m3.mission == 2) == {Cell(*c) for c in ROUTES[2]}
    # Mission 2's observations in its own threshold units: the model after mission 1
    # scored the whole map into maps.npz (cell_novelty, float32) with the same model.
    alpha, beta = r1["alpha"], r1["beta"]
    with np.load(result.run_dir / "missions" / "001" / "maps.npz") as maps:
        d = maps["cell_novelty"].astype(np.float64)
    seen = m3.mission == 2
    np.testing.assert_allclose(m3.novelty[seen], ((d - alpha) / (beta - alpha))[seen], rtol=1e-4)
    assert np.isfinite(m3.gradient[seen]).all() and np.isnan(m3.gradient[~seen]).all()
    # What is stored after mission 3 is what mission 4 would be handed.
    stored = memory_npz(result.run_dir, 3)
    assert cells(stored["annotated"]) == cells(m3.annotated) | {Cell(0, 1), Cell(0, 2)}
    assert cells(stored["mission"] == 3) == {Cell(*c) for c in ROUTES[3]}
    assert cells(stored["mission"] == 2) == {Cell(2, 1), Cell(2, 2)}  # the latest wins
    # The planner's copy is read-only (and the snapshots above were not changed later).
    with pytest.raises(ValueError):
        m3.annotated[0, 0] = True


def test_an_annotation_budget_annotates_the_novel_and_diverse_few(tmp_path):
    Scripted.handed.clear()
    result = run_pipeline(scripted(annotation_budget=1), out=tmp_path / "run", registry=registry())
    run = result.run_dir
    # Mission 1 (no model): the middle one of (1,1), (1,2), (1,3).
    assert collected(run, 1) == [Cell(1, 2)]
    # Mission 2: of the new cells (1,1), (2,1), (2,2), the most novel as observed.
    memory = memory_npz(run, 2)
    new = [Cell(1, 1), Cell(2, 1), Cell(2, 2)]
    z = [memory["novelty"][c] for c in new]
    assert all(memory["mission"][c] == 2 for c in new)
    picked = [new[i] for i in novel_and_diverse(new, 1, z, weight=1.0, radius=2)]
    assert collected(run, 2) == picked == [new[int(np.argmax(z))]]
    # Unannotated cells are not in the pool, but what the drone saw there is remembered.
    pool = {Cell(1, 2), *collected(run, 2)}
    assert cells(memory["annotated"]) == pool
    assert cells(memory["mission"] == 2) == set(new) | {Cell(1, 2)}
    r1, r2, r3 = result.records
    assert [r["new_images"] for r in result.records] == [1, 1, 1]
    assert r2["revisited_cells"] == 1  # (1,2)
    assert r3["revisited_cells"] == len({Cell(*c) for c in ROUTES[3]} & pool)
    assert r3["labelled_images"] == 3


def test_a_lawnmower_under_a_budget_picks_the_same_way(tmp_path):
    config = {**TINY, "planner": {"name": "small_lawnmower"}}
    config["missions"] = {**TINY["missions"], "count": 1, "annotation_budget": 2}
    result = run_pipeline(config, out=tmp_path / "run", registry=registry())
    path = json.loads((result.run_dir / "missions" / "001" / "path.json").read_text())
    flown = list(dict.fromkeys(Cell(*c) for c in path["path"]))
    assert len(flown) > 2
    assert collected(result.run_dir, 1) == spread_along_path(flown, 2)
    assert result.records[0]["new_images"] == 2


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """Three missions of ipp (bootstrap lawnmower first), uninterrupted."""
    return run_pipeline(TINY, out=tmp_path_factory.mktemp("whole") / "run", registry=registry())


@pytest.mark.parametrize("after", [1, 2])
def test_the_memory_survives_an_interruption(whole, tmp_path, after):
    interrupted_run(TINY, tmp_path / "run", after=after, registry=registry())
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == after
    resumed = run_pipeline(TINY, out=tmp_path / "run", registry=registry())
    assert without_times(resumed.records) == without_times(whole.records)
    for mission in (2, 3):  # the state of the last two missions is kept
        a, b = memory_npz(whole.run_dir, mission), memory_npz(resumed.run_dir, mission)
        assert sorted(a) == sorted(b) == sorted(MissionMemory.FIELDS)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    # Mission 2 (ipp, scored) observed something: the memory was not trivially empty.
    assert (memory_npz(whole.run_dir, 2)["mission"] == 2).any()


def test_a_damaged_memory_is_one_line_and_resuming_stops(whole, tmp_path):
    from novelmap.errors import DamagedRunError

    interrupted_run(TINY, tmp_path / "run", after=2, registry=registry())
    target = tmp_path / "run" / "missions" / "002" / "state" / "memory.npz"
    target.write_bytes(b"not an archive")
    with pytest.raises(DamagedRunError, match=r"memory.npz: not a .npz archive"):
        run_pipeline(TINY, out=tmp_path / "run", registry=registry())
    target.unlink()
    with pytest.raises(DamagedRunError, match=r"memory.npz: missing"):
        run_pipeline(TINY, out=tmp_path / "run", registry=registry())


# -- the planner service ------------------------------------------------------------------------


def _images(session, n, cell, world, grid, count):
    """Post the image of each cell the service asks for, at most ``count``; the next cell,
    or ``None`` once the flight is over."""
    for _ in range(count):
        answer = session.observe(n, npy_bytes(grid.cell_image(world.survey, cell)), None)
        if answer["done"]:
            return None
        cell = answer["next"]
    return cell


def _end(session, n, world, grid):
    ended = session.end_mission(n, abort=False)
    labels = {
        tuple(c): grid.cell_labels(world.survey, c, world.ignore_index) for c in ended["collected"]
    }
    session.put_labels(labels)
    session.request_retrain()
    deadline = time.monotonic() + 120
    while session.retrain_status()["state"] not in ("done", "failed"):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert session.retrain_status()["state"] == "done", session.retrain_status()
    return ended


def _same_memory(memory, stored):
    for key in MissionMemory.FIELDS:
        np.testing.assert_array_equal(getattr(memory, key), stored[key])


def test_the_service_remembers_what_run_remembers_and_after_a_restart(whole, tmp_path):
    config = {**TINY, "output": {"dir": str(tmp_path / "run")}}

    def path_of(n):
        stored = json.loads((whole.run_dir / "missions" / f"{n:03d}" / "path.json").read_text())
        return stored["path"]

    service, store = prepare(config, state=tmp_path / "state", registry=registry())
    try:
        world, grid = service.world, service.grid
        session = service.new_session()
        sid = session.sid
        for n in (1, 2):
            opened = session.open_mission(None, None, None)
            assert _images(session, n, opened["next"], world, grid, 99) is None
            assert _end(session, n, world, grid)["path"] == path_of(n)
        _same_memory(session.state.mission_memory(), memory_npz(whole.run_dir, 2))
        # Mission 3, flown with that memory, is cut short by a restart after two images.
        opened = session.open_mission(None, None, None)
        cell = _images(session, 3, opened["next"], world, grid, 2)
        assert cell is not None
    finally:
        service.close()
        store.unlock()
    # The restarted service rebuilds the memory from the stored heatmaps (mission 3's
    # first two replayed), and the drone flies on where it was.
    service, store = prepare(config, state=tmp_path / "state", registry=registry())
    try:
        session = service.session(sid)
        assert _images(session, 3, session.mission_view(3)["at"], world, grid, 99) is None
        assert _end(session, 3, world, grid)["path"] == path_of(3)
        _same_memory(session.state.mission_memory(), memory_npz(whole.run_dir, 3))
    finally:
        service.close()
        store.unlock()
    # And so does one restarted after the mission's end, before any request.
    service, store = prepare(config, state=tmp_path / "state", registry=registry())
    with contextlib.closing(service), _unlocking(store):
        session = service.session(sid)
        session._runtime()
        _same_memory(session.state.mission_memory(), memory_npz(whole.run_dir, 3))


@contextlib.contextmanager
def _unlocking(store):
    try:
        yield store
    finally:
        store.unlock()
