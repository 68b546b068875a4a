"""Replica mode over HTTP: a request that drives a mission reaches the replica holding its lease.

Why forwarding rather than store-and-notify through the database: the holder keeps the mission's planner
and Bag of Views in memory and answers each frame with the next view at once; forwarding keeps that one
synchronous path (the holder's own pipeline, its dedup of retried frames, its 4xx answers) and needs no
inbox table, no frame bytes in PostgreSQL and no polling for results. Its cost is one extra hop for frames
that reach another replica (a load balancer with no mission affinity).

``POST /v1/missions/{id}/{frames,start,abort}`` and ``DELETE /v1/missions/{id}``: when another replica holds
a live lease on the mission, the request (body and headers as they came, the API key included: the holder
checks it against the same database) is sent to that replica and its answer returned unchanged. When the
holder cannot be reached (it died), the request waits until its lease expires, then runs here: this
replica takes the mission over. A retried frame that the dead holder had committed is recognised by its
``mission_seq`` + capture time + pose and answered from the stored result, so nothing is counted twice.

The WebSocket frame stream (``/v1/missions/{id}/stream``) on a replica sends each frame through this same
router as an in-process ``POST …/frames`` (frame_via_router), so a streamed frame reaches the holder, waits
out a dead holder's lease and is deduplicated exactly as a posted one."""

from __future__ import annotations

import asyncio
import json
import re

import httpx
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from service.lease import LeaseMoved

DRIVING = re.compile(r"^/v1/missions/([^/]+)/(frames|start|abort)$")
MISSION = re.compile(r"^/v1/missions/([^/]+)$")
FORWARDED = "x-uavscan-forwarded"  # a forwarded request runs where it lands: never a second hop
MOVED = "x-uavscan-lease"
HOP_HEADERS = {b"host", b"content-length", b"transfer-encoding", b"connection", b"keep-alive", b"upgrade"}
FORWARD_TIMEOUT_S = 120.0  # a frame's perception, queued behind others, may take a while


def install(app: FastAPI) -> None:
    app.add_middleware(ReplicaRouter)

    @app.exception_handler(LeaseMoved)
    async def _moved(_req: Request, exc: LeaseMoved):
        headers = {"Retry-After": "1", MOVED: "moved", **({"x-uavscan-owner": exc.url} if exc.url else {})}
        return JSONResponse({"detail": str(exc)}, status_code=503, headers=headers)


def _driven_mission(scope: dict) -> str | None:
    method, path = scope.get("method", ""), scope.get("path", "")
    if method == "POST" and (m := DRIVING.match(path)):
        return m.group(1)
    if method == "DELETE" and (m := MISSION.match(path)):
        return m.group(1)
    return None


class ReplicaRouter:
    def __init__(self, app):
        self.app = app
        self._client: httpx.AsyncClient | None = None

    async def __call__(self, scope, receive, send):
        ctx = (scope.get("state") or {}).get("ctx") if scope["type"] == "http" else None
        coord = getattr(getattr(ctx, "manager", None), "replica", None)
        if coord is None:
            return await self.app(scope, receive, send)
        send = _tagged(send, coord.id)
        mid = _driven_mission(scope)
        headers = dict(scope.get("headers") or [])
        if mid is None or FORWARDED.encode() in headers:
            return await self.app(scope, receive, send)
        body = await _read_body(receive)
        loop = asyncio.get_running_loop()
        until = loop.time() + coord.takeover_s + 5.0
        while True:
            last = loop.time() >= until
            h = await asyncio.to_thread(coord.holder, mid)
            if h is None or h.replica_id == coord.id or not h.live or not h.url:
                status, out_headers, chunks = await self._local(scope, body, receive)
                if status == 503 and _moved(out_headers) and not last:
                    await asyncio.sleep(0.2)  # the lease moved meanwhile: route again
                    continue
                return await _respond(send, status, out_headers, b"".join(chunks))
            try:
                r = await self._forward(scope, h.url, body, coord.id)
            except httpx.TransportError as e:  # the holder is gone: wait for its lease to lapse
                if last:
                    return await _respond(send, 503, [(b"content-type", b"application/json"),
                                                      (b"retry-after", b"1")],
                                          b'{"detail":"the replica driving this mission is unreachable: '
                                          + type(e).__name__.encode() + b'"}')
                await asyncio.sleep(0.25)
                continue
            if r.status_code == 503 and r.headers.get(MOVED) == "moved" and not last:
                await asyncio.sleep(0.2)
                continue
            keep = [(k.encode(), v.encode()) for k, v in r.headers.items()
                    if k.encode() not in HOP_HEADERS and k != "content-encoding" and k != "x-uavscan-replica"]
            return await _respond(send, r.status_code, keep + [(b"x-uavscan-served-by", h.replica_id.encode())],
                                  r.content)

    async def _local(self, scope, body: bytes, receive):
        """Runs the request here with the buffered body; returns the answer instead of sending it."""
        return await _call(self.app, scope, body, receive)

    async def _forward(self, scope, base_url: str, body: bytes, me: str) -> httpx.Response:
        if self._client is None:
            self._client = httpx.AsyncClient(timeout=FORWARD_TIMEOUT_S)
        url = base_url + scope["path"] + (("?" + scope["query_string"].decode()) if scope.get("query_string")
                                          else "")
        headers = [(k, v) for k, v in scope.get("headers") or [] if k not in HOP_HEADERS]
        headers.append((FORWARDED.encode(), me.encode()))
        return await self._client.request(scope["method"], url, headers=headers, content=body)


async def frame_via_router(ws_scope: dict, mission_id: str, key: str | None, meta: str, rgb: bytes,
                           depth: bytes | None) -> dict:
    """One streamed frame as ``POST /v1/missions/{id}/frames`` through the whole app (body limit, this router,
    the route): the FrameResult, or {"error", "status"} as the stream answers a refused frame."""
    files = {"rgb": ("rgb", rgb, "application/octet-stream")}
    if depth is not None:
        files["sparse_depth"] = ("depth.npy" if depth[:6] == b"\x93NUMPY" else "depth.png", depth,
                                 "application/octet-stream")
    req = httpx.Request("POST", "http://replica/", files=files, data={"meta": meta})
    body = req.read()
    path = f"/v1/missions/{mission_id}/frames"
    headers = [(b"content-type", req.headers["content-type"].encode()), (b"content-length", str(len(body)).encode())]
    if key:
        headers.append((b"x-api-key", key.encode()))
    scope = {"type": "http", "asgi": ws_scope.get("asgi", {"version": "3.0"}), "http_version": "1.1",
             "method": "POST", "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"",
             "root_path": ws_scope.get("root_path", ""), "headers": headers, "client": ws_scope.get("client"),
             "server": ws_scope.get("server"), "state": dict(ws_scope.get("state") or {}), "app": ws_scope["app"]}
    status, _headers, chunks = await _call(ws_scope["app"], scope, body)
    try:
        out = json.loads(b"".join(chunks) or b"null")
    except ValueError:
        out = None
    if status == 200 and isinstance(out, dict):
        return out
    detail = out.get("detail") if isinstance(out, dict) else b"".join(chunks)[:500].decode(errors="replace")
    return {"error": detail, "status": status}


async def _call(app, scope: dict, body: bytes, receive=None):
    """Runs an ASGI request in-process with a buffered body; returns (status, headers, body chunks). After the
    body, ``receive`` (the client's own) reports a disconnect; without one the request never disconnects."""
    sent = False

    async def replay():
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        if receive is not None:
            return await receive()
        await asyncio.Event().wait()  # an in-process request of ours: nobody disconnects
        return {"type": "http.disconnect"}

    status, headers, chunks = 500, [], []

    async def send(msg):
        nonlocal status, headers
        if msg["type"] == "http.response.start":
            status, headers = msg["status"], list(msg.get("headers") or [])
        elif msg["type"] == "http.response.body":
            chunks.append(msg.get("body", b""))

    await app(scope, replay, send)
    return status, headers, chunks


def _moved(headers) -> bool:
    return any(k.lower() == MOVED.encode() and v == b"moved" for k, v in headers)


def _tagged(send, replica_id: str):
    """Every answer says which replica sent it (x-uavscan-replica), for operators behind a load balancer."""
    async def tagged(msg):
        if msg["type"] == "http.response.start":
            hs = [(k, v) for k, v in msg.get("headers") or [] if k != b"x-uavscan-replica"]
            msg = {**msg, "headers": [*hs, (b"x-uavscan-replica", replica_id.encode())]}
        await send(msg)
    return tagged


async def _read_body(receive) -> bytes:
    parts = []
    while True:
        msg = await receive()
        if msg["type"] == "http.request":
            parts.append(msg.get("body", b""))
            if not msg.get("more_body"):
                return b"".join(parts)
        elif msg["type"] == "http.disconnect":
            return b"".join(parts)


async def _respond(send, status: int, headers, body: bytes) -> None:
    hs = [(k, v) for k, v in headers if k.lower() not in (b"content-length", b"transfer-encoding")]
    await send({"type": "http.response.start", "status": status,
                "headers": [*hs, (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})
