"""The run's progress display: one tqdm line per run, silent when disabled.

:class:`TerminalReporter` is the built-in terminal reporter: a plugin that
implements the reporter hooks (``novelmap.hookspecs``), registered on the plugin
manager for one run by whoever shows progress (``novelmap run`` without ``-q``,
``run_pipeline(progress=True)``) with :func:`terminal_reporter`, and
unregistered afterwards, as pytest registers its ``terminalreporter``.

When standard error is not a terminal (a log file, a pipe, CI), a redrawn
line would write a carriage-return frame for every flight step and epoch into
the log; there the reporter writes plain lines instead, one per mission phase
and one per finished mission, as pip and pytest do (:class:`PlainLines` is the
same for the matrix's bar of runs).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING

from novelmap.hookspecs import hookimpl

if TYPE_CHECKING:
    import pluggy

    from novelmap.rundir.records import MissionRecord

#: The plugin name the terminal reporter is registered under.
TERMINAL_REPORTER = "terminalreporter"


class TerminalReporter:
    """Shows mission, phase, flight step and training epoch on one line (stderr).

    The line opens when the run starts (``novelmap_run_started``) and closes
    when it ends (``novelmap_run_finished``); the hooks and the direct calls
    (:meth:`mission`, :meth:`step`, ...) show the same text.
    """

    def __init__(self, desc: str = "missions", plain: bool | None = None) -> None:
        self.desc = desc
        #: Plain lines instead of a redrawn bar; by default when stderr is no terminal.
        self.plain = (not _is_terminal()) if plain is None else plain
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
        self.close()
        if self.plain:
            self._bar = PlainLines(total_missions, self.desc)
        else:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total_missions, desc=self.desc, file=sys.stderr, dynamic_ncols=True
            )
        self._mission = ""

    def mission(self, mission: int, planner: str) -> None:
        self._mission = f"m{mission} {planner}"
        self._show("flying")

    def step(self, n: int, energy_left: int) -> None:
        if not self.plain:  # a line per step would flood a log
            self._show(f"step {n}, {energy_left} moves left")

    def epoch(self, epoch: int, loss: float) -> None:
        if not self.plain:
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


def _is_terminal() -> bool:
    isatty = getattr(sys.stderr, "isatty", None)
    return bool(isatty and isatty())


class PlainLines:
    """What a tqdm bar shows, as plain lines on stderr for a log: ``desc: n/total``
    and the postfix, written when the count or the text changes (never a
    carriage return). The subset of tqdm's interface novelmap's bars use."""

    def __init__(self, total: int, desc: str, initial: int = 0) -> None:
        self.total, self.desc, self.n = total, desc, initial
        self._postfix = ""
        self._last = ""
        if initial:
            self._write()

    def update(self, n: int = 1) -> None:
        self.n += n
        self._write()

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        self._postfix = text
        self._write()

    def refresh(self) -> None:
        self._write()

    def close(self) -> None:
        pass

    def _write(self) -> None:
        line = f"{self.desc}: {self.n}/{self.total}" + (
            f"  {self._postfix}" if self._postfix else ""
        )
        if line != self._last:
            print(line, file=sys.stderr, flush=True)
            self._last = line


def progress_bar(total: int, desc: str, initial: int = 0, unit: str = "it"):
    """A tqdm bar on stderr where it is a terminal, else :class:`PlainLines`."""
    if not _is_terminal():
        return PlainLines(total, desc, initial)
    from tqdm import tqdm

    return tqdm(
        total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True
    )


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
