"""Reporters and executors are plugins (pytest style): hooks in, registration on the
plugin manager, nothing wired by hand.

A third-party reporter registered on the plugin manager receives the reporter
hooks of a tiny real run in order; the terminal reporter (the progress line) is
registered for a run only with progress on and is gone afterwards; an executor
that a third-party plugin registers through ``novelmap_register_executors`` is
listed, selected by name and runs a tiny matrix.
"""

from __future__ import annotations

import argparse
import types

import pytest
import yaml
from support_experiments import TINY_BASE, calls, fake_run, toy_registry
from support_segmenters import registry_with_nearest_mean

import novelmap
from novelmap import cli, hookimpl, registry
from novelmap.errors import PluginError, UserError
from novelmap.experiments import builtin_executors
from novelmap.experiments.cli import add_commands
from novelmap.experiments.executor_registry import executor_specs, make_executor
from novelmap.experiments.executors import (
    Executor,
    execute_run,
    pipeline_run,
)
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix
from novelmap.mission.run import run_pipeline
from novelmap.progress import TERMINAL_REPORTER, TerminalReporter
from novelmap.registry import get_registry
from novelmap.reporting import registered
from novelmap.rundir.results import COMPLETE

#: test_pipeline's tiny run, with the fast per-pixel segmenter (one "epoch" per fit).
CONFIG = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
    "segmenter": {"name": "nearest_mean"},
    "novelty": {"name": "knn"},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "threads": 1,
}
#: What one mission reports after its flight steps, in order.
AFTER_FLIGHT = [
    ("mission_phase", "training"),
    ("training_epoch", 1),
    ("mission_phase", "refitting novelty"),
    ("mission_phase", "evaluating"),
    ("mission_finished",),
]


@pytest.fixture(scope="module")
def reg():
    """The built-ins plus ``nearest_mean``, on a plugin manager of this module's own."""
    return registry_with_nearest_mean()


class Recorder:
    """A third-party reporter: remembers every reporter hook call."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    @hookimpl
    def novelmap_run_started(self, run_dir, missions, done):
        self.calls.append(("run_started", run_dir, missions, done))

    @hookimpl
    def novelmap_mission_started(self, mission, planner):
        self.calls.append(("mission_started", mission, planner))

    @hookimpl
    def novelmap_flight_step(self, mission, step, energy_left):
        self.calls.append(("flight_step", mission, step, energy_left))

    @hookimpl
    def novelmap_mission_phase(self, mission, phase):
        self.calls.append(("mission_phase", mission, phase))

    @hookimpl
    def novelmap_training_epoch(self, mission, epoch, loss):
        assert isinstance(loss, float)
        self.calls.append(("training_epoch", mission, epoch))

    @hookimpl
    def novelmap_mission_finished(self, record):
        self.calls.append(("mission_finished", record.mission, record))

    @hookimpl
    def novelmap_run_finished(self, run_dir, status):
        self.calls.append(("run_finished", run_dir, status))

    def mission(self, mission: int) -> list[tuple]:
        """The calls of mission ``mission``, without the mission number."""
        return [
            (c[0], *c[2:])
            for c in self.calls
            if c[0] not in ("run_started", "run_finished") and c[1] == mission
        ]


def _check_mission(events: list[tuple], record) -> None:
    """mission_started, flight steps 1..n with the energy going down, then AFTER_FLIGHT."""
    assert events[0] == ("mission_started", record.planner)
    steps = [e for e in events if e[0] == "flight_step"]
    assert steps and [e[1] for e in steps] == list(range(1, len(steps) + 1))
    energy = [e[2] for e in steps]
    assert energy == sorted(energy, reverse=True) and energy[0] == CONFIG["missions"]["energy"]
    assert events[1 : 1 + len(steps)] == steps
    after = events[1 + len(steps) :]
    assert [e[:2] for e in after[:-1]] == AFTER_FLIGHT[:-1]
    assert after[-1][0] == "mission_finished"
    assert after[-1][1].to_json() == record.to_json()  # what metrics.jsonl holds


class _Killer:
    """Interrupts the run right after mission 1 is stored, like a Ctrl-C would."""

    @hookimpl
    def novelmap_mission_finished(self, record):
        if record.mission == 1:
            raise KeyboardInterrupt


# -- reporter hooks -----------------------------------------------------------------------


def test_a_reporter_plugin_receives_the_hooks_in_order(reg, tmp_path):
    recorder = Recorder()
    with registered(reg.pm, recorder):
        result = run_pipeline(CONFIG, out=tmp_path / "run", registry=reg)
    assert not reg.pm.is_registered(recorder)
    run_dir = str(result.run_dir)
    assert recorder.calls[0] == ("run_started", run_dir, 2, 0)
    assert recorder.calls[-1] == ("run_finished", run_dir, "complete")
    assert [c[1] for c in recorder.calls if c[0] == "mission_started"] == [1, 2]
    for record in result.records:
        _check_mission(recorder.mission(record.mission), record)
    # Nothing but these calls, and mission 2 only after mission 1 finished.
    assert len(recorder.calls) == 2 + sum(len(recorder.mission(m)) for m in (1, 2))
    kinds = [c[:2] for c in recorder.calls]
    after_1 = kinds.index(("mission_finished", 1)) + 1
    assert recorder.calls[after_1] == ("mission_started", 2, result.records[1].planner)


def test_an_interrupted_run_reports_so_and_its_resumption_only_what_is_left(reg, tmp_path):
    first = Recorder()
    with (
        registered(reg.pm, first),
        registered(reg.pm, _Killer()),
        pytest.raises(KeyboardInterrupt),
    ):
        run_pipeline(CONFIG, out=tmp_path / "run", registry=reg)
    again = Recorder()
    with registered(reg.pm, again):
        result = run_pipeline(CONFIG, out=tmp_path / "run", registry=reg)
    run_dir = str(result.run_dir)
    assert first.calls[0] == ("run_started", run_dir, 2, 0)
    assert first.calls[-1] == ("run_finished", run_dir, "interrupted")
    assert first.mission(2) == []
    assert again.calls[0] == ("run_started", run_dir, 2, 1)  # mission 1 is done
    assert again.calls[-1] == ("run_finished", run_dir, "complete")
    assert again.mission(1) == []
    _check_mission(again.mission(2), result.records[1])


def test_a_reporter_that_raises_is_a_plugin_error_naming_the_hook(reg, tmp_path):
    class Broken:
        @hookimpl
        def novelmap_flight_step(self, step):
            if step == 2:
                raise ValueError("the dashboard is down")

    recorder = Recorder()
    with (
        registered(reg.pm, recorder),
        registered(reg.pm, Broken()),
        pytest.raises(PluginError) as err,
    ):
        run_pipeline(CONFIG, out=tmp_path / "run", registry=reg)
    assert str(err.value) == (
        "a novelmap_flight_step hook: novelmap_flight_step raised ValueError: the dashboard is down"
    )
    assert recorder.calls[-1][0] == "run_finished" and recorder.calls[-1][2] == "failed"


# -- the terminal reporter ------------------------------------------------------------------


class _Spy:
    """Notes which terminal reporter is registered when the run starts and when it ends."""

    def __init__(self, pm) -> None:
        self.pm = pm
        self.seen: list[object] = []

    @hookimpl
    def novelmap_run_started(self):
        self.seen.append(self.pm.get_plugin(TERMINAL_REPORTER))

    @hookimpl
    def novelmap_run_finished(self):
        self.seen.append(self.pm.get_plugin(TERMINAL_REPORTER))


def test_the_terminal_reporter_is_registered_only_with_progress_and_only_for_the_run(
    reg, tmp_path, capsys
):
    before = set(reg.pm.get_plugins())
    spy = _Spy(reg.pm)
    with registered(reg.pm, spy):
        run_pipeline(CONFIG, out=tmp_path / "shown", registry=reg, progress=True)
        shown = capsys.readouterr()
        reporter = spy.seen[0]
        assert isinstance(reporter, TerminalReporter) and spy.seen == [reporter, reporter]
        assert reg.pm.get_plugin(TERMINAL_REPORTER) is None  # unregistered after the run
        # stderr is no terminal here: plain lines, one per phase and per mission, no \r.
        assert shown.out == "" and "\r" not in shown.err
        lines = shown.err.splitlines()
        assert "missions: 0/2  m1 small_lawnmower: flying" in lines
        assert any(line.startswith("missions: 2/2  m2 ipp mIoU ") for line in lines)
        assert not any("step 1" in line or "training epoch" in line for line in lines)
        assert len(lines) == len(set(lines))  # a line is written only when it changes
        spy.seen.clear()
        run_pipeline(CONFIG, out=tmp_path / "quiet", registry=reg)
        assert spy.seen == [None, None]  # no leak from the run before
        assert capsys.readouterr().err == ""
    assert set(reg.pm.get_plugins()) == before


def test_novelmap_run_registers_the_terminal_reporter_unless_quiet(monkeypatch, tmp_path):
    pm = get_registry().pm
    seen = []

    def fake_run(config, **kwargs):
        seen.append((pm.get_plugin(TERMINAL_REPORTER), kwargs.get("progress", False)))
        if config == "broken.yaml":
            raise UserError("broken.yaml: no such file")
        return types.SimpleNamespace(records=[], run_dir=tmp_path)

    monkeypatch.setattr(novelmap, "run", fake_run)
    assert cli.main(["run", "p.yaml"]) == 0
    assert isinstance(seen[-1][0], TerminalReporter)
    assert seen[-1][1] is False  # the CLI's reporter shows the run, not run_pipeline's
    assert pm.get_plugin(TERMINAL_REPORTER) is None
    assert cli.main(["run", "p.yaml", "-q"]) == 0
    assert seen[-1][0] is None
    assert cli.main(["run", "broken.yaml"]) == 2
    assert isinstance(seen[-1][0], TerminalReporter)
    assert pm.get_plugin(TERMINAL_REPORTER) is None  # also after a failed run


# -- executors are registered through a hook -----------------------------------------------


class InlineExecutor(Executor):
    """A third-party executor: every run in this process, in order, noting what it ran.

    ``run_instead`` replaces the run function it is given (the real pipeline
    from the CLI) so that the matrix stays fast.
    """

    name = "inline"

    def __init__(self, workers=None, run_instead=None) -> None:
        super().__init__(workers)
        self.run_instead = run_instead
        self.ran: list[str] = []
        self.given: list[object] = []

    def execute(self, tasks, run_fn):
        self.given.append(run_fn)
        for task in tasks:
            self.ran.append(task.name)
            yield execute_run(task, self.run_instead or run_fn)


class InlinePlugin:
    def __init__(self, run_instead=None) -> None:
        self.run_instead = run_instead
        self.built: list[InlineExecutor] = []

    @hookimpl
    def novelmap_register_executors(self, register):
        register("inline", self.build, description="every run in this process, in order")

    def build(self, workers=None, address=None):
        if address:
            raise UserError("--ray-address: only used with --executor ray")
        self.built.append(InlineExecutor(workers, self.run_instead))
        return self.built[-1]


def test_a_registered_executor_is_listed_selected_and_runs_a_matrix(tmp_path):
    reg = toy_registry()  # a plugin manager built by hand: the experiments add their hooks
    plugin = InlinePlugin()
    reg.pm.register(plugin, name="inline-plugin")
    specs = executor_specs(reg.pm)
    assert list(specs) == ["inline", "local", "ray"]
    assert (specs["inline"].plugin, specs["inline"].description) == (
        "inline-plugin",
        "every run in this process, in order",
    )
    assert specs["local"].plugin == builtin_executors.PLUGIN_NAME
    with pytest.raises(UserError, match="--executor: expected one of inline, local, ray, got 'x'"):
        make_executor("x", pm=reg.pm)
    executor = make_executor("inline", 2, pm=reg.pm)
    assert executor is plugin.built[-1] and executor.workers == 2
    matrix = parse_matrix({"base": TINY_BASE, "axes": {"seed": [0, 1]}}, output=tmp_path / "m")
    runs = resolve_runs(matrix, reg)
    outcome = run_matrix(matrix, runs, executor, progress=False, run_fn=fake_run)
    assert outcome.ok
    assert executor.ran == [r.name for r in runs] and executor.given == [fake_run]
    for run in runs:
        assert (run.run_dir / COMPLETE).is_file() and calls(run.run_dir) == 1


def _matrix_cli(*argv):
    parser = argparse.ArgumentParser(prog="novelmap")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args([str(a) for a in argv])
    return args.func(args)


def test_the_matrix_command_lists_and_uses_a_registered_executor(tmp_path, capsys):
    path = tmp_path / "m.yaml"
    out = tmp_path / "out"
    path.write_text(
        yaml.safe_dump({"base": TINY_BASE, "axes": {"seed": [0, 1]}, "output": str(out)})
    )
    plugin = InlinePlugin(run_instead=fake_run)
    with registered(get_registry().pm, plugin, name="inline-plugin"):
        with pytest.raises(SystemExit) as done:
            _matrix_cli("matrix", "--list-executors")
        assert done.value.code == 0
        listed = capsys.readouterr().out.splitlines()
        assert [line.split()[0] for line in listed] == ["inline", "local", "ray"]
        assert listed[0].split()[1] == "[inline-plugin]"  # not from an entry point
        assert listed[0].endswith("every run in this process, in order")
        assert _matrix_cli("matrix", path, "--executor", "inline", "-q") == 0
        (executor,) = plugin.built
        assert len(executor.ran) == 2 and executor.given == [pipeline_run]
        assert all((out / name / COMPLETE).is_file() for name in executor.ran)
    with pytest.raises(UserError, match="--executor: expected one of local, ray, got 'inline'"):
        _matrix_cli("matrix", path, "--executor", "inline", "--resume", "-q")


class _EntryPoint:
    def __init__(self, name, obj, dist):
        self.name, self._obj = name, obj
        self.dist = types.SimpleNamespace(name=dist)

    def load(self):
        return self._obj


@pytest.mark.parametrize("third_party_first", [True, False])
def test_an_executor_plugin_loads_through_the_entry_point_group(monkeypatch, third_party_first):
    # The kernel checks that every implemented hook is declared; the experiments'
    # built-in plugin declares novelmap_register_executors as it is registered, so a
    # third-party executor plugin passes that check, whichever loads first.
    eps = [
        _EntryPoint("executors", builtin_executors, "novelmap"),
        _EntryPoint("inline", InlinePlugin(), "novelmap-inline"),
    ]
    if third_party_first:
        eps.reverse()
    monkeypatch.setattr(registry.importlib.metadata, "entry_points", lambda group: eps)
    pm, provided = registry.make_plugin_manager(autoload=True)
    assert provided == {"executors": "novelmap", "inline": "novelmap-inline"}
    specs = executor_specs(pm)
    assert [(s.name, s.distribution) for s in specs.values()] == [
        ("inline", "novelmap-inline"),
        ("local", "novelmap"),
        ("ray", "novelmap"),
    ]


def test_on_a_terminal_the_line_shows_every_step_and_epoch(reg, tmp_path, capsys, monkeypatch):
    import novelmap.progress

    monkeypatch.setattr(novelmap.progress, "_is_terminal", lambda: True)
    run_pipeline(CONFIG, out=tmp_path / "tty", registry=reg, progress=True)
    err = capsys.readouterr().err
    assert "missions:" in err and "2/2" in err and "\r" in err  # one redrawn line
    assert "m1 small_lawnmower: step 1, 6 moves left" in err
    assert "m2 ipp: training epoch 1 loss " in err and "m2 ipp mIoU " in err


def test_plain_lines_write_each_change_once(capsys):
    from novelmap.progress import PlainLines

    bar = PlainLines(3, "runs", initial=1)
    bar.update(1)
    bar.set_postfix_str("", refresh=True)  # nothing changed: no line
    bar.set_postfix_str("1 failed")
    bar.close()
    assert capsys.readouterr().err.splitlines() == ["runs: 1/3", "runs: 2/3", "runs: 2/3  1 failed"]
