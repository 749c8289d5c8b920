"""Hostile bodies against the real service: limited while they arrive, checked from their headers.

The service runs as in ``test_serve_thread`` (uvicorn on 127.0.0.1, a free
port, in a thread of this process) with small limits, so that a body just
over them is cheap to send: JSON bodies 4096 bytes, image and label bodies
512 KiB, what one body decodes to 1 MiB. Every refusal must be the
service's one-line ``{"error": ...}`` with the documented status, and must
leave the session's files exactly as they were.
"""

from __future__ import annotations

import io
import json
import socket
import struct
import zipfile
import zlib
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest
from test_serve import _ok, _refused
from test_serve_thread import thread_server

from novelmap.serve.codec import Limits, npy_bytes, npz_bytes

LIMITS = Limits(json=4096, upload=512 * 1024, decoded=2**20)
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with thread_server(tmp_path_factory.mktemp("limits"), limits=LIMITS) as (url, service):
        yield url, service


@pytest.fixture
def client(served):
    with httpx.Client(base_url=served[0], timeout=60) as api:
        yield api


def _files(service, sid: str) -> dict[str, bytes]:
    """Every file of the session, by path: what a refusal must leave unchanged."""
    root = service.store.session_dir(sid)
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _flying(client) -> tuple[str, str]:
    """A new session with mission 1 open at cell (1, 1); its images route."""
    sid = _ok(client.post("/sessions"), 201)["session"]
    _ok(client.post(f"/sessions/{sid}/missions", json={"home": [1, 1]}), 201)
    return sid, f"/sessions/{sid}/missions/1/images"


# -- hostile files, written by hand ----------------------------------------------------------
def npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    """A ``.npy`` file's magic and header (format 1.0) claiming ``shape``, without the data."""
    header = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}"
    header = header.ljust(117) + "\n"  # magic (6) + version (2) + length (2) + 118: 128 bytes
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1")


def png(width: int, height: int, depth: int = 8, colour: int = 2) -> bytes:
    """A PNG whose IHDR chunk claims ``width`` x ``height`` px, with a token IDAT."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data)
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(bytes(64)))
        + chunk(b"IEND", b"")
    )


def tiff(width: int, height: int) -> bytes:
    """A little-endian TIFF whose one IFD claims a ``width`` x ``height`` 8-bit grey strip."""
    tags = [
        (256, 4, 1, width),  # ImageWidth
        (257, 4, 1, height),  # ImageLength
        (258, 3, 1, 8),  # BitsPerSample
        (259, 3, 1, 1),  # Compression: none
        (262, 3, 1, 1),  # PhotometricInterpretation: black is zero
        (273, 4, 1, 8),  # StripOffsets
        (277, 3, 1, 1),  # SamplesPerPixel
        (278, 4, 1, height),  # RowsPerStrip
        (279, 4, 1, width * height),  # StripByteCounts
    ]
    ifd = struct.pack("<H", len(tags)) + b"".join(struct.pack("<HHII", *t) for t in tags)
    return b"II*\x00" + struct.pack("<I", 8) + ifd + struct.pack("<I", 0)


def npz(members: dict[str, bytes]) -> bytes:
    """A deflated zip of these members (``numpy.savez_compressed``'s layout)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def _raw(url: str, head: bytes, parts: list[bytes]) -> tuple[int, dict]:
    """Send a request's head and these parts of its body, never its end; the answer."""
    split = urlsplit(url)
    with socket.create_connection((split.hostname, split.port), timeout=20) as sock:
        sock.sendall(head)
        for part in parts:
            sock.sendall(part)
        data = b""
        while b"\r\n\r\n" not in data:
            received = sock.recv(65536)
            assert received, f"the connection closed before an answer: {data!r}"
            data += received
        head_bytes, _, body = data.partition(b"\r\n\r\n")
        lines = head_bytes.decode("latin1").split("\r\n")
        length = next(
            int(line.split(":")[1]) for line in lines if line.lower().startswith("content-length")
        )
        while len(body) < length:
            received = sock.recv(65536)
            assert received, "the connection closed in the middle of the answer"
            body += received
    return int(lines[0].split()[1]), json.loads(body)


# -- 1. every body is limited while it arrives -----------------------------------------------------
def test_a_json_body_just_over_its_limit_is_413_on_every_route(served, client):
    url, service = served
    sid, _ = _flying(client)
    end = f"/sessions/{sid}/missions/1/end"
    before = _files(service, sid)
    at_limit = b'{"abort": false}'.ljust(LIMITS.json)
    # At the limit the body is read and answered: the mission is flying.
    _refused(client.post(end, content=at_limit, headers=JSON), 409, "abort")
    # One byte over, with its Content-Length: refused before it is read.
    _refused(
        client.post(end, content=at_limit + b" ", headers=JSON),
        413,
        f"POST {end}: the body is 4097 bytes (Content-Length)",
        "JSON request bodies are at most 4096 bytes",
    )
    # One byte over, chunked (no Content-Length): refused as it arrives.
    _refused(
        client.post(end, content=iter([at_limit, b" "]), headers=JSON),
        413,
        f"POST {end}: the body is over 4096 bytes, the limit of JSON request bodies",
    )
    # Routes that take no body, a known one and an unknown one, are limited alike.
    for method, path in (("POST", "/sessions"), ("GET", "/health"), ("PUT", "/no/such/route")):
        _refused(
            client.request(method, path, content=iter([at_limit, b" "])),
            413,
            f"{method} {path}: the body is over 4096 bytes",
        )
    assert _files(service, sid) == before
    view = _ok(client.get(f"/sessions/{sid}/missions/1"))
    assert view["state"] == "flying" and view["steps"] == 0


def test_an_image_or_labels_body_just_over_the_upload_limit_is_413(served, client):
    url, service = served
    sid, images = _flying(client)
    before = _files(service, sid)
    over = b"\x93NUMPY" + bytes(LIMITS.upload - 5)
    _refused(
        client.post(images, content=over),
        413,
        f"POST {images}: the body is 524289 bytes",
        "image and label bodies are at most 524288 bytes",
    )
    _refused(
        client.put(f"/sessions/{sid}/labels/1/1", content=iter([over[:1000], over[1000:]])),
        413,
        f"PUT /sessions/{sid}/labels/1/1: the body is over 524288 bytes",
    )
    # Under the upload limit but over the JSON one: an image route reads it (and decodes it).
    _refused(client.post(images, content=over[:-1000]), 400, "image: not a readable .npy")
    assert _files(service, sid) == before


@pytest.mark.parametrize("route", ["end", "images"])
def test_the_413_comes_before_the_rest_of_the_body(served, client, route):
    """A 300 MB Content-Length, or a chunked body that passes the limit, is answered
    at once: the client has not sent (and never sends) the rest."""
    url, service = served
    sid, images = _flying(client)
    path = images if route == "images" else f"/sessions/{sid}/missions/1/end"
    limit = LIMITS.upload if route == "images" else LIMITS.json
    request = f"POST {path} HTTP/1.1\r\nHost: test\r\n".encode()
    status, body = _raw(url, request + b"Content-Length: 314572800\r\n\r\n", [b"{"])
    assert status == 413 and "314572800 bytes (Content-Length)" in body["error"], body
    kib = b"400\r\n" + b" " * 1024 + b"\r\n"  # one 1 KiB chunk; no last chunk is ever sent
    parts = [kib] * (limit // 1024 + 1)
    status, body = _raw(url, request + b"Transfer-Encoding: chunked\r\n\r\n", parts)
    assert status == 413 and f"over {limit} bytes" in body["error"], body
    assert set(body) == {"error"}
    assert _ok(client.get(f"/sessions/{sid}/missions/1"))["steps"] == 0


# -- 2. a .npy is checked from its header -----------------------------------------------------------
def test_an_npy_header_claiming_a_huge_array_is_refused_before_it_is_allocated(served, client):
    url, service = served
    survey, grid = service.world.survey, service.grid
    sid, images = _flying(client)
    before = _files(service, sid)
    huge = npy_header((10**6, 10**6, 3))
    assert len(huge) == 128  # and no data: a MemoryError, once
    _refused(
        client.post(images, content=huge),
        413,
        "image: the .npy header says (1000000, 1000000, 3) float64, 24000000000000 bytes "
        "decoded; at most 1 MiB (1048576 bytes) are accepted",
    )
    # A small array of the wrong shape, or dtype: 422 from the header, before any data.
    _refused(
        client.post(images, content=npy_header((32, 32, 3))), 422, "(32, 32, 3)", "(64, 64, 3)"
    )
    _refused(client.post(images, content=npy_header((64, 64, 3), "<i4")), 422, "dtype int32")
    # The right header, but the data is not there.
    _refused(client.post(images, content=npy_header((64, 64, 3))), 400, "truncated", "98304 bytes")
    _refused(
        client.put(f"/sessions/{sid}/labels/1/1", content=npy_header((10**6, 10**6), "<i8")),
        413,
        "labels of cell [1, 1]: the .npy header says (1000000, 1000000) int64",
    )
    _refused(
        client.put(f"/sessions/{sid}/labels/1/1", content=npy_header((64, 65), "<i8")),
        422,
        "labels of cell [1, 1]: shape (64, 65); expected (64, 64) class ids of one cell",
    )
    assert _files(service, sid) == before
    # The service goes on: the right image is taken (a Fortran-ordered one, as numpy reads it).
    image = np.asfortranarray(grid.cell_image(survey, (1, 1)))
    answer = _ok(client.post(images, content=npy_bytes(image)))
    assert answer["step"] == 1
    stored = service.store.read_array(sid, "images/1_1.npy")
    assert np.array_equal(stored, grid.cell_image(survey, (1, 1)))


# -- 3. a PNG by its IHDR chunk, a TIFF by its tags, a .npz by its directory and members ---------
def test_a_png_or_tiff_whose_header_claims_a_huge_image_is_refused_before_decoding(served, client):
    url, service = served
    sid, images = _flying(client)
    before = _files(service, sid)
    # 17320 x 17320 RGB: 900 MB decoded, from a file of a few hundred bytes.
    _refused(
        client.post(images, content=png(17320, 17320)),
        413,
        "image: the PNG's header says 17320 x 17320 px, RGB, 8-bit",
        "at most 1 MiB (1048576 bytes)",
    )
    _refused(
        client.put(f"/sessions/{sid}/labels/1/1", content=png(10**5, 10**5, depth=16, colour=0)),
        413,
        "labels of cell [1, 1]: the PNG's header says 100000 x 100000 px, grey, 16-bit",
    )
    # Within the limit but not a cell's size: 422 from the header (its IDAT is no image).
    _refused(
        client.post(images, content=png(200, 200)),
        422,
        "image: shape (200, 200, 3); expected (64, 64, 3)",
        "from the PNG's header",
    )
    _refused(
        client.post(images, content=tiff(50_000, 50_000)),
        413,
        "image: the TIFF's tags say (50000, 50000) uint8, 2500000000 bytes decoded",
    )
    assert _files(service, sid) == before


def test_an_npz_is_refused_from_its_directory_and_headers_before_decompressing(served, client):
    url, service = served
    sid = _ok(client.post("/sessions"), 201)["session"]
    labels = f"/sessions/{sid}/labels"
    before = _files(service, sid)
    cell = np.zeros((64, 64), np.uint8)
    # A member whose .npy header claims 80 GB.
    _refused(
        client.post(labels, content=npz({"0_0.npy": npy_header((10**5, 10**5), "<i8")})),
        413,
        "labels of cell [0, 0]: the .npy header says (100000, 100000) int64",
    )
    # A member that decompresses to 2 MiB, from a body of about 2 KB.
    bomb = npz({"0_0.npy": npy_header((2048, 1024), "|u1") + bytes(2 * 2**20)})
    assert len(bomb) < 5000
    _refused(
        client.post(labels, content=bomb),
        413,
        "labels: the .npz's member '0_0.npy' decompresses to 2097280 bytes",
        "at most 1 MiB",
    )
    # More members than the 4 x 4 grid has cells: refused from the zip's directory.
    many = npz({f"{k}_0.npy": b"" for k in range(100)})
    _refused(client.post(labels, content=many), 413, "labels: the .npz's directory is")
    _refused(
        client.post(labels, content=npz({"2_3.npy": npy_bytes(cell[:, :10])})),
        422,
        "labels of cell [2, 3]: shape (64, 10)",
    )
    assert _files(service, sid) == before
    # A bundle that decodes is read to the end: here it is refused for what it says.
    _refused(client.post(labels, content=npz_bytes({(2, 3): cell})), 409, "not collected")


def test_the_limits_are_the_documented_ones_and_are_checked():
    assert Limits() == Limits(json=2**20, upload=256 * 2**20, decoded=256 * 2**20)
    for bad in (0, -1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="Limits.json: expected a number of bytes >= 1"):
            Limits(json=bad)


def test_a_compressed_tiff_is_refused_before_its_strips_are_inflated(served, client):
    import tifffile

    url, service = served
    sid, images = _flying(client)
    before = _files(service, sid)
    body = io.BytesIO()
    # The cell's own shape, deflated: its tags pass, its strips could inflate without bound.
    tifffile.imwrite(body, np.zeros((64, 64, 3), np.uint8), compression="zlib")
    _refused(
        client.post(images, content=body.getvalue()),
        415,
        "image: a TIFF compressed with ADOBE_DEFLATE; the service decodes only uncompressed TIFF",
    )
    assert _files(service, sid) == before
