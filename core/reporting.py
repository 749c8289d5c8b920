"""The reporter hooks as the pipeline calls them, and plugins registered for one run.

:class:`RunEvents` is what a pipeline run reports through: the mission steps
call its :meth:`~RunEvents.mission`, :meth:`~RunEvents.step`,
:meth:`~RunEvents.phase` and :meth:`~RunEvents.epoch` (see :class:`MissionEvents`),
and the run its ``run_started``/``mission_finished``/``run_finished``; each becomes a call of
the reporter hook of ``novelmap.hookspecs`` on the plugin manager, under
``plugin_checks.guard``, so that a reporter that raises is a ``PluginError``
naming the hook. Whatever is registered on the plugin manager receives them: the
terminal reporter (``novelmap.progress``), the mission log of the matrix
executors, a third-party dashboard.

:func:`registered` registers a plugin object for the duration of a block, as
the CLI does with the terminal reporter and the executors with their log.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any, Protocol

from novelmap.plugin_checks import guard

if TYPE_CHECKING:
    import pluggy

    from novelmap.rundir.records import MissionRecord


class MissionEvents(Protocol):
    """What the mission loop reports while a mission runs."""

    def mission(self, mission: int, planner: str) -> None: ...

    def step(self, n: int, energy_left: int) -> None: ...

    def epoch(self, epoch: int, loss: float) -> None: ...

    def phase(self, text: str) -> None: ...


class RunEvents:
    """One run's reports, as calls of the reporter hooks on ``pm``.

    Flight steps, phases and epochs carry the number of the mission last
    announced with :meth:`mission`.
    """

    def __init__(self, pm: pluggy.PluginManager) -> None:
        self.pm = pm
        self._mission = 0

    def _call(self, name: str, **kwargs: Any) -> None:
        with guard(f"a {name} hook", name):
            getattr(self.pm.hook, name)(**kwargs)

    def run_started(self, run_dir: str, missions: int, done: int) -> None:
        self._call("novelmap_run_started", run_dir=run_dir, missions=missions, done=done)

    def mission(self, mission: int, planner: str) -> None:
        self._mission = mission
        self._call("novelmap_mission_started", mission=mission, planner=planner)

    def step(self, n: int, energy_left: int) -> None:
        self._call("novelmap_flight_step", mission=self._mission, step=n, energy_left=energy_left)

    def phase(self, text: str) -> None:
        self._call("novelmap_mission_phase", mission=self._mission, phase=text)

    def epoch(self, epoch: int, loss: float) -> None:
        self._call("novelmap_training_epoch", mission=self._mission, epoch=epoch, loss=loss)

    def mission_finished(self, record: MissionRecord) -> None:
        self._call("novelmap_mission_finished", record=record)

    def run_finished(self, run_dir: str, status: str) -> None:
        """``novelmap_run_finished``; unless the run is complete, what a hook raises is
        dropped, so that the error that stopped the run is the one that propagates."""
        try:
            self._call("novelmap_run_finished", run_dir=run_dir, status=status)
        except Exception:
            if status == "complete":
                raise


@contextlib.contextmanager
def registered(
    pm: pluggy.PluginManager, plugin: object, name: str | None = None
) -> Iterator[object]:
    """Register ``plugin`` on ``pm`` for the block and unregister it afterwards."""
    pm.register(plugin, name=name)
    try:
        yield plugin
    finally:
        pm.unregister(plugin)
