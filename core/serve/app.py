"""The HTTP API of the planner service (FastAPI); the routes are documented in docs/serve.md.

Every error is ``{"error": "one line"}``: 400 (a body that does not decode),
404 (unknown session, mission or route), 409 (the request does not fit the
session's state: a mission still open, an image after the mission ended,
labels for a cell that was not collected, a retrain running), 413 (a body over
its route's limit, or one whose header says it decodes to more than
``Limits.decoded``), 415 (a body in no known format), 422 (a body or parameter
that decodes but is wrong: an image of the wrong shape, labels outside the
class ids, a home outside the grid); 500 when a plugin broke its contract or
novelmap has a bug (the traceback goes to the server's log, never to the client).

Every request's body is counted while it arrives (:class:`BodyLimit`, before
any route or parser sees it): image and label routes (``UPLOAD_ROUTES``) take
``Limits.upload`` bytes, every other route ``Limits.json``. A
``Content-Length`` over the limit is answered 413 before a byte of the body
is read; a body (chunked, say) that passes the limit is answered 413 the
moment it does, and nothing beyond the limit is ever held.
"""

from __future__ import annotations

import contextlib
import logging
import re
import sys
import time
import traceback
from collections.abc import AsyncIterator, Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from novelmap.errors import DamagedRunError, PluginError, UserError
from novelmap.plugin_checks import one_line
from novelmap.serve import live
from novelmap.serve.codec import (
    Limits,
    decode_label_bundle,
    decode_labels,
    labels_expected,
    size_text,
)
from novelmap.serve.errors import ApiError
from novelmap.serve.sessions import Service
from novelmap.version import __version__

#: The routes whose bodies are images or labels (``Limits.upload``); every other
#: route, an unknown one included, takes ``Limits.json``.
UPLOAD_ROUTES = re.compile(r"^/sessions/[^/]+/(missions/[^/]+/images|labels(/[^/]+/[^/]+)?)/?$")


class MissionRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    home: tuple[int, int] | None = Field(
        None, description="home cell [row, col] (default: the config's start of this mission)"
    )
    home_xy: tuple[float, float] | None = Field(
        None, description="home as [x, y] in the world's CRS (georeferenced worlds only)"
    )
    energy: int | None = Field(
        None, ge=1, le=100_000, description="cell moves (default: the config's missions.energy)"
    )


class EndRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    abort: bool = Field(False, description="end a mission that is still flying (or failed)")


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": one_line(message, 500)}, status_code=status)


def _validation_line(exc: RequestValidationError) -> str:
    errors = exc.errors()
    if not errors:
        return "invalid request"
    first = errors[0]
    loc = ".".join(str(p) for p in first.get("loc", ()) if p != "body") or "body"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    if loc == "body" and first.get("type") in ("model_attributes_type", "dict_type"):
        return f"the body: expected a JSON object, got {type(first.get('input')).__name__}"
    return f"{loc}: {first.get('msg', 'invalid')}{more}"


#: The service's log (``novelmap serve --log-level``): access lines at INFO, one per request.
log = logging.getLogger("novelmap.serve")


class AccessLog:
    """ASGI middleware, outermost: one INFO line per request once it is answered,
    ``METHOD PATH STATUS MS ms`` (the path without its query), 413s and 500s included."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not log.isEnabledFor(logging.INFO):
            await self.app(scope, receive, send)
            return
        start, status = time.perf_counter(), 0

        async def logged(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, logged)
        finally:
            ms = (time.perf_counter() - start) * 1000
            path = scope["path"][:200].encode("unicode_escape").decode("ascii")
            log.info("%s %s %s %.1f ms", scope["method"], path, status or "-", ms)


def _json_error(exc: RequestValidationError) -> str | None:
    """What is wrong with a JSON body that does not decode (a 400), else ``None``."""
    for error in exc.errors():
        if error.get("type") == "json_invalid":
            loc = error.get("loc", ())
            why = (error.get("ctx") or {}).get("error") or "JSON decode error"
            at = f" at offset {loc[1]}" if len(loc) > 1 and isinstance(loc[1], int) else ""
            return f"the body is not valid JSON: {why[0].lower()}{why[1:]}{at}"
    return None


class BodyTooLarge(Exception):
    """Raised to the app from ``receive`` once a body passed its limit (the 413 is sent)."""


class BodyLimit:
    """ASGI middleware: a request body over its route's limit is answered 413, counted as
    it arrives (``Content-Length`` first), so no body is ever held beyond the limit.

    An image or labels body (``UPLOAD_ROUTES``) streams to the route, which
    gets :class:`BodyTooLarge` from ``receive`` once the 413 is sent (and whose
    own answer is then dropped). Any other request's body (``Limits.json`` at
    most, 1 MiB by default) is read before the route runs, so a route that never reads its body is
    limited too and no route acts on a request that is then refused.
    """

    def __init__(self, app: ASGIApp, limits: Limits) -> None:
        self.app, self.limits = app, limits

    def limit(self, path: str) -> tuple[int, str, bool]:
        """The limit of ``path``'s bodies, what they are called, and whether they stream."""
        if UPLOAD_ROUTES.match(path):
            return self.limits.upload, "image and label bodies", True
        return self.limits.json, "JSON request bodies", False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit, kind, streams = self.limit(scope["path"])
        where = f"{scope['method']} {scope['path'][:120]}"
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            line = f"{where}: the body is {declared} bytes (Content-Length); {kind} are at most"
            await _refuse(send, f"{line} {size_text(limit)}")
            return
        over = f"{where}: the body is over {size_text(limit)}, the limit of {kind}"
        if not streams:
            await self._read_first(scope, receive, send, limit, over)
            return
        received, refused, started = 0, False, False

        async def counted() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    if not started:
                        refused = True
                        await _refuse(send, over)
                    raise BodyTooLarge
            return message

        async def answer(message: Message) -> None:
            nonlocal started
            if refused:
                return  # the 413 was the answer
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, answer)
        except BodyTooLarge:
            if not refused:
                raise

    async def _read_first(
        self, scope: Scope, receive: Receive, send: Send, limit: int, over: str
    ) -> None:
        """Read the whole body (at most ``limit`` bytes) and only then run the app on it."""
        chunks: list[bytes] = []
        received, more = 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away: there is no one to answer
            chunk = message.get("body", b"")
            received += len(chunk)
            if received > limit:
                await _refuse(send, over)
                return
            chunks.append(chunk)
            more = message.get("more_body", False)
        whole: Message | None = {"type": "http.request", "body": b"".join(chunks)}
        if whole["body"]:
            # A JSON route's body is JSON whatever its Content-Type says (curl -d sends
            # form-encoded): FastAPI parses only application/json, so say that.
            headers = [(k, v) for k, v in scope["headers"] if k != b"content-type"]
            scope = {**scope, "headers": [*headers, (b"content-type", b"application/json")]}

        async def replay() -> Message:
            nonlocal whole
            if whole is not None:
                message, whole = whole, None
                return message
            return await receive()  # after the body: a disconnect, when it comes

        await self.app(scope, replay, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope["headers"]:
        if name == b"content-length":
            return int(value) if value.isdigit() else None
    return None


async def _refuse(send: Send, line: str) -> None:
    body = JSONResponse({"error": one_line(line, 500)}, status_code=413).body
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


async def _body(request: Request) -> bytes:
    """The request's body; ``BodyLimit`` has bounded it while it arrived."""
    return b"".join([chunk async for chunk in request.stream()])


def create_app(service: Service, on_startup: Callable[[], None] | None = None) -> FastAPI:
    """The FastAPI app serving ``service``'s sessions; ``on_startup`` runs once it serves
    (with uvicorn's ``lifespan="on"``)."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if on_startup is not None:
            on_startup()
        yield

    app = FastAPI(
        title="novelmap planner service",
        version=__version__,
        description="Next waypoints from a drone's images; see docs/serve.md.",
        lifespan=lifespan,
    )
    app.state.service = service
    app.add_middleware(BodyLimit, limits=service.limits)
    app.add_middleware(AccessLog)  # added last: the outermost, it sees every answer
    grid = service.grid
    label_shapes = labels_expected(
        grid.cell_size, grid.margin, grid.rows * grid.cols, service.limits.decoded
    )

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return _error(exc.status, exc.message)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else "request refused"
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no such route: {request.method} {request.url.path}"
        elif exc.status_code == 405:
            detail = f"method {request.method} is not allowed on {request.url.path}"
        return _error(exc.status_code, detail)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        undecodable = _json_error(exc)
        if undecodable is not None:
            return _error(400, f"{request.method} {request.url.path[:120]}: {undecodable}")
        return _error(422, _validation_line(exc))

    @app.exception_handler(DamagedRunError)
    async def _damaged(request: Request, exc: DamagedRunError) -> JSONResponse:
        return _error(500, exc.lines[0])

    @app.exception_handler(UserError)
    async def _user_error(request: Request, exc: UserError) -> JSONResponse:
        return _error(422, exc.lines[0])

    @app.exception_handler(PluginError)
    async def _plugin_error(request: Request, exc: PluginError) -> JSONResponse:
        traceback.print_exception(exc, file=sys.stderr)
        return _error(500, str(exc))

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        # Starlette re-raises it after this answer: uvicorn logs the traceback.
        return _error(500, f"internal error (a bug): {type(exc).__name__}: {exc}")

    # -- the service ------------------------------------------------------------------
    @app.get("/", response_model=None)
    def info(request: Request) -> dict[str, Any] | HTMLResponse:
        if "text/html" in request.headers.get("accept", ""):
            return HTMLResponse(live.PAGE)  # a browser: the live mission page
        return service.info()

    # -- the live mission page (novelmap.serve.live) -------------------------------------
    survey: list[bytes] = []

    @app.get("/live", response_class=HTMLResponse)
    def live_page() -> str:
        return live.PAGE

    @app.get("/live/survey.png")
    def live_survey() -> Response:
        if not survey:
            survey.append(live.survey_png(service))
        return Response(survey[0], media_type="image/png")

    @app.get("/live/events")
    async def live_events(request: Request, session: str | None = None) -> StreamingResponse:
        if session is not None:
            service.session(session)  # 404 for an unknown one, before the stream starts

        def stopping() -> bool:
            should_exit = getattr(app.state, "should_exit", None)
            return bool(should_exit is not None and should_exit())

        stream = live.events(service, session, stopping, request.is_disconnected, run_in_threadpool)
        headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
        return StreamingResponse(stream, media_type="text/event-stream", headers=headers)

    @app.get("/live/sessions/{sid}/prediction.png")
    async def live_prediction(sid: str) -> Response:
        session = service.session(sid)
        image = await run_in_threadpool(live.prediction_png, service, session)
        if image is None:
            raise ApiError(404, f"session {sid}: no prediction yet (no model, or no image since)")
        return Response(image, media_type="image/png")

    @app.get("/health")
    def health() -> dict[str, Any]:
        return {"ok": True, "sessions": len(service.sessions)}

    # -- sessions -----------------------------------------------------------------------
    @app.post("/sessions", status_code=201)
    def open_session() -> dict[str, Any]:
        session = service.new_session()
        return {"session": session.sid, **service.info()["world"]}

    @app.get("/sessions")
    def list_sessions() -> dict[str, Any]:
        return {"sessions": sorted(service.sessions)}

    @app.get("/sessions/{sid}")
    def get_session(sid: str) -> dict[str, Any]:
        return service.session(sid).summary()

    # -- missions -----------------------------------------------------------------------
    @app.post("/sessions/{sid}/missions", status_code=201)
    def open_mission(sid: str, body: MissionRequest | None = None) -> dict[str, Any]:
        body = body or MissionRequest()
        return service.session(sid).open_mission(body.home, body.home_xy, body.energy)

    @app.get("/sessions/{sid}/missions/{n}")
    def get_mission(sid: str, n: int) -> dict[str, Any]:
        return service.session(sid).mission_view(n)

    @app.post("/sessions/{sid}/missions/{n}/images")
    async def post_image(
        sid: str, n: int, request: Request, row: int | None = None, col: int | None = None
    ) -> JSONResponse:
        session = service.session(sid)
        if (row is None) != (col is None):
            raise ApiError(422, "give both row and col of the image's cell, or neither")
        data = await _body(request)
        cell = None if row is None else (row, col)
        return JSONResponse(await run_in_threadpool(session.observe, n, data, cell))

    @app.post("/sessions/{sid}/missions/{n}/end")
    def end_mission(sid: str, n: int, body: EndRequest | None = None) -> dict[str, Any]:
        return service.session(sid).end_mission(n, (body or EndRequest()).abort)

    # -- labels and retraining ------------------------------------------------------------
    @app.put("/sessions/{sid}/labels/{row}/{col}")
    async def put_cell_labels(sid: str, row: int, col: int, request: Request) -> dict[str, Any]:
        session = service.session(sid)
        data = await _body(request)

        def put() -> dict[str, Any]:
            array = decode_labels(data, f"labels of cell {[row, col]}", label_shapes)
            return session.put_labels({(row, col): array})

        return await run_in_threadpool(put)

    @app.post("/sessions/{sid}/labels")
    async def post_labels(sid: str, request: Request) -> dict[str, Any]:
        session = service.session(sid)
        data = await _body(request)
        return await run_in_threadpool(
            lambda: session.put_labels(decode_label_bundle(data, label_shapes))
        )

    @app.post("/sessions/{sid}/retrain", status_code=202)
    def retrain(sid: str) -> dict[str, Any]:
        return service.session(sid).request_retrain()

    @app.get("/sessions/{sid}/retrain")
    def retrain_status(sid: str) -> dict[str, Any]:
        return service.session(sid).retrain_status()

    return app
