"""Reconstruction jobs: a mission's completed depth maps through the reconstruction pipeline
(perception.reconstruction: gate, photometric refinement, weighted TSDF, mesh), mesh export
(perception.meshio), metrics when a reference mesh is known. One job at a time in its
own worker thread: fusion is memory-hungry and must not starve the frame pipeline's pool. Reference meshes are
names, resolved by ReferenceMeshes in the owner's uploads and the operator's directory, never request paths."""

from __future__ import annotations

import logging
import math
import shutil
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from sqlalchemy import select

from conventions.camera import Intrinsics, Viewpoint
from conventions.frames import png16_to_depth, read_png, write_png
from service.db import Database, Mission, ReconJob
from service.records import JOB_ACTIVE_STATES, JobState
from service.references import ReferenceMeshes
from service.store import MissionFiles, add_event, frames_of

log = logging.getLogger(__name__)
SECTORS = 36  # azimuth sectors of the coverage estimate (10° each)
SEEN_HALF_WIDTH = math.radians(45.0)  # a camera's azimuth sees the target's surface facing within this of it


def job_out(j: ReconJob) -> dict:
    dl = {}
    if j.state == JobState.COMPLETED:
        base = f"/v1/missions/{j.mission_id}/reconstruction"
        dl = {"ply": f"{base}/mesh.ply", "glb": f"{base}/mesh.glb", "preview": f"{base}/preview.png"}
    return {"id": j.id, "mission_id": j.mission_id, "state": j.state, "params": j.params, "metrics": j.metrics,
            "error": j.error, "created_at": j.created_at, "finished_at": j.finished_at, "downloads": dl}


def azimuth_coverage(points: np.ndarray, center: np.ndarray, cameras: np.ndarray) -> float:
    """Share of the 36 azimuth sectors about the target centre that hold reconstructed surface *and* were
    photographed from within 45° of azimuth: a reference-free estimate of how much of the circumference the
    mission captured. Surface alone is no estimate: the fused faces of three views, and the ground about
    the target, reach into every sector."""
    if len(points) == 0 or len(cameras) == 0:
        return 0.0
    width = 2 * math.pi / SECTORS
    az = np.arctan2(points[:, 1] - center[1], points[:, 0] - center[0]) % (2 * math.pi)
    counts = np.bincount((az // width).astype(int).clip(0, SECTORS - 1), minlength=SECTORS)
    surface = counts >= max(3, len(points) // (SECTORS * 50))
    mid = (np.arange(SECTORS) + 0.5) * width
    cam = np.arctan2(cameras[:, 1] - center[1], cameras[:, 0] - center[0])
    gap = np.abs((mid[:, None] - cam[None, :] + math.pi) % (2 * math.pi) - math.pi)
    seen = np.any(gap <= SEEN_HALF_WIDTH + width / 2, axis=1)
    return float(np.mean(surface & seen))


def _png_depth(files: MissionFiles, rel: str | None) -> np.ndarray | None:
    """A stored 16-bit millimetre PNG (σ, sparse returns) in metres, or None where the frame has none."""
    if not rel or not files.path(rel).is_file():
        return None
    return png16_to_depth(read_png(files.path(rel)))


class ReconFailed(ValueError):
    """A reconstruction that cannot be made from the mission's data: its message is the client's to read."""


def job_error(e: Exception) -> str:
    """What a failed job's ``error`` tells the client: the reason when it is about the mission's data, a disk's
    complaint when files failed, and otherwise only that the server's log has it (no internal text)."""
    if isinstance(e, ReconFailed):
        return str(e)[:1900]
    if isinstance(e, OSError) and e.strerror:
        return f"the server could not read or write the mission's files: {e.strerror}"
    return "the reconstruction failed on the server; its log has the details (search for the job id)"


def fuse_mission(db: Database, data_dir: Path, mission_id: str, params: dict, out_dir: Path,
                 references: ReferenceMeshes | None = None) -> dict:
    from perception.meshio import export_mesh, render_mesh
    from perception.reconstruction import ReconFrame, Reconstructor

    with db.session() as s:
        m = s.get(Mission, mission_id)
        target, spec, owner = m.target, m.spec, m.owner
        frames = frames_of(s, mission_id)
    files = MissionFiles(data_dir, mission_id)
    bbox = np.asarray(target["bbox_enu"], dtype=np.float64)
    kind = "completed" if params.get("use", "completed") == "completed" else "sparse"
    # completed depth: gated, refined against the neighbouring views' colour, weighted
    # (perception.reconstruction)
    rec = Reconstructor(bbox, voxel_size=params.get("voxel_size_m"))
    center = np.asarray(target["center_enu"], dtype=np.float64)
    t0 = time.perf_counter()
    poses = []
    for f in frames:
        if kind not in f.files or f.stale:  # a stale frame answered no view: it is not the mission's data
            continue
        pose = np.asarray(f.pose, dtype=np.float64)
        completed = kind == "completed"  # with its MC-dropout σ and the sparse returns the gate reads
        sigma = _png_depth(files, f.files.get("uncertainty")) if completed else None
        sparse = _png_depth(files, f.files.get("sparse")) if completed else None
        rec.add(ReconFrame(png16_to_depth(read_png(files.path(f.files[kind]))), pose,
                           Intrinsics.from_dict(f.intrinsics), read_png(files.path(f.files["rgb"]), rgb=True),
                           completed=completed, sigma=sigma, sparse=sparse))
        poses.append(pose)
    mesh = rec.mesh()
    fuse_s = time.perf_counter() - t0
    if len(mesh.triangles) == 0:
        raise ReconFailed(f"the reconstruction is empty: none of the {len(frames)} frames' {kind} depth fell "
                         "inside the target box")
    out_dir.mkdir(parents=True, exist_ok=True)
    export_mesh(mesh, out_dir / "mesh.ply")
    export_mesh(mesh, out_dir / "mesh.glb")
    img = render_mesh(mesh, Viewpoint(0.0, math.radians(35), math.radians(30)), centre=center)
    write_png(out_dir / "preview.png", (np.clip(img, 0, 1) * 255).astype(np.uint8))
    verts = np.asarray(mesh.vertices)
    metrics: dict = {
        "frames": len(frames), "frames_integrated": rec.frames_integrated, "voxel_size_m": rec.voxel_size,
        "vertices": int(len(verts)), "triangles": int(len(mesh.triangles)), "fuse_s": round(fuse_s, 3),
        "coverage_estimate": azimuth_coverage(verts, center, np.array([p[:3, 3] for p in poses]).reshape(-1, 3)),
        "depth": kind, **({"gate": rec.gate.to_dict(), "photo_refine": rec.photo_stats} if kind == "completed"
                          else {}),
    }
    ref_name = params.get("reference_mesh") or spec.get("reference_mesh")
    if ref_name:
        ref = (references or ReferenceMeshes(data_dir / "references")).load(owner, ref_name)
        # the reference is in the scene's frame; the mission frame differs by the origin offset
        shift = np.asarray(params.get("reference_offset_enu") or [0.0, 0.0, 0.0], dtype=np.float64)
        ref.translate(shift)
        # measured against the reference's own extent: cropping it to the *estimated* box would score only
        # the part of the target the estimate happened to cover
        # and, as everywhere (docs/design.md metrics), only the surface the 288-view hemisphere scan of the
        # target's shell can see; coverage_all / chamfer_all_m count all of it
        ab = ref.get_axis_aligned_bounding_box()
        ref_box = np.array([ab.get_min_bound(), ab.get_max_bound()])
        rm = rec.metrics(ref, target_bbox=ref_box)
        metrics.update({k: v for k, v in rm.items() if k not in metrics and (isinstance(v, int | float | str)
                                                                             or v is None)})
    return metrics


class ReconService:
    def __init__(self, db: Database, data_dir: Path, manager, references: ReferenceMeshes | None = None):
        self.db = db
        self.data_dir = Path(data_dir)
        self.manager = manager
        self.references = references or ReferenceMeshes(self.data_dir / "references")
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="recon")
        # replica mode: each job names its replica; another reruns it once that one's heartbeat is dead
        self.replica = getattr(manager, "replica", None)
        if self.replica is not None:
            self.replica.recon = self

    async def resume(self) -> None:
        """Jobs interrupted by a restart run again from the start (fusion is deterministic)."""
        with self.db.session() as s:
            ids = list(s.scalars(select(ReconJob.id).where(ReconJob.state.in_(list(JOB_ACTIVE_STATES)))))
        for jid in ids:
            self.pool.submit(self._run, jid)

    def start(self, mission_id: str, params: dict) -> dict:
        j = ReconJob(id=uuid.uuid4().hex[:12], mission_id=mission_id, state=JobState.QUEUED, params=params,
                     metrics={}, created_at=time.time(), replica_id=self.replica.id if self.replica else None)
        with self.db.session() as s:
            s.add(j)
            add_event(s, mission_id, "reconstruction", {"job": j.id, "state": JobState.QUEUED})
        log.info("mission %s: reconstruction %s %s: will fuse the frames' %s", mission_id, j.id, JobState.QUEUED,
                 "sparse depth" if params.get("use") == "sparse" else "depth-completed maps",
                 extra={"mission_id": mission_id})
        self.manager.wake(mission_id)
        self.pool.submit(self._run, j.id)
        return job_out(j)

    def rerun(self, job_id: str) -> None:
        """Replica mode: a job this replica took over from a dead one runs again from the start."""
        self.pool.submit(self._run, job_id)

    def out_dir(self, mission_id: str, job_id: str) -> Path:
        return MissionFiles(self.data_dir, mission_id).recon_dir / job_id

    def _work_dir(self, mission_id: str, job_id: str) -> Path:
        """Where this run writes; renamed to out_dir when its result commits. Replicas: a run per replica, so a
        stalled one that lost the job never writes into the files of the one that took it over."""
        out = self.out_dir(mission_id, job_id)
        return out if self.replica is None else out.with_name(f"{job_id}.{self.replica.id}.tmp")

    def _set(self, job_id: str, publish: Path | None = None, **kw) -> str:
        with self.db.session() as s:
            if self.replica is None:
                j = s.get(ReconJob, job_id)
            else:  # the fence: a job another replica took over is no longer this one's to update
                j = self.replica.leases.holds_job(s, job_id)
            if j is None:
                return ""
            if publish is not None and publish != (out := self.out_dir(j.mission_id, job_id)):
                shutil.rmtree(out, ignore_errors=True)  # a run that died between its rename and its commit
                publish.rename(out)
                for stale in out.parent.glob(f"{job_id}.*.tmp"):  # what dead replicas' runs left behind
                    shutil.rmtree(stale, ignore_errors=True)
            for k, v in kw.items():
                setattr(j, k, v)
            add_event(s, j.mission_id, "reconstruction", {"job": job_id, "state": j.state,
                                                          **({"metrics": j.metrics} if j.state == JobState.COMPLETED else {})})
            mid = j.mission_id
        self.manager.wake(mid)
        return mid

    def _run(self, job_id: str) -> None:
        with self.db.session() as s:
            j = s.get(ReconJob, job_id)
            if j is None:
                return
            mid, params = j.mission_id, dict(j.params)
        if not self._set(job_id, state=JobState.RUNNING):
            return  # taken over by another replica
        work = self._work_dir(mid, job_id)
        try:
            if work != self.out_dir(mid, job_id):
                shutil.rmtree(work, ignore_errors=True)
            metrics = fuse_mission(self.db, self.data_dir, mid, params, work, self.references)
            if not self._set(job_id, publish=work, state=JobState.COMPLETED, metrics=metrics, finished_at=time.time()):
                shutil.rmtree(work, ignore_errors=True)  # another replica took the job: its result counts
            else:
                log.info("mission %s: reconstruction %s %s: %d of %d frames fused in %.1f s, %d vertices, coverage "
                         "estimate %.2f", mid, job_id, JobState.COMPLETED, metrics["frames_integrated"],
                         metrics["frames"], metrics["fuse_s"], metrics["vertices"], metrics["coverage_estimate"],
                         extra={"mission_id": mid})
        except Exception as e:  # reported on the job; the service stays up
            log.exception("mission %s: reconstruction %s %s", mid, job_id, JobState.FAILED, extra={"mission_id": mid})
            self._set(job_id, state=JobState.FAILED, error=job_error(e), finished_at=time.time())
            if work != self.out_dir(mid, job_id):
                shutil.rmtree(work, ignore_errors=True)

    def shutdown(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
