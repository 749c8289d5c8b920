"""A lost answer reposted: the same image for the same step gets the same answer (docs/serve.md).

The service runs in a thread on 127.0.0.1 (``test_serve_thread.thread_server``);
it is stopped and started again on the same state directory to check that the
stored answer survives a restart.
"""

from __future__ import annotations

import httpx
import numpy as np
from test_serve_thread import thread_server

from novelmap.serve.codec import npy_bytes

STEP_KEYS = ("mission", "step", "cell", "next", "next_xy", "energy_left", "done", "novelty")


def _same_step(first: dict, again: dict) -> None:
    assert {k: again[k] for k in STEP_KEYS} == {k: first[k] for k in STEP_KEYS}
    assert first["repeated"] is False and again["repeated"] is True
    assert set(again["seconds"]) == {"decode", "score", "plan", "commit"}


def test_a_reposted_image_gets_the_same_answer_and_the_mission_waits(tmp_path):
    with thread_server(tmp_path) as (url, service):
        survey, grid = service.world.survey, service.grid

        def image(cell) -> bytes:
            return npy_bytes(grid.cell_image(survey, tuple(cell)))

        with httpx.Client(base_url=url, timeout=60) as client:
            sid = client.post("/sessions").json()["session"]
            missions = f"/sessions/{sid}/missions"
            assert client.post(missions, json={"home": [1, 1]}).status_code == 201
            images = f"{missions}/1/images"
            first = client.post(images, content=image([1, 1])).json()
            assert first["step"] == 1 and first["next"] is not None
            # The same bytes, with and without the cell: the same answer, nothing advances.
            _same_step(first, client.post(images, content=image([1, 1])).json())
            again = client.post(images, content=image([1, 1]), params={"row": 1, "col": 1})
            _same_step(first, again.json())
            view = client.get(f"{missions}/1").json()
            assert view["steps"] == 1 and view["at"] == first["next"]
            # The answered step's cell with other bytes: refused, one line, nothing changes.
            other = npy_bytes(np.zeros(service.image_shape, np.float32))
            refused = client.post(images, content=other, params={"row": 1, "col": 1})
            assert refused.status_code == 409
            assert refused.json() == {
                "error": f"step 1 of mission 1 (cell [1, 1]) was answered already, for an "
                "image with other bytes (a lost answer is asked again with the same image); "
                f"mission 1 waits for the image at {first['next']}"
            }
            assert client.get(f"{missions}/1").json() == view
    # Restarted on the same state: the stored answer is still the answer.
    with (
        thread_server(tmp_path) as (url, _),
        httpx.Client(base_url=url, timeout=60) as client,
    ):
        _same_step(first, client.post(images, content=image([1, 1])).json())
        cell, answers = first["next"], [first]
        for _ in range(8):  # energy 4: the mission is over within 5 images
            answers.append(client.post(images, content=image(cell)).json())
            assert answers[-1]["repeated"] is False and answers[-1]["cell"] == cell
            if answers[-1]["done"]:
                break
            cell = answers[-1]["next"]
        last = answers[-1]
        assert last["done"] and [a["step"] for a in answers] == list(range(1, len(answers) + 1))
        # The last answer again, once the mission is over and once it has ended.
        _same_step(last, client.post(images, content=image(cell)).json())
        assert client.post(f"{missions}/1/end").json()["state"] == "ended"
        _same_step(last, client.post(images, content=image(cell)).json())
        # An earlier step's image is not the last step's: refused as after any end.
        earlier = next(a["cell"] for a in answers if a["cell"] != last["cell"])
        late = client.post(images, content=image(earlier))
        assert late.status_code == 409 and "has ended" in late.json()["error"]
