"""The run directory: ownership, --fresh, the lock, damage, and one commit point per mission."""

import json
import os
import random
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support_experiments import TINY_PIPELINE, without_times

from novelmap.errors import DamagedRunError, UserError
from novelmap.mission.run import run_pipeline
from novelmap.rundir.results import CRASH_ENV, MARKER, RunStore

#: The tiny pipeline, three missions.
TINY = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "count": 3}}


def snapshot(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return run_pipeline(TINY, out=tmp_path_factory.mktemp("done") / "run")


# -- ownership -----------------------------------------------------------------------------


def test_fresh_refuses_a_folder_novelmap_did_not_write(tmp_path):
    project = tmp_path / "project"
    (project / "maps").mkdir(parents=True)
    (project / "maps" / "site.tif").write_bytes(b"user data")
    (project / "metrics.jsonl").write_text("mine\n")
    before = snapshot(project)
    with pytest.raises(UserError, match="not a novelmap run directory"):
        run_pipeline(TINY, out=project, fresh=True)
    with pytest.raises(UserError, match="not a novelmap run directory"):
        run_pipeline(TINY, out=project)
    assert snapshot(project) == before


def test_fresh_removes_only_what_novelmap_wrote(finished, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for path in finished.run_dir.rglob("*"):
        target = run / path.relative_to(finished.run_dir)
        if path.is_dir():
            target.mkdir(exist_ok=True)
        else:
            target.write_bytes(path.read_bytes())
    (run / "notes.txt").write_text("my notes")
    config = {**TINY, "missions": {**TINY["missions"], "count": 1}}
    result = run_pipeline(config, out=run, fresh=True)
    assert (run / "notes.txt").read_text() == "my notes"
    assert [r["mission"] for r in result.records] == [1]
    assert not (run / "missions" / "003").exists()


def test_an_empty_folder_is_adopted_and_marked(tmp_path):
    (tmp_path / "empty").mkdir()
    config = {**TINY, "missions": {**TINY["missions"], "count": 1}}
    run_pipeline(config, out=tmp_path / "empty")
    assert (tmp_path / "empty" / MARKER).is_file()


def test_an_empty_output_dir_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = {**TINY, "output": {"dir": "  "}}
    with pytest.raises(UserError, match="output.dir: "):
        run_pipeline(config)
    assert list(tmp_path.iterdir()) == []


def test_a_file_as_run_directory_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(UserError, match="exists and is not a directory"):
        run_pipeline(TINY, out=tmp_path / "f")


# -- the lock --------------------------------------------------------------------------------


def test_a_second_process_on_the_same_run_is_refused(tmp_path):
    store = RunStore(tmp_path / "run")
    store.claim()
    with store.locked(), pytest.raises(UserError, match=rf"in use by pid {os.getpid()} on "):
        run_pipeline(TINY, out=tmp_path / "run")
    # Released: the run goes ahead.
    config = {**TINY, "missions": {**TINY["missions"], "count": 1}}
    assert len(run_pipeline(config, out=tmp_path / "run").records) == 1


def test_a_stale_lock_of_a_killed_process_is_taken_over(tmp_path):
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from novelmap.rundir.results import RunStore; "
            f"s = RunStore({str(run)!r}); s.claim(); s.lock(); print('locked', flush=True); "
            "time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(UserError, match=rf"in use by pid {holder.pid} "):
            RunStore(run).lock()
    finally:
        holder.kill()
        holder.wait()
    store = RunStore(run)
    store.lock()  # the kernel dropped the dead holder's lock
    assert f"pid {os.getpid()} " in (run / ".lock").read_text()
    store.unlock()


# -- damage ----------------------------------------------------------------------------------


def _copy_run(src: Path, dst: Path) -> Path:
    for path in sorted(src.rglob("*")):
        target = dst / path.relative_to(src)
        if path.is_dir():
            target.mkdir(parents=True, exist_ok=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    return dst


def _interrupted(finished, tmp_path, committed: int) -> Path:
    """A copy of the finished run as if it had been killed after ``committed`` missions."""
    run = _copy_run(finished.run_dir, tmp_path / "run")
    (run / "COMPLETE").unlink()
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    (run / "metrics.jsonl").write_text("".join(lines[:committed]))
    return run


def test_a_cut_last_line_of_metrics_is_redone(finished, tmp_path):
    run = _copy_run(finished.run_dir, tmp_path / "run")
    (run / "COMPLETE").unlink()
    text = (run / "metrics.jsonl").read_text()
    cut = text[: len(text) - 40]  # mission 3's record, cut short by a kill
    (run / "metrics.jsonl").write_text(cut)
    assert [r["mission"] for r in RunStore(run).records()] == [1, 2]
    # Missions 1 and 2 keep their state (mission 2's) as if the kill came mid-commit.
    resumed = run_pipeline(TINY, out=run)
    assert without_times(resumed.records) == without_times(finished.records)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda run: (run / "run.json").write_text("{not json"), r"run\.json: not valid JSON"),
        (lambda run: (run / "run.json").write_text("[1, 2]"), r"run\.json: has no config_hash"),
        (
            lambda run: (run / "metrics.jsonl").write_text("garbage\n" + "{}\n"),
            r"metrics\.jsonl:1: not a JSON record",
        ),
        (
            lambda run: (run / "metrics.jsonl").write_bytes(b"\xff\xfe\x00\n"),
            r"metrics\.jsonl: not a text file",
        ),
        (
            lambda run: (run / "missions" / "001" / "path.json").unlink(),
            r"missions/001/path\.json: missing",
        ),
        (
            lambda run: (run / "missions" / "002" / "state" / "segmenter.pt").unlink(),
            r"missions/002/state/segmenter\.pt: missing",
        ),
        (
            lambda run: (run / "missions" / "002" / "state" / "planners.json").write_text("{"),
            r"missions/002/state/planners\.json: not valid JSON",
        ),
    ],
)
def test_a_damaged_run_is_one_line_and_nothing_is_rewritten(finished, tmp_path, damage, message):
    run = _interrupted(finished, tmp_path, committed=2)
    damage(run)
    before = snapshot(run)
    with pytest.raises(DamagedRunError, match=message) as info:
        run_pipeline(TINY, out=run)
    assert len(info.value.lines) == 1 and "--fresh" in info.value.lines[0]
    assert snapshot(run) == before


def test_opening_a_run_removes_temp_files_and_uncommitted_missions(finished, tmp_path):
    run = _interrupted(finished, tmp_path, committed=2)
    # Temporary names as atomic_write draws them: .<name>.<8 characters>.tmp
    (run / ".metrics.jsonl.abc123xy.tmp").write_text("half")
    (run / "missions" / "002" / ".path.json.x_7k2m9q.tmp").write_text("half")
    # Mission 3 was written but never committed: its files go, the mission is redone.
    (run / "missions" / "003" / "path.json").write_text("from the killed attempt")
    result = run_pipeline(TINY, out=run)
    assert [r["mission"] for r in result.records] == [1, 2, 3]
    assert not list(run.rglob("*.tmp"))
    assert json.loads((run / "missions" / "003" / "path.json").read_text())  # rewritten
    assert not (run / "missions" / "001" / "state").exists()


def test_run_json_is_never_ahead_of_the_marker(finished):
    info = json.loads((finished.run_dir / "run.json").read_text())
    assert info["status"] == "complete" and (finished.run_dir / "COMPLETE").is_file()


# -- crash safety: SIGKILL to the process group ----------------------------------------------


def _run_cli(config: Path, out: Path, env_extra=None, kill_after: float | None = None) -> int:
    env = {k: v for k, v in os.environ.items() if k != CRASH_ENV}
    env.update({"OMP_WAIT_POLICY": "PASSIVE", **(env_extra or {})})
    proc = subprocess.Popen(
        [sys.executable, "-m", "novelmap", "run", str(config), "--out", str(out), "-q"],
        env=env,
        start_new_session=True,  # its own process group, killed whole
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    if kill_after is not None:
        try:
            proc.wait(timeout=kill_after)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=300)
    return proc.returncode


def _outcome(run: Path) -> dict:
    store = RunStore(run)
    records = without_times(store.records())
    missions = {}
    for r in records:
        m = r["mission"]
        maps = store.read_maps(m)
        missions[m] = (store.read_path(m), {k: v.tobytes() for k, v in maps.items()})
    last = records[-1]["mission"]
    return {
        "records": records,
        "missions": missions,
        "planners": store.read_state_json(last, "planners.json"),
    }


@pytest.fixture(scope="module")
def crash_config(tmp_path_factory):
    root = tmp_path_factory.mktemp("crash")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "planner": {"name": "big_lawnmower"}}))
    assert _run_cli(config, root / "whole") == 0
    return config, _outcome(root / "whole")


@pytest.mark.slow
@pytest.mark.parametrize("point", ["before-commit:1", "after-commit:1", "before-commit:3"])
def test_a_kill_at_the_commit_point_resumes_to_the_same_results(crash_config, tmp_path, point):
    config, expected = crash_config
    run = tmp_path / "run"
    assert _run_cli(config, run, {CRASH_ENV: point}) == -signal.SIGKILL
    assert _run_cli(config, run) == 0
    assert _outcome(run) == expected
    assert not list(run.rglob("*.tmp"))


@pytest.mark.slow
def test_kills_at_random_points_resume_to_the_same_results(crash_config, tmp_path):
    config, expected = crash_config
    rng = random.Random(12)
    run = tmp_path / "run"
    kills = 0
    for _ in range(6):
        code = _run_cli(config, run, kill_after=rng.uniform(0.5, 6.0))
        if code == 0:
            break
        assert code == -signal.SIGKILL
        kills += 1
    assert _run_cli(config, run) == 0
    assert kills >= 1
    assert _outcome(run) == expected
    assert not list(run.rglob("*.tmp"))
    assert json.loads((run / "run.json").read_text())["status"] == "complete"
