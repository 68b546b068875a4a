"""Reconstruction jobs, mesh downloads and the QGroundControl plan export."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query
from fastapi.responses import FileResponse, Response

from conventions.geo import enu_to_geodetic
from service.api.deps import AppContext, ctx, owned_mission
from service.api.references import check_reference
from service.db import Mission, ViewRecord
from service.models import ReconCreate, ReconOut
from service.plan_export import build_plan, dumps_plan, dumps_wpl
from service.recon import job_out
from service.records import JOB_ACTIVE_STATES, JobState
from service.store import captures_of, latest_job

router = APIRouter(prefix="/v1", tags=["reconstruction"])
NOT_FOUND = {404: {"description": "No such mission (or no reconstruction yet)"}}


@router.post("/missions/{mission_id}/reconstruction", status_code=202, response_model=ReconOut,
             responses={404: {"description": "No such mission for this API key; or `reference_mesh` (the body's, "
                              "else the mission's) names no mesh this key may use: then `detail` is a list of one "
                              "{loc, msg, type: \"not_found\"} naming `body.reference_mesh`"},
                        409: {"description": "No frames to fuse, or a job is already running"},
                        422: {"description": "Bad parameters (a malformed `reference_mesh` name included)"}},
             summary="Start a TSDF reconstruction of the mission's completed depth maps")
def start_recon(body: ReconCreate | None = None, m: Mission = Depends(owned_mission),
                c: AppContext = Depends(ctx)) -> dict:
    if m.frames == 0:
        raise HTTPException(409, "mission has no frames to reconstruct")
    with c.db.session() as s:
        j = latest_job(s, m.id)
    if j is not None and j.state in JOB_ACTIVE_STATES:
        raise HTTPException(409, f"reconstruction {j.id} is still {j.state}")
    params = (body or ReconCreate()).model_dump(mode="json")
    if params.get("reference_mesh"):
        check_reference(c, m.owner, params["reference_mesh"], ("body", "reference_mesh"))
    elif m.spec_rec.reference_mesh:  # the mission's own, named at creation: still there for this key?
        check_reference(c, m.owner, m.spec_rec.reference_mesh, ("body", "reference_mesh"))
    return c.recon.start(m.id, params)


@router.get("/missions/{mission_id}/reconstruction", response_model=ReconOut,
            responses={404: {"description": "No such mission for this API key"}},
            summary="The latest reconstruction job: state and metrics (state `none` before the first one)")
def get_recon(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> dict:
    with c.db.session() as s:
        j = latest_job(s, m.id)
    if j is None:  # a new mission has its (empty) reconstruction resource: 200, not a 404 for something created
        return {"id": None, "mission_id": m.id, "state": JobState.NONE, "params": {}, "metrics": {}, "error": None,
                "created_at": None, "finished_at": None, "downloads": {}}
    return job_out(j)


@router.get("/missions/{mission_id}/reconstruction/{name}", response_class=FileResponse,
            responses={**NOT_FOUND, 200: {"content": {"model/gltf-binary": {}, "application/octet-stream": {},
                                                       "image/png": {}}}},
            summary="Download mesh.ply, mesh.glb or preview.png of the latest finished reconstruction")
def download(name: str, m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)):
    media = {"mesh.ply": "application/octet-stream", "mesh.glb": "model/gltf-binary", "preview.png": "image/png"}
    if name not in media:
        raise HTTPException(404, "downloads: mesh.ply, mesh.glb, preview.png")
    with c.db.session() as s:
        j = latest_job(s, m.id)
    if j is None or j.state != JobState.COMPLETED:
        raise HTTPException(404, "no finished reconstruction")
    path = c.recon.out_dir(m.id, j.id) / name
    if not path.is_file():
        raise HTTPException(404, f"{name} is missing")
    return FileResponse(path, media_type=media[name], filename=f"{m.id}-{name}")


@router.get("/missions/{mission_id}/plan",
            responses={**NOT_FOUND, 200: {"description": "`format=plan`: QGroundControl's JSON .plan; "
                                          "`format=wpl`: a QGC WPL 110 waypoint file (text)",
                                          "content": {"application/json": {}, "text/plain": {}}}},
            response_class=Response, summary="The flown and planned views as a QGroundControl .plan or a QGC WPL "
            "110 waypoint file (MAVProxy's `wp load`, pymavlink's mavwp, Mission Planner)")
def plan(m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx),
         include: str = Query("all", pattern="^(all|flown|planned)$"),
         fmt: str = Query("plan", alias="format", pattern="^(plan|wpl)$",
                          description="plan: QGroundControl's JSON .plan; wpl: QGC WPL 110 text (line 0 a "
                          "take-off at home, then the items of the .plan)")) -> Response:
    with c.db.session() as s:
        rows = list(s.query(ViewRecord).filter(ViewRecord.mission_id == m.id).order_by(ViewRecord.seq))
    views = [r.data for r in rows if include == "all" or (include == "flown") == (r.status == "flown")]
    origin = m.target_rec.origin
    home = m.spec_rec.home or origin
    home_z = float(views[0]["enu"][2] - views[0]["rel_alt_m"]) if views else 0.0
    for v in views:
        v["via_geo"] = []
        for p in v.get("via", []):
            lat, lon, _ = enu_to_geodetic(np.asarray(p), origin)
            v["via_geo"].append({"lat_deg": lat, "lon_deg": lon, "rel_alt_m": float(p[2] - home_z)})
    plan_d = build_plan(home, views)
    if fmt == "wpl":
        return Response(dumps_wpl(plan_d), media_type="text/plain",
                        headers={"Content-Disposition": f'attachment; filename="{m.id}.waypoints"'})
    if include != "planned":  # where each photo was taken, beside the view it answered (QGC ignores the key)
        with c.db.session() as s:
            plan_d["captures"] = captures_of(s, m.id)
    body = dumps_plan(plan_d)
    return Response(body, media_type="application/json",
                    headers={"Content-Disposition": f'attachment; filename="{m.id}.plan"'})
