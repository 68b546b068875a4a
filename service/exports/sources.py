"""Where exports read from: a service mission (its rows, files and latest finished reconstruction), or a
dataset directory on disk (conventions.frames)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sqlalchemy import select

from conventions.camera import Intrinsics
from conventions.frames import Dataset
from conventions.geo import DEFAULT_HOME, GeoPoint
from service.exports.base import Cloud, ExportFrame, ExportSource


def mission_source(db, data_dir: Path, mission_id: str) -> ExportSource:
    """The mission's frames (RGB as uploaded, completed depth), planned views, origin and, when its latest
    reconstruction finished, the fused surface (mesh.ply's vertices) and the ENU meshes."""
    from service.db import Mission, ViewRecord
    from service.records import JobState
    from service.store import MissionFiles, frames_of, latest_job

    with db.session() as s:
        m = s.get(Mission, mission_id)
        if m is None:
            raise KeyError(mission_id)
        target = dict(m.target)
        rows = frames_of(s, mission_id)
        views = [v.data for v in s.scalars(select(ViewRecord).where(ViewRecord.mission_id == mission_id)
                                           .order_by(ViewRecord.seq))]
        job = latest_job(s, mission_id)
        job_id = job.id if job is not None and job.state == JobState.COMPLETED else None
    files = MissionFiles(data_dir, mission_id)
    frames = []
    for f in rows:
        rgb = files.path(f.files["rgb"])
        depth = files.path(f.files["completed"]) if "completed" in f.files else None
        frames.append(ExportFrame(
            name=rgb.name, rgb=rgb, pose=np.asarray(f.pose, dtype=np.float64),
            intrinsics=Intrinsics.from_dict(f.intrinsics), timestamp=float(f.timestamp), depth=depth,
            properties={"seq": f.seq, "accepted": bool(f.accepted), "utility": float(f.utility)}))
    planned: list[np.ndarray] = []
    for v in views:  # detour points first: the vehicle flies them on the way to the view
        planned += [np.asarray(p, dtype=np.float64) for p in v.get("via", [])]
        planned.append(np.asarray(v["enu"], dtype=np.float64))
    meshes: list[Path] = []
    loader = None
    if job_id is not None:
        out = files.recon_dir / job_id
        meshes = [p for p in (out / "mesh.ply", out / "mesh.glb") if p.is_file()]
        if (out / "mesh.ply").is_file():
            def loader() -> Cloud:
                return Cloud.read(out / "mesh.ply")
    o = target["origin"]
    return ExportSource(name=mission_id, origin=GeoPoint(float(o["lat_deg"]), float(o["lon_deg"]),
                                                         float(o["alt_m"])),
                        frames=frames, cloud_loader=loader, meshes=meshes, planned=planned,
                        target_center=np.asarray(target["center_enu"], dtype=np.float64))


def dataset_source(root: Path, origin: GeoPoint | None = None, cloud: Path | None = None,
                   work_dir: Path | None = None) -> ExportSource:
    """A dataset directory. Depth: the dense ``depth/`` maps, else the ``sparse/`` samples. The cloud: the
    given PLY, else the dataset's depth fused by perception.tsdf (its mesh also goes to ``work_dir`` as the
    ENU mesh.ply/.glb of the LAS export). Datasets carry no geodetic origin: ``origin`` (default: the
    simulator's home, DEFAULT_HOME, where flightsim puts every scene)."""
    ds = Dataset(root)
    meta_origin = ds.meta.get("origin")
    if origin is None:
        origin = (GeoPoint(float(meta_origin["lat_deg"]), float(meta_origin["lon_deg"]), float(meta_origin["alt_m"]))
                  if meta_origin else GeoPoint(*DEFAULT_HOME))
    frames = []
    for rec in ds.records:
        name = rec["name"]
        depth = next((p for p in (ds.root / "depth" / f"{name}.png", ds.root / "sparse" / f"{name}.png")
                      if p.is_file()), None)
        frames.append(ExportFrame(name=f"{name}.png", rgb=ds.root / "rgb" / f"{name}.png",
                                  pose=np.asarray(rec["pose"], dtype=np.float64), intrinsics=ds.intrinsics,
                                  timestamp=float(rec.get("timestamp", 0.0)), depth=depth,
                                  properties={"index": int(rec["index"])}))
    src = ExportSource(name=Path(root).resolve().name, origin=origin, frames=frames)
    center = (ds.target or {}).get("center")
    src.target_center = np.asarray(center, dtype=np.float64) if center is not None else None
    if cloud is not None:
        src.cloud_loader = lambda: Cloud.read(cloud)
        src.meshes = [Path(cloud)]
    elif any(f.depth is not None for f in frames):
        src.cloud_loader = lambda: _fuse(ds, src, work_dir)
    else:
        src.cloud_missing = "the dataset has no depth to fuse; pass one with --cloud"
    return src


def _fuse(ds: Dataset, src: ExportSource, work_dir: Path | None) -> Cloud | None:
    import open3d as o3d

    from perception.meshio import export_mesh
    from perception.reconstruction import reconstruct_dataset
    from perception.tsdf import target_bbox_of

    use = "depth" if (ds.root / "depth").is_dir() else "sparse"
    try:
        bbox = target_bbox_of(ds)
    except ValueError as e:  # nothing to crop the fusion to: the user names a cloud instead
        src.cloud_missing = f"{e}; pass one with --cloud"
        return None
    rec = reconstruct_dataset(ds, use=use, target_bbox=bbox)
    pc: o3d.geometry.PointCloud = rec.point_cloud()
    if len(pc.points) == 0:
        src.cloud_missing = f"its {use} depth fused to no surface inside the target box; pass one with --cloud"
        return None
    if work_dir is not None:
        mesh = rec.mesh()
        if len(mesh.triangles):
            work_dir.mkdir(parents=True, exist_ok=True)
            src.meshes = [export_mesh(mesh, work_dir / "mesh.ply"), export_mesh(mesh, work_dir / "mesh.glb")]
    cols = (np.clip(np.asarray(pc.colors), 0, 1) * 255).round().astype(np.uint8) if pc.has_colors() else None
    return Cloud(np.asarray(pc.points, dtype=np.float64), cols)
