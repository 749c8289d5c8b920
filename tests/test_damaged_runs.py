"""`summarize` and `report` on damaged run directories: one warning line naming the
file, the other runs still summarised, exit codes, and never a byte of a run changed."""

import shutil
import zipfile
import zlib

import pytest
from support_experiments import TINY_BASE, fake_run, toy_registry

from novelmap.cli import main
from novelmap.experiments.executors import LocalExecutor
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix
from novelmap.rundir.results import METRICS, RUN_JSON, RunStore

REGISTRY = toy_registry()
WARNING = "novelmap: warning: "


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A matrix of 2 methods x 2 seeds, 3 missions each, written by the fake run."""
    out = tmp_path_factory.mktemp("damaged") / "m"
    matrix = parse_matrix(
        {"base": TINY_BASE, "axes": {"planner.name": ["ipp", "small_lawnmower"], "seed": [0, 1]}},
        output=out,
    )
    runs = resolve_runs(matrix, REGISTRY)
    assert run_matrix(matrix, runs, LocalExecutor(1), progress=False, run_fn=fake_run).ok
    return out, [r.name for r in runs]


@pytest.fixture
def matrix(pristine, tmp_path):
    """A copy of the pristine matrix for one test to damage."""
    out, names = pristine
    copy = tmp_path / "m"
    shutil.copytree(out, copy)
    return copy, names


@pytest.fixture(autouse=True)
def toy_worlds(monkeypatch):
    # `novelmap report` loads each run's world through the registry: the toy one here.
    monkeypatch.setattr("novelmap.experiments.report.get_registry", lambda: REGISTRY)


def snapshot(directory):
    """Every entry under ``directory``: its bytes (files) and modification time."""
    return {
        str(p.relative_to(directory)): (
            p.read_bytes() if p.is_file() else None,
            p.stat().st_mtime_ns,
        )
        for p in sorted(directory.rglob("*"))
    }


def _runs_snapshot(matrix_dir, names):
    return {name: snapshot(matrix_dir / name) for name in names}


def _stderr_lines(capsys):
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


# -- the kinds of damage -----------------------------------------------------------------


def _metrics_middle(run_dir):
    lines = (run_dir / METRICS).read_text().splitlines(keepends=True)
    lines[1] = '{"mission": 2, "miou": \n'
    (run_dir / METRICS).write_text("".join(lines))
    return f"{METRICS}:2"


def _run_json(run_dir):
    (run_dir / RUN_JSON).write_text('{"config_hash": "ab')
    return RUN_JSON


def _config_yaml(run_dir):
    (run_dir / "config.yaml").write_text("world: [unclosed\n  : :\n")
    return "config.yaml"


def _path_missing(run_dir):
    (run_dir / "missions" / "002" / "path.json").unlink()
    return "missions/002/path.json"


def _maps_missing(run_dir):
    (run_dir / "missions" / "002" / "maps.npz").unlink()
    return "missions/002/maps.npz"


def _maps_truncated(run_dir):
    path = run_dir / "missions" / "003" / "maps.npz"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return "missions/003/maps.npz"


def _maps_garbage(run_dir):
    (run_dir / "missions" / "001" / "maps.npz").write_bytes(b"not a zip file at all")
    return "missions/001/maps.npz"


def _maps_bad_member(run_dir):
    # A valid zip whose array data is corrupt: only reading the array finds it.
    path = run_dir / "missions" / "002" / "maps.npz"
    data = bytearray(path.read_bytes())
    middle = len(data) // 3
    data[middle : middle + 64] = bytes(64)
    path.write_bytes(bytes(data))
    return "missions/002/maps.npz"


def _maps_bad_deflate(run_dir):
    # Corrupt compressed data inside a valid zip: zlib itself fails (not the CRC check).
    path = run_dir / "missions" / "002" / "maps.npz"
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = max(archive.infolist(), key=lambda i: i.compress_size)
    header = info.header_offset
    start = header + 30 + int.from_bytes(data[header + 26 : header + 28], "little")
    start += int.from_bytes(data[header + 28 : header + 30], "little")
    for offset in range(start + 8, start + info.compress_size - 8):
        stream = bytearray(data[start : start + info.compress_size])
        stream[offset - start : offset - start + 8] = b"\xff" * 8
        try:
            zlib.decompressobj(-15).decompress(bytes(stream))
        except zlib.error:
            data[offset : offset + 8] = b"\xff" * 8
            path.write_bytes(bytes(data))
            return "missions/002/maps.npz"
    raise AssertionError("no offset breaks the deflate stream")


DAMAGE = {
    "metrics.jsonl bad in the middle": _metrics_middle,
    "run.json not JSON": _run_json,
    "config.yaml not YAML": _config_yaml,
    "path.json of a committed mission missing": _path_missing,
    "maps.npz of a committed mission missing": _maps_missing,
    "maps.npz cut short": _maps_truncated,
    "maps.npz not a zip": _maps_garbage,
    "maps.npz with a corrupt array": _maps_bad_member,
    "maps.npz with a corrupt deflate stream": _maps_bad_deflate,
}


@pytest.mark.parametrize("damage", list(DAMAGE), ids=list(DAMAGE))
def test_summarize_names_a_damaged_run_once_and_summarises_the_others(matrix, capsys, damage):
    out, names = matrix
    bad = names[1]  # planner ipp, seed 1
    where = DAMAGE[damage](out / bad)
    before = _runs_snapshot(out, names)

    assert main(["summarize", str(out)]) == 0
    lines = _stderr_lines(capsys)
    assert len(lines) == 1, lines
    (line,) = lines
    assert line.startswith(f"{WARNING}{out / bad / where}") and line.endswith("; left out")
    assert "--fresh" in line  # the remedy
    assert _runs_snapshot(out, names) == before  # not a byte, not a time, no new file

    text = (out / "summary.md").read_text()
    assert f"Left out, damaged (1): {bad}" in text
    assert "| planner=ipp | 1 |" in text and "| planner=small_lawnmower | 2 |" in text
    rows = (out / "summary.csv").read_text().splitlines()
    assert rows[0].split(",")[:6] == [
        "method",
        "planner.name",
        "n_runs",
        "n_incomplete",
        "n_damaged",
        "miou_m1_mean",
    ]
    assert rows[1].startswith("planner=ipp,ipp,1,0,1,")


def test_a_complete_run_short_of_its_last_mission_is_damage(matrix, capsys):
    # A kill during the (atomic) commit can never leave this; a copy cut short can. The
    # records read stop before the cut line, so a run marked complete is one mission
    # short: it is left out with one line that says so, never counted as if finished.
    out, names = matrix
    path = out / names[0] / METRICS
    text = path.read_text()
    path.write_text(text[: text.rstrip("\n").rfind("\n") + 1] + '{"mission": 3, "mi')
    assert main(["summarize", str(out)]) == 0
    lines = _stderr_lines(capsys)
    assert len(lines) == 1 and names[0] in lines[0]
    assert "2 of 3 missions, though the run is marked complete" in lines[0]
    assert "Left out, damaged" in (out / "summary.md").read_text()
    assert len(RunStore(out / names[0]).records()) == 2


def test_every_run_damaged_is_exit_2_and_writes_nothing(matrix, capsys):
    out, names = matrix
    for name in names:
        _metrics_middle(out / name)
    before = snapshot(out)
    assert main(["summarize", str(out)]) == 2
    lines = _stderr_lines(capsys)
    assert [line.startswith(WARNING) for line in lines] == [True] * len(names) + [False]
    assert lines[-1] == (
        f"novelmap: error: {out}: nothing to summarize: all {len(names)} complete runs are "
        "damaged and were left out"
    )
    assert snapshot(out) == before  # no summary.csv either
    assert main(["report", str(out)]) == 2
    lines = _stderr_lines(capsys)
    assert len(lines) == len(names) + 1 and "nothing to report on" in lines[-1]
    assert snapshot(out) == before  # no report/ either


def test_report_on_a_matrix_leaves_the_damaged_run_out(matrix, capsys):
    out, names = matrix
    bad = names[2]  # small_lawnmower, seed 0: the first run of its method
    where = _maps_truncated(out / bad)
    before = _runs_snapshot(out, names)
    assert main(["report", str(out), "--mission", "3"]) == 0
    lines = _stderr_lines(capsys)
    assert len(lines) == 1 and lines[0].startswith(f"{WARNING}{out / bad / where}")
    assert _runs_snapshot(out, names) == before
    text = (out / "report" / "report.md").read_text()
    assert "2 method(s), 3 complete run(s)." in text
    assert f"Left out, damaged (1): {bad}" in text


@pytest.mark.parametrize("damage", ["metrics.jsonl bad in the middle", "maps.npz not a zip"])
def test_report_on_one_damaged_run_is_one_line_and_exit_2(matrix, capsys, damage):
    out, names = matrix
    run_dir = out / names[0]
    where = DAMAGE[damage](run_dir)
    before = snapshot(run_dir)
    assert main(["report", str(run_dir)]) == 2
    (line,) = _stderr_lines(capsys)
    assert line.startswith(f"novelmap: error: {run_dir / where}: ")
    assert snapshot(run_dir) == before  # not even report/ was made


def test_report_on_one_run_writes_only_its_report_folder(matrix, capsys):
    out, names = matrix
    run_dir = out / names[0]
    before = snapshot(run_dir)
    assert main(["report", str(run_dir), "--mission", "2"]) == 0
    after = snapshot(run_dir)
    added = {k for k in after if k not in before}
    assert added and all(k == "report" or k.startswith("report/") for k in added)
    assert {k: after[k] for k in before} == before


def test_a_run_directory_is_known_by_its_marker(matrix, capsys):
    # Runs made with the marker need no run.json to be reported on (a run
    # interrupted before its first mission wrote none yet: nothing to report).
    out, names = matrix
    run_dir = out / names[0]
    (run_dir / RUN_JSON).unlink()
    assert main(["report", str(run_dir), "--out", str(out / "r")]) == 0
    plain = out / "plain"
    plain.mkdir()
    (plain / "notes.txt").write_text("mine")
    assert main(["report", str(plain)]) == 2
    assert "neither a matrix directory" in capsys.readouterr().err
    assert sorted(p.name for p in plain.iterdir()) == ["notes.txt"]


def test_a_damaged_matrix_json_is_one_line(matrix, capsys):
    out, _ = matrix
    (out / "matrix.json").write_text('{"runs": [')
    assert main(["summarize", str(out)]) == 2
    (line,) = _stderr_lines(capsys)
    assert line.startswith(f"novelmap: error: {out / 'matrix.json'}: not valid JSON")
