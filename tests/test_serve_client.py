"""docs/serve.md's Python client, run as written against a real ``novelmap serve``.

The block under "From Python" is taken from the page; only ``URL`` and
``CONFIG`` are set to this test's server and config. It flies two missions
with ``novelmap.serve.Camera`` and retrains after each; the service's
sessions must then hold what ``novelmap run`` holds after two missions.
``novelmap world --cells`` writes the same images and labels as files.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_serve import TINY, Server, _ok

from novelmap.errors import UserError
from novelmap.mission.run import run_pipeline
from novelmap.serve import Camera

DOC = Path(__file__).resolve().parents[1] / "docs" / "serve.md"


def _client_code() -> str:
    text = DOC.read_text(encoding="utf-8")
    section = text.split("### From Python: a companion computer's loop", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("client")
    path = root / "tiny.yaml"
    path.write_text(yaml.safe_dump({**TINY, "output": {"dir": str(root / "run")}}))
    return path


def test_the_documented_client_flies_two_missions_with_retrains(config, tmp_path):
    code = _client_code()
    assert 'URL = "http://127.0.0.1:8000"' in code and 'CONFIG = "my-pipeline.yaml"' in code
    assert "params={" in code and "range(mission[" in code  # ?row=&col=, a bounded loop
    server = Server(config, tmp_path / "state", tmp_path / "server.log").start()
    try:
        code = code.replace("http://127.0.0.1:8000", server.url)
        code = code.replace('"my-pipeline.yaml"', repr(str(config)))
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=600
        )
        assert out.returncode == 0, out.stderr + server.log_text()
        assert re.fullmatch(
            r"mission 1: \d+ cells labelled, alpha \S+\nmission 2: \d+ cells labelled, alpha \S+\n",
            out.stdout,
        ), out.stdout
        with server.client() as client:
            [sid] = _ok(client.get("/sessions"))["sessions"]
            summary = _ok(client.get(f"/sessions/{sid}"))
    finally:
        assert server.stop() == 0, server.log_text()
    # What novelmap run does with the same config: the same paths, pool and thresholds.
    result = run_pipeline(str(config))
    paths = [
        json.loads((result.run_dir / "missions" / f"{r['mission']:03d}" / "path.json").read_text())
        for r in result.records
    ]
    assert [m["state"] for m in summary["missions"]] == ["ended", "ended"]
    assert summary["collected"] == paths[0]["collected"] + paths[1]["collected"]
    assert summary["labels_needed"] == [] and summary["retrain"]["state"] == "done"
    assert summary["model"]["alpha"] == result.records[1]["alpha"]


def test_the_camera_and_world_cells_write_what_the_service_takes(config, tmp_path):
    camera = Camera(str(config))
    assert camera.shape == (4, 4) and camera.image_shape == (64, 64, 3)
    image, labels = camera.image((1, 2)), camera.labels((1, 2))
    assert image.dtype == np.float32 and image.shape == (64, 64, 3)
    assert image.min() >= 0.0 and image.max() <= 1.0 and labels.shape == (64, 64)
    with pytest.raises(UserError, match=r"cell \[4, 0\] is outside the 4 x 4 grid"):
        camera.image((4, 0))
    cells = tmp_path / "cells"
    cmd = [sys.executable, "-m", "novelmap", "world", str(config), "--cells", str(cells)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (cells / "images").iterdir()) == sorted(
        f"{r}_{c}.npy" for r in range(4) for c in range(4)
    )
    np.testing.assert_array_equal(np.load(cells / "images" / "1_2.npy"), image)
    np.testing.assert_array_equal(np.load(cells / "labels" / "1_2.npy"), labels)
    assert json.loads((cells / "world.json").read_text())["image_shape"] == [64, 64, 3]
    # A directory that holds anything is refused, one line, exit code 2, nothing written.
    again = subprocess.run(cmd + ["--png", str(tmp_path / "w.png")], capture_output=True, text=True)
    assert again.returncode == 2
    assert again.stderr.splitlines() == [
        f"novelmap: error: --cells {cells}: not empty; give a new or empty directory"
    ]
    assert not (tmp_path / "w.png").exists()


@pytest.mark.parametrize("exists", [False, True])
def test_an_interrupted_cells_write_leaves_the_directory_as_it_was(
    config, tmp_path, monkeypatch, exists
):
    camera = Camera(str(config))
    cells = tmp_path / "cells"
    if exists:
        cells.mkdir()  # an empty directory the user made is taken, and kept if it fails
    real, calls = Camera.labels, []

    def failing(self, cell):
        calls.append(cell)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(self, cell)

    monkeypatch.setattr(Camera, "labels", failing)
    with pytest.raises(KeyboardInterrupt):
        camera.write(cells)
    assert len(calls) == 5
    assert cells.is_dir() == exists and (not exists or not any(cells.iterdir()))
    assert [p.name for p in tmp_path.iterdir()] == (["cells"] if exists else [])
    monkeypatch.setattr(Camera, "labels", real)
    assert camera.write(cells) == 16
    assert (cells / "world.json").is_file() and len(list((cells / "labels").iterdir())) == 16
    if not exists:  # the folder it made has the usual mode, not mkdtemp's private 0700
        from novelmap.rundir.dirlock import current_umask

        assert cells.stat().st_mode & 0o777 == 0o777 & ~current_umask()
