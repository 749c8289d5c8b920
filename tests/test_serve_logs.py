"""``novelmap serve``'s log on stderr: a line at start, one per request, one at shutdown.

The real command in a subprocess on 127.0.0.1 (a free port), as in test_serve.py.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import httpx
import pytest
import yaml
from test_serve import START_TIMEOUT, TINY, _read_line

ACCESS = re.compile(r"^novelmap: (GET|POST|PUT) (\S+) (\d{3}) (\d+\.\d) ms$")


def _serve(tmp_path, *args: str) -> tuple[list[str], list[str]]:
    """Start the service, make a few requests, SIGTERM it; the access lines seen, and stderr."""
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "output": {"dir": str(tmp_path / "run")}}))
    cmd = [sys.executable, "-m", "novelmap", "serve", str(config), "--port", "0"]
    cmd += ["--state", str(tmp_path / "state"), *args]
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    err = tmp_path / "stderr.txt"
    with open(err, "w") as stderr:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True, env=env)
    try:
        line = _read_line(proc, START_TIMEOUT)
        assert line.startswith("novelmap: serving on http://127.0.0.1:"), (line, err.read_text())
        with httpx.Client(base_url=line.split()[3], timeout=60) as client:
            assert client.get("/health").status_code == 200
            sid = client.post("/sessions").json()["session"]
            assert client.get("/no/such/route", params={"q": 1}).status_code == 404
            assert client.post(f"/sessions/{sid}/missions", content=b"{").status_code == 400
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
        proc.stdout.close()
    assert code == 0, err.read_text()
    lines = err.read_text().splitlines()
    return [m.groups() for m in map(ACCESS.match, lines) if m], lines


def test_info_logs_start_every_request_and_shutdown(tmp_path):
    access, lines = _serve(tmp_path, "--log-level", "info")
    assert [(method, status) for method, _, status, _ in access] == [
        ("GET", "200"),
        ("POST", "201"),
        ("GET", "404"),
        ("POST", "400"),
    ]
    assert [path for _, path, _, _ in access][:3] == ["/health", "/sessions", "/no/such/route"]
    assert re.fullmatch(r"/sessions/[a-z0-9]{12}/missions", access[3][1])
    assert all(float(ms) < 60_000 for *_, ms in access)
    assert re.fullmatch(
        r"novelmap: started \(pid \d+\): world synthetic, planner ipp, novelty knn, "
        r"0 sessions, config hash \w+, novelmap \S+",
        lines[0],
    ), lines
    assert lines[-1] == f"novelmap: stopped: 1 sessions stay in {tmp_path / 'state'}", lines
    assert len(lines) == 6, lines  # nothing else: no uvicorn lines, no traceback


def test_warning_logs_no_requests(tmp_path):
    access, lines = _serve(tmp_path, "--log-level", "warning")
    assert access == [] and lines == []


@pytest.mark.parametrize("level", ["loud"])
def test_an_unknown_log_level_is_refused_before_anything_is_written(tmp_path, level):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    cmd = [sys.executable, "-m", "novelmap", "serve", str(config), "--log-level", level]
    out = subprocess.run(cmd + ["--state", str(tmp_path / "s")], capture_output=True, text=True)
    assert out.returncode == 2
    assert "--log-level: invalid choice: 'loud'" in out.stderr.splitlines()[-1]
    assert not (tmp_path / "s").exists()
