"""Frames in (multipart POST and a WebSocket stream), next view out, captured frames, and the event stream."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterable

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from starlette.datastructures import FormData, UploadFile

from service import apikeys, replica_http
from service.api.deps import AppContext, ctx, owned_mission, owned_mission_q
from service.api.errors import unprocessable
from service.api.parts import binary, multipart_body, part_bytes, read_form, ref, strict_json, validate_part
from service.db import Mission
from service.models import MAX_DB_INT, FrameList, FrameMeta, FrameResult, NextView
from service.records import FINISHED_STATES, LIVE_STATES, LinkState
from service.runner import FrameIn, FrameRejected, MissionConflict
from service.store import MissionFiles, event_data, events_after, frames_of, get_owned, image_kinds

router = APIRouter(prefix="/v1", tags=["frames"])
NOT_FOUND = {404: {"description": "No such mission for this API key"}}


def parse_frame_meta(meta: str | bytes) -> dict:
    raw = strict_json(meta, ("body", "meta"))
    if not isinstance(raw, dict):
        raise unprocessable(("body", "meta"), f"meta: expected a JSON object, got {type(raw).__name__}")
    d = validate_part(FrameMeta, raw, ("body", "meta")).model_dump(mode="json")
    return {**raw, **d}


async def read_depth_part(form: FormData) -> tuple[bytes | None, str]:
    data = await part_bytes(form, "sparse_depth")
    if data is None:
        return None, "png"
    part = form.get("sparse_depth")
    name = part.filename if isinstance(part, UploadFile) else ""
    return data, "npy" if data[:6] == b"\x93NUMPY" or (name or "").endswith(".npy") else "png"


FRAME_BODY = multipart_body(["rgb", "meta"], {
    "rgb": binary("RGB PNG/JPEG; size must match meta.intrinsics"),
    "meta": ref(FrameMeta, "JSON, as a field (`-F \"meta=<meta.json\"`) or a file (`-F meta=@meta.json`)"),
    "sparse_depth": binary("Sparse depth: 16-bit PNG (mm) or .npy (m)")}, ("meta",))


async def _submit(c: AppContext, mission_id: str, fi: FrameIn) -> dict:
    try:
        return await c.manager.submit(mission_id, fi)
    except FrameRejected as e:
        field = str(e).split(":")[0].strip()
        raise unprocessable(("body", *field.split(".")), str(e)) from e
    except MissionConflict as e:
        raise HTTPException(409, str(e)) from e


@router.post("/missions/{mission_id}/frames", response_model=FrameResult,
             summary="Post a captured frame; returns its utility, reward and the next viewpoint",
             responses={**NOT_FOUND, 409: {"description": "Mission not running"}, 422: {"description": "Bad frame"}},
             openapi_extra=FRAME_BODY)
async def post_frame(request: Request, m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> dict:
    if m.state not in LIVE_STATES:  # before reading the upload: the state, not the frame, is what is wrong
        raise HTTPException(409, f"mission is {m.state}; frames go to a started mission (POST …/start) that "
                            "has not finished")
    form = await read_form(request)
    meta_d = parse_frame_meta(await part_bytes(form, "meta", required=True))
    depth, kind = await read_depth_part(form)
    rgb = await part_bytes(form, "rgb", required=True)
    return await _submit(c, m.id, FrameIn(rgb=rgb, depth=depth, depth_kind=kind, meta=meta_d))


@router.get("/missions/{mission_id}/next-view", response_model=NextView, responses=NOT_FOUND,
            summary="The view to fly next (ground stations that fly the drone themselves)")
def next_view(m: Mission = Depends(owned_mission)) -> dict:
    return {"mission_id": m.id, "mission_state": m.state, "done": m.state in FINISHED_STATES,
            "view": m.next_view}


@router.get("/missions/{mission_id}/frames", response_model=FrameList, responses=NOT_FOUND,
            summary="Acknowledged frames")
def list_frames(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> dict:
    with c.db.session() as s:
        rows = frames_of(s, m.id)
    return {"frames": [{
        "seq": f.seq, "timestamp": f.timestamp, "received_at": f.received_at, "accepted": f.accepted,
        "utility": f.utility, "reward": f.reward, "range_id": f.range_id, "viewpoint": f.viewpoint,
        "position_enu": [row[3] for row in f.pose[:3]], "lat_deg": f.geo["lat_deg"], "lon_deg": f.geo["lon_deg"],
        "alt_m": f.geo["alt_m"], "processing_ms": f.processing_ms, "perception": f.files.get("perception", ""),
        "files": image_kinds(f.files), "view_seq": f.view_seq, "capture_error_m": f.capture_error_m,
        "stale": bool(f.stale)} for f in rows]}


@router.get("/missions/{mission_id}/frames/{seq}/{kind}.png", response_class=FileResponse,
            responses={**NOT_FOUND, 200: {"content": {"image/png": {}}}},
            summary="A stored image: rgb (as uploaded, PNG or JPEG), sparse or completed depth (16-bit mm), "
            "uncertainty (MC-dropout σ of the completed depth, 16-bit mm; network perception only)")
def frame_image(seq: int, kind: str, m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)):
    with c.db.session() as s:
        rows = [f for f in frames_of(s, m.id) if f.seq == seq]
    if not rows or kind not in image_kinds(rows[0].files):
        raise HTTPException(404, f"frame {seq} has no {kind!r} image")
    path = MissionFiles(c.settings.data_dir, m.id).path(rows[0].files[kind])
    return FileResponse(path, media_type="image/jpeg" if path.suffix == ".jpg" else "image/png")


@router.get("/missions/{mission_id}/events", response_class=EventSourceResponse, responses=NOT_FOUND,
            summary="Server-Sent Events: state changes, frames, proposed views, progress, link, reconstruction")
async def events(
    m: Mission = Depends(owned_mission_q), c: AppContext = Depends(ctx),
    after: int = Query(0, ge=0, le=MAX_DB_INT, description="Replay events after this id (or the "
                       "`Last-Event-ID` header, which wins: a reconnecting EventSource sends it)"),
    # typed int (default None, never validated): the schema is an integer, not "integer or null" ("null" is
    # no header value a client would send)
    last_event_id: int = Header(None, alias="Last-Event-ID", ge=0, le=MAX_DB_INT,
                                       description="The id of the last event received: replay after it. "
                                       "Validated as `after` is."),
    follow: bool = Query(True, description="Keep streaming until the mission finishes and, when it has a "
                         "vehicle, until the vehicle is on the ground (link `landed` or `failed`)"),
) -> AsyncIterable[ServerSentEvent]:
    last = after if last_event_id is None else last_event_id
    ev = c.manager.waiter(m.id)
    idle_since = time.monotonic()
    while True:
        rows, finished, link = await asyncio.to_thread(_events_page, c, m.id, last)  # the session off the loop
        for r in rows:
            last = r.id
            yield ServerSentEvent(data={**event_data(r), "ts": r.ts}, event=r.type, id=str(r.id))
        if rows:
            idle_since = time.monotonic()
            continue
        # a finished mission's vehicle may still be returning: a follower sees it land (or the link fail)
        if not follow or finished and (link in _VEHICLE_DOWN or not c.manager.link_alive(m.id)):
            return
        ev.clear()
        try:
            await asyncio.wait_for(ev.wait(), timeout=1.0)
        except TimeoutError:
            if time.monotonic() - idle_since > 15:
                idle_since = time.monotonic()
                yield ServerSentEvent(comment="keep-alive")


_VEHICLE_DOWN = frozenset({LinkState.NONE, LinkState.IDLE, LinkState.LANDED, LinkState.FAILED})


def _events_page(c: AppContext, mission_id: str, after: int) -> tuple[list, bool, str]:
    """Events after ``after``, whether the mission is finished, its link's state. The mission is read first: an
    end it shows was committed with its event, so that event is in the rows and no stream ends before it."""
    with c.db.session() as s:
        m = s.get(Mission, mission_id)
        finished = m is None or m.state in FINISHED_STATES
        link = LinkState.NONE if m is None else (m.link or {}).get("state", LinkState.NONE)
        return events_after(s, mission_id, after), finished, link


def _stream_mission(c: AppContext, mission_id: str, key: str | None) -> Mission | None:
    who = apikeys.lookup(c.db, key) if key else (None if apikeys.any_keys(c.db) else apikeys.LOCAL_OWNER)
    with c.db.session() as s:
        return get_owned(s, mission_id, who) if who else None


@router.websocket("/missions/{mission_id}/stream")
async def stream(ws: WebSocket, mission_id: str):
    """Push frames continuously: send a JSON text message (the meta) followed by one binary message (the RGB
    PNG) and optionally a second binary message (the sparse depth PNG) announced by meta.has_depth; each frame
    is answered with the FrameResult JSON (or {"error", "status"})."""
    c: AppContext = ws.state.ctx
    key = ws.headers.get("x-api-key") or ws.query_params.get("api_key")
    m = await asyncio.to_thread(_stream_mission, c, mission_id, key)  # database lookups off the event loop
    if m is None:
        await ws.close(code=4404, reason="mission not found")
        return
    await ws.accept()
    try:
        while True:
            meta_txt = await ws.receive_text()
            rgb = await ws.receive_bytes()
            try:
                meta_d = parse_frame_meta(meta_txt)
                depth = await ws.receive_bytes() if meta_d.get("has_depth") else None
                if c.manager.replica is not None:
                    # replicas: each frame as a POST …/frames through the replica router, not a WebSocket proxy to
                    # the holder: one synchronous frame path (its dedup, its 4xx, its wait-out of a dead holder)
                    await ws.send_json(await replica_http.frame_via_router(ws.scope, mission_id, key, meta_txt,
                                                                           rgb, depth))
                    continue
                kind = "npy" if depth is not None and depth[:6] == b"\x93NUMPY" else "png"
                res = await _submit(c, mission_id, FrameIn(rgb=rgb, depth=depth, depth_kind=kind, meta=meta_d))
                await ws.send_json(res)
            except HTTPException as e:
                await ws.send_json({"error": e.detail, "status": e.status_code})
    except WebSocketDisconnect:
        return
