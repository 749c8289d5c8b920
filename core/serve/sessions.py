"""Sessions of the planner service: missions flown one HTTP request at a time.

A session is one active-learning run at a site, as ``novelmap run`` would do
it, except that the images come from the drone and the labels from the
user. It holds the run's components (``mission.base.Components``: the
segmenter, the novelty estimator and the planners of the config) and the
mission state, and composes the pipeline's own steps (``novelmap.mission``):

* open mission N: ``mission.plan.plan_mission`` (planner, start, energy,
  thresholds, the rng derived from the seed) and ``flight.Flight.start``;
* an image at the current cell: ``mission.fly.observe`` (the novelty
  heatmap, its mean and gradient), ``Flight.advance`` (the planner's next
  cell under the flight rules) and ``MissionState.remember`` (the mission
  memory the next missions' planners get);
* end the mission: ``mission.select.new_cells`` (the cells to annotate, under
  ``missions.annotation_budget`` ranked by what the drone observed) and the
  planners' ``state_dict``;
* retrain: ``mission.learn.learn`` (fit, refit, rescore, calibrate) in the
  service's background thread; :meth:`Service.close` (SIGTERM) stops it at its
  next safe point (an epoch's end, a phase's start) and waits for it, so the
  process never exits while it runs; what it did not commit is redone after a
  restart.

So a client that replays a world cell by cell flies exactly the path
``novelmap run`` flies. Every event is committed to the state directory
(``novelmap.serve.store``) before it is answered; a restarted service reads
the sessions back, restores each model as a resumed run does, and replays
the heatmaps of a mission in flight through a fresh ``Flight``, so that it
continues where the drone is. The mission memory is rebuilt the same way:
the stored heatmaps of every mission, each in threshold units of the alpha
and beta its mission flew with (stored with the mission), go through
``MissionState.remember`` in the order they were taken.
"""

from __future__ import annotations

import hashlib
import math
import queue
import sys
import threading
import time
import traceback
import uuid
from typing import Any

import numpy as np

from novelmap.config import PipelineConfig
from novelmap.errors import PluginError, UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, LabelledPool, World
from novelmap.mission.base import Components, MissionPlan, MissionState
from novelmap.mission.build import build_components, initial_state
from novelmap.mission.commit import planner_state, save_segmenter
from novelmap.mission.flight import Flight
from novelmap.mission.fly import observation_from_heatmap, observe
from novelmap.mission.learn import fit_embedder, learn
from novelmap.mission.plan import plan_mission
from novelmap.mission.restore import load_planners, load_segmenter, restore_novelty
from novelmap.mission.select import new_cells
from novelmap.plugin_checks import one_line
from novelmap.preflight import RunPlan
from novelmap.registry import Registry
from novelmap.rundir.results import json_safe
from novelmap.serve.codec import Limits, check_labels, decode_image
from novelmap.serve.errors import ApiError
from novelmap.serve.store import JOURNAL_SEQ, SESSION_ID, StateStore
from novelmap.version import __version__

#: Mission states: ``flying`` (waiting for the image at the current cell),
#: ``over`` (the flight is over at home: end it), ``failed`` (the planner broke a
#: rule: end it with ``abort``), ``ended`` / ``aborted`` (closed; its cells collected).
OPEN = ("flying", "over", "failed")
#: Retrain states; the first three block every change to the session.
PENDING = ("queued", "training", "refitting")
PHASES = {"training": "training", "refitting novelty": "refitting"}


class Cancelled(BaseException):
    """Raised in the retrain worker at a safe point once the service is stopping.

    A ``BaseException``, so that the plugin guards (which turn an ``Exception``
    into a ``PluginError``) let it through.
    """


def _cell(value: Any) -> Cell:
    return Cell(int(value[0]), int(value[1]))


def _name(cell: Cell) -> str:
    return f"{cell.row}_{cell.col}"


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class Georef:
    """Cells and coordinates of a georeferenced world (``World.transform``)."""

    def __init__(self, world: World, grid: Grid) -> None:
        self.crs, self.transform, self.grid = world.crs, world.transform, grid

    @property
    def enabled(self) -> bool:
        return self.transform is not None

    def centre(self, cell: Cell) -> list[float] | None:
        """The cell's centre ``[x, y]`` in the world's CRS, ``None`` without a transform."""
        if self.transform is None:
            return None
        a, b, c, d, e, f = self.transform
        size = self.grid.cell_size
        col, row = (cell.col + 0.5) * size, (cell.row + 0.5) * size
        return [a * col + b * row + c, d * col + e * row + f]

    def cell_at(self, x: float, y: float) -> Cell:
        if self.transform is None:
            raise ApiError(
                422,
                "home_xy: the world is not georeferenced (no transform); give home as [row, col]",
            )
        a, b, c, d, e, f = self.transform
        det = a * e - b * d
        if det == 0 or not math.isfinite(det):
            raise ApiError(422, "home_xy: the world's transform cannot be inverted")
        col = (e * (x - c) - b * (y - f)) / det
        row = (-d * (x - c) + a * (y - f)) / det
        size = self.grid.cell_size
        return Cell(math.floor(row / size), math.floor(col / size))


def committed(store: StateStore, sid: str) -> dict[str, Any]:
    """Session ``sid`` as committed: its snapshot with the journal's steps after it."""
    data = store.read_session(sid)
    steps = store.read_steps(sid, data)
    data.pop(JOURNAL_SEQ, None)  # the store's own; each snapshot writes it anew
    for step in steps:
        _apply_step(
            data, step, lambda problem: store.damaged(f"sessions/{sid}/journal.log", problem)
        )
    return data


def _apply_step(data: dict[str, Any], step: dict[str, Any], damaged) -> None:
    """Apply one journal record (``Session.observe``'s ``step``) to the session's data."""
    try:
        n, k = int(step["mission"]), int(step["steps"])
        m = data["missions"][n - 1] if n >= 1 else None
        if m is None or m["steps"] != k - 1:
            raise damaged(
                f"record {step.get('seq')} (mission {n}, step {k}) does not follow the snapshot"
            )
        m["steps"], m["state"], m["answered"] = k, step["state"], step["answered"]
        if step["next"] is not None:
            m["path"].append(step["next"])
        if step["image"] is not None and step["image"] not in data["images"]:
            data["images"].append(step["image"])
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise damaged(
            f"record {step.get('seq')} is not a step ({type(exc).__name__}: {exc})"
        ) from None


class Service:
    """The sessions of one config: its world, the state directory and the retrain worker."""

    def __init__(
        self,
        config: PipelineConfig,
        registry: Registry,
        plan: RunPlan,
        world: World,
        store: StateStore,
        limits: Limits | None = None,
    ) -> None:
        self.config, self.registry, self.plan, self.world, self.store = (
            config,
            registry,
            plan,
            world,
            store,
        )
        self.limits = limits or Limits()
        self.grid = plan.grid
        self.georef = Georef(world, self.grid)
        side = self.grid.cell_size + 2 * self.grid.margin
        self.image_shape = (side, side, world.survey.bands)
        self._lock = threading.Lock()
        self._jobs: queue.Queue[Session | None] = queue.Queue()
        self._stopping = threading.Event()
        self._running: Session | None = None
        # Read every session now: a damaged one is found before the server starts.
        self.sessions = {
            sid: Session(self, sid, committed(store, sid)) for sid in store.session_ids()
        }
        for sid, session in self.sessions.items():
            store.settle(sid, session.data)
        self._worker = threading.Thread(target=self._work, name="novelmap-retrain", daemon=True)
        self._worker.start()
        for session in self.sessions.values():
            if session.data["retrain"]["state"] in PENDING:  # interrupted by a restart: redo it
                session.data["retrain"] = {**session.data["retrain"], "state": "queued"}
                self._jobs.put(session)

    # -- what the service serves ------------------------------------------------------
    def info(self) -> dict[str, Any]:

        cfg, world, grid = self.config, self.world, self.grid
        return {
            "novelmap_version": __version__,
            "config_hash": cfg.config_hash(),
            "world": {
                "name": cfg.world.name,
                "grid": [grid.rows, grid.cols],
                "cell_size": grid.cell_size,
                "margin": grid.margin,
                "image_shape": list(self.image_shape),
                "band_names": list(world.band_names),
                "class_names": list(world.class_names),
                "ignore_index": int(world.ignore_index),
                "crs": world.crs,
                "transform": None if world.transform is None else list(world.transform),
            },
            "segmenter": cfg.segmenter.name,
            "novelty": cfg.novelty.name,
            "planner": cfg.planner.name,
            "bootstrap_planner": cfg.missions.bootstrap_planner,
            "energy": cfg.missions.energy,
            "seed": cfg.seed,
        }

    def new_session(self) -> Session:
        with self._lock:
            sid = uuid.uuid4().hex[:12]
            while sid in self.sessions:
                sid = uuid.uuid4().hex[:12]
            data = {
                "session": sid,
                "created": _now(),
                "missions": [],
                "collected": [],
                "images": [],
                "labelled": [],
                "planners": None,
                "model": None,
                "retrains": 0,
                "retrain": {"state": "idle", "error": None},
            }
            self.store.session_dir(sid).mkdir(parents=True, exist_ok=True)
            self.store.commit_session(sid, data)
            session = self.sessions[sid] = Session(self, sid, data)
            return session

    def session(self, sid: str) -> Session:
        session = self.sessions.get(sid) if SESSION_ID.match(sid) else None
        if session is None:
            raise ApiError(404, f"unknown session {sid[:40]!r}; open one with POST /sessions")
        return session

    # -- the retrain worker -------------------------------------------------------------
    def submit(self, session: Session) -> None:
        self._jobs.put(session)

    def check_stop(self) -> None:
        """A safe point of the retrain worker: raise :class:`Cancelled` once stopping."""
        if self._stopping.is_set():
            raise Cancelled

    def retraining(self) -> str | None:
        """The id of the session whose retrain runs now, if one does."""
        running = self._running
        return None if running is None else running.sid

    def _work(self) -> None:
        while True:
            session = self._jobs.get()
            if session is None or self._stopping.is_set():
                return  # queued retrains stay queued in session.json: redone after a restart
            self._running = session
            try:
                session.run_retrain()
            finally:
                self._running = None

    def close(self, timeout: float | None = None) -> bool:
        """Stop the retrain worker and wait for it (at most ``timeout`` seconds): a retrain
        that runs stops at its next safe point, uncommitted (it is queued again when the
        service starts on this state), or commits if it gets there first. True once the
        worker has ended."""
        self._stopping.set()
        self._jobs.put(None)
        if self._worker is not threading.current_thread():
            self._worker.join(timeout)
        return not self._worker.is_alive()


class Session:
    """One session: its committed data (``session.json``) and, once used, its live
    components and mission state."""

    def __init__(self, service: Service, sid: str, data: dict[str, Any]) -> None:
        self.service, self.sid, self.data = service, sid, data
        self.store = service.store
        self.lock = threading.RLock()
        self.parts: Components | None = None
        self.state: MissionState | None = None
        self.plan: MissionPlan | None = None
        self.flight: Flight | None = None
        self._index()

    def _index(self) -> None:
        self.images = {_cell(c) for c in self.data["images"]}
        self.labelled = {_cell(c) for c in self.data["labelled"]}
        self.collected = [_cell(c) for c in self.data["collected"]]

    def _commit(self) -> None:
        """Write ``session.json`` (the commit); on failure forget what was not committed."""
        try:
            self.store.commit_session(self.sid, self.data)
        except BaseException:
            self._forget()
            raise

    def _forget(self) -> None:
        """Drop the live state and read the committed one back (after a failed event)."""
        self.parts = self.state = self.plan = self.flight = None
        self.data = committed(self.store, self.sid)
        self._index()

    def _damaged(self, what: str):
        return lambda problem: self.store.damaged(f"sessions/{self.sid}/{what}", problem)

    # -- the live loop ------------------------------------------------------------------
    def _runtime(self) -> Components:
        """The session's components, built and its state restored from the committed
        state on first use (``self.state``)."""
        if self.parts is not None:
            return self.parts
        svc, data = self.service, self.data
        parts = build_components(svc.config, svc.registry, svc.plan, world=svc.world)
        state = initial_state(parts).with_pool(self.collected)
        if data["planners"] is not None:
            load_planners(parts, data["planners"], self._damaged("session.json (planners)"))
        model = data["model"]
        if model is not None:
            checkpoint = self.store.path(self.sid, f"{model['dir']}/segmenter.pt")
            if not checkpoint.is_file():
                raise self.store.damaged(checkpoint.relative_to(self.store.root), "missing")
            state = load_segmenter(
                parts, state, checkpoint, self._damaged(f"{model['dir']}/segmenter.pt")
            )
            # The frozen embedder, fitted again on the pool of the first retrain.
            if state.embedder_pending:
                first = self._pool(model.get("embedder_pool", model["pool"]))
                state = fit_embedder(parts, state, first)
            state = restore_novelty(
                parts,
                state,
                model["mission"],
                self._pool(model["pool"]),
                (model["alpha"], model["beta"]),
            )
        for m in self.data["missions"]:
            if m["state"] not in OPEN:
                state = self._remember(state, m)
        current = self._current()
        if current is not None:
            self.plan, self.flight, state = self._replay(parts, state, current)
        self.parts, self.state = parts, state
        return parts

    def _remember(self, state: MissionState, m: dict[str, Any]) -> MissionState:
        """``state`` with what the drone observed in closed mission ``m`` remembered."""
        thresholds = m.get("thresholds")
        if not m["scored"] or thresholds is None:
            # Unscored, or stored before missions kept their thresholds: nothing to remember.
            return state
        thresholds = (float(thresholds[0]), float(thresholds[1]))
        observations = [
            observation_from_heatmap(
                _cell(m["path"][k]),
                0,
                self.store.read_array(self.sid, self._heat_name(m["mission"], k)),
            )
            for k in range(m["steps"])
        ]
        return state.remember(m["mission"], thresholds, observations)

    def _replay(
        self, parts: Components, state: MissionState, m: dict[str, Any]
    ) -> tuple[MissionPlan, Flight, MissionState]:
        """The flight of an open mission, rebuilt from its stored heatmaps, and the state
        with what it observed remembered."""
        plan = plan_mission(parts, state, m["mission"], start=_cell(m["home"]), energy=m["energy"])
        damaged = self.store.damaged(
            f"sessions/{self.sid}/session.json",
            f"mission {m['mission']} does not replay to its stored path",
        )
        if plan.planner_name != m["planner"] or plan.scored != m["scored"]:
            raise damaged
        flight = Flight(plan.planner, plan.label)
        flight.start(plan.spec)
        observations = []
        for k in range(m["steps"]):
            heat = (
                self.store.read_array(self.sid, self._heat_name(m["mission"], k))
                if m["scored"]
                else None
            )
            observation = observation_from_heatmap(flight.here, flight.energy, heat)
            flight.advance(observation)
            observations.append(observation)
        if [list(c) for c in flight.path] != m["path"] or flight.over != (m["state"] == "over"):
            raise damaged
        state = state.remember(plan.spec.mission, plan.spec.thresholds, observations)
        return plan, flight, state

    def _pool(self, n: int) -> LabelledPool:
        cells = self.collected[:n]
        read = self.store.read_array
        return LabelledPool(
            cells=tuple(cells),
            images=np.stack([read(self.sid, f"images/{_name(c)}.npy") for c in cells]),
            labels=np.stack([read(self.sid, f"labels/{_name(c)}.npy") for c in cells]),
        )

    @staticmethod
    def _heat_name(mission: int, step: int) -> str:
        return f"missions/{mission:03d}/heat/{step:04d}.npy"

    # -- reading ------------------------------------------------------------------------
    def _current(self) -> dict[str, Any] | None:
        missions = self.data["missions"]
        return missions[-1] if missions and missions[-1]["state"] in OPEN else None

    def _mission(self, n: int) -> dict[str, Any]:
        missions = self.data["missions"]
        if not 1 <= n <= len(missions):
            raise ApiError(404, f"session {self.sid} has no mission {n} (it has {len(missions)})")
        return missions[n - 1]

    def summary(self) -> dict[str, Any]:
        with self.lock:
            data = self.data
            current = self._current()
            return json_safe(
                {
                    "session": self.sid,
                    "created": data["created"],
                    "missions": [self._mission_view(m) for m in data["missions"]],
                    "current_mission": None if current is None else current["mission"],
                    "collected": data["collected"],
                    "labelled": len(self.labelled),
                    "labels_needed": self._labels_needed(),
                    "model": data["model"],
                    "retrain": dict(data["retrain"]),
                }
            )

    def mission_view(self, n: int) -> dict[str, Any]:
        with self.lock:
            return json_safe(self._mission_view(self._mission(n), full=True))

    def _mission_view(self, m: dict[str, Any], full: bool = False) -> dict[str, Any]:
        view = {
            k: m[k] for k in ("mission", "planner", "state", "home", "energy", "steps", "error")
        }
        view["collected"] = m.get("collected")
        if full:
            view["path"] = m["path"]
            if m["state"] == "flying":
                here = _cell(m["path"][-1])
                view["at"] = list(here)
                view["at_xy"] = self.service.georef.centre(here)
                view["energy_left"] = m["energy"] - (len(m["path"]) - 1)
        return view

    def _labels_needed(self) -> list[list[int]]:
        return [list(c) for c in self.collected if c not in self.labelled]

    def retrain_status(self) -> dict[str, Any]:
        return json_safe(dict(self.data["retrain"]))

    # -- events -------------------------------------------------------------------------
    def _refuse_while_retraining(self) -> None:
        state = self.data["retrain"]["state"]
        if state in PENDING:
            raise ApiError(
                409,
                f"session {self.sid} is retraining ({state}); wait until "
                f"GET /sessions/{self.sid}/retrain says done",
            )

    def _refuse_while_flying(self, before: str) -> None:
        current = self._current()
        if current is not None:
            n = current["mission"]
            raise ApiError(
                409,
                f"mission {n} is still open ({current['state']}); end it {before} "
                f"with POST /sessions/{self.sid}/missions/{n}/end",
            )

    def open_mission(
        self, home: tuple[int, int] | None, home_xy: tuple[float, float] | None, energy: int | None
    ) -> dict[str, Any]:
        svc = self.service
        with self.lock:
            self._refuse_while_retraining()
            self._refuse_while_flying("before opening another")
            if home is not None and home_xy is not None:
                raise ApiError(422, "give home as [row, col] or home_xy as [x, y], not both")
            start = None
            if home_xy is not None:
                start = svc.georef.cell_at(*home_xy)
            elif home is not None:
                start = Cell(*home)
            if start is not None and not svc.grid.contains(start):
                where = "home_xy" if home_xy is not None else "home"
                raise ApiError(
                    422,
                    f"{where}: cell {list(start)} is outside the {svc.grid.rows} x "
                    f"{svc.grid.cols} grid (rows x cols)",
                )
            n = len(self.data["missions"]) + 1
            parts = self._runtime()
            plan = plan_mission(parts, self.state, n, start=start, energy=energy)
            flight = Flight(plan.planner, plan.label)
            home_cell = flight.start(plan.spec)  # PluginError: the planner's reset() failed
            m = {
                "mission": n,
                "planner": plan.planner_name,
                "scored": plan.scored,
                "home": list(home_cell),
                "energy": plan.spec.energy,
                "thresholds": None
                if plan.spec.thresholds is None
                else [float(t) for t in plan.spec.thresholds],
                "state": "flying",
                "steps": 0,
                "path": [list(home_cell)],
                "error": None,
                "opened": _now(),
            }
            self.data["missions"].append(m)
            self._commit()
            self.plan, self.flight = plan, flight
            return json_safe(
                {
                    "session": self.sid,
                    "mission": n,
                    "planner": plan.planner_name,
                    "scored": plan.scored,
                    "home": list(home_cell),
                    "home_xy": svc.georef.centre(home_cell),
                    "energy": plan.spec.energy,
                    "thresholds": None
                    if plan.spec.thresholds is None
                    else list(plan.spec.thresholds),
                    "next": list(home_cell),
                    "next_xy": svc.georef.centre(home_cell),
                    "done": False,
                }
            )

    def observe(self, n: int, body: bytes, cell: tuple[int, int] | None) -> dict[str, Any]:
        """The image at the current cell of mission ``n``: score it, ask the planner, commit."""
        svc = self.service
        t_start = time.perf_counter()
        digest = hashlib.sha256(body).hexdigest()
        with self.lock:
            m = self._mission(n)
            repeated = self._repeated(m, digest, cell)
            if repeated is not None:
                seconds = {"decode": time.perf_counter() - t_start, "score": 0.0, "plan": 0.0}
                return {**repeated, "repeated": True, "seconds": {**seconds, "commit": 0.0}}
            if m["state"] != "flying":
                raise ApiError(409, self._not_flying(m))
            image = decode_image(body, svc.image_shape, svc.limits.decoded)
            parts = self._runtime()
            flight, plan = self.flight, self.plan
            assert flight is not None and plan is not None
            here = flight.here
            if cell is not None and Cell(*cell) != here:
                raise ApiError(
                    409,
                    f"the image is of cell {list(cell)}, but mission {n} waits for the one at "
                    f"{list(here)}",
                )
            t0 = time.perf_counter()
            observation = observe(parts, plan, here, flight.energy, image)
            t1 = time.perf_counter()
            step = m["steps"]
            try:
                nxt = flight.advance(observation)
            except PluginError as exc:
                m["state"], m["error"] = "failed", one_line(str(exc))
                self._commit()
                raise ApiError(500, str(exc)) from exc
            # Remembered once the step stands, as a replay after a restart remembers it.
            self.state = self.state.remember(plan.spec.mission, plan.spec.thresholds, [observation])
            t2 = time.perf_counter()
            novelty = None
            if observation.heatmap is not None:
                novelty = {
                    "mean": observation.novelty,
                    "max": float(np.nanmax(observation.heatmap)),
                    "gradient": list(observation.gradient),
                }
            answer = json_safe(
                {
                    "mission": n,
                    "step": step + 1,
                    "cell": list(here),
                    "next": None if nxt is None else list(nxt),
                    "next_xy": None if nxt is None else svc.georef.centre(nxt),
                    "energy_left": flight.energy,
                    "done": flight.over,
                    "novelty": novelty,
                }
            )
            # One journal record commits the step (_apply_step replays it), its answer
            # included: a lost one is asked again (_repeated).
            first = here not in self.images
            arrays = {f"images/{_name(here)}.npy": image} if first else {}
            if observation.heatmap is not None:
                arrays[self._heat_name(n, step)] = np.asarray(observation.heatmap)
            record = {
                "mission": n,
                "steps": step + 1,
                "next": None if nxt is None else list(nxt),
                "state": "over" if flight.over else m["state"],
                "answered": {"sha256": digest, "answer": answer},
                "image": list(here) if first else None,
            }
            try:
                self.store.commit_step(self.sid, record, arrays)
            except BaseException:
                self._forget()
                raise
            _apply_step(self.data, record, AssertionError)
            self.images.add(here)
            t3 = time.perf_counter()
            seconds = {"decode": t0 - t_start, "score": t1 - t0, "plan": t2 - t1}
            return {**answer, "repeated": False, "seconds": {**seconds, "commit": t3 - t2}}

    def _repeated(
        self, m: dict[str, Any], digest: str, cell: tuple[int, int] | None
    ) -> dict[str, Any] | None:
        """The stored answer of mission ``m``'s last step when this post repeats it.

        A repeat is the same bytes (their SHA-256), and the same cell when the post
        names one. The last step's cell named with other bytes is a 409: that step
        was answered, for another image. Moves are to a 4-neighbour, so the last
        step's cell is never the cell the mission waits for.
        """
        last = m.get("answered")
        if last is None:
            return None
        answer = last["answer"]
        if cell is not None and list(cell) != answer["cell"]:
            return None
        if digest == last["sha256"]:
            return answer
        if cell is None:
            return None  # an image of the current cell
        n = m["mission"]
        waits = (
            f"mission {n} waits for the image at {m['path'][-1]}"
            if m["state"] == "flying"
            else self._not_flying(m)
        )
        raise ApiError(
            409,
            f"step {answer['step']} of mission {n} (cell {answer['cell']}) was answered "
            f"already, for an image with other bytes (a lost answer is asked again with the "
            f"same image); {waits}",
        )

    def _not_flying(self, m: dict[str, Any]) -> str:
        n, state = m["mission"], m["state"]
        if state == "over":
            return (
                f"mission {n} is over (the drone is home); end it with "
                f"POST /sessions/{self.sid}/missions/{n}/end"
            )
        if state == "failed":
            return (
                f"mission {n} failed ({m['error']}); end it with "
                f'POST /sessions/{self.sid}/missions/{n}/end and {{"abort": true}}'
            )
        return f"mission {n} has ended; open a new one with POST /sessions/{self.sid}/missions"

    def end_mission(self, n: int, abort: bool) -> dict[str, Any]:
        with self.lock:
            m = self._mission(n)
            state = m["state"]
            if state not in OPEN:
                raise ApiError(409, f"mission {n} has ended already ({state})")
            if state in ("flying", "failed") and not abort:
                where = f"the drone is at {m['path'][-1]}" if state == "flying" else m["error"]
                raise ApiError(
                    409,
                    f"mission {n} is {state} ({where}); fly it home until a step says done, "
                    'or end it early with {"abort": true}',
                )
            parts = self._runtime()
            assert self.flight is not None
            path = list(self.flight.path)
            try:
                new = new_cells(parts, self.state, path, self.plan, observed=self.images)
                self.state = self.state.with_pool(new)
                self.collected.extend(new)
                self.data["collected"].extend(list(c) for c in new)
                self.data["planners"] = planner_state(parts)
                m["state"] = "ended" if state == "over" else "aborted"
                m["collected"] = [list(c) for c in new]
                m["ended"] = _now()
                self._commit()
            except BaseException:
                self._forget()
                raise
            self.plan = self.flight = None
            return json_safe(
                {
                    "session": self.sid,
                    "mission": n,
                    "state": m["state"],
                    "path": m["path"],
                    "collected": m["collected"],
                    "labels_needed": self._labels_needed(),
                }
            )

    def put_labels(self, arrays: dict[tuple[int, int], np.ndarray]) -> dict[str, Any]:
        svc, world = self.service, self.service.world
        with self.lock:
            self._refuse_while_retraining()
            collected = set(self.collected)
            model = self.data["model"]
            trained = set(self.collected[: model["pool"]]) if model else set()
            checked: dict[Cell, np.ndarray] = {}
            for key, array in sorted(arrays.items()):
                cell = Cell(*key)
                what = f"labels of cell {list(cell)}"
                if cell not in collected:
                    raise ApiError(
                        409,
                        f"{what}: the cell was not collected; labels are taken for the cells "
                        f"of ended missions ({len(collected)} so far, see labels_needed)",
                    )
                labels = check_labels(
                    array,
                    svc.grid.cell_size,
                    svc.grid.margin,
                    world.n_classes,
                    int(world.ignore_index),
                    world.survey.labels.dtype,
                    what,
                )
                if cell in trained:
                    stored = self.store.read_array(self.sid, f"labels/{_name(cell)}.npy")
                    if not np.array_equal(stored, labels):
                        raise ApiError(
                            409,
                            f"{what}: the current model was trained on this cell's labels; "
                            "they can no longer change",
                        )
                    continue
                checked[cell] = labels
            try:
                for cell, labels in checked.items():
                    self.store.write_array(self.sid, f"labels/{_name(cell)}.npy", labels)
                    if cell not in self.labelled:
                        self.labelled.add(cell)
                        self.data["labelled"].append(list(cell))
                if checked:
                    self._commit()
            except BaseException:
                self._forget()
                raise
            return {
                "session": self.sid,
                "labelled": len(self.labelled),
                "collected": len(self.collected),
                "labels_needed": self._labels_needed(),
            }

    def request_retrain(self) -> dict[str, Any]:
        with self.lock:
            self._refuse_while_retraining()
            self._refuse_while_flying("before retraining")
            closed = [m for m in self.data["missions"] if m["state"] in ("ended", "aborted")]
            if not closed or not self.collected:
                raise ApiError(409, "nothing to train on yet: fly and end a mission first")
            needed = self._labels_needed()
            if needed:
                raise ApiError(
                    409,
                    f"{len(needed)} collected cells have no labels yet (first {needed[0]}); "
                    f"upload them with POST /sessions/{self.sid}/labels",
                )
            self.data["retrain"] = {
                "state": "queued",
                "error": None,
                "mission": closed[-1]["mission"],
                "pool": len(self.collected),
                "requested": _now(),
            }
            try:
                self._commit()
            except BaseException:
                self._forget()
                raise
        self.service.submit(self)
        return self.retrain_status()

    def run_retrain(self) -> None:
        """In the worker thread: the pipeline's post-flight steps, then the commit.

        Once the service is stopping, the next safe point (the start of a phase,
        the end of an epoch) cancels it: the live models are dropped and nothing
        is written, so ``session.json`` still says ``queued`` and a restart redoes it.
        """
        check_stop = self.service.check_stop
        try:
            try:
                check_stop()
                with self.lock:
                    status = dict(self.data["retrain"])
                    if status["state"] not in PENDING:
                        return
                    parts, state = self._runtime(), self.state
                    pool = self._pool(status["pool"])
                    self.data["retrain"] = {**status, "state": "training", "started": _now()}

                def phase(text: str) -> None:
                    check_stop()
                    self.data["retrain"] = {
                        **self.data["retrain"],
                        "state": PHASES.get(text, text),
                    }

                def on_epoch(epoch: int, loss: float) -> None:
                    self.data["retrain"] = {**self.data["retrain"], "epoch": epoch, "loss": loss}
                    check_stop()

                state, learned = learn(
                    parts, state, status["mission"], pool, phase=phase, on_epoch=on_epoch
                )
            except Cancelled:
                with self.lock:
                    self._forget()  # the half-trained models; session.json says "queued"
                print(
                    f"novelmap: the retrain of session {self.sid} stopped at a safe point; "
                    "it runs again when the service is started on this state",
                    file=sys.stderr,
                    flush=True,
                )
                return
            # Done learning: committing takes a moment, so it is done even when stopping.
            with self.lock:
                k = self.data["retrains"] + 1
                directory = f"models/{k:04d}"
                self.store.path(self.sid, directory).mkdir(parents=True, exist_ok=True)
                save_segmenter(parts, self.store.path(self.sid, f"{directory}/segmenter.pt"))
                self.state = state
                alpha, beta = state.thresholds
                old = self.data["model"]
                self.data["model"] = {
                    "dir": directory,
                    "mission": status["mission"],
                    "pool": status["pool"],
                    "embedder_pool": (old or {}).get("embedder_pool", status["pool"]),
                    "alpha": alpha,
                    "beta": beta,
                    "calibration": learned.calibration,
                }
                self.data["retrains"] = k
                self.data["retrain"] = {
                    **self.data["retrain"],
                    "state": "done",
                    "finished": _now(),
                    "alpha": alpha,
                    "beta": beta,
                    "calibration": learned.calibration,
                    "seconds": {"train": learned.seconds_train, "refit": learned.seconds_refit},
                }
                self._commit()
                if old is not None and old["dir"] != directory:
                    self.store.remove(self.sid, old["dir"])
        except Exception as exc:
            if not isinstance(exc, UserError | PluginError | ApiError):
                traceback.print_exc(file=sys.stderr)
            message = (
                exc.lines[0]
                if isinstance(exc, UserError)
                else exc.message
                if isinstance(exc, ApiError)
                else str(exc)
                if isinstance(exc, PluginError)
                else f"internal error (a bug): {type(exc).__name__}: {exc}"
            )
            with self.lock:
                # The live models are half-trained: forget them; the last commit is reloaded.
                failed = {**self.data["retrain"], "state": "failed", "error": one_line(message)}
                try:
                    self._forget()
                    self.data["retrain"] = failed
                    self._commit()
                except Exception:
                    self.data["retrain"] = failed
