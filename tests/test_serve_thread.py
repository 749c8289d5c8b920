"""The service with plugins registered by the test: a georeferenced world, a faulty planner.

The server runs in a thread of this process (uvicorn on 127.0.0.1, a free
port) so that it can serve plugins that exist only here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time

import httpx
import pytest
import uvicorn

from novelmap import hookimpl
from novelmap.interfaces import Cell, Planner, WorldSource
from novelmap.registry import Registry, make_plugin_manager
from novelmap.serve import prepare
from novelmap.serve.app import create_app
from novelmap.serve.codec import npy_bytes
from novelmap.serve.server import bind
from novelmap_worlds.synthetic import SyntheticParams, SyntheticWorld

#: 0.5 m pixels, north up, the survey's top-left corner at (400000, 5000000) in UTM 33N.
TRANSFORM = (0.5, 0.0, 400000.0, 0.0, -0.5, 5000000.0)


class GeoSynthetic(WorldSource):
    def __init__(self, **params):
        self.inner = SyntheticWorld(**params)

    def describe(self):
        return self.inner.describe()

    def load(self):
        return dataclasses.replace(self.inner.load(), crs="EPSG:32633", transform=TRANSFORM)


class Leaper(Planner):
    """Moves east once, then jumps two cells: a broken rule on its second step."""

    def reset(self, spec):
        self.home, self.steps = spec.start, 0

    def step(self, observation):
        self.steps += 1
        row, col = observation.cell
        return Cell(row, col + 1) if self.steps == 1 else Cell(row + 2, col)


class TestPlugins:
    @hookimpl
    def novelmap_register_worlds(self, register):
        register("geo_synthetic", GeoSynthetic, params=SyntheticParams, description="test")

    @hookimpl
    def novelmap_register_planners(self, register):
        register("leaper", Leaper, description="test: breaks the rules")


@contextlib.contextmanager
def thread_server(tmp_path, limits=None, **changes):
    """The service of a tiny config with this file's plugins, on 127.0.0.1 in a thread
    (``limits``: its ``Limits``, by default the documented ones)."""
    pm, provided = make_plugin_manager(autoload=False)
    pm.register(TestPlugins(), name="serve-test")
    config = {
        "world": {"name": "geo_synthetic", "params": {"height": 256, "width": 256, "seed": 2}},
        "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1}},
        "missions": {"energy": 4, "cell_size": 64},
        "threads": 1,
        "output": {"dir": str(tmp_path / "run")},
        **changes,
    }
    service, store = prepare(
        config, state=tmp_path / "state", registry=Registry(pm, provided), limits=limits
    )
    sock = bind("127.0.0.1", 0)
    server = uvicorn.Server(
        uvicorn.Config(create_app(service), log_level="critical", lifespan="off")
    )
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}", service
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        service.close()
        store.unlock()
        sock.close()


@pytest.fixture
def geo_server(tmp_path):
    with thread_server(tmp_path) as served:
        yield served


def test_homes_and_waypoints_in_the_worlds_crs(geo_server):
    url, service = geo_server
    survey, grid = service.world.survey, service.grid
    with httpx.Client(base_url=url, timeout=60) as client:
        session = client.post("/sessions").json()
        assert session["crs"] == "EPSG:32633" and session["transform"] == list(TRANSFORM)
        sid = session["session"]
        # The centre of cell (row 1, col 2): pixel (x 160, y 96) -> (400080, 4999952).
        opened = client.post(f"/sessions/{sid}/missions", json={"home_xy": [400081.0, 4999950.0]})
        assert opened.status_code == 201, opened.text
        assert opened.json()["home"] == [1, 2]
        assert opened.json()["home_xy"] == [400080.0, 4999952.0]
        answer = client.post(
            f"/sessions/{sid}/missions/1/images", content=npy_bytes(grid.cell_image(survey, (1, 2)))
        ).json()
        r, c = answer["next"]
        assert answer["next_xy"] == [
            400000.0 + 0.5 * 64 * (c + 0.5),
            5000000.0 - 0.5 * 64 * (r + 0.5),
        ]
        outside = client.post(f"/sessions/{sid}/missions", json={"home_xy": [0.0, 0.0]})
        assert outside.status_code == 409  # mission 1 is still open
        view = client.get(f"/sessions/{sid}/missions/1").json()
        assert view["at_xy"] == answer["next_xy"]
        # The drone turns back early: only the cell it imaged is collected.
        ended = client.post(f"/sessions/{sid}/missions/1/end", json={"abort": True}).json()
        assert ended["state"] == "aborted" and ended["collected"] == [[1, 2]]
        outside = client.post(f"/sessions/{sid}/missions", json={"home_xy": [0.0, 0.0]})
        assert outside.status_code == 422 and "outside the 4 x 4 grid" in outside.json()["error"]


def test_a_planner_breaking_a_rule_fails_the_mission_in_one_line(tmp_path):
    with thread_server(tmp_path, planner={"name": "leaper"}) as (url, service):
        survey, grid = service.world.survey, service.grid
        with httpx.Client(base_url=url, timeout=60) as client:
            sid = client.post("/sessions").json()["session"]
            images = f"/sessions/{sid}/missions/1/images"
            assert (
                client.post(f"/sessions/{sid}/missions", json={"home": [1, 1]}).status_code == 201
            )
            first = client.post(images, content=npy_bytes(grid.cell_image(survey, (1, 1))))
            assert first.json()["next"] == [1, 2]
            second = client.post(images, content=npy_bytes(grid.cell_image(survey, (1, 2))))
            assert second.status_code == 500
            assert second.json() == {
                "error": "planner plugin 'leaper' (distribution 'serve-test'): "
                "jumped: (1, 2) -> (3, 2) is not a 4-neighbour move"
            }
            again = client.post(images, content=npy_bytes(grid.cell_image(survey, (1, 2))))
            assert again.status_code == 409 and "failed (planner plugin 'leaper'" in again.text
            assert client.post(f"/sessions/{sid}/missions/1/end").status_code == 409
            ended = client.post(f"/sessions/{sid}/missions/1/end", json={"abort": True}).json()
            assert ended["state"] == "aborted" and ended["collected"] == [[1, 1]]
            assert client.get("/health").json()["ok"] is True
