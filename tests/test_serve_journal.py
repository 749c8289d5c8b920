"""The service's step journal (``novelmap.serve.journal``): one fsync per step, and what a
kill leaves is read back (docs/serve.md, "Persistence and restarts")."""

from __future__ import annotations

import json
import os
import signal

import httpx
import numpy as np
import pytest
from test_serve import TINY, Server, _ok
from test_serve_shutdown import _site
from test_serve_thread import thread_server

from novelmap.errors import DamagedRunError
from novelmap.rundir.results import CRASH_ENV
from novelmap.serve.codec import npy_bytes
from novelmap.serve.journal import Journal
from novelmap.serve.store import JOURNAL, SESSION, StateStore

STEP_KEYS = ("mission", "step", "cell", "next", "next_xy", "energy_left", "done", "novelty")


def _damaged(problem: str) -> DamagedRunError:
    return DamagedRunError(f"journal: {problem}")


def _heat(k: int) -> np.ndarray:
    return np.arange(64, dtype=np.float32).reshape(8, 8) + k


def _three_records(path) -> list[int]:
    """Three records with an 8 x 8 heatmap each; the file's size after each."""
    journal, sizes = Journal(path, _damaged), []
    for k in range(3):
        journal.append({"step": k}, {f"missions/001/heat/{k:04d}.npy": _heat(k)})
        sizes.append(path.stat().st_size)
    journal.close()
    return sizes


def test_a_torn_last_record_is_cut_off_wherever_the_write_stopped(tmp_path):
    path = tmp_path / "journal.log"
    sizes = _three_records(path)
    whole = path.read_bytes()
    for cut in range(sizes[1], sizes[2]):  # every length the last write can have left
        path.write_bytes(whole[:cut])
        journal = Journal(path, _damaged)
        assert [h["step"] for h in journal.load(0)] == [0, 1], cut
        assert path.stat().st_size == sizes[1] and journal.seq == 2
        assert np.array_equal(journal.array("missions/001/heat/0001.npy"), _heat(1))
        assert journal.array("missions/001/heat/0002.npy") is None
        journal.close()
    # Appends go on after the last good record.
    journal = Journal(path, _damaged)
    journal.load(0)
    assert journal.append({"step": 9}, {}) == 3
    assert [h["step"] for h in Journal(path, _damaged).load(1)] == [1, 9]


def test_a_last_record_whose_bytes_did_not_reach_the_disk_is_cut_off(tmp_path):
    path = tmp_path / "journal.log"
    sizes = _three_records(path)
    data = bytearray(path.read_bytes())
    data[sizes[2] - 10 : sizes[2]] = bytes(10)  # the length was written, the data not
    path.write_bytes(bytes(data))
    assert [h["step"] for h in Journal(path, _damaged).load(0)] == [0, 1]
    assert path.stat().st_size == sizes[1]


def test_a_damaged_record_with_records_after_it_is_refused_in_one_line(tmp_path):
    path = tmp_path / "journal.log"
    sizes = _three_records(path)
    data = bytearray(path.read_bytes())
    data[sizes[0] + 20] ^= 0xFF  # inside record 2's payload
    path.write_bytes(bytes(data))
    with pytest.raises(DamagedRunError, match=f"record at byte {sizes[0]} is damaged"):
        Journal(path, _damaged).load(0)
    assert path.read_bytes() == bytes(data)  # nothing cut off


def test_the_store_reads_the_snapshot_and_the_steps_after_it_then_compacts(tmp_path):
    store = StateStore(tmp_path / "state")
    store.claim()
    sid = "abc123"
    store.session_dir(sid).mkdir(parents=True)
    store.commit_session(sid, {"session": sid})
    image = np.random.default_rng(0).random((4, 4, 3), dtype=np.float32)
    store.commit_step(
        sid, {"k": 1}, {"images/0_1.npy": image, "missions/001/heat/0000.npy": _heat(0)}
    )
    store.commit_step(sid, {"k": 2}, {"missions/001/heat/0001.npy": _heat(1)})
    with pytest.raises(ValueError, match="not an array a journal holds"):
        store.commit_step(sid, {}, {"../elsewhere.npy": image})
    # A fresh store (a restart): the snapshot and both steps, the arrays from the journal.
    again = StateStore(tmp_path / "state")
    data = again.read_session(sid)
    steps = again.read_steps(sid, data)
    assert data == {"session": sid, "journal_seq": 0}
    assert [(s["k"], s["seq"]) for s in steps] == [(1, 1), (2, 2)]
    assert np.array_equal(again.read_array(sid, "images/0_1.npy"), image)
    assert not (again.session_dir(sid) / "images").exists()
    # A snapshot that holds both steps, not compacted: nothing to replay, arrays still read.
    again.commit_session(sid, {"session": sid, "steps": 2})
    assert json.loads((again.session_dir(sid) / SESSION).read_text())["journal_seq"] == 2
    third = StateStore(tmp_path / "state")
    assert third.read_steps(sid, third.read_session(sid)) == []
    assert np.array_equal(third.read_array(sid, "missions/001/heat/0001.npy"), _heat(1))
    # Settled (as when a service opens the directory): arrays in their files, journal empty.
    third.settle(sid, {"session": sid, "steps": 2})
    assert (third.session_dir(sid) / JOURNAL).stat().st_size == 0
    assert np.array_equal(np.load(third.session_dir(sid) / "images/0_1.npy"), image)
    fourth = StateStore(tmp_path / "state")
    assert fourth.read_session(sid) == {"session": sid, "steps": 2, "journal_seq": 2}
    assert fourth.read_steps(sid, fourth.read_session(sid)) == []
    assert np.array_equal(fourth.read_array(sid, "missions/001/heat/0000.npy"), _heat(0))
    fourth.commit_step(sid, {"k": 3}, {})
    fifth = StateStore(tmp_path / "state")
    assert [s["seq"] for s in fifth.read_steps(sid, fifth.read_session(sid))] == [3]


def test_a_step_is_committed_with_one_fsync(tmp_path, monkeypatch):
    syncs = []
    for name in ("fsync", "fdatasync"):
        real = getattr(os, name)
        monkeypatch.setattr(
            os, name, lambda fd, real=real, name=name: (syncs.append(name), real(fd))
        )
    with (
        thread_server(tmp_path) as (url, service),
        httpx.Client(base_url=url, timeout=60) as client,
    ):
        survey, grid = service.world.survey, service.grid
        sid = _ok(client.post("/sessions"), 201)["session"]
        cell = _ok(client.post(f"/sessions/{sid}/missions", json={"home": [1, 1]}), 201)["next"]
        counts = []
        for _ in range(3):
            syncs.clear()
            answer = _ok(
                client.post(
                    f"/sessions/{sid}/missions/1/images",
                    content=npy_bytes(grid.cell_image(survey, cell)),
                )
            )
            counts.append(len(syncs))
            cell = answer["next"]
        assert counts == [2, 1, 1]  # the first also creates journal.log (its folder's fsync)
        assert answer["step"] == 3 and _ok(client.get(f"/sessions/{sid}/missions/1"))["steps"] == 3


def _post(client, sid, site, cell) -> httpx.Response:
    body = npy_bytes(site["grid"].cell_image(site["world"].survey, cell))
    return client.post(f"/sessions/{sid}/missions/1/images", content=body)


def _fly(client, sid, site, cell, count) -> list[dict]:
    """Post the images of at most ``count`` steps of mission 1 from ``cell``; the answers."""
    answers = []
    for _ in range(count):
        answers.append(_ok(_post(client, sid, site, cell)))
        if answers[-1]["done"]:
            break
        cell = answers[-1]["next"]
    return answers


def _killed(server, client, sid, site, cell) -> None:
    """The step at ``cell`` kills the server (a crash point): no answer comes back."""
    with pytest.raises(httpx.TransportError):
        _post(client, sid, site, cell)
    assert server.proc.wait(timeout=60) == -signal.SIGKILL
    server.proc.stdout.close()
    server.proc = None


@pytest.mark.slow
def test_a_kill_inside_a_steps_commit_loses_no_answered_step(tmp_path, monkeypatch):
    """SIGKILL with half a record written, and with the record written but not synced:
    every answered step survives, and the session answers what an uninterrupted one
    answers (the torn step scored anew; the unsynced one, kept by the page cache, as a
    repost of its stored answer)."""
    config, site = _site(tmp_path, TINY)
    server = Server(config, tmp_path / "state", tmp_path / "server.log")
    try:
        monkeypatch.setenv(CRASH_ENV, "journal-torn:3")  # a session's third record
        server.start()
        with server.client() as client:
            sid = _ok(client.post("/sessions"), 201)["session"]
            _ok(client.post(f"/sessions/{sid}/missions", json={"home": [1, 1]}), 201)
            answers = _fly(client, sid, site, [1, 1], 2)
            _killed(server, client, sid, site, answers[-1]["next"])
        monkeypatch.setenv(CRASH_ENV, "journal-unsynced:5")
        server.start()
        with server.client() as client:
            view = _ok(client.get(f"/sessions/{sid}/missions/1"))
            assert view["steps"] == 2 and view["at"] == answers[-1]["next"]
            answers += _fly(client, sid, site, view["at"], 2)
            _killed(server, client, sid, site, answers[-1]["next"])
        monkeypatch.delenv(CRASH_ENV)
        server.start()
        with server.client() as client:
            answers += _fly(client, sid, site, answers[-1]["next"], 20)
            ended = _ok(client.post(f"/sessions/{sid}/missions/1/end"))
            # The same mission, uninterrupted, in another session of the same service.
            ref = _ok(client.post("/sessions"), 201)["session"]
            _ok(client.post(f"/sessions/{ref}/missions", json={"home": [1, 1]}), 201)
            reference = _fly(client, ref, site, [1, 1], 20)
            ref_ended = _ok(client.post(f"/sessions/{ref}/missions/1/end"))
        assert server.stop() == 0
    finally:
        if server.proc is not None:
            server.stop(kill=True)
    assert [a["repeated"] for a in answers] == [False] * 4 + [True] + [False] * (len(answers) - 5)
    assert [a["step"] for a in answers] == list(range(1, len(answers) + 1))
    assert [{k: a[k] for k in STEP_KEYS} for a in answers] == [
        {k: a[k] for k in STEP_KEYS} for a in reference
    ]
    assert answers[-1]["done"] and len(answers) > 5
    assert ended["path"] == ref_ended["path"] and ended["collected"] == ref_ended["collected"]
    assert "Traceback" not in server.log_text()


def test_a_state_written_before_the_journal_reads_as_a_compacted_one(tmp_path):
    store = StateStore(tmp_path / "state")
    store.claim()
    sid = "old123"
    store.session_dir(sid).mkdir(parents=True)
    (store.session_dir(sid) / SESSION).write_text(json.dumps({"session": sid}))
    store.write_array(sid, "images/2_3.npy", _heat(5))
    snapshot = store.read_session(sid)
    assert store.read_steps(sid, snapshot) == [] and snapshot == {"session": sid}
    assert np.array_equal(store.read_array(sid, "images/2_3.npy"), _heat(5))
    store.commit_step(sid, {"k": 1}, {})  # its first record follows a snapshot of 0 records
    assert [s["seq"] for s in store.read_steps(sid, store.read_session(sid))] == [1]
