"""``run_pipeline``: the missions of a config composed from the steps, into a run directory."""

from __future__ import annotations

import contextlib
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from novelmap.config import PipelineConfig, load_config
from novelmap.errors import PluginError, UserError
from novelmap.interfaces import plugin_tags
from novelmap.mission.base import Components, MissionState
from novelmap.mission.build import build_components, initial_state
from novelmap.mission.commit import commit_mission, mission_record
from novelmap.mission.fly import fly_survey
from novelmap.mission.learn import learn
from novelmap.mission.overview import before_flight
from novelmap.mission.plan import plan_mission
from novelmap.mission.restore import restore_run
from novelmap.mission.select import labelled_pool, new_cells
from novelmap.preflight import RunPlan, preflight
from novelmap.progress import terminal_reporter
from novelmap.registry import Registry, get_registry
from novelmap.reporting import MissionEvents, RunEvents
from novelmap.rundir.records import MissionRecord
from novelmap.rundir.results import RunStore
from novelmap.threads import compute_platform, torch_threads
from novelmap.version import __version__


@dataclass
class RunResult:
    """What ``novelmap.run`` returns: the run directory and one record per mission."""

    run_dir: Path
    config: PipelineConfig
    records: list[MissionRecord]

    @property
    def miou(self) -> list[float | None]:
        return [r.miou for r in self.records]


def run_mission(
    parts: Components, state: MissionState, store: RunStore, events: MissionEvents, mission: int
) -> tuple[MissionState, MissionRecord]:
    """One mission on the survey, every step in turn: the overview at altitude (where
    configured), plan, fly, select, learn (calibrate and evaluate within), commit.
    The state after it and its record."""
    state, overview, energy = before_flight(parts, state, mission)
    plan = plan_mission(parts, state, mission, energy=energy)
    events.mission(mission, plan.planner_name)
    path, state, seconds_fly = fly_survey(parts, state, plan, events)
    revisited = len(set(path) & set(state.pool_cells))
    collected = new_cells(parts, state, path, plan)
    state = state.with_pool(collected)
    pool = labelled_pool(parts, state)
    state, learned = learn(parts, state, mission, pool, events.phase, events.epoch, evaluate=True)
    record = mission_record(
        parts, state, plan, (path, collected, revisited), pool, learned, seconds_fly, overview
    )
    commit_mission(parts, state, store, record, (path, collected), learned)
    return state, record


def run_pipeline(
    config: Any,
    *,
    out: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    progress: bool = False,
    fresh: bool = False,
    registry: Registry | None = None,
) -> RunResult:
    """Run (or resume, or return the finished) pipeline for ``config``.

    A run directory that already holds this config's finished run is returned
    as it is; one holding an interrupted run of this config is resumed after
    its last committed mission; ``fresh=True`` starts over. Nothing is
    written before the config, the world's metadata and the run directory
    have passed every check.
    """
    registry = registry or get_registry()
    cfg = load_config(config, overrides, registry)
    if out is not None:
        cfg = cfg.model_copy(update={"output": cfg.output.model_copy(update={"dir": str(out)})})
    if not cfg.output.dir.strip():
        raise UserError("output.dir: empty; expected the path of a run directory")
    store = RunStore(cfg.output.dir)
    store.check_claimable()
    digest = cfg.config_hash()
    if not fresh and store.is_run and store.is_complete and store.stored_hash() == digest:
        done = store.mission_records()
        # Finished, unless a record was cut short since: then that mission is redone.
        if len(done) == cfg.missions.count:
            return RunResult(store.root, cfg, done)
    plan = preflight(cfg, registry)
    created = not store.root.exists()
    store.claim()
    try:
        with store.locked():
            _run_locked(cfg, registry, store, plan, digest, fresh, progress)
    except BaseException:
        if created:
            store.unclaim()  # nothing was written: leave no trace of the attempt
        raise
    return RunResult(store.root, cfg, store.mission_records())


def _run_locked(
    cfg: PipelineConfig,
    registry: Registry,
    store: RunStore,
    plan: RunPlan,
    digest: str,
    fresh: bool,
    progress: bool,
) -> None:
    if fresh:
        store.clear()
    old = store.stored_hash()
    if old is not None and old != digest:
        raise UserError(
            f"{store.root}: holds a run of another config (hash {old}, this one {digest}); "
            "choose another --out or pass --fresh to replace it"
        )
    done = store.mission_records()
    # What the run reports goes through the reporter hooks: the progress line is
    # the terminal reporter plugin, registered for this run only.
    events = RunEvents(registry.pm)
    run_dir = str(store.root)
    begun, status = False, "failed"
    with terminal_reporter(registry.pm, enabled=progress):
        try:
            events.run_started(run_dir, cfg.missions.count, len(done))
            with torch_threads(cfg.threads):
                parts = build_components(cfg, registry, plan)
                state = initial_state(parts)
                if done:
                    state = restore_run(parts, state, store, done)
                # Everything is read and checked: from here on the run writes.
                store.tidy(len(done))
                _begin(store, parts, digest)
                begun = True
                for mission in range(len(done) + 1, cfg.missions.count + 1):
                    state, record = run_mission(parts, state, store, events, mission)
                    events.mission_finished(record)
            store.finish()
            status = "complete"
        except PluginError as exc:
            if begun:
                # A full disk must not turn the plugin's error into another one.
                with contextlib.suppress(OSError):
                    exc.log_path = str(store.append_log(traceback.format_exc()))
            raise
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            events.run_finished(run_dir, status)


def _begin(store: RunStore, parts: Components, digest: str) -> None:
    """``run.json``: the config, its hash, the version, the plugins' roles, the threads
    and the CPU the run computes on."""
    import torch

    roles = {
        "planner": plugin_tags(parts.planner).role,
        "novelty": plugin_tags(parts.estimator).role,
        "acquisition": plugin_tags(parts.acquisition).role,
    }
    store.begin(
        parts.config.to_dict(),
        digest,
        __version__,
        roles,
        threads=torch.get_num_threads(),
        platform=compute_platform(),
    )
