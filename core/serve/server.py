"""``novelmap serve``: the checks of ``novelmap run``, then the HTTP server on one socket.

Stopping (SIGTERM, SIGINT): uvicorn stops accepting and finishes the requests
in flight; then the retrain worker is stopped and waited for
(``Service.close``: a retrain stops at its next safe point, or commits if it
gets there first), and only then is the state directory unlocked and the
process allowed to exit, with code 0. A second SIGTERM or SIGINT while it
waits ends the process at once (exit code 128 + the signal's number); the
state stays consistent, since every commit is an atomic rename.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from novelmap.config import load_config
from novelmap.errors import UserError
from novelmap.mission.build import build_components, load_world
from novelmap.preflight import preflight
from novelmap.registry import Registry, get_registry
from novelmap.serve.codec import Limits
from novelmap.serve.store import StateStore
from novelmap.version import __version__

LOOPBACK = ("127.0.0.1", "::1", "localhost")


#: ``--log-level``'s choices, most verbose first.
LOG_LEVELS = ("debug", "info", "warning", "error")
log = logging.getLogger("novelmap.serve")


def _log_to_stderr(level: str) -> logging.Handler:
    """The service's log on stderr at ``level``, each line ``novelmap: ...``."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("novelmap: %(message)s"))
    log.addHandler(handler)
    log.setLevel(level.upper())
    log.propagate = False
    return handler


def default_state_dir(output_dir: str) -> str:
    return f"{output_dir.rstrip('/')}-serve"


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on ``host:port`` (port 0: a free one); ``UserError`` if refused."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP explicitly: asyncio turns Nagle's algorithm off only on sockets that
    # say so, and with it on, a keep-alive answer waits ~40 ms for the client's delayed ACK.
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # inherited by accepted ones
        sock.bind((host, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise UserError(
            f"--host {host} --port {port}: cannot listen there ({exc.strerror})"
        ) from None
    except (OverflowError, socket.gaierror) as exc:
        sock.close()
        raise UserError(
            f"--host {host} --port {port}: not an address to listen on ({exc})"
        ) from None
    return sock


class Stopped(Exception):
    """SIGTERM: stop the server and return normally."""


def _stop(signum: int, frame: Any) -> None:
    raise Stopped


def stop_background(service: Any) -> None:
    """Stop the service's retrain worker and wait for it; in the main thread, a second
    SIGINT or SIGTERM meanwhile ends the process at once (``os._exit(128 + signum)``)."""
    handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():

        def at_once(signum: int, frame: Any) -> None:
            print(
                f"novelmap: {signal.Signals(signum).name} again: stopped at once; an unfinished "
                "retrain runs again when the service is started on this state",
                file=sys.stderr,
                flush=True,
            )
            os._exit(128 + signum)

        handlers = {sig: signal.signal(sig, at_once) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        sid = service.retraining()
        if sid is not None:
            print(
                f"novelmap: stopping: waiting for the retrain of session {sid} to reach a safe "
                "point (a second Ctrl-C or SIGTERM stops at once)",
                file=sys.stderr,
                flush=True,
            )
        service.close()
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


def prepare(
    config: Any,
    overrides: list[str] | tuple[str, ...] = (),
    state: str | Path | None = None,
    registry: Registry | None = None,
    before_claim: Callable[[], None] | None = None,
    limits: Limits | None = None,
):
    """Everything before the server listens: config, pre-flight, state directory, world.

    Returns ``(service, store)``; the store is locked. Raises ``UserError``
    (exit 2) or ``PluginError`` (exit 3) with nothing written on failure.
    ``before_claim`` runs once the config has passed its checks, before the
    state directory is created (``run_service`` binds its socket there).
    ``limits``: the body and decoding limits (default ``Limits()``, docs/serve.md).
    """
    from novelmap.serve.sessions import Service

    registry = registry or get_registry()
    cfg = load_config(config, overrides, registry)
    if cfg.missions.overview is not None:
        raise UserError(
            "missions.overview: the planner service flies at one altitude only; "
            "leave the overview out of a config for `novelmap serve`"
        )
    plan = preflight(cfg, registry)
    root = Path(state) if state is not None else Path(default_state_dir(cfg.output.dir))
    store = StateStore(root)
    store.check_claimable()
    if before_claim is not None:
        before_claim()
    created = not root.exists()
    store.claim()
    try:
        store.lock()
        try:
            if cfg.threads:
                import torch

                torch.set_num_threads(cfg.threads)  # for the service's lifetime
            world = load_world(cfg, registry, plan)
            # A plugin that cannot even be built is found now, not at the first session.
            build_components(cfg, registry, plan, world=world)
            store.begin(cfg.to_dict(), cfg.config_hash(), __version__)
            service = Service(cfg, registry, plan, world, store, limits)
        except BaseException:
            store.unlock()
            raise
    except BaseException:
        if created:
            store.unclaim()
        raise
    return service, store


def run_service(
    config: Any,
    *,
    overrides: list[str] | tuple[str, ...] = (),
    host: str = "127.0.0.1",
    port: int = 8000,
    state: str | Path | None = None,
    registry: Registry | None = None,
    log_level: str = "info",
    announce: Callable[[str], None] | None = None,
    limits: Limits | None = None,
) -> None:
    """Check, then serve until SIGINT/SIGTERM; sessions stay in the state directory.

    ``log_level`` (``LOG_LEVELS``): ``info`` logs a line at start, one per
    request (``novelmap.serve.app.AccessLog``) and one at shutdown, on stderr;
    ``warning`` and ``error`` only problems; ``debug`` uvicorn's own lines too.
    Returns once the retrain worker has stopped (see the module's docstring).
    """
    if log_level not in LOG_LEVELS:
        raise UserError(f"--log-level: expected one of {', '.join(LOG_LEVELS)}, got {log_level!r}")
    import uvicorn

    from novelmap.serve.app import create_app

    sockets: list[socket.socket] = []
    try:
        service, store = prepare(
            config, overrides, state, registry, lambda: sockets.append(bind(host, port)), limits
        )
    except BaseException:
        for sock in sockets:
            sock.close()
        raise
    sock = sockets[0]
    handler = _log_to_stderr(log_level)
    try:
        bound = sock.getsockname()
        url_host = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
        say = announce or (lambda text: print(text, flush=True))

        def started() -> None:  # uvicorn handles SIGINT and SIGTERM from here on
            say(f"novelmap: serving on http://{url_host}:{bound[1]} (state in {store.root})")
            cfg = service.config
            log.info(
                "started (pid %d): world %s, planner %s, novelty %s, %d sessions, "
                "config hash %s, novelmap %s",
                os.getpid(),
                cfg.world.name,
                cfg.planner.name,
                cfg.novelty.name,
                len(service.sessions),
                cfg.config_hash(),
                __version__,
            )
            if host not in LOOPBACK:
                print(
                    f"novelmap: warning: listening on {host}: the API has no authentication; "
                    "anyone who reaches this port can fly your sessions",
                    file=sys.stderr,
                )

        app = create_app(service, on_startup=started)
        server = uvicorn.Server(
            uvicorn.Config(
                app,
                # uvicorn's own lines ("Started server process", ...) only when debugging.
                log_level="debug" if log_level == "debug" else "warning",
                access_log=False,
                lifespan="on",
            )
        )
        app.state.should_exit = lambda: server.should_exit  # live pages' streams end then
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGTERM, _stop) if main else None
        try:
            server.run(sockets=[sock])
        except Stopped:
            pass
        finally:
            if main:
                signal.signal(signal.SIGTERM, previous)
    finally:
        try:
            stop_background(service)  # never exit while the worker runs (torch aborts)
        finally:
            store.unlock()
            sock.close()
            log.info("stopped: %d sessions stay in %s", len(service.sessions), store.root)
            log.removeHandler(handler)
