"""The planner service with ``embedding.source: frozen``: restarted between missions, it
fits the frozen embedder again on the first retrain's pool and flies what ``novelmap
run`` flies (the replay of test_serve.py, with the embedder)."""

from __future__ import annotations

import json

import pytest
import yaml
from test_serve import TINY, Server, _ok, end_label_retrain, fly

from novelmap.config import load_config
from novelmap.mission.run import run_pipeline
from novelmap.preflight import preflight
from novelmap.registry import get_registry

FROZEN = {**TINY, "embedding": {"source": "frozen", "params": {"freeze": "encoder"}}}


@pytest.mark.slow
def test_a_restarted_service_refits_the_frozen_embedder_and_flies_what_run_flies(tmp_path):
    config = tmp_path / "frozen.yaml"
    config.write_text(yaml.safe_dump({**FROZEN, "output": {"dir": str(tmp_path / "run")}}))
    registry = get_registry()
    plan = preflight(load_config(str(config), [], registry), registry)
    result = run_pipeline(str(config))
    records = result.records
    paths = [
        json.loads((result.run_dir / "missions" / f"{r['mission']:03d}" / "path.json").read_text())
        for r in records
    ]
    site = {"world": plan.source.load(), "grid": plan.grid}
    server = Server(config, tmp_path / "state", tmp_path / "server.log").start()
    try:
        with server.client() as client:
            sid = _ok(client.post("/sessions"), 201)["session"]
            assert fly(client, sid, site, 1) is None
            end_label_retrain(client, sid, site, 1)
        server.restart()  # the model comes back, the embedder is fitted again
        with server.client() as client:
            assert fly(client, sid, site, 2, home=records[1]["start"]) is None
            ended, status = end_label_retrain(client, sid, site, 2)
    finally:
        assert server.stop() == 0, server.log_text()
    assert "Traceback" not in server.log_text(), server.log_text()
    assert ended["path"] == paths[1]["path"] and ended["collected"] == paths[1]["collected"]
    assert (status["alpha"], status["beta"]) == (records[1]["alpha"], records[1]["beta"])
