"""The FastAPI application: `create_app(settings)`; `uavscan serve` runs it under uvicorn."""

from __future__ import annotations

import fcntl
import logging
import math
import os
import re
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.api.deps import AppContext
from service.api.errors import public, public_detail
from service.config import Settings
from service.db import Database
from service.engines import limit_blas_threads
from service.metrics import Metrics
from service.runner import FrameRejected, MissionConflict, MissionManager

log = logging.getLogger(__name__)

DESCRIPTION = """Plans and flies UAV image acquisition for 3D reconstruction, one next-best view at a time.

Create a mission (an explicit target, or a frame in which the target is seen), start it, then either let the
service fly the vehicle over MAVSDK or fly it yourself: post each frame, read the next view. Reconstruct at
the end and download the mesh or the QGroundControl plan. Authenticate with `X-API-Key`."""


class BodyLimit:
    """413 for request bodies over the limit, whether announced (Content-Length) or streamed (chunked)."""

    def __init__(self, app, limit: int):
        self.app = app
        self.limit = limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = 0
                if n > self.limit:
                    return await _too_large(send, self.limit)
        seen = 0
        started = False

        async def limited():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge()
            return msg

        async def tracking_send(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, limited, tracking_send)
        except _TooLarge:
            if not started:
                await _too_large(send, self.limit)


class _TooLarge(Exception):
    pass


async def _too_large(send, limit: int) -> None:
    body = f'{{"detail":"request body exceeds the {limit}-byte limit (UAVSCAN_MAX_UPLOAD_BYTES)"}}'.encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


def json_safe(v, depth: int = 0):
    """A JSON-serialisable copy: non-finite floats as strings, bytes and other objects as short text."""
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if v is None or isinstance(v, bool | int | float | str):
        return v
    if depth > 8:
        return "…"
    if isinstance(v, dict):
        return {str(k): json_safe(x, depth + 1) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x, depth + 1) for x in v]
    if isinstance(v, bytes):
        return v[:200].decode("utf-8", "replace")
    return str(v)[:200]  # exceptions in ctx, upload objects: their text, never their internals


def _is_json(ctype: str) -> bool:
    return ctype == "application/json" or (ctype.startswith("application/") and ctype.endswith("+json"))


def _allowed_methods(app: FastAPI, scope: dict) -> list[str]:
    """The methods the OpenAPI document gives the request's path (the contract clients read)."""
    path = scope.get("path", "")
    matches: dict[int, set[str]] = {}  # by parameter count: a literal segment wins (from-detection ≠ {mission_id})
    for template, ops in app.openapi().get("paths", {}).items():
        if re.fullmatch(re.sub(r"\\\{[^}]*\\\}", "[^/]+", re.escape(template)), path):
            matches.setdefault(template.count("{"), set()).update(m.upper() for m in ops)
    return sorted(matches[min(matches)]) if matches else []


def _record(scope: dict, status: int) -> None:
    ctx = (scope.get("state") or {}).get("ctx")
    if ctx is None:
        return
    ctx.metrics.requests.labels(method=scope.get("method", ""), status=str(status)).inc()
    if status >= 500:
        route = scope.get("route")
        ctx.metrics.server_errors.labels(route=getattr(route, "path", "unmatched"), status=str(status)).inc()


class CountRequests:
    """Requests by method and status, 5xx by route (service.metrics). Plain ASGI: a BaseHTTPMiddleware would put
    every streamed body (the event stream) through one more task and memory stream."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        status: int | None = None

        async def counting_send(msg):
            nonlocal status
            if msg["type"] == "http.response.start":
                status = int(msg["status"])
                _record(scope, status)
            await send(msg)

        try:
            await self.app(scope, receive, counting_send)
        except Exception:
            if status is None:  # unhandled: Starlette's outermost middleware turns it into the 500
                _record(scope, 500)
            raise


def _disconnect_errors() -> tuple[type[BaseException], ...]:
    import anyio
    from starlette.requests import ClientDisconnect

    kinds: list[type[BaseException]] = [anyio.BrokenResourceError, anyio.ClosedResourceError, ClientDisconnect,
                                        BrokenPipeError, ConnectionResetError, ConnectionAbortedError]
    try:
        from uvicorn.protocols.utils import ClientDisconnected

        kinds.append(ClientDisconnected)
    except ImportError:
        pass
    return tuple(kinds)


def _only(exc: BaseException, kinds: tuple) -> bool:
    """Whether ``exc`` (an exception group: every exception in it) is one of ``kinds``."""
    if isinstance(exc, BaseExceptionGroup):
        return all(_only(e, kinds) for e in exc.exceptions)
    return isinstance(exc, kinds)


class QuietDisconnect:
    """A client that goes away mid-response (an event-stream follower closing its tab) is no server error: the
    streaming machinery under this raises when its next write finds the client gone (anyio.BrokenResourceError
    from FastAPI's SSE pump, a closed socket), which uvicorn would log as "Exception in ASGI application" with
    a traceback. Such a failure, once the response has started, ends the request with a DEBUG line."""

    def __init__(self, app):
        self.app = app
        self.kinds = _disconnect_errors()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = False

        async def tracking_send(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception as e:
            if not (started and _only(e, self.kinds)):
                raise
            log.debug("client left %s %s mid-response (%s)", scope.get("method"), scope.get("path"),
                      type(e).__name__)


class DataDirInUse(RuntimeError):
    pass


def lock_data_dir(data_dir: Path) -> int:
    """An exclusive flock on data_dir/.serve.lock, held through the returned fd: a second service on the same
    directory would resume the same missions. The kernel drops it when the process dies, even by SIGKILL, so
    a stale lock file never blocks a restart."""
    path = Path(data_dir) / ".serve.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise DataDirInUse(f"data directory {Path(data_dir).resolve()} is in use by another uavscan service "
                           f"(pid {holder}): two services on one data directory would both resume its missions. "
                           "Stop the other one, or give this one its own --data-dir / UAVSCAN_DATA_DIR.") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd


def unlock_data_dir(fd: int) -> None:
    os.close(fd)  # closing the only descriptor of the open file releases the flock


def create_app(settings: Settings | None = None, link_factory=None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # per-run state lives in the yielded dict, not app.state (schemathesis runs its own lifespan)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        # SQLite: one service per data directory; a database server: replicas share it under leases
        lock_fd = None if settings.replicated() else lock_data_dir(settings.data_dir)
        try:
            async with _running(app) as state:
                yield state
        finally:
            if lock_fd is not None:
                unlock_data_dir(lock_fd)

    @asynccontextmanager
    async def _running(app: FastAPI):
        limit_blas_threads()
        db = Database(settings.resolved_database_url())
        metrics = Metrics()
        from service.perception_ray import make_perception

        perception = make_perception(settings)  # in-process, or Ray actors for perception=ray:…
        factory = link_factory
        if factory is None:
            from service.vehicle import run_link as factory
        replica = None
        if settings.replicated():
            from service.replica import ReplicaCoordinator

            replica = ReplicaCoordinator(settings, db)
        manager = MissionManager(db, settings.data_dir, perception, settings.workers, factory, metrics,
                                 settings.capture_tolerance_m, replica, settings.link_lost_timeout_s)
        from service.recon import ReconService
        from service.references import ReferenceMeshes

        recon = ReconService(db, settings.data_dir, manager, ReferenceMeshes(settings.reference_dir))
        await manager.resume_all()
        if replica is None:  # replicas: the heartbeat reruns a dead replica's jobs (service.lease.claim_jobs)
            await recon.resume()
        try:
            yield {"ctx": AppContext(settings, db, manager, metrics, recon)}
        finally:
            await manager.shutdown()
            if replica is not None:
                await replica.stop()
            recon.shutdown()
            perception.close()
            db.dispose()

    from service import redact

    redact.install()
    # docs_url/redoc_url None: service/api/docs.py serves both pages with local assets
    app = FastAPI(title="uavscan mission service", version="1", description=DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None)
    from service import dashboard
    from service.api import docs, exports, frames, missions, recon, references, system
    from service.models import FrameMeta, MissionOptions

    for r in (system.router, missions.router, frames.router, recon.router, references.router, dashboard.router,
              docs.router, exports.router):
        app.include_router(r)
    docs.finish_openapi(app, (FrameMeta, MissionOptions))

    @app.exception_handler(StarletteHTTPException)
    async def _http(req: Request, exc: StarletteHTTPException):
        if exc.status_code == 405:  # Starlette names only the first matching route's methods; a path has several
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(_allowed_methods(app, req.scope))}
        if 400 <= exc.status_code < 500:
            exc.detail = public_detail(exc.detail)
        return await http_exception_handler(req, exc)

    @app.exception_handler(RequestValidationError)
    async def _invalid(req: Request, exc: RequestValidationError):
        errors = exc.errors()
        if unparsed := [e for e in errors if e.get("type") == "json_invalid"]:
            # a body that is not JSON at all is a 400, like a malformed multipart body (Starlette's answer)
            # and as docs/service.md and the OpenAPI document say; a JSON body with a bad field is the 422
            why = (unparsed[0].get("ctx") or {}).get("error")
            msg = "body: not valid JSON" + (f" ({str(why)[:120]})" if isinstance(why, str) and why else "")
            return JSONResponse({"detail": [{"loc": ["body"], "msg": msg, "type": "json_invalid"}]},
                                status_code=400)
        ctype = req.headers.get("content-type", "").split(";")[0].strip().lower()
        if (req.method in ("POST", "PUT", "PATCH") and ctype and not _is_json(ctype)
                and any(tuple(e.get("loc", ())) == ("body",) and e.get("type") == "model_attributes_type"
                        for e in errors)):
            return JSONResponse({"detail": [{"loc": ["body"], "msg": f"body: expected JSON (content-type "
                                             f"application/json), got {ctype[:60]!r}", "type": "json_invalid"}]},
                                status_code=400)
        # pydantic echoes the input: a NaN there would make the 422 itself unserialisable (a 500)
        return JSONResponse({"detail": json_safe(errors)}, status_code=422)

    @app.exception_handler(MissionConflict)
    async def _conflict(_req: Request, exc: MissionConflict):
        return JSONResponse({"detail": public(str(exc))}, status_code=409)

    @app.exception_handler(FrameRejected)
    async def _rejected(_req: Request, exc: FrameRejected):
        return JSONResponse({"detail": [{"loc": ["body"], "msg": public(str(exc)), "type": "value_error"}]}, 422)

    app.add_middleware(CountRequests)
    from service import replica_http

    replica_http.install(app)  # inert unless the lifespan made this service a replica
    app.add_middleware(BodyLimit, limit=settings.max_upload_bytes)
    app.add_middleware(QuietDisconnect)  # outermost of ours: whatever fails under it because the client left
    return app
