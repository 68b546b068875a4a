"""Pydantic v2 models of the REST API (request and response bodies, with examples for the OpenAPI document)."""

from __future__ import annotations

import re
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from conventions.wire import POSE_DET_TOL, POSE_LAST_ROW_BOUNDS, POSE_ROW_TOL
from service.engines import available_planners, check_planner
from service.records import JobState, LinkState, MissionState

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf", ".off")
_ANY_CASE = "|".join("".join(f"[{c}{c.upper()}]" for c in x[1:]) for x in MESH_SUFFIXES)
REFERENCE_NAME_PATTERN = rf"^(?!.*\.\.)[A-Za-z0-9][A-Za-z0-9._-]{{0,123}}\.({_ANY_CASE})$"
REFERENCE_NAME_HELP = ("a plain file name such as tavern.ply (letters, digits, '.', '_', '-'; no '/', no '..'; "
                       f"suffix {', '.join(MESH_SUFFIXES)})")


def reference_name_error(name: str) -> str | None:
    """Why ``name`` cannot name a reference mesh, or None. A name, never a path: the server resolves it in
    the caller's uploads and the operator's reference directory only."""
    if re.fullmatch(REFERENCE_NAME_PATTERN, name):
        return None
    if "/" in name or "\\" in name or ".." in name or name.startswith("~"):
        return f"{name[:80]!r} is a path, not a name: use {REFERENCE_NAME_HELP}"
    if not name.lower().endswith(MESH_SUFFIXES):
        return f"{name[:80]!r} has no mesh suffix: use {REFERENCE_NAME_HELP}"
    return f"{name[:80]!r} is not a valid name: use {REFERENCE_NAME_HELP}"


def _reference_field(what: str):
    return Field(None, max_length=128, json_schema_extra={"pattern": REFERENCE_NAME_PATTERN},
                 description=f"Name of a reference mesh {what}: one uploaded with PUT /v1/reference-meshes/{{name}} "
                 "or one the operator put in the server's reference directory (GET /v1/reference-meshes lists "
                 "both).")


def _check_reference(v: str | None) -> str | None:
    if v is not None and (err := reference_name_error(v)) is not None:
        raise ValueError(err)
    return v


# SQLite INTEGER is a signed 64-bit value; JSON numbers beyond it would overflow at the insert (a 500)
MAX_DB_INT = 2**63 - 1
# Positions (m) about a mission origin: far beyond any geofence (≤ 50 km), well inside float precision
MAX_ENU_M = 1e6


class _Model(BaseModel):
    # NaN/Infinity (and 1e999, which JSON parsers read as inf) are never valid: 422 naming the field
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class LatLon(_Model):
    lat_deg: float = Field(..., ge=-90, le=90)
    lon_deg: float = Field(..., ge=-180, le=180)


class GeoPoint(LatLon):
    alt_m: float = Field(..., ge=-500, le=9000, description="Altitude above mean sea level (m).")


class GeoOut(_Model):
    """A geodetic point the server reports (computed, or the vehicle's telemetry): no input ranges, so a value
    derived from valid input (a target centre above 9000 m) never fails the response."""

    lat_deg: float
    lon_deg: float
    alt_m: float = Field(..., description="Altitude above mean sea level (m).")


class IntrinsicsModel(_Model):
    fx: float = Field(..., gt=0, le=1e5)
    fy: float = Field(..., gt=0, le=1e5)
    cx: float = Field(..., ge=0, le=1e5)
    cy: float = Field(..., ge=0, le=1e5)
    width: int = Field(..., ge=16, le=4096)
    height: int = Field(..., ge=16, le=4096)

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"fx": 228.5, "fy": 228.5, "cx": 159.5, "cy": 119.5, "width": 320, "height": 240}]})


# The schema says what the model validator enforces: radius_m or footprint, given and not null
_RADIUS_OR_FOOTPRINT = {"anyOf": [
    {"required": ["radius_m"], "properties": {"radius_m": {"type": "number"}}},
    {"required": ["footprint"], "properties": {"footprint": {"type": "array"}}}]}


class ExplicitTarget(GeoPoint):
    """A target given by its ground centre (lat/lon/alt AMSL) and a rough size: a radius and height, or a
    footprint polygon and height."""

    radius_m: float | None = Field(None, gt=0, le=500)
    height_m: float = Field(..., gt=0, le=500)
    footprint: list[LatLon] | None = Field(None, min_length=3, max_length=256,
                                           description="Footprint polygon (≥ 3 vertices); overrides radius_m. Its "
                                           "vertices lie within 1 km of the target's `lat_deg`/`lon_deg` and span "
                                           "at least 0.1 m east and north (JSON Schema cannot state either: any "
                                           "other footprint is a 422 naming `target`).")

    model_config = ConfigDict(extra="forbid", json_schema_extra={**_RADIUS_OR_FOOTPRINT, "examples": [
        {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0, "radius_m": 8.0, "height_m": 12.0}]})

    @model_validator(mode="after")
    def _size(self) -> ExplicitTarget:
        if self.radius_m is None and self.footprint is None:
            raise ValueError("target needs radius_m or footprint")
        return self


class Budget(_Model):
    max_views: int = Field(15, ge=1, le=500, description="Views (frames) after which the mission ends.")
    max_path_m: float = Field(2000.0, gt=0, le=100_000, description=(
        "Flight path length limit (m), counted as the planner counts it: straight from home to the first "
        "view, then around the target between views."))


class SafetyLimits(_Model):
    standoff_m: float = Field(3.0, ge=0.5, le=200, description="Minimum distance from the target's bounds.")
    min_alt_m: float = Field(2.0, ge=0, le=1000, description="Minimum altitude above home.")
    max_alt_m: float = Field(120.0, gt=0, le=5000, description="Maximum altitude above home; it must exceed "
                             "`min_alt_m` (JSON Schema cannot state a rule between two fields: any other is a 422 "
                             "naming `safety`).")
    geofence_radius_m: float = Field(500.0, gt=0, le=50_000, description="Horizontal distance limit from home.")

    @model_validator(mode="after")
    def _order(self) -> SafetyLimits:
        if self.max_alt_m <= self.min_alt_m:
            raise ValueError("safety.max_alt_m must exceed safety.min_alt_m")
        return self


class MissionOptions(_Model):
    """Everything of a mission except its target."""

    name: str = Field("", max_length=200)
    planner: Annotated[str, Field(min_length=1, max_length=32, json_schema_extra={"enum": available_planners()})] \
        | None = Field(None, description="Planner name (GET /v1/planners); default the best available.")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    budget: Budget = Field(default_factory=Budget)
    safety: SafetyLimits = Field(default_factory=SafetyLimits)
    intrinsics: IntrinsicsModel | None = Field(None, description="Camera; default 320×240, 70° HFOV.")
    vehicle_url: str | None = Field(None, max_length=300, pattern=r"^(udp|udpin|udpout|tcp|tcpin|tcpout|serial)://.+",
                                    description="MAVSDK connection; without it the client flies the drone "
                                    "and reads GET next-view.")
    home: GeoPoint | None = Field(None, description="Launch point; default the vehicle's home or first frame.")
    reference_mesh: str | None = _reference_field("for reconstruction metrics")
    envelope: Literal["inspection", "thesis"] = Field("inspection", description=(
        "Where views may be: `inspection` flies down to `safety.standoff_m` from the target's bounds with the "
        "camera level at the wall (views above the roof look down at it), and a view counts as covering a "
        "surface within the `gsd_m` range and ≤ 60° off its normal; `thesis` is the thesis's full-frame shell "
        "with every view looking at the target centre."))
    gsd_m: float = Field(0.05, ge=0.002, le=1.0, description=(
        "Ground sampling distance the inspection must reach (m per pixel at the mission camera): the nbv "
        "planner covers surfaces from at most gsd_m × fx away."))

    @field_validator("reference_mesh")
    @classmethod
    def _reference(cls, v: str | None) -> str | None:
        return _check_reference(v)

    @field_validator("planner")
    @classmethod
    def _planner(cls, v: str | None) -> str | None:
        if v is not None:
            check_planner(v)
        return v


class MissionCreate(MissionOptions):
    target: ExplicitTarget

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "name": "tavern", "planner": "orbit", "budget": {"max_views": 15, "max_path_m": 1500},
        "target": {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0, "radius_m": 8.0, "height_m": 12.0}}]})


class DetectionInfo(_Model):
    box: list[float] = Field(..., description="x0, y0, x1, y1 (pixels) of the box used.")
    label: str
    score: float
    points: int = Field(..., description="Completed-depth points inside the box that made the estimate "
                        "(ground and background removed).")
    seen_depth_m: float | None = Field(None, description="Target depth along the line of sight the view shows.")
    assumed_depth_m: float | None = Field(None, description="Depth used: the seen one, or the width when the view "
                                          "shows less (single-view square-footprint assumption).")
    notes: list[str] = Field(default_factory=list, description="What the estimate dropped or assumed.")


class TargetOut(_Model):
    source: Literal["explicit", "detection"]
    origin: GeoOut = Field(..., description="Geodetic origin of the mission's ENU frame.")
    center_enu: list[float] = Field(..., description="Target centre (ENU, m) — the viewpoint sphere's centre.")
    bbox_enu: list[list[float]] = Field(..., description="[[xmin,ymin,zmin],[xmax,ymax,zmax]] (ENU, m).")
    center: GeoOut
    radius_m: float
    height_m: float
    detection: DetectionInfo | None = None


class SafetyOut(_Model):
    ok: bool
    adjusted: bool = False
    reasons: list[str] = Field(default_factory=list)


class ViewOut(_Model):
    seq: int
    kind: Literal["initial", "planned"]
    r_m: float
    azimuth_rad: float
    elevation_rad: float
    enu: list[float]
    lat_deg: float
    lon_deg: float
    alt_m: float = Field(..., description="AMSL.")
    rel_alt_m: float = Field(..., description="Above home (MAVLink mission item altitude).")
    yaw_deg: float = Field(..., description="Heading of the camera, compass degrees (0 = north, CW): towards "
                           "the target, or towards `look_enu` for an aimed view.")
    gimbal_pitch_deg: float = Field(..., description="Camera pitch, degrees (negative looks down): at the "
                                    "target centre in the thesis envelope, level at the wall in the inspection one, "
                                    "at `look_enu` for an aimed view.")
    via: list[list[float]] = Field(default_factory=list, description="Detour waypoints (ENU) flown first.")
    safety: SafetyOut
    coverage_estimate: float | None = Field(None, description=(
        "The planner's own estimate (nbv: from its surface model) of the share of the reachable surface covered "
        "at the GSD before this view; null for planners that keep no model."))
    look_enu: list[float] | None = Field(None, description=(
        "ENU point (m) the camera faces, for a view nbv aimed at one patch of uncovered surface; null when it "
        "looks where the envelope points it."))


class LinkOut(_Model):
    url: str | None = None
    state: LinkState = LinkState.NONE
    detail: str = ""
    position: GeoOut | None = None
    position_enu: list[float] | None = Field(None, description="`position` in the mission's ENU frame (m), "
                                             "converted by the server (conventions.geo) so clients need no geodesy.")
    mission_progress: list[int] | None = None


class MissionOut(_Model):
    id: str
    name: str
    state: MissionState
    planner: str
    seed: int
    target: TargetOut
    budget: Budget
    safety: SafetyLimits
    intrinsics: IntrinsicsModel
    home: GeoOut | None
    vehicle_url: str | None
    envelope: Literal["inspection", "thesis"]
    gsd_m: float
    coverage_estimate: float | None = Field(None, description=(
        "Live: the planner's estimate of the reachable surface covered at the GSD, as of its latest view "
        "(docs/planner.md says how it compares with the ground truth)."))
    frames: int
    accepted: int
    views_proposed: int
    path_m: float
    next_view: ViewOut | None
    end_reason: str | None
    link: LinkOut
    created_at: float
    updated_at: float

    @model_validator(mode="after")
    def _link_enu(self) -> MissionOut:
        p = self.link.position
        if p is not None and self.link.position_enu is None:
            from conventions.geo import geodetic_to_enu

            enu = geodetic_to_enu(p.lat_deg, p.lon_deg, p.alt_m, self.target.origin.model_dump())
            self.link.position_enu = [float(x) for x in enu]
        return self


class MissionList(_Model):
    missions: list[MissionOut]


class FrameResult(_Model):
    mission_id: str
    seq: int
    accepted: bool
    utility: float
    reward: float
    range_id: int
    n_features: int
    processing_ms: float = Field(..., description="Decode → next view committed, this frame's own work.")
    latency_ms: float = Field(..., description="Frame received → next view committed (includes waiting "
                              "behind earlier frames of the mission).")
    mission_state: MissionState
    done: bool = Field(..., description="True once the mission is finished (`mission_state` completed, aborted "
                       "or failed): no next view follows.")
    end_reason: str | None = None
    next_view: ViewOut | None = None
    duplicate: bool = Field(False, description="True when this frame (same mission_seq, capture time and "
                            "pose) was already acknowledged; the stored result is returned.")
    stale: bool = Field(False, description="True when the frame was taken farther than the capture tolerance "
                        "from the view it answers: stored, but not counted as that view (next_view unchanged).")
    capture_error_m: float | None = Field(None, description="Distance from the frame's position to the view it "
                                          "answers (m); null when no view was pending.")


_PoseRow = Annotated[list[Annotated[float, Field(ge=-MAX_ENU_M, le=MAX_ENU_M)]],
                     Field(min_length=4, max_length=4)]


def _rigid_pose_schema(schema: dict) -> None:
    """The pose's schema says what JSON Schema can of a rigid transform: three rows of numbers, then the row
    0 0 0 1 (each entry within conventions.wire.POSE_ROW_TOL). The rotation's determinant cannot be said."""
    row = schema["items"]
    last = {"type": "array", "minItems": 4, "maxItems": 4,
            "prefixItems": [{"type": "number", "minimum": lo, "maximum": hi} for lo, hi in POSE_LAST_ROW_BOUNDS]}
    schema["prefixItems"] = [row, row, row, last]
    del schema["items"]  # maxItems 4: nothing follows the four rows


class FrameMeta(_Model):
    """The ``meta`` part of a frame upload."""

    model_config = ConfigDict(extra="allow")

    timestamp: float = 0.0
    intrinsics: IntrinsicsModel
    pose: list[_PoseRow] = Field(..., min_length=4, max_length=4, json_schema_extra=_rigid_pose_schema,
                                 description="4×4 world_from_camera, ENU about `origin` (or the mission's origin "
                                 f"when omitted); entries within ±{MAX_ENU_M:g} m. A rigid transform: the last row "
                                 f"0 0 0 1 (each entry within ±{POSE_ROW_TOL:g}), and the upper-left 3×3 rotation's "
                                 f"determinant 1 (within ±{POSE_DET_TOL:g}; JSON Schema cannot state it: any other "
                                 "is a 422 naming `meta.pose`).")
    origin: GeoPoint | None = None
    mission_seq: int | None = Field(None, ge=0, le=MAX_DB_INT, description="Client frame number; a retry with "
                                    "the same number is answered from the stored result.")
    lat_deg: float | None = Field(None, ge=-90, le=90, description="The camera's own geodetic fix (used to "
                                  "place a detection when `origin` is omitted).")
    lon_deg: float | None = Field(None, ge=-180, le=180)
    alt_m: float | None = Field(None, ge=-500, le=9000, description="AMSL.")
    has_depth: bool = Field(False, description="WebSocket stream only: a depth message follows the RGB one.")

    @field_validator("pose")
    @classmethod
    def _rigid(cls, v: list[list[float]]) -> list[list[float]]:
        if not all(lo <= x <= hi for x, (lo, hi) in zip(v[3], POSE_LAST_ROW_BOUNDS, strict=True)):
            raise ValueError(f"the last row must be 0 0 0 1 (each entry within ±{POSE_ROW_TOL:g})")
        if not abs(float(np.linalg.det(np.asarray(v, dtype=np.float64)[:3, :3])) - 1.0) <= POSE_DET_TOL:
            raise ValueError(f"not a rigid transform: the rotation's determinant must be 1 (within "
                             f"±{POSE_DET_TOL:g})")
        return v


class NextView(_Model):
    mission_id: str
    mission_state: MissionState
    done: bool = Field(..., description="True once the mission is finished (`mission_state` completed, aborted "
                       "or failed): `view` is null.")
    view: ViewOut | None


class FrameSummary(_Model):
    seq: int
    timestamp: float
    received_at: float
    accepted: bool
    utility: float
    reward: float
    range_id: int
    viewpoint: list[float] = Field(..., description="r (m), azimuth, elevation (rad) about the target centre.")
    position_enu: list[float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    processing_ms: float
    perception: str
    files: list[str] = Field(..., description="Image kinds downloadable from /frames/{seq}/{kind}.png")
    view_seq: int | None = Field(None, description="The proposed view this frame answered (null: stale or "
                                 "none pending).")
    capture_error_m: float | None = Field(None, description="Distance to the view it answers (m).")
    stale: bool = Field(False, description="Taken beyond the capture tolerance from its view; not counted.")


class FrameList(_Model):
    frames: list[FrameSummary]


class ReconOut(_Model):
    id: str | None = Field(..., description="The job id; null while the mission has no job (state `none`).")
    mission_id: str
    state: JobState = Field(..., description="The job's state, in the mission's words: `completed` is its "
                            "success; `none`: no reconstruction was started yet (POST …/reconstruction starts one).")
    params: dict
    metrics: dict
    error: str | None
    created_at: float | None
    finished_at: float | None
    downloads: dict[str, str] = Field(default_factory=dict)


class ReconCreate(_Model):
    voxel_size_m: float | None = Field(None, gt=0.005, le=5.0, description="Default from the target size.")
    use: Literal["completed", "sparse"] = "completed"
    reference_mesh: str | None = _reference_field("for Chamfer/Hausdorff/coverage (default: the mission's)")
    reference_offset_enu: list[Annotated[float, Field(ge=-1e5, le=1e5)]] | None = Field(
        None, min_length=3, max_length=3, description="Shift (m) taking the reference mesh into the mission's "
        "ENU frame (each component within ±100 km).")

    @field_validator("reference_mesh")
    @classmethod
    def _reference(cls, v: str | None) -> str | None:
        return _check_reference(v)


class ReferenceMeshOut(_Model):
    name: str
    source: Literal["upload", "operator"] = Field(..., description="upload: this key's (PUT); operator: the "
                                                  "server's reference directory, visible to every key.")
    bytes: int
    vertices: int | None = Field(None, description="Known for uploads (checked when stored).")
    triangles: int | None = None
    modified_at: float


class ReferenceMeshList(_Model):
    meshes: list[ReferenceMeshOut] = Field(..., description="This key's uploads first; an upload shadows an "
                                           "operator mesh of the same name.")


class PlannerList(_Model):
    planners: list[str]
    default: str


class Health(_Model):
    status: Literal["ok"]
    version: str
    missions_running: int
    perception: str
