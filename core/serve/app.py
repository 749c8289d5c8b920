"""The HTTP API of the planner service (FastAPI); the routes are documented in docs/serve.md.

Every error is ``{"error": "one line"}``: 400 (a body that does not decode),
404 (unknown session, mission or route), 409 (the request does not fit the
session's state: a mission still open, an image after the mission ended,
labels for a cell that was not collected, a retrain running), 413 (a body over
``MAX_BODY``), 415 (a body in no known format), 422 (a body or parameter that
decodes but is wrong: an image of the wrong shape, labels outside the class
ids, a home outside the grid); 500 when a plugin broke its contract or
novelmap has a bug (the traceback goes to the server's log, never to the client).
"""

from __future__ import annotations

import contextlib
import sys
import traceback
from collections.abc import AsyncIterator, Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

import novelmap
from novelmap.errors import DamagedRunError, PluginError, UserError
from novelmap.plugin_checks import one_line
from novelmap.serve.codec import decode_array, decode_label_bundle
from novelmap.serve.errors import ApiError
from novelmap.serve.sessions import Service

#: Largest request body accepted, in bytes.
MAX_BODY = 256 * 2**20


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
    return f"{loc}: {first.get('msg', 'invalid')}{more}"


async def _body(request: Request) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > MAX_BODY:
        raise ApiError(413, f"the body is {int(declared)} bytes; at most {MAX_BODY} are accepted")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > MAX_BODY:
            raise ApiError(413, f"the body is over {MAX_BODY} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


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
        version=novelmap.__version__,
        description="Next waypoints from a drone's images; see docs/serve.md.",
        lifespan=lifespan,
    )
    app.state.service = service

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
    @app.get("/")
    def info() -> dict[str, Any]:
        return service.info()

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
        array = decode_array(await _body(request), f"labels of cell {[row, col]}")
        return await run_in_threadpool(session.put_labels, {(row, col): array})

    @app.post("/sessions/{sid}/labels")
    async def post_labels(sid: str, request: Request) -> dict[str, Any]:
        session = service.session(sid)
        arrays = decode_label_bundle(await _body(request))
        return await run_in_threadpool(session.put_labels, arrays)

    @app.post("/sessions/{sid}/retrain", status_code=202)
    def retrain(sid: str) -> dict[str, Any]:
        return service.session(sid).request_retrain()

    @app.get("/sessions/{sid}/retrain")
    def retrain_status(sid: str) -> dict[str, Any]:
        return service.session(sid).retrain_status()

    return app
