"""Missions: create (explicit target or from a target detection), list, get, delete, start, abort."""

from __future__ import annotations

import asyncio
import logging
import math
import time
import uuid

import numpy as np
from fastapi import APIRouter, Depends, Request, Response
from sqlalchemy import select

from conventions.geo import enu_to_geodetic
from service import engines
from service.api.deps import AppContext, ctx, owned_mission, owner
from service.api.errors import unprocessable
from service.api.parts import binary, multipart_body, part_bytes, read_form, ref, strict_json, validate_part
from service.api.references import REFERENCE_NOT_FOUND, check_reference
from service.db import Mission
from service.models import FrameMeta, MissionCreate, MissionList, MissionOptions, MissionOut
from service.records import MissionState, Spec
from service.runner import FrameRejected
from service.store import add_event, mission_out
from service.target import depth_support, detection_target, explicit_target, pick_box

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1", tags=["missions"])
NOT_FOUND = {404: {"description": "No such mission for this API key"}}
CONFLICT = {409: {"description": "The mission's state forbids this"}}


def _box_index(raw: bytes | None) -> int | None:
    if raw is None or raw.strip() in (b"", b"null"):
        return None
    try:
        i = int(raw)
    except ValueError:
        i = -1
    if not 0 <= i <= 1000:
        raise unprocessable(("body", "box_index"), "box_index: an integer in [0, 1000]")
    return i


_BOX_SCHEMA = {"anyOf": [{"type": "array", "minItems": 4, "maxItems": 4,
                          "items": {"type": "number", "minimum": 0, "maximum": 4096}}, {"type": "null"}],
               "description": "JSON [x0, y0, x1, y1] (pixels): use this box instead of a detection"}
# a detection is placed on the map from the frame's origin or, without one, from the camera's own fix: the
# schema says so (anyOf), so a generated client sends one of them
DETECTION_META = {
    "allOf": [{"$ref": f"#/components/schemas/{FrameMeta.__name__}"}],
    "anyOf": [{"required": ["origin"], "properties": {"origin": {"$ref": "#/components/schemas/GeoPoint"}}},
              {"required": ["lat_deg", "lon_deg", "alt_m"], "properties": {
                  "lat_deg": {"type": "number", "minimum": -90, "maximum": 90},
                  "lon_deg": {"type": "number", "minimum": -180, "maximum": 180},
                  "alt_m": {"type": "number", "minimum": -500, "maximum": 9000}}}],
    "description": "Frame meta JSON (intrinsics, pose) with `origin` or the camera's own `lat_deg`/`lon_deg`/"
                   "`alt_m` (one of them places the target on the map), as a field or a file"}
DETECTION_BODY = multipart_body(["rgb", "meta"], {
    "rgb": binary("RGB PNG/JPEG of meta.intrinsics' width × height in which the target is seen: a detection "
                  "scored at least UAVSCAN_DETECTION_MIN_SCORE (or the given `box`) holding, when `sparse_depth` is "
                  "sent, at least UAVSCAN_DETECTION_MIN_DEPTH_POINTS measured points. JSON Schema can only say "
                  "binary: an image that does not decode, has another size or shows no such target is a 422 "
                  "naming the part (`rgb`, `detection`, `box`…)."),
    "meta": DETECTION_META,
    "sparse_depth": binary("16-bit PNG (mm) or .npy (m)"),
    "mission": ref(MissionOptions, "MissionOptions JSON (planner, budget, safety, vehicle_url…)"),
    "box_index": {"type": "integer", "minimum": 0, "maximum": 1000, "description": "Pick this detection"},
    "label": {"type": "string", "maxLength": 32, "description": "Pick the best detection of this class"},
    "box": _BOX_SCHEMA}, ("meta", "mission", "box"))


def _spec(c: AppContext, who: str, opts: MissionOptions, loc: tuple = ("body",)) -> Spec:
    """The validated options as the service's own record (the pydantic model stays at this edge)."""
    check_reference(c, who, opts.reference_mesh, (*loc, "reference_mesh"))
    spec = opts.model_dump(mode="json")
    spec["planner"] = spec.get("planner") or engines.default_planner()
    try:
        engines.check_planner(spec["planner"])
    except ValueError as e:
        raise unprocessable((*loc, "planner"), str(e)) from e
    return Spec.from_dict(spec)


def _insert(c: AppContext, who: str, spec: Spec, target: dict) -> dict:
    now = time.time()
    m = Mission(id=uuid.uuid4().hex[:16], owner=who, name=spec.name, state=MissionState.CREATED,
                planner=spec.planner, spec=spec.to_dict(), target=target, created_at=now, updated_at=now,
                pending_views=[], link={"url": spec.vehicle_url, "state": "idle" if spec.vehicle_url else "none"})
    with c.db.session() as s:
        s.add(m)
        s.flush()
        add_event(s, m.id, "state", {"state": MissionState.CREATED})
        out = mission_out(m)
    centre = target.get("center") or target.get("origin") or {}
    log.info("mission %s created (%s target): planner %s, at most %d views, target centre %.6f, %.6f%s", m.id,
             target.get("source", "explicit"), spec.planner, spec.budget.max_views,
             centre.get("lat_deg", math.nan), centre.get("lon_deg", math.nan),
             f", vehicle {spec.vehicle_url}" if spec.vehicle_url else ", no vehicle (the client flies)",
             extra={"mission_id": m.id})
    return out


@router.post("/missions", status_code=201, response_model=MissionOut, summary="Create a mission (explicit target)",
             responses={404: REFERENCE_NOT_FOUND, 422: {"description": "Invalid target, budget or planner"}})
def create_mission(body: MissionCreate, who: str = Depends(owner), c: AppContext = Depends(ctx)) -> dict:
    spec = _spec(c, who, body)
    try:
        target = explicit_target(body.target.model_dump())
    except ValueError as e:
        raise unprocessable(("body", "target"), str(e)) from e
    return _insert(c, who, spec, target)


@router.post("/missions/from-detection", status_code=201, response_model=MissionOut,
             summary="Create a mission from a frame in which the target is seen",
             responses={404: REFERENCE_NOT_FOUND,
                        422: {"description": "Bad frame, no (or too weak a) detection, a box without depth, "
                                          "or bad options"}},
             openapi_extra=DETECTION_BODY)
async def create_from_detection(request: Request, who: str = Depends(owner), c: AppContext = Depends(ctx)) -> dict:
    form = await read_form(request)
    raw = await part_bytes(form, "mission")
    opts = validate_part(MissionOptions, strict_json(raw, ("body", "mission")) if raw else {}, ("body", "mission"))
    spec = _spec(c, who, opts, ("body", "mission"))
    from service.api.frames import parse_frame_meta, read_depth_part

    meta_d = parse_frame_meta(await part_bytes(form, "meta", required=True))
    depth_bytes, depth_kind = await read_depth_part(form)
    from service.runner import FrameIn

    fi = FrameIn(rgb=await part_bytes(form, "rgb", required=True), depth=depth_bytes, depth_kind=depth_kind,
                 meta=meta_d)
    box_index = _box_index(await part_bytes(form, "box_index"))
    label = (await part_bytes(form, "label") or b"").decode("utf-8", "replace") or None
    if label is not None and len(label) > 32:
        raise unprocessable(("body", "label"), "label: at most 32 characters")
    given_box = None
    if raw_box := await part_bytes(form, "box"):
        parsed = strict_json(raw_box, ("body", "box"))
        if parsed is not None:
            if not (isinstance(parsed, list) and len(parsed) == 4
                    and all(isinstance(x, int | float) and not isinstance(x, bool) for x in parsed)):
                raise unprocessable(("body", "box"), "box must be a JSON list [x0, y0, x1, y1]")
            given_box = [float(x) for x in parsed]
    frame_origin = meta_d.get("origin") or _origin_from_camera(meta_d)
    mgr = c.manager

    def work() -> dict:
        frame, sparse = mgr.decode(fi)
        try:
            per = mgr.perception.perceive(frame.rgb, sparse, frame.intrinsics)
        except ValueError as e:
            raise FrameRejected(str(e)) from e
        if given_box is not None:
            chosen, lab, score = given_box, label or "given", 1.0
        else:
            try:
                i = pick_box(per.boxes, per.labels, per.scores, box_index, label,
                             c.settings.detection_min_score)
            except ValueError as e:
                raise FrameRejected(str(e)) from e
            chosen, lab, score = per.boxes[i], per.labels[i], per.scores[i]
        try:
            depth_support(sparse, chosen, c.settings.detection_min_depth_points)
            return detection_target(per.depth, np.asarray(frame.pose), frame.intrinsics, chosen, frame_origin,
                                    lab, float(score))
        except ValueError as e:
            raise FrameRejected(str(e)) from e

    try:
        target = await asyncio.get_running_loop().run_in_executor(mgr.pool, work)
    except FrameRejected as e:
        raise unprocessable(("body", str(e).split(":")[0]), str(e)) from e
    return await asyncio.to_thread(_insert, c, who, spec, target)


def _origin_from_camera(meta: dict) -> dict:
    """The frame's ENU origin from the camera's own geodetic fix, when the client sent no origin."""
    if not all(isinstance(meta.get(k), int | float) for k in ("lat_deg", "lon_deg", "alt_m")):
        raise unprocessable(("body", "meta", "origin"), "meta needs origin {lat_deg, lon_deg, alt_m} or the "
                            "camera's lat_deg/lon_deg/alt_m to place the target on the map")
    cam = {"lat_deg": meta["lat_deg"], "lon_deg": meta["lon_deg"], "alt_m": meta["alt_m"]}
    pos = -np.asarray(meta["pose"], dtype=float)[:3, 3]
    lat, lon, alt = enu_to_geodetic(pos, cam)
    return {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}


@router.get("/missions", response_model=MissionList, summary="List this key's missions")
def list_missions(who: str = Depends(owner), c: AppContext = Depends(ctx)) -> dict:
    with c.db.session() as s:
        rows = s.scalars(select(Mission).where(Mission.owner == who).order_by(Mission.created_at))
        return {"missions": [mission_out(m) for m in rows]}


@router.get("/missions/{mission_id}", response_model=MissionOut, responses=NOT_FOUND)
def get_mission(m: Mission = Depends(owned_mission)) -> dict:
    return mission_out(m)


@router.delete("/missions/{mission_id}", status_code=204, responses=NOT_FOUND)
async def delete_mission(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> Response:
    await c.manager.delete(m.id)
    return Response(status_code=204)


@router.post("/missions/{mission_id}/start", response_model=MissionOut, responses={**NOT_FOUND, **CONFLICT},
             summary="Start (or resume) a mission: connects the vehicle when it has one, proposes the first view")
async def start_mission(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> dict:
    await c.manager.start(m.id)  # MissionConflict → 409 by the app's exception handler
    return await asyncio.to_thread(_fresh, c, m.id)  # no database session on the event loop


@router.post("/missions/{mission_id}/abort", response_model=MissionOut, responses={**NOT_FOUND, **CONFLICT},
             summary="Abort: the vehicle returns to launch")
async def abort_mission(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> dict:
    await c.manager.abort(m.id)  # MissionConflict → 409 by the app's exception handler
    return await asyncio.to_thread(_fresh, c, m.id)  # no database session on the event loop


def _fresh(c: AppContext, mission_id: str) -> dict:
    with c.db.session() as s:
        return mission_out(s.get(Mission, mission_id))
