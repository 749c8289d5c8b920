"""Every hook novelmap calls. A plugin implements any of them with ``@novelmap.hookimpl``.

Registration hooks hand the plugin a ``register`` callable (in the manner of
tox's ``tox_register_tox_env(register)``)::

    register(name, factory, params=ParamsModel, description="one line")

``factory`` is called with the validated parameters as keyword arguments and
returns the plugin's object (a ``WorldSource``, ``Segmenter``,
``NoveltyEstimator`` or ``Planner``). ``params`` is a pydantic model with
``extra="forbid"``, a default and a description for every field; the pipeline
config validates ``<section>.params`` against it.

Reporter hooks follow a run as it goes (in the manner of pytest's
``pytest_sessionstart``/``pytest_runtest_logreport``): for every run of the
pipeline, in this order,

* ``novelmap_run_started(run_dir, missions, done)`` once,
* per mission ``novelmap_mission_started(mission, planner)``, a
  ``novelmap_flight_step`` per image taken, ``novelmap_mission_phase`` as the
  post-flight steps begin, a ``novelmap_training_epoch`` per epoch the
  segmenter reports, then ``novelmap_mission_finished(record)``,
* ``novelmap_run_finished(run_dir, status)`` once, also when the run failed
  or was interrupted.

Return values are ignored; an exception a reporter raises is a
``PluginError`` naming the hook. The progress line of ``novelmap run`` is
itself such a plugin (``novelmap.progress.TerminalReporter``), registered
for the run unless ``-q`` is given.

``novelmap_addhooks(pluginmanager)`` lets a plugin declare hooks of its own
(as pytest's ``pytest_addhooks``); the experiment application declares
``novelmap_register_executors`` this way (``novelmap.experiments.hookspecs``).

Every hook below is documented with an example in ``docs/plugins.md``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from novelmap.rundir.records import MissionRecord

PROJECT = "novelmap"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec(historic=True)
def novelmap_addhooks(pluginmanager: pluggy.PluginManager) -> None:
    """Add hook specifications of a plugin's own: ``pluginmanager.add_hookspecs(module)``.

    Called once for every plugin as it is registered (a historic hook), before
    the plugin manager checks that every implemented hook is declared, so
    other plugins may implement the hooks added here. Adding the same hook
    twice is an error: add only what ``pluginmanager.hook`` does not declare
    yet.
    """


@hookspec
def novelmap_register_worlds(register) -> None:
    """Register world sources: terrain the drone flies over, with ground truth.

    The factory returns a ``novelmap.interfaces.WorldSource`` whose ``load()``
    gives a ``World``.
    """


@hookspec
def novelmap_register_segmenters(register) -> None:
    """Register semantic segmenters (``novelmap.interfaces.Segmenter``)."""


@hookspec
def novelmap_register_novelty(register) -> None:
    """Register novelty estimators (``novelmap.interfaces.NoveltyEstimator``).

    Estimators return patch-wise heatmaps where higher means more novel.
    """


@hookspec
def novelmap_register_planners(register) -> None:
    """Register online path planners (``novelmap.interfaces.Planner``)."""


@hookspec
def novelmap_register_acquisition(register) -> None:
    """Register acquisition rules (``novelmap.interfaces.AcquisitionRule``): which of a
    mission's candidate cells are annotated under ``missions.annotation_budget``."""


@hookspec
def novelmap_mission_finished(record: MissionRecord) -> None:
    """Called after each mission with its metrics record (for loggers and live
    dashboards): a ``novelmap.rundir.records.MissionRecord``, typed fields and a
    read-only mapping of the JSON line written to ``metrics.jsonl``
    (``record.miou`` or ``record["miou"]``; ``record.to_json()`` for the dict).
    Return values are ignored."""


# -- reporter hooks: a run as it goes ---------------------------------------------------------


@hookspec
def novelmap_run_started(run_dir: str, missions: int, done: int) -> None:
    """Called once when a run begins, after its config, world metadata and run
    directory passed every check and before the world is loaded.

    ``run_dir`` is the run directory, ``missions`` the number of missions of the
    run (``missions.count``) and ``done`` how many of them an interrupted
    earlier attempt already committed (they are not flown again; 0 for a fresh
    run). A run directory that already holds the finished run is returned as it
    is, without any reporter hook. Return values are ignored.
    """


@hookspec
def novelmap_mission_started(mission: int, planner: str) -> None:
    """Called when mission ``mission`` (1-based) takes off, with the registered name
    of the planner that flies it (the bootstrap planner in mission 1 where the
    configured one needs novelty). Return values are ignored."""


@hookspec
def novelmap_flight_step(mission: int, step: int, energy_left: int) -> None:
    """Called for every image the drone takes in mission ``mission``: ``step``
    counts them from 1 (the start cell's is step 1), ``energy_left`` is the
    number of moves left at that cell. Called often: keep it cheap. Return
    values are ignored."""


@hookspec
def novelmap_mission_phase(mission: int, phase: str) -> None:
    """Called as each post-flight step of mission ``mission`` begins; ``phase`` is
    one of ``"pretraining"`` (mission 1 of a segmenter that pretrains only),
    ``"training"``, ``"refitting novelty"`` and ``"evaluating"``, in that order.
    Return values are ignored."""


@hookspec
def novelmap_training_epoch(mission: int, epoch: int, loss: float) -> None:
    """Called for every epoch the segmenter reports while it trains after mission
    ``mission`` (through ``Segmenter.fit``'s ``on_epoch``; a segmenter without
    epochs reports none): ``epoch`` counts from 1, ``loss`` is that epoch's
    training loss. Return values are ignored."""


@hookspec
def novelmap_run_finished(run_dir: str, status: str) -> None:
    """Called once when a run that ``novelmap_run_started`` announced ends, whatever
    the outcome: ``status`` is ``"complete"`` (every mission committed, the run
    directory marked complete), ``"failed"`` (an error stopped it) or
    ``"interrupted"`` (Ctrl-C; running it again resumes). Return values are
    ignored; when the run failed, an exception raised here is dropped so that
    the run's own error is the one reported."""
