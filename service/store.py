"""Mission rows ⇄ API dicts, events, and the mission's files on disk (written atomically)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from conventions.frames import atomic_write, depth_to_png16, write_png
from service.db import EventRecord, FrameRecord, Mission, ReconJob, ViewRecord
from service.records import job_state


def mission_out(m: Mission) -> dict:
    """The row as service.models.MissionOut reads it (the API answers with that model)."""
    spec = m.spec_rec.to_dict()
    return {
        "id": m.id, "name": m.name, "state": m.state, "planner": m.planner, "seed": spec["seed"],
        "target": m.target, "budget": spec["budget"], "safety": spec["safety"],
        "intrinsics": spec["intrinsics"], "home": spec["home"], "envelope": spec["envelope"],
        "gsd_m": spec["gsd_m"], "coverage_estimate": m.coverage_estimate,
        "vehicle_url": spec["vehicle_url"], "frames": m.frames, "accepted": m.accepted,
        "views_proposed": m.views_proposed, "path_m": m.path_m, "next_view": m.next_view,
        "end_reason": m.end_reason, "link": m.link or {}, "created_at": m.created_at, "updated_at": m.updated_at,
    }


def get_owned(s: Session, mission_id: str, owner: str) -> Mission | None:
    m = s.get(Mission, mission_id)
    return m if m is not None and m.owner == owner else None


def add_event(s: Session, mission_id: str, type_: str, data: dict) -> None:
    s.add(EventRecord(mission_id=mission_id, type=type_, data=data, ts=time.time()))


def event_data(r: EventRecord) -> dict:
    """An event's data as the API sends it: a ``reconstruction`` event stored by an older version says
    ``done`` where the job state is now ``completed``."""
    if r.type == "reconstruction" and isinstance(state := r.data.get("state"), str):
        try:
            return {**r.data, "state": job_state(state).value}
        except ValueError:  # not a job state at all: sent as stored
            pass
    return r.data


def events_after(s: Session, mission_id: str, after: int, limit: int = 200) -> list[EventRecord]:
    q = (select(EventRecord).where(EventRecord.mission_id == mission_id, EventRecord.id > after)
         .order_by(EventRecord.id).limit(limit))
    return list(s.scalars(q))


def frames_of(s: Session, mission_id: str) -> list[FrameRecord]:
    return list(s.scalars(select(FrameRecord).where(FrameRecord.mission_id == mission_id)
                          .order_by(FrameRecord.seq)))


def captures_of(s: Session, mission_id: str) -> list[dict]:
    """Where each photo was taken (the frame's pose) beside the view it answered: the flown record."""
    views = {r.seq: r.data for r in s.scalars(select(ViewRecord).where(ViewRecord.mission_id == mission_id))}
    out = []
    for f in frames_of(s, mission_id):
        v = views.get(f.view_seq) if f.view_seq is not None else None
        out.append({"frame_seq": f.seq, "view_seq": f.view_seq, "stale": bool(f.stale),
                    "capture_error_m": f.capture_error_m,
                    "taken": {**f.geo, "enu": [row[3] for row in f.pose[:3]]},
                    "proposed": ({k: v.get(k) for k in ("lat_deg", "lon_deg", "alt_m", "enu", "yaw_deg",
                                                         "gimbal_pitch_deg", "look_enu")} if v else None)})
    return out


def latest_job(s: Session, mission_id: str) -> ReconJob | None:
    return s.scalar(select(ReconJob).where(ReconJob.mission_id == mission_id)
                    .order_by(ReconJob.created_at.desc()).limit(1))


IMAGE_KINDS = ("rgb", "sparse", "completed", "uncertainty")


def image_kinds(files: dict) -> list[str]:
    """The image kinds a frame has stored (downloadable from /frames/{seq}/{kind}.png)."""
    return [k for k in IMAGE_KINDS if k in files]


class MissionFiles:
    """data_dir/missions/<id>/{rgb,sparse,completed,uncertainty}/NNNNNN.png (depth as 16-bit millimetres) + recon/."""

    def __init__(self, data_dir: Path, mission_id: str):
        self.root = Path(data_dir) / "missions" / mission_id

    def write_frame(self, seq: int, rgb_upload: bytes, rgb_kind: str, sparse_upload: bytes | None,
                    sparse: np.ndarray | None, completed: np.ndarray | None,
                    variance: np.ndarray | None = None) -> dict:
        """The uploaded images are kept byte for byte (no re-encoding: it was the costliest write); a .npy
        sparse map is stored as the 16-bit millimetre PNG of the dataset format. The MC-dropout variance (m²)
        is stored as its standard deviation σ, 16-bit PNG in millimetres like depth (uncertainty/). A frame
        that was not perceived (stale) has no completed depth."""
        name = f"{seq:06d}"
        files = {"rgb": f"rgb/{name}.{rgb_kind}"}
        atomic_write(self.root / files["rgb"], rgb_upload)
        if completed is not None:
            files["completed"] = f"completed/{name}.png"
            write_png(self.root / files["completed"], depth_to_png16(completed))
        if variance is not None:
            files["uncertainty"] = f"uncertainty/{name}.png"
            sigma = np.sqrt(np.clip(np.nan_to_num(np.asarray(variance, np.float64)), 0.0, None))
            write_png(self.root / files["uncertainty"], depth_to_png16(sigma))
        if sparse is not None:
            files["sparse"] = f"sparse/{name}.png"
            if sparse_upload is not None:
                atomic_write(self.root / files["sparse"], sparse_upload)
            else:
                write_png(self.root / files["sparse"], depth_to_png16(sparse))
        return files

    def path(self, rel: str) -> Path:
        return self.root / rel

    @property
    def recon_dir(self) -> Path:
        return self.root / "recon"

    def remove(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)
