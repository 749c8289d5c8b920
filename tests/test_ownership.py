"""Nothing outside novelmap's own files is ever deleted, and damage is never reported as success.

Resume, ``--fresh``, the service's restart and ``novelmap matrix --resume`` remove
only the exact names novelmap writes (and their temporary names), never through a
link; a finished run whose last record was cut is redone, not called complete; a
report is never drawn for a mission the run has not committed. Each case runs the
real command line in-process on the tiny 2-mission run and checks the exit code,
the one line and a snapshot of every file it must not touch.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import support_hostile as sh

from novelmap import cli
from novelmap.rundir.results import COMPLETE, METRICS, RunStore, is_temp_of, temp_target
from novelmap.serve.store import StateStore

PREFIX = "novelmap: error: "


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A real finished 2-mission run of the tiny config, made once."""
    from novelmap.mission.run import run_pipeline

    out = tmp_path_factory.mktemp("finished") / "run"
    run_pipeline(sh.tiny(), out=out)
    return out


def _copy(finished: Path, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(finished, run, symlinks=True)
    (tmp_path / "cfg.yaml").write_text(sh.dump(sh.tiny()))
    return run


def _interrupt_after_mission_1(run: Path) -> None:
    """What a kill after mission 1's commit leaves (mission 2 folder included)."""
    lines = (run / METRICS).read_text().splitlines(keepends=True)
    (run / METRICS).write_text(lines[0])
    (run / COMPLETE).unlink()


def _main(argv: list[str], capsys) -> tuple[int, list[str]]:
    capsys.readouterr()
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, err.splitlines()


def _resume(capsys) -> tuple[int, list[str]]:
    return _main(["run", "cfg.yaml", "--out", "run", "-q"], capsys)


# -- the temporary names of atomic_write ------------------------------------------------


def test_temp_target_reads_only_atomic_writes_own_names():
    assert temp_target(".metrics.jsonl.k2_x9abc.tmp") == "metrics.jsonl"
    assert temp_target(".maps.npz.abcdefgh.tmp") == "maps.npz"
    for not_ours in (".notes.tmp", "metrics.jsonl.abcdefgh.tmp", ".x.abc.tmp", ".abcdefgh.tmp"):
        assert temp_target(not_ours) is None, not_ours
    assert is_temp_of(".path.json.abcdefgh.tmp", ("path.json",))
    assert not is_temp_of(".notes.txt.abcdefgh.tmp", ("path.json",))


def test_a_temporary_name_atomic_write_draws_is_recognised(tmp_path):
    import tempfile

    for _ in range(50):
        fd, name = tempfile.mkstemp(prefix=".memory.npz.", suffix=".tmp", dir=tmp_path)
        Path(name).unlink()
        assert temp_target(Path(name).name) == "memory.npz"


# -- resume -----------------------------------------------------------------------------


def test_resume_removes_its_own_leftovers_and_nothing_of_the_users(
    finished, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    run = _copy(finished, tmp_path)
    _interrupt_after_mission_1(run)
    ours = [
        run / ".metrics.jsonl.abcd1234.tmp",
        run / "missions/001/.maps.npz.zz_9yy8x.tmp",
        run / "missions/001/state/.memory.npz.q1w2e3r4.tmp",
    ]
    theirs = [
        run / ".notes.tmp",
        run / "missions/.draft.tmp",
        run / "missions/001/.sketch.tmp",
        run / "missions/001/state/.mine.tmp",
        run / "missions/002/notes.txt",  # in a folder novelmap redoes
        run / "missions/099/notes.txt",  # a numbered folder novelmap never made
        run / "field/.photo.jpg.abcdefgh.tmp",
    ]
    for path in ours + theirs:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    rc, lines = _resume(capsys)
    assert rc == 0, lines
    assert not any(p.exists() for p in ours)
    assert all(p.read_text() == "x" for p in theirs)
    assert len(RunStore(run).records()) == 2 and (run / COMPLETE).is_file()


def test_superseded_state_goes_but_a_users_file_in_it_stays(tmp_path):
    store = RunStore(tmp_path / "run")
    store.claim()
    store.commit_mission({"mission": 1}, [[0, 0]], [[0, 0]], None, _planners_only)
    (store.state_dir(1) / "mine.txt").write_text("x")
    for m in (2, 3):  # mission 3's commit drops mission 1's state
        store.commit_mission({"mission": m}, [[0, 0]], [[0, 0]], None, _planners_only)
    assert [p.name for p in store.state_dir(1).iterdir()] == ["mine.txt"]
    assert [store.state_dir(m).is_dir() for m in (2, 3)] == [True, True]


def _planners_only(directory: Path) -> None:
    (directory / "planners.json").write_text("{}")


@pytest.mark.parametrize("link", ["missions", "missions/002", "missions/001/state"])
def test_a_planted_link_is_refused_and_nothing_behind_it_is_touched(
    finished, tmp_path, capsys, monkeypatch, link
):
    monkeypatch.chdir(tmp_path)
    run = _copy(finished, tmp_path)
    _interrupt_after_mission_1(run)
    outside = tmp_path / "outside"
    shutil.move(run / link, outside)
    (outside / ".metrics.jsonl.abcd1234.tmp").write_text("x")
    (outside / "path.json").write_text("theirs")
    (run / link).symlink_to(outside, target_is_directory=True)
    before = sh.snapshot(tmp_path)
    rc, lines = _resume(capsys)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(PREFIX), lines
    assert f"run/{link}: a symbolic link" in lines[0] and "never writes or deletes" in lines[0]
    assert sh.diff(before, sh.snapshot(tmp_path)) == []
    # --fresh starts over: it removes the link itself, never what it points to.
    outside_before = sh.snapshot(outside)
    rc, lines = _main(["run", "cfg.yaml", "--out", "run", "--fresh", "-q"], capsys)
    assert rc == 0, lines
    assert not (run / link).is_symlink() and (run / link).is_dir()
    assert sh.snapshot(outside) == outside_before


def test_fresh_leaves_a_users_files_inside_the_missions_folder(
    finished, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    run = _copy(finished, tmp_path)
    mine = [run / "missions/001/notes.txt", run / "missions/099/notes.txt", run / "missions/readme"]
    for path in mine:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    store = RunStore(run)
    store.clear()
    left = sorted(p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file())
    assert left == [
        ".lock",
        ".novelmap-run",
        "missions/001/notes.txt",
        "missions/099/notes.txt",
        "missions/readme",
    ]


# -- damage is not success ----------------------------------------------------------------


def test_a_finished_run_with_its_last_record_cut_redoes_that_mission(
    finished, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    run = _copy(finished, tmp_path)
    original = RunStore(run).records()
    text = (run / METRICS).read_text()
    (run / METRICS).write_text(text[: len(text) - 40])  # the last line cut, COMPLETE kept
    assert len(RunStore(run).records()) == 1
    rc, lines = _resume(capsys)
    assert rc == 0, lines
    redone = RunStore(run).records()
    assert [r["mission"] for r in redone] == [1, 2]
    assert redone[1]["miou"] == original[1]["miou"]
    assert redone[1]["labelled_images"] == original[1]["labelled_images"]
    assert redone[1]["confusion"] == original[1]["confusion"]


def test_summarize_calls_a_cut_finished_run_damaged(finished, tmp_path):
    from novelmap.errors import DamagedRunError
    from novelmap.experiments.summary import RunData

    run = _copy(finished, tmp_path)
    text = (run / METRICS).read_text()
    (run / METRICS).write_text(text[: len(text) - 40])
    with pytest.raises(
        DamagedRunError, match=r"metrics\.jsonl: 1 of 2 missions, though the run is marked complete"
    ):
        RunData("run", run).check()


def test_report_refuses_a_mission_the_run_has_not_committed(
    finished, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    run = _copy(finished, tmp_path)
    _interrupt_after_mission_1(run)
    before = sh.snapshot(tmp_path)
    rc, lines = _main(["report", "run", "--mission", "2"], capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0] == f"{PREFIX}--mission 2: run has 1 committed mission(s); choose one of 1 to 1"
    assert sh.diff(before, sh.snapshot(tmp_path)) == []
    # Without --mission the report shows the run's last mission.
    rc, lines = _main(["report", "run"], capsys)
    assert rc == 0, lines
    assert "## The map after mission 1" in (run / "report/report.md").read_text()


# -- the service's state directory ----------------------------------------------------------


def test_the_service_removes_only_its_own_temporary_files(tmp_path):
    store = StateStore(tmp_path / "state")
    store.claim()
    session = tmp_path / "state/sessions/abc123"
    ours = [
        tmp_path / "state/.service.json.abcdefgh.tmp",
        session / ".session.json.k2_x9abc.tmp",
        session / "images/.3_4.npy.abcdefgh.tmp",
        session / "missions/001/heat/.0007.npy.abcdefgh.tmp",
    ]
    theirs = [
        tmp_path / "state/.notes.tmp",
        tmp_path / "state/.mine.txt.abcdefgh.tmp",
        session / ".draft.tmp",
        session / "images/.photo.jpg.abcdefgh.tmp",
        tmp_path / "state/elsewhere/.session.json.abcdefgh.tmp",
    ]
    for path in ours + theirs:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("x")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / ".session.json.abcdefgh.tmp").write_text("x")
    (tmp_path / "state/sessions/def456").symlink_to(outside, target_is_directory=True)
    store.tidy()
    assert not any(p.exists() for p in ours)
    assert all(p.read_text() == "x" for p in theirs)
    assert (outside / ".session.json.abcdefgh.tmp").read_text() == "x"


# -- the matrix -----------------------------------------------------------------------------------


def test_resuming_another_matrix_into_a_finished_one_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pipe.yaml").write_text(sh.dump(sh.tiny({"missions.count": 1})))
    (tmp_path / "a.yaml").write_text("base: pipe.yaml\noutput: out\naxes: {seed: [0]}\n")
    (tmp_path / "b.yaml").write_text("base: pipe.yaml\noutput: out\naxes: {seed: [5]}\n")
    rc, lines = _main(["matrix", "a.yaml"], capsys)
    assert rc == 0, lines
    before = sh.snapshot(tmp_path)
    rc, lines = _main(["matrix", "b.yaml", "--resume"], capsys)
    assert rc == 2 and len(lines) == 1, lines
    assert (
        "out: holds the results of a.yaml, none of whose 1 runs is a run of this matrix" in lines[0]
    )
    assert sh.diff(before, sh.snapshot(tmp_path)) == []
    # The same matrix, grown by a seed, resumes into it.
    (tmp_path / "a.yaml").write_text("base: pipe.yaml\noutput: out\naxes: {seed: [0, 1]}\n")
    rc, lines = _main(["matrix", "a.yaml", "--resume"], capsys)
    assert rc == 0, lines
    assert len(json.loads((tmp_path / "out/matrix.json").read_text())["runs"]) == 2
