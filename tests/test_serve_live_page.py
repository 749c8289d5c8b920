"""The live mission page in a real headless Chromium, while a client flies a mission.

``novelmap serve`` runs for real on 127.0.0.1 (test_serve.Server); Debian's
Chromium (``/usr/bin/chromium``) is driven by Playwright, with no download:
CI installs it (``.ci/run``). The page must draw one more cell of path per
step, as the server-sent events bring them, and show the mission's end.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml
from test_serve import TINY, Server, _ok

from novelmap.serve import Camera

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
if not CHROMIUM.exists() and not os.environ.get("CI"):
    pytest.skip(
        "no /usr/bin/chromium (apt-get install chromium; CI has it)", allow_module_level=True
    )
sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("live")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "output": {"dir": str(root / "run")}}))
    server = Server(config, root / "state", root / "server.log").start()
    yield server
    assert server.stop() == 0, server.log_text()  # an open page does not hold the service up


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield browser
        browser.close()


def _path_length(page) -> int:
    return int(page.get_attribute("#map", "data-path-length"))


def test_the_page_draws_the_path_step_by_step_and_the_mission_end(browser, served):
    camera = Camera(str(served.config))
    page = browser.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    with served.client() as client:
        sid = _ok(client.post("/sessions"), 201)["session"]
        page.goto(f"{served.url}/?session={sid}")
        page.wait_for_function("document.getElementById('mission').textContent === 'none yet'")
        opened = _ok(client.post(f"/sessions/{sid}/missions", json={}), 201)
        page.wait_for_function("document.getElementById('map').dataset.pathLength === '1'")
        assert page.text_content("#mission-state") == "flying"
        cell, lengths = opened["next"], [1]
        for _ in range(opened["energy"] + 1):
            image = camera.image_body(cell)
            answer = _ok(client.post(f"/sessions/{sid}/missions/1/images", content=image))
            want = len(_ok(client.get(f"/sessions/{sid}/missions/1"))["path"])
            page.wait_for_function(
                f"document.getElementById('map').dataset.pathLength === '{want}'", timeout=10_000
            )
            lengths.append(_path_length(page))
            assert page.text_content("#steps") == str(answer["step"])
            if answer["done"]:
                break
            cell = answer["next"]
        assert answer["done"]
        # One more cell of path for every step that moved the drone, none skipped.
        assert all(b - a in (0, 1) for a, b in zip(lengths, lengths[1:], strict=False))
        assert lengths[-1] == len(_ok(client.get(f"/sessions/{sid}/missions/1"))["path"]) > 2
        page.wait_for_function("document.getElementById('mission-state').textContent === 'over'")
        ended = _ok(client.post(f"/sessions/{sid}/missions/1/end"))
        page.wait_for_function("document.getElementById('mission-state').textContent === 'ended'")
        cells = f"{len(ended['collected'])} / 0"
        page.wait_for_function(f"document.getElementById('cells').textContent === '{cells}'")
    # Everything the page loaded came from the service.
    assert requests and all(url.startswith(served.url) for url in requests), requests
    # The page stays open: stopping the service (the fixture) must not wait for its stream.
