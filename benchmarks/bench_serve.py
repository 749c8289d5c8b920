"""``serve``: step latency of the planner service, image upload to next waypoint, over HTTP.

A real ``novelmap serve`` in a subprocess on 127.0.0.1 (a free port), the
default pipeline (synthetic world of 24 x 24 cells of 128 px, ``fcn``,
``knn`` on conv1_2, ``ipp``), and a client in this process that replays the
world as a drone would: mission 1 (the bootstrap lawnmower, energy 60, no
model: its steps are transport, decoding and the commit only), labels of
the collected cells, a retrain, then mission 2 with ``ipp`` and kNN scoring
of every image, 200 moves long, each step timed from the
moment the client sends the ``.npy`` image to the moment it has parsed the
next waypoint. The baselines, from the same run: the server's own
in-process time to score the image (``mission.fly.observe``: FCN embed,
kNN search, heatmap mean and gradient), which every step reports, and the
unscored steps of mission 1. Budget: 100 ms at the 95th percentile; issue
28's target, with each step's commit one journal record and one fsync: 25 ms.
"""

from __future__ import annotations

import selectors
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import yaml
from common import ratio

from novelmap.config import load_config
from novelmap.preflight import preflight
from novelmap.registry import get_registry
from novelmap.serve.codec import npy_bytes, npz_bytes

BUDGET_S = 0.100
TARGET_P95_S = 0.025  # issue 28


def cases(options) -> list[dict]:
    if options.quick:
        return [
            {
                "world": {"height": 512, "width": 512},
                "segmenter": {"max_steps": 2, "epochs": 1},
                "energy": [6, 12],
            }
        ]
    return [{"world": {}, "segmenter": {}, "energy": [60, 200]}]


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def _start(config: Path, state: Path, log) -> tuple[subprocess.Popen, str, float]:
    cmd = [sys.executable, "-m", "novelmap", "serve", str(config), "--port", "0"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd + ["--state", str(state)], stdout=subprocess.PIPE, stderr=log, text=True
    )
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    if not selector.select(timeout=600):
        proc.kill()
        raise RuntimeError("the server did not start within 600 s")
    line = proc.stdout.readline().strip()
    if not line.startswith("novelmap: serving on "):
        proc.kill()
        raise RuntimeError(f"the server did not start: {line!r}")
    return proc, line.split()[3], time.perf_counter() - t0


def _peak_rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def fly(client: httpx.Client, sid: str, n: int, energy: int, world, grid) -> dict:
    """Fly mission ``n``; time every image's round trip and keep the server's own split."""
    opened = client.post(f"/sessions/{sid}/missions", json={"energy": energy})
    opened.raise_for_status()
    cell = opened.json()["next"]
    trips, server = [], {"decode": [], "score": [], "plan": [], "commit": []}
    for _ in range(energy + 2):
        body = npy_bytes(grid.cell_image(world.survey, cell))
        t0 = time.perf_counter()
        response = client.post(f"/sessions/{sid}/missions/{n}/images", content=body)
        answer = response.json()
        trips.append(time.perf_counter() - t0)
        if response.status_code != 200:
            raise RuntimeError(answer)
        for key in server:
            server[key].append(answer["seconds"][key])
        if answer["done"]:
            break
        cell = answer["next"]
    ended = client.post(f"/sessions/{sid}/missions/{n}/end").json()
    return {"trips": trips, "server": server, "collected": ended["collected"]}


def run(case: dict, options) -> dict:
    config = {
        "world": {"name": "synthetic", "params": case["world"]},
        "segmenter": {"name": "fcn", "params": case["segmenter"]},
        "missions": {"energy": case["energy"][0]},
        "threads": options.threads,
    }
    registry = get_registry()
    with tempfile.TemporaryDirectory(prefix="novelmap-bench-serve-") as tmp:
        root = Path(tmp)
        config["output"] = {"dir": str(root / "run")}
        path = root / "pipeline.yaml"
        path.write_text(yaml.safe_dump(config))
        plan = preflight(load_config(str(path), [], registry), registry)
        world, grid = plan.source.load(), plan.grid
        log = open(root / "server.log", "w")  # noqa: SIM115 (closed after the server stops)
        proc, url, startup = _start(path, root / "state", log)
        try:
            with httpx.Client(base_url=url, timeout=600) as client:
                sid = client.post("/sessions").json()["session"]
                first = fly(client, sid, 1, case["energy"][0], world, grid)
                labels = {
                    tuple(c): grid.cell_labels(world.survey, c, world.ignore_index)
                    for c in first["collected"]
                }
                client.post(f"/sessions/{sid}/labels", content=npz_bytes(labels)).raise_for_status()
                t0 = time.perf_counter()
                client.post(f"/sessions/{sid}/retrain").raise_for_status()
                while True:
                    status = client.get(f"/sessions/{sid}/retrain").json()
                    if status["state"] in ("done", "failed"):
                        break
                    time.sleep(0.2)
                retrain_s = time.perf_counter() - t0
                if status["state"] != "done":
                    raise RuntimeError(f"retrain failed: {status['error']}")
                second = fly(client, sid, 2, case["energy"][1], world, grid)
            server_rss = _peak_rss_mb(proc.pid)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=120)
            log.close()
    trips = second["trips"]
    score = statistics.median(second["server"]["score"])
    unscored = statistics.median(first["trips"])
    p50, p95 = percentile(trips, 50), percentile(trips, 95)
    return {
        "grid": list(grid.shape),
        "cell_size": grid.cell_size,
        "pool_cells": len(first["collected"]),
        "steps": len(trips),
        "p50_s": p50,
        "p95_s": p95,
        "max_s": max(trips),
        "max_step": trips.index(max(trips)) + 1,
        "first_step_s": trips[0],
        "mean_s": statistics.fmean(trips),
        "server_median_s": {k: statistics.median(v) for k, v in second["server"].items()},
        "score_in_process_s": score,
        "p50_vs_score": ratio(p50, score),
        "p95_vs_score": ratio(p95, score),
        "unscored_steps": len(first["trips"]),
        "unscored_p50_s": unscored,
        "unscored_p95_s": percentile(first["trips"], 95),
        "within_budget": p95 < BUDGET_S,
        "budget_s": BUDGET_S,
        "within_target": p95 <= TARGET_P95_S,
        "target_p95_s": TARGET_P95_S,
        "commit_share_p50": ratio(statistics.median(second["server"]["commit"]), p50),
        "startup_s": startup,
        "retrain_s": retrain_s,
        "retrain_train_s": status["seconds"]["train"],
        "retrain_refit_s": status["seconds"]["refit"],
        "server_peak_rss_mb": server_rss,
    }


def summary(row: dict) -> str:
    if "error" in row:
        return f"{row['case']}: ERROR {row['error']}"
    ms = {k: 1e3 * v for k, v in row["server_median_s"].items()}
    return (
        f"{row['steps']} scored steps: p50 {1e3 * row['p50_s']:.1f} ms, p95 {1e3 * row['p95_s']:.1f} ms "
        f"(x{row['p95_vs_score']:.1f} of in-process scoring {1e3 * row['score_in_process_s']:.1f} ms; "
        f"server: decode {ms['decode']:.1f}, score {ms['score']:.1f}, plan {ms['plan']:.2f}, "
        f"commit {ms['commit']:.1f}); unscored p50 {1e3 * row['unscored_p50_s']:.1f} ms; "
        f"retrain {row['retrain_s']:.0f} s; {'within' if row['within_budget'] else 'OVER'} 100 ms, "
        f"p95 {'within' if row.get('within_target') else 'over'} the 25 ms target"
    )
