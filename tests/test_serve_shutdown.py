"""Stopping the service while a retrain runs: a clean exit, and a state a restart can serve.

SIGTERM used to end ``novelmap serve`` with SIGABRT (exit -6: "terminate called
without an active exception") when it came while the retrain worker was
inside torch: the interpreter finalised with the worker thread still running.
The service now waits for the worker, which stops at its next safe point (an
epoch's end, a phase's start) or, past the last one, finishes and commits.
"""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest
import yaml
from test_serve import TINY, Server, _ok, fly
from test_serve_thread import thread_server

from novelmap.config import load_config
from novelmap.preflight import preflight
from novelmap.registry import get_registry
from novelmap.serve.codec import npy_bytes, npz_bytes
from novelmap.serve.sessions import Service

#: The flow estimator refits with torch (an optimiser loop): a refitting phase long
#: enough to be caught, inside torch, as in the report.
FLOW = {**TINY, "novelty": {"name": "flow", "params": {"max_steps": 60, "patience": 10_000}}}


def _site(root, config: dict) -> tuple:
    path = root / "config.yaml"
    path.write_text(yaml.safe_dump({**config, "output": {"dir": str(root / "run")}}))
    registry = get_registry()
    plan = preflight(load_config(str(path), [], registry), registry)
    return path, {"world": plan.source.load(), "grid": plan.grid}


def _labels(client, sid: str, site: dict, collected: list) -> None:
    world, grid = site["world"], site["grid"]
    labels = {tuple(c): grid.cell_labels(world.survey, c, world.ignore_index) for c in collected}
    assert (
        _ok(client.post(f"/sessions/{sid}/labels", content=npz_bytes(labels)))["labels_needed"]
        == []
    )


def _wait_for(client, sid: str, until, timeout: float = 300) -> dict:
    """Poll the retrain's status until ``until(status)``; every state seen on the way."""
    deadline, seen = time.monotonic() + timeout, []
    while time.monotonic() < deadline:
        status = _ok(client.get(f"/sessions/{sid}/retrain"))
        if not seen or seen[-1] != status["state"]:
            seen.append(status["state"])
        if until(status):
            return status
        assert status["state"] not in ("done", "failed"), seen
        time.sleep(0.01)
    raise AssertionError(f"timed out; states seen: {seen}")


@pytest.mark.slow
def test_sigterm_while_a_retrain_refits_lets_it_finish_and_exits_0(tmp_path):
    config, site = _site(tmp_path, FLOW)
    server = Server(config, tmp_path / "state", tmp_path / "server.log").start()
    try:
        with server.client() as client:
            sid = _ok(client.post("/sessions"), 201)["session"]
            assert fly(client, sid, site, 1) is None
            ended = _ok(client.post(f"/sessions/{sid}/missions/1/end"))
            _labels(client, sid, site, ended["collected"])
            assert _ok(client.post(f"/sessions/{sid}/retrain"), 202)["state"] == "queued"
            _wait_for(client, sid, lambda status: status["state"] == "refitting")
        code = server.stop()  # SIGTERM, while the flow refits
    finally:
        if server.proc is not None:
            server.stop(kill=True)
    log = server.log_text()
    assert code == 0, log  # not -6 (SIGABRT), nor 134
    assert "terminate called" not in log and "Traceback" not in log, log
    assert "waiting for the retrain of session" in log, log
    # Past its last safe point, the retrain finished and committed before the exit.
    session = tmp_path / "state" / "sessions" / sid
    data = json.loads((session / "session.json").read_text())
    assert data["retrain"]["state"] == "done" and data["retrains"] == 1
    assert (session / data["model"]["dir"] / "segmenter.pt").is_file()
    assert not list(session.rglob("*.tmp*"))

    server.start()  # the state is served as it was left
    try:
        with server.client() as client:
            summary = _ok(client.get(f"/sessions/{sid}"))
            assert summary["retrain"]["state"] == "done"
            assert summary["model"] == data["model"]
            # Mission 2 restores the model (checkpoint, refitted novelty) and flies on it.
            opened = _ok(client.post(f"/sessions/{sid}/missions", json={}), 201)
            assert opened["planner"] == "ipp" and opened["scored"] is True
            assert opened["thresholds"] == [data["model"]["alpha"], data["model"]["beta"]]
        assert server.stop() == 0
    finally:
        if server.proc is not None:
            server.stop(kill=True)
    assert "Traceback" not in server.log_text()


@pytest.mark.slow
def test_stopping_while_a_retrain_trains_cancels_it_at_an_epoch_and_requeues_it(tmp_path):
    """``Service.close`` (what SIGTERM ends in) during training: the worker stops at the
    next epoch's end, writes nothing, and a service started on the state queues it again."""
    long = {"name": "fcn", "params": {"width": 0.0625, "epochs": 500, "augment": False}}
    with thread_server(tmp_path, segmenter=long) as (url, service):
        survey, grid = service.world.survey, service.grid
        site = {"world": service.world, "grid": grid}
        with httpx.Client(base_url=url, timeout=60) as client:
            sid = _ok(client.post("/sessions"), 201)["session"]
            _ok(client.post(f"/sessions/{sid}/missions", json={"home": [1, 1]}), 201)
            cell = [1, 1]
            while True:
                image = np.asarray(grid.cell_image(survey, cell))
                images = f"/sessions/{sid}/missions/1/images"
                answer = _ok(client.post(images, content=npy_bytes(image)))
                if answer["done"]:
                    break
                cell = answer["next"]
            ended = _ok(client.post(f"/sessions/{sid}/missions/1/end"))
            _labels(client, sid, site, ended["collected"])
            _ok(client.post(f"/sessions/{sid}/retrain"), 202)
            _wait_for(client, sid, lambda status: (status.get("epoch") or 0) >= 1)
            committed = (service.store.session_dir(sid) / "session.json").read_bytes()
            t0 = time.monotonic()
            assert service.close() is True
            stopped_in = time.monotonic() - t0
            status = _ok(client.get(f"/sessions/{sid}/retrain"))
        assert status["state"] == "queued" and status.get("epoch") is None, status
        assert stopped_in < 60  # an epoch, not the 500
        assert (service.store.session_dir(sid) / "session.json").read_bytes() == committed
        assert not service.store.path(sid, "models").exists()
        # A service started on this state queues the retrain again.
        store, cfg, registry, plan, world = (
            service.store,
            service.config,
            service.registry,
            service.plan,
            service.world,
        )
    store.lock()
    try:
        again = Service(cfg, registry, plan, world, store)
        try:
            assert again.sessions[sid].retrain_status()["state"] in ("queued", "training")
        finally:
            assert again.close() is True
        data = store.read_session(sid)
        assert data["retrain"]["state"] == "queued" and data["model"] is None
    finally:
        store.unlock()
