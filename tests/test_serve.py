"""The planner service as a drone uses it: the real server, a client replaying the world over HTTP.

The server is ``novelmap serve`` in a subprocess bound to 127.0.0.1 on a free
port (``--port 0``; it prints the address it got). The client crops each
image the service asks for from the world's survey (``Grid.cell_image``),
posts it, flies to the cell it gets back, uploads the ground-truth labels of
the collected cells after each mission and retrains; the path, the pool and
alpha/beta must be exactly what ``novelmap run`` gives for the same config.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml

from novelmap.config import load_config
from novelmap.mission.run import run_pipeline
from novelmap.preflight import preflight
from novelmap.registry import get_registry
from novelmap.serve.codec import npy_bytes, npz_bytes

TINY = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
    "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "threads": 1,
}
START_TIMEOUT = 120  # seconds for the server to listen
RETRAIN_TIMEOUT = 300


class Server:
    """``novelmap serve`` in a subprocess on 127.0.0.1, a free port; restartable."""

    def __init__(self, config: Path, state: Path, log: Path) -> None:
        self.config, self.state, self.log = config, state, log
        self.proc: subprocess.Popen | None = None
        self.url = ""

    def start(self) -> Server:
        cmd = [sys.executable, "-m", "novelmap", "serve", str(self.config)]
        cmd += ["--host", "127.0.0.1", "--port", "0", "--state", str(self.state)]
        env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
        with open(self.log, "a") as err:
            self.proc = subprocess.Popen(
                cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env
            )
        line = _read_line(self.proc, START_TIMEOUT)
        assert line.startswith("novelmap: serving on http://127.0.0.1:"), (line, self.log_text())
        self.url = line.split()[3]
        return self

    def stop(self, kill: bool = False) -> int:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL if kill else signal.SIGTERM)
        try:
            code = self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(timeout=30)
        self.proc.stdout.close()
        self.proc = None
        return code

    def restart(self, kill: bool = False) -> Server:
        self.stop(kill)
        return self.start()

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=120)

    def log_text(self) -> str:
        return self.log.read_text() if self.log.exists() else ""


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if selector.select(timeout=1.0):
            return proc.stdout.readline().strip()
        if proc.poll() is not None:
            return f"(exited with {proc.returncode})"
    return "(timed out)"


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The tiny config, its world and grid, and what ``novelmap run`` does with it."""
    root = tmp_path_factory.mktemp("serve")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "output": {"dir": str(root / "run")}}))
    registry = get_registry()
    plan = preflight(load_config(str(config), [], registry), registry)
    result = run_pipeline(str(config))
    paths = [
        json.loads((result.run_dir / "missions" / f"{r['mission']:03d}" / "path.json").read_text())
        for r in result.records
    ]
    return {
        "root": root,
        "config": config,
        "world": plan.source.load(),
        "grid": plan.grid,
        "records": result.records,
        "paths": paths,
    }


@pytest.fixture(scope="module")
def server(site):
    srv = Server(site["config"], site["root"] / "state", site["root"] / "server.log").start()
    yield srv
    if srv.proc is not None:
        assert srv.stop() == 0, srv.log_text()
    assert "Traceback" not in srv.log_text(), srv.log_text()


def _ok(response: httpx.Response, status: int = 200) -> dict:
    assert response.status_code == status, response.text
    return response.json()


def fly(client, sid, site, n, stop_after=None, resume=False, **body):
    """Fly mission ``n``: open it (or, with ``resume``, go on from where it waits) and post
    the image of every cell the service asks for; stop after ``stop_after`` images.

    Returns the cell the drone is at when stopped early, ``None`` once the mission is over.
    """
    survey, grid = site["world"].survey, site["grid"]
    if resume:
        view = _ok(client.get(f"/sessions/{sid}/missions/{n}"))
        cell, energy = view["at"], view["energy_left"]
    else:
        opened = _ok(client.post(f"/sessions/{sid}/missions", json=body), 201)
        assert opened["mission"] == n
        cell, energy = opened["next"], opened["energy"]
    for step in range(energy + 2):  # bounded: the service ends the mission by then
        if step == stop_after:
            return cell
        image = npy_bytes(grid.cell_image(survey, cell))
        answer = _ok(client.post(f"/sessions/{sid}/missions/{n}/images", content=image))
        assert answer["cell"] == cell
        if answer["done"]:
            return None
        cell = answer["next"]
    raise AssertionError(f"mission {n} did not end within {energy + 2} images")


def end_label_retrain(client, sid, site, n) -> tuple[dict, dict]:
    world, grid = site["world"], site["grid"]
    ended = _ok(client.post(f"/sessions/{sid}/missions/{n}/end"))
    labels = {
        tuple(c): grid.cell_labels(world.survey, c, world.ignore_index) for c in ended["collected"]
    }
    stored = _ok(client.post(f"/sessions/{sid}/labels", content=npz_bytes(labels)))
    assert stored["labels_needed"] == []
    assert _ok(client.post(f"/sessions/{sid}/retrain"), 202)["state"] == "queued"
    deadline = time.monotonic() + RETRAIN_TIMEOUT
    while time.monotonic() < deadline:
        status = _ok(client.get(f"/sessions/{sid}/retrain"))
        if status["state"] in ("done", "failed"):
            break
        time.sleep(0.2)
    assert status["state"] == "done", status
    return ended, status


@pytest.mark.slow
def test_a_drone_replaying_the_world_flies_what_novelmap_run_flies(site, server):
    records, paths = site["records"], site["paths"]
    with server.client() as client:
        session = _ok(client.post("/sessions"), 201)
        sid = session["session"]
        assert session["grid"] == [4, 4] and session["image_shape"] == [64, 64, 3]
        assert session["class_names"] == ["other", "grass", "tree", "sand", "water"]
        # Mission 1: the config's start and energy, the bootstrap lawnmower.
        assert fly(client, sid, site, 1) is None
        ended, status = end_label_retrain(client, sid, site, 1)
    assert ended["path"] == paths[0]["path"] and ended["collected"] == paths[0]["collected"]
    assert (status["alpha"], status["beta"]) == (records[0]["alpha"], records[0]["beta"])
    assert status["calibration"] == records[0]["calibration"]

    server.restart()  # between missions: the session, its model and planners come back
    with server.client() as client:
        summary = _ok(client.get(f"/sessions/{sid}"))
        assert summary["model"]["alpha"] == records[0]["alpha"]
        assert summary["current_mission"] is None
        # Mission 2: home given explicitly; killed after two images, then flown on.
        cell = fly(client, sid, site, 2, stop_after=2, home=records[1]["start"])
        assert cell is not None
    server.restart(kill=True)
    with server.client() as client:
        view = _ok(client.get(f"/sessions/{sid}/missions/2"))
        assert view["state"] == "flying" and view["at"] == cell and view["steps"] == 2
        assert fly(client, sid, site, 2, resume=True) is None
        ended, status = end_label_retrain(client, sid, site, 2)
        summary = _ok(client.get(f"/sessions/{sid}"))
    assert [m["planner"] for m in summary["missions"]] == ["small_lawnmower", "ipp"]
    assert ended["path"] == paths[1]["path"] and ended["collected"] == paths[1]["collected"]
    assert (status["alpha"], status["beta"]) == (records[1]["alpha"], records[1]["beta"])
    # The labelled pool: every collected cell once, in the pipeline's order.
    assert summary["collected"] == paths[0]["collected"] + paths[1]["collected"]
    assert summary["labelled"] == records[1]["labelled_images"]


def _refused(response: httpx.Response, status: int, *words: str) -> str:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"}, body
    line = body["error"]
    assert "\n" not in line and "Traceback" not in line
    for word in words:
        assert word in line, line
    return line


def test_bad_requests_get_one_line_json_errors(site, server):
    grid, survey = site["grid"], site["world"].survey
    with server.client() as client:
        _refused(client.get("/sessions/nosuchsession"), 404, "unknown session")
        _refused(client.post("/sessions/../missions"), 404)
        sid = _ok(client.post("/sessions"), 201)["session"]
        missions = f"/sessions/{sid}/missions"
        _refused(client.post(f"{missions}/1/images", content=b"x"), 404, "no mission 1")
        _refused(client.post(missions, json={"home": [9, 9]}), 422, "outside the 4 x 4 grid")
        _refused(client.post(missions, json={"home_xy": [1.0, 2.0]}), 422, "not georeferenced")
        _refused(client.post(missions, json={"energy": "lots"}), 422, "energy")
        _refused(client.post(missions, json={"speed": 3}), 422, "speed")
        _refused(
            client.post(
                missions, content=b"{not json", headers={"content-type": "application/json"}
            ),
            400,
            f"POST {missions}: the body is not valid JSON: expecting property name",
        )
        _refused(client.post(f"/sessions/{sid}/retrain"), 409, "nothing to train on")
        opened = _ok(client.post(missions, json={"home": [0, 0], "energy": 2}), 201)
        assert opened["next"] == [0, 0] and opened["planner"] == "small_lawnmower"
        _refused(client.post(missions, json={}), 409, "still open")
        wrong = npy_bytes(np.zeros((32, 32, 3), np.float32))
        _refused(
            client.post(f"{missions}/1/images", content=wrong), 422, "(32, 32, 3)", "(64, 64, 3)"
        )
        _refused(client.post(f"{missions}/1/images", content=b"GIF89a..."), 415)
        _refused(client.post(f"{missions}/1/images", content=b""), 400, "empty")
        bright = npy_bytes(np.full((64, 64, 3), 2.0, np.float32))
        _refused(client.post(f"{missions}/1/images", content=bright), 422, "[0, 1]")
        image = npy_bytes(grid.cell_image(survey, (0, 0)))
        _refused(
            client.post(f"{missions}/1/images", params={"row": 1, "col": 1}, content=image),
            409,
            "waits for the one at [0, 0]",
        )
        _refused(client.post(f"{missions}/1/end"), 409, "abort")
        _refused(client.post(f"/sessions/{sid}/retrain"), 409, "end it")
        cell = [0, 0]
        for _ in range(4):  # energy 2: at most two moves and the end
            answer = _ok(
                client.post(
                    f"{missions}/1/images", content=npy_bytes(grid.cell_image(survey, cell))
                )
            )
            if answer["done"]:
                break
            cell = answer["next"]
        assert answer["done"]
        # A move request after the mission is over, then after it ended (another image:
        # the last one again is a repost, answered again, test_serve_repost.py).
        image = npy_bytes(np.full((64, 64, 3), 0.5, np.float32))
        _refused(client.post(f"{missions}/1/images", content=image), 409, "over", "end it")
        ended = _ok(client.post(f"{missions}/1/end"))
        _refused(client.post(f"{missions}/1/images", content=image), 409, "has ended")
        _refused(client.post(f"{missions}/1/end"), 409, "ended already")
        # Labels: only for collected cells, of the right shape and classes.
        uncollected = next(
            [r, c] for r in range(4) for c in range(4) if [r, c] not in ended["collected"]
        )
        ones = np.ones((64, 64), np.uint8)
        _refused(
            client.post(f"/sessions/{sid}/labels", content=npz_bytes({tuple(uncollected): ones})),
            409,
            "not collected",
        )
        first = tuple(ended["collected"][0])
        _refused(
            client.put(
                f"/sessions/{sid}/labels/{first[0]}/{first[1]}", content=npy_bytes(ones[:10])
            ),
            422,
            "shape (10, 64)",
        )
        _refused(
            client.put(
                f"/sessions/{sid}/labels/{first[0]}/{first[1]}", content=npy_bytes(ones * 7)
            ),
            422,
            "class ids 0..4",
        )
        _refused(client.post(f"/sessions/{sid}/labels", content=npy_bytes(ones)), 415, ".npz")
        _refused(client.post(f"/sessions/{sid}/retrain"), 409, "no labels yet")
        put = _ok(
            client.put(f"/sessions/{sid}/labels/{first[0]}/{first[1]}", content=npy_bytes(ones))
        )
        assert put["labelled"] == 1
        _refused(client.delete(f"/sessions/{sid}"), 405)
        _refused(client.get("/no/such/route"), 404, "no such route")


def test_the_documented_body_limits_hold_on_the_real_server(site, server):
    """``novelmap serve`` as started: JSON bodies up to 1 MiB, image bodies more (docs/serve.md)."""
    mib = 2**20
    with server.client() as client:
        sid = _ok(client.post("/sessions"), 201)["session"]
        end = f"/sessions/{sid}/missions/1/end"
        json_headers = {"content-type": "application/json"}
        before = _ok(client.get(f"/sessions/{sid}"))
        over = b'{"abort": true}'.ljust(mib + 1)
        _refused(
            client.post(end, content=over, headers=json_headers),
            413,
            f"POST {end}: the body is 1048577 bytes (Content-Length)",
            "JSON request bodies are at most 1 MiB (1048576 bytes)",
        )
        _refused(
            client.post(end, content=iter([over[:mib], over[mib:]]), headers=json_headers),
            413,
            f"POST {end}: the body is over 1 MiB (1048576 bytes)",
        )
        # At the limit it is read (and refused for what it says: there is no mission 1).
        _refused(client.post(end, content=over[:mib], headers=json_headers), 404, "no mission 1")
        # An image route reads a 2 MiB body (and refuses it for what it is).
        junk = b"\x93NUMPY" + bytes(2 * mib)
        _refused(
            client.post(f"/sessions/{sid}/missions/1/images", content=junk),
            404,
            "no mission 1",
        )
        _refused(client.put(f"/sessions/{sid}/labels/0/0", content=junk), 400, "not a readable")
        assert _ok(client.get(f"/sessions/{sid}")) == before


def test_a_second_service_on_the_same_state_is_refused(site, server):
    cmd = [sys.executable, "-m", "novelmap", "serve", str(site["config"]), "--port", "0"]
    out = subprocess.run(
        cmd + ["--state", str(server.state)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.splitlines()) == 1 and "in use by pid" in out.stderr


def test_serve_checks_the_config_like_run(site, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("missions:\n  count: five\n")
    cmd = [sys.executable, "-m", "novelmap", "serve", str(bad), "--state", str(tmp_path / "s")]
    out = subprocess.run(cmd + ["--port", "0"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        "novelmap: error: missions.count: expected an integer >= 1 and <= 1000, got 'five'"
    ]
    assert not (tmp_path / "s").exists()  # nothing written


def test_a_state_directory_keeps_to_its_config(site, tmp_path):
    from novelmap.errors import UserError
    from novelmap.serve import prepare

    service, store = prepare(str(site["config"]), state=tmp_path / "state")
    service.close()
    store.unlock()
    with pytest.raises(UserError, match="holds sessions of another config"):
        prepare(str(site["config"]), ["seed=5"], state=tmp_path / "state")
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("the user's")
    with pytest.raises(UserError, match="not a novelmap service state directory"):
        prepare(str(site["config"]), state=tmp_path / "mine")


def test_a_busy_port_is_one_line_and_nothing_is_written(site, tmp_path):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        cmd = [sys.executable, "-m", "novelmap", "serve", str(site["config"]), "--port", str(port)]
        out = subprocess.run(
            cmd + ["--state", str(tmp_path / "s")], capture_output=True, text=True, timeout=120
        )
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        f"novelmap: error: --host 127.0.0.1 --port {port}: cannot listen there (Address already in use)"
    ]
    assert not (tmp_path / "s").exists()
