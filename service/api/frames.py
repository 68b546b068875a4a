"""Frames in (multipart POST and a WebSocket stream), next view out, captured frames, and the event stream."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterable

from fastapi import (
    APIRouter,
    Depends,
    File,
    Form,
    HTTPException,
    Query,
    UploadFile,
    WebSocket,
    WebSocketDisconnect,
)
from fastapi.responses import FileResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import ValidationError

from service import apikeys
from service.api.deps import AppContext, ctx, owned_mission, owned_mission_q
from service.api.errors import unprocessable
from service.db import Mission
from service.models import FINISHED_STATES, FrameList, FrameMeta, FrameResult, NextView
from service.runner import FrameIn, FrameRejected, MissionConflict
from service.store import MissionFiles, events_after, frames_of, get_owned, image_kinds

router = APIRouter(prefix="/v1", tags=["frames"])
NOT_FOUND = {404: {"description": "No such mission for this API key"}}


def parse_frame_meta(meta: str | bytes) -> dict:
    try:
        fm = FrameMeta.model_validate_json(meta)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ["body", "meta", *[str(x) for x in err["loc"]]]
        raise unprocessable(tuple(loc), f"{'.'.join(loc[1:])}: {err['msg']}") from e
    d = fm.model_dump(mode="json")
    return {**json.loads(meta), **d}


async def read_depth_part(part: UploadFile | None) -> tuple[bytes | None, str]:
    if part is None:
        return None, "png"
    data = await part.read()
    if not data:
        return None, "png"
    kind = "npy" if data[:6] == b"\x93NUMPY" or (part.filename or "").endswith(".npy") else "png"
    return data, kind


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
             responses={**NOT_FOUND, 409: {"description": "Mission not running"},
                        413: {"description": "Upload too large"}, 422: {"description": "Bad frame"}})
async def post_frame(
    rgb: UploadFile = File(..., description="RGB PNG/JPEG; size must match meta.intrinsics"),
    meta: str = Form(..., description="JSON: timestamp, intrinsics, pose (4×4 world_from_camera ENU), "
                     "origin, mission_seq"),
    sparse_depth: UploadFile | None = File(None, description="Sparse depth: 16-bit PNG (mm) or .npy (m)"),
    m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx),
) -> dict:
    meta_d = parse_frame_meta(meta)
    depth, kind = await read_depth_part(sparse_depth)
    return await _submit(c, m.id, FrameIn(rgb=await rgb.read(), depth=depth, depth_kind=kind, meta=meta_d))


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
        "files": image_kinds(f.files)} for f in rows]}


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
    after: int = Query(0, ge=0, description="Replay events after this id (Last-Event-ID works too)"),
    follow: bool = Query(True, description="Keep streaming until the mission finishes"),
) -> AsyncIterable[ServerSentEvent]:
    last = after
    ev = c.manager.waiter(m.id)
    idle_since = time.monotonic()
    while True:
        with c.db.session() as s:
            rows = events_after(s, m.id, last)
            state = s.get(Mission, m.id)
            finished = state is None or state.state in FINISHED_STATES
        for r in rows:
            last = r.id
            yield ServerSentEvent(data={**r.data, "ts": r.ts}, event=r.type, id=str(r.id))
        if rows:
            idle_since = time.monotonic()
            continue
        if not follow or finished:
            return
        ev.clear()
        try:
            await asyncio.wait_for(ev.wait(), timeout=1.0)
        except TimeoutError:
            if time.monotonic() - idle_since > 15:
                idle_since = time.monotonic()
                yield ServerSentEvent(comment="keep-alive")


@router.websocket("/missions/{mission_id}/stream")
async def stream(ws: WebSocket, mission_id: str):
    """Push frames continuously: send a JSON text message (the meta) followed by one binary message (the RGB
    PNG) and optionally a second binary message (the sparse depth PNG) announced by meta.has_depth; each frame
    is answered with the FrameResult JSON (or {"error", "status"})."""
    c: AppContext = ws.state.ctx
    key = ws.headers.get("x-api-key") or ws.query_params.get("api_key")
    who = apikeys.lookup(c.db, key) if key else (None if apikeys.any_keys(c.db) else apikeys.LOCAL_OWNER)
    with c.db.session() as s:
        m = get_owned(s, mission_id, who) if who else None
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
                kind = "npy" if depth is not None and depth[:6] == b"\x93NUMPY" else "png"
                res = await _submit(c, mission_id, FrameIn(rgb=rgb, depth=depth, depth_kind=kind, meta=meta_d))
                await ws.send_json(res)
            except HTTPException as e:
                await ws.send_json({"error": e.detail, "status": e.status_code})
    except WebSocketDisconnect:
        return
