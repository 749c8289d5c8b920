"""A full disk (ENOSPC) is one line and exit code 2, leaves nothing half-written, and the
run resumes, once there is space again, to the numbers of an uninterrupted run."""

from __future__ import annotations

import errno
import json
import os

import pytest
import yaml
from support_experiments import TINY_PIPELINE

import novelmap.rundir.results
from novelmap import cli

TINY = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "count": 2}}


def _records(run):
    return [
        {k: v for k, v in json.loads(line).items() if k != "seconds"}
        for line in (run / "metrics.jsonl").read_text().splitlines()
    ]


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


# The run's 1st fsync is its marker's, its 9th mission 2's path.json (8 before: marker,
# config, run.json, mission 1's four files, metrics.jsonl).
@pytest.mark.parametrize(("fail_at", "committed"), [(1, 0), (9, 1)])
def test_a_full_disk_is_one_line_and_the_run_resumes_identically(
    config, tmp_path, capsys, monkeypatch, fail_at, committed
):
    assert cli.main(["run", str(config), "--out", str(tmp_path / "whole"), "-q"]) == 0
    capsys.readouterr()
    calls = {"n": 0}
    real_fsync = os.fsync

    def full(fd):
        calls["n"] += 1
        if calls["n"] >= fail_at:  # the disk stays full once it is
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(novelmap.rundir.results.os, "fsync", full)
    run = tmp_path / "run"
    code = cli.main(["run", str(config), "--out", str(run), "-q"])
    err = capsys.readouterr().err.splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("novelmap: error: no space left on the device")
    assert "run the same command again" in err[0]
    assert not list(run.rglob("*.tmp"))  # every write was atomic: nothing half-written
    assert not (run / "COMPLETE").exists()
    metrics = run / "metrics.jsonl"
    assert (len(_records(run)) if metrics.exists() else 0) == committed

    monkeypatch.setattr(novelmap.rundir.results.os, "fsync", real_fsync)
    assert cli.main(["run", str(config), "--out", str(run), "-q"]) == 0
    assert _records(run) == _records(tmp_path / "whole")
