"""A JSON route's body that is not JSON is a 400 that says so, whatever its Content-Type
(docs/serve.md, "Errors"); JSON that is not an object is a 422."""

from __future__ import annotations

import httpx
import pytest
from test_serve_thread import thread_server


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with (
        thread_server(tmp_path_factory.mktemp("json")) as (url, _),
        httpx.Client(base_url=url, timeout=60) as client,
    ):
        yield client, client.post("/sessions").json()["session"]


@pytest.mark.parametrize("content_type", [None, "application/json", "text/plain"])
def test_undecodable_json_is_400_with_where_and_why(served, content_type):
    client, sid = served
    headers = {} if content_type is None else {"content-type": content_type}
    answer = client.post(f"/sessions/{sid}/missions", content=b"{home: 1}", headers=headers)
    assert answer.status_code == 400
    assert answer.json() == {
        "error": f"POST /sessions/{sid}/missions: the body is not valid JSON: expecting "
        "property name enclosed in double quotes at offset 1"
    }


def test_json_of_the_wrong_kind_is_422_and_good_json_is_read_whatever_its_type(served):
    client, sid = served
    wrong = client.post(f"/sessions/{sid}/missions", content=b"[1, 2]")
    assert wrong.status_code == 422
    assert wrong.json() == {"error": "the body: expected a JSON object, got list"}
    opened = client.post(
        f"/sessions/{sid}/missions",
        content=b'{"home": [2, 1], "energy": 2}',
        headers={"content-type": "application/x-www-form-urlencoded"},  # what curl -d sends
    )
    assert opened.status_code == 201, opened.text
    assert opened.json()["home"] == [2, 1] and opened.json()["energy"] == 2
