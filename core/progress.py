"""The run's progress display: one tqdm line per run, silent when disabled.

:class:`TerminalReporter` is the built-in terminal reporter: a plugin that
implements the reporter hooks (``novelmap.hookspecs``), registered on the plugin
manager for one run by whoever shows progress (``novelmap run`` without ``-q``,
``run_pipeline(progress=True)``) with :func:`terminal_reporter`, and
unregistered afterwards, as pytest registers its ``terminalreporter``.
:class:`Progress` is the same line driven by direct calls, for code that runs a
``MissionLoop`` by hand (the planner service passes a disabled one).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING

from novelmap.hookspecs import hookimpl

if TYPE_CHECKING:
    import pluggy

    from novelmap.records import MissionRecord

#: The plugin name the terminal reporter is registered under.
TERMINAL_REPORTER = "terminalreporter"


class TerminalReporter:
    """Shows mission, phase, flight step and training epoch on one line (stderr).

    The line opens when the run starts (``novelmap_run_started``) and closes
    when it ends (``novelmap_run_finished``); the hooks and the direct calls
    (:meth:`mission`, :meth:`step`, ...) show the same text.
    """

    def __init__(self, desc: str = "missions") -> None:
        self.desc = desc
        self._bar = None
        self._mission = ""

    # -- the hooks ---------------------------------------------------------------------
    @hookimpl
    def novelmap_run_started(self, missions: int, done: int) -> None:
        self.open(missions)
        if done:
            self.skip(done)

    @hookimpl
    def novelmap_mission_started(self, mission: int, planner: str) -> None:
        self.mission(mission, planner)

    @hookimpl
    def novelmap_flight_step(self, step: int, energy_left: int) -> None:
        self.step(step, energy_left)

    @hookimpl
    def novelmap_mission_phase(self, phase: str) -> None:
        self.phase(phase)

    @hookimpl
    def novelmap_training_epoch(self, epoch: int, loss: float) -> None:
        self.epoch(epoch, loss)

    # Last, as before reporters were plugins: other hooks see the record first.
    @hookimpl(trylast=True)
    def novelmap_mission_finished(self, record: MissionRecord) -> None:
        self.mission_done(record.miou)

    @hookimpl
    def novelmap_run_finished(self) -> None:
        self.close()

    # -- the line ------------------------------------------------------------------------
    def open(self, total_missions: int) -> None:
        """Draw the line for a run of ``total_missions`` missions (closing any open one)."""
        from tqdm import tqdm

        self.close()
        self._bar = tqdm(total=total_missions, desc=self.desc, file=sys.stderr, dynamic_ncols=True)
        self._mission = ""

    def mission(self, mission: int, planner: str) -> None:
        self._mission = f"m{mission} {planner}"
        self._show("flying")

    def step(self, n: int, energy_left: int) -> None:
        self._show(f"step {n}, {energy_left} moves left")

    def epoch(self, epoch: int, loss: float) -> None:
        self._show(f"training epoch {epoch} loss {loss:.3f}")

    def phase(self, text: str) -> None:
        self._show(text)

    def mission_done(self, miou: float) -> None:
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(f"{self._mission} mIoU {miou:.3f}")

    def skip(self, n: int) -> None:
        """Count ``n`` missions an earlier attempt committed, and show them at once."""
        if self._bar is not None:
            self._bar.update(n)
            self._bar.refresh()

    def _show(self, text: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(f"{self._mission}: {text}", refresh=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class Progress(TerminalReporter):
    """The terminal line driven by direct calls, open from construction; disabled, it
    shows nothing (``Progress(0, enabled=False)`` is a silent ``MissionLoop`` sink)."""

    def __init__(self, total_missions: int, enabled: bool = True, desc: str = "missions") -> None:
        super().__init__(desc)
        self.enabled = enabled
        if enabled:
            self.open(total_missions)


@contextlib.contextmanager
def terminal_reporter(
    pm: pluggy.PluginManager, enabled: bool = True, desc: str = "missions"
) -> Iterator[TerminalReporter | None]:
    """Register a :class:`TerminalReporter` on ``pm`` for the block, and unregister it after.

    Yields the reporter, or ``None`` when ``enabled`` is false, a terminal
    reporter is already registered (the caller's then shows the run) or the
    name is blocked (``pm.set_blocked("terminalreporter")``). Its line is closed
    on the way out even if the run never reached ``novelmap_run_finished``.
    """
    taken = pm.get_plugin(TERMINAL_REPORTER) is not None or pm.is_blocked(TERMINAL_REPORTER)
    if not enabled or taken:
        yield None
        return
    reporter = TerminalReporter(desc)
    pm.register(reporter, name=TERMINAL_REPORTER)
    try:
        yield reporter
    finally:
        pm.unregister(reporter)
        reporter.close()
