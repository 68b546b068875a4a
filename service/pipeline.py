"""The frame pipeline: decode → (dedup, capture check) → perceive → BoV → plan → proposal, committed in one
transaction with the frame's files, so every acknowledged frame is on disk and in the database (with the
planner and BoV state) before its answer leaves. Runs in worker threads, never on the event loop.

A frame answers the mission's pending view. One taken farther than the capture tolerance from that view
(a vehicle that photographed on its way, or before it had the new waypoint) is stored and answered, flagged
``stale``, and not counted: it feeds neither the BoV nor the planner, and the view stays pending."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import func, select

from conventions.camera import Intrinsics, position_to_viewpoint
from conventions.geo import enu_to_geodetic, origin_offset
from service import engines
from service.brain import Brain
from service.db import Database, FrameRecord, Mission, ViewRecord
from service.records import FINISHED_STATES, FrameIn, FrameRejected, MissionConflict, MissionState, View
from service.store import MissionFiles, add_event, image_kinds

CAPTURE_TOLERANCE_M = 2.0


@dataclass
class MissionCore:
    """What the pipeline keeps per running mission: its brain, and the lock that orders its frames."""

    id: str
    brain: Brain | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class Capture:
    """One uploaded frame on its way through the pipeline, in the mission's frame."""

    fi: FrameIn
    frame: object  # conventions.frames.Frame
    sparse: np.ndarray | None
    pose: np.ndarray
    vp: object  # conventions.camera.Viewpoint
    cseq: int | None
    pending: View | None  # the view it answers
    error_m: float | None  # its distance from that view
    t0: float


class FramePipeline:
    def __init__(self, db: Database, data_dir: Path, perception: engines.PerceptionEngine, metrics=None,
                 capture_tolerance_m: float = CAPTURE_TOLERANCE_M, on_change: Callable[[str], None] | None = None):
        self.db = db
        self.data_dir = Path(data_dir)
        self.perception = perception
        self.metrics = metrics
        self.tolerance = float(capture_tolerance_m)
        self.on_change = on_change or (lambda _mid: None)

    # ---- decoding ---------------------------------------------------------------------------------------
    def decode(self, fi: FrameIn):
        """The frame and its sparse depth (None when none was sent); FrameRejected names the bad field."""
        meta = fi.meta
        intr = Intrinsics.from_dict(meta["intrinsics"])
        try:
            if fi.depth_kind == "npy":
                frame = engines.decode_frame(fi.rgb, None, meta)
                sparse = engines.decode_npy_depth(fi.depth)
            else:
                frame = engines.decode_frame(fi.rgb, fi.depth, meta)
                sparse = frame.sparse_depth
        except (ValueError, KeyError, TypeError) as e:
            raise FrameRejected(str(e)) from e
        h, w = frame.rgb.shape[:2]
        if (w, h) != (intr.width, intr.height):
            raise FrameRejected(f"rgb: image is {w}×{h} but meta.intrinsics says {intr.width}×{intr.height}")
        if sparse is not None and sparse.shape != (h, w):
            raise FrameRejected(f"sparse_depth: shape {sparse.shape[1]}×{sparse.shape[0]} does not match "
                                f"the {w}×{h} image")
        return frame, sparse

    # ---- a mission's brain --------------------------------------------------------------------------------
    def init(self, core: MissionCore) -> None:
        """Loads the mission's brain; a fresh mission gets its initial views and its first proposal."""
        with self.db.session() as s:
            m = s.get(Mission, core.id)
            brain = Brain(m)
            if brain.fresh:
                brain.init_views()
                view, rejected, end = brain.propose(0, None, m.path_m)
                self._store_proposal(s, m, brain, view, rejected, end)
            core.brain = brain
        self.on_change(core.id)

    def reload(self, core: MissionCore) -> None:
        with self.db.session() as s:
            core.brain = Brain(s.get(Mission, core.id))

    # ---- one frame --------------------------------------------------------------------------------------
    def process(self, core: MissionCore, fi: FrameIn) -> dict:
        """The frame's answer (a FrameResult dict). Raises FrameRejected (422) or MissionConflict (409)."""
        t0 = time.perf_counter()
        with core.lock:
            pose = self._mission_pose(core.brain, fi)
            cseq = fi.meta.get("mission_seq")
            if cseq is not None and (dup := self._duplicate(core.id, cseq, fi, pose)) is not None:
                return {**dup.result, "duplicate": True}
            frame, sparse = self.decode(fi)
            with self.db.session() as s:  # short: perception must not run inside a transaction
                m = s.get(Mission, core.id)
                state, pending = m.state, m.next_view_rec
            if state in FINISHED_STATES:
                raise MissionConflict(f"mission is {state}; it takes no more frames")
            pos = pose[:3, 3]
            try:
                vp = position_to_viewpoint(core.brain.center, pos)
            except ValueError as e:
                raise FrameRejected(f"meta.pose: {e}") from e
            err = float(np.linalg.norm(pos - pending.position)) if pending is not None else None
            cap = Capture(fi, frame, sparse, pose, vp, cseq, pending, err, t0)
            if err is not None and err > self.tolerance:
                result = self._stale(core, cap)
                accepted = False
            else:
                try:
                    perceived = self.perception.perceive(frame.rgb, sparse, frame.intrinsics, detect=False)
                except ValueError as e:
                    raise FrameRejected(str(e)) from e
                try:
                    result, accepted = self._commit(core, cap, perceived)
                except (FrameRejected, MissionConflict):
                    raise
                except BaseException:
                    # the BoV/planner may already hold this frame; rebuild them from the last committed state
                    self.reload(core)
                    raise
        if self.metrics is not None and not result["stale"]:
            self.metrics.observe_frame(result["processing_ms"] / 1000.0, accepted)
        self.on_change(core.id)
        return result

    @staticmethod
    def _mission_pose(brain: Brain, fi: FrameIn) -> np.ndarray:
        try:
            pose = np.asarray(fi.meta["pose"], dtype=np.float64).reshape(4, 4).copy()
        except (KeyError, ValueError, TypeError) as e:
            raise FrameRejected(f"meta.pose: not a 4×4 matrix ({e})") from e
        try:
            pose[:3, 3] += origin_offset(fi.meta.get("origin"), brain.origin)
        except (KeyError, ValueError, TypeError) as e:
            raise FrameRejected(f"meta.origin: {e}") from e
        return pose

    def _duplicate(self, mid: str, cseq: int, fi: FrameIn, pose: np.ndarray) -> FrameRecord | None:
        """The stored frame this upload repeats: same client number, capture time and pose. A vehicle
        restarts item numbering with every upload, and a ground station may send no time at all, so a
        frame from somewhere else is a new frame even when its number and time match."""
        with self.db.session() as s:
            rows = s.scalars(select(FrameRecord).where(
                FrameRecord.mission_id == mid, FrameRecord.client_seq == cseq,
                FrameRecord.timestamp == float(fi.meta.get("timestamp", 0.0))))
            for r in rows:
                if np.allclose(np.asarray(r.pose), pose, atol=1e-6):
                    return r
        return None

    @staticmethod
    def _next_seq(s, mid: str) -> int:
        return int(s.scalar(select(func.count()).select_from(FrameRecord).where(FrameRecord.mission_id == mid))
                   or 0)

    def _record(self, core: MissionCore, cap: Capture, seq: int) -> dict:
        lat, lon, alt = enu_to_geodetic(cap.pose[:3, 3], core.brain.origin)
        return dict(mission_id=core.id, seq=seq, client_seq=cap.cseq, received_at=cap.fi.received_at,
                    timestamp=float(cap.frame.timestamp), pose=cap.pose.tolist(),
                    intrinsics=cap.frame.intrinsics.to_dict(), viewpoint=cap.vp.as_array().tolist(),
                    geo={"lat_deg": lat, "lon_deg": lon, "alt_m": alt}, capture_error_m=cap.error_m)

    def _files(self, core: MissionCore, cap: Capture, seq: int, perceived) -> dict:
        kind = "jpg" if cap.fi.rgb[:3] == b"\xff\xd8\xff" else "png"
        upload = cap.fi.depth if cap.fi.depth_kind == "png" else None
        return MissionFiles(self.data_dir, core.id).write_frame(
            seq, cap.fi.rgb, kind, upload, cap.sparse, perceived.depth if perceived else None,
            perceived.variance if perceived else None)

    def _commit(self, core: MissionCore, cap: Capture, perceived) -> tuple[dict, bool]:
        brain, pos, pending = core.brain, cap.pose[:3, 3], cap.pending
        with self.db.session() as s:
            m = s.get(Mission, core.id)
            if m.state in FINISHED_STATES:
                raise MissionConflict(f"mission is {m.state}; it takes no more frames")
            upd = brain.bov.update(cap.frame.rgb, cap.vp)
            brain.planner.observe(engines.observation(cap.frame.rgb, perceived.depth, cap.pose, cap.vp, upd))
            seq = self._next_seq(s, m.id)
            files = self._files(core, cap, seq, perceived)
            # the budget's metric, the planner context's (Brain.leg_m): what the planner and the gate count
            m.path_m += brain.leg_m(np.asarray(m.last_position) if m.last_position else None, pos)
            m.frames += 1
            m.accepted += int(upd.accepted)
            m.last_position = pos.tolist()
            if pending is not None:
                s.execute(ViewRecord.__table__.update()
                          .where(ViewRecord.mission_id == m.id, ViewRecord.seq == pending.seq)
                          .values(status="flown"))
            if (spent := brain.budget_spent(m.frames, m.path_m)) is not None:
                view, rejected, end = None, [], spent
            else:
                view, rejected, end = brain.propose(m.views_proposed, pos, m.path_m)
            ms = (time.perf_counter() - cap.t0) * 1000.0
            result = {
                "mission_id": m.id, "seq": seq, "accepted": bool(upd.accepted),
                "utility": float(upd.utility), "reward": float(upd.reward), "range_id": int(upd.range_id),
                "n_features": int(upd.n_features), "processing_ms": ms,
                "latency_ms": (time.time() - cap.fi.received_at) * 1000.0,
                "mission_state": MissionState.COMPLETED if end else m.state, "done": end is not None,
                "end_reason": end, "next_view": view.to_dict() if view else None, "duplicate": False,
                "stale": False, "capture_error_m": cap.error_m,
            }
            s.add(FrameRecord(**self._record(core, cap, seq), accepted=bool(upd.accepted),
                              utility=float(upd.utility), reward=float(upd.reward), range_id=int(upd.range_id),
                              n_features=int(upd.n_features), processing_ms=ms,
                              files={**files, "perception": perceived.method}, result=result,
                              view_seq=pending.seq if pending is not None else None, stale=False))
            add_event(s, m.id, "frame", {**{k: result[k] for k in ("seq", "accepted", "utility", "reward",
                                                                   "range_id", "capture_error_m")},
                                         "viewpoint": cap.vp.as_array().tolist(), "position_enu": pos.tolist(),
                                         "files": image_kinds(files), "perception": perceived.method})
            add_event(s, m.id, "progress", {"frames": m.frames, "max_views": brain.ctx.budget_views,
                                            "accepted": m.accepted, "path_m": m.path_m})
            self._store_proposal(s, m, brain, view, rejected, end, bov_changed=bool(upd.accepted))
        return result, bool(upd.accepted)

    def _stale(self, core: MissionCore, cap: Capture) -> dict:
        """Stored (the photo is real and its pose known) but not counted; no perception is spent on it."""
        with self.db.session() as s:
            m = s.get(Mission, core.id)
            if m.state in FINISHED_STATES:
                raise MissionConflict(f"mission is {m.state}; it takes no more frames")
            seq = self._next_seq(s, m.id)
            files = self._files(core, cap, seq, None)
            ms = (time.perf_counter() - cap.t0) * 1000.0
            result = {"mission_id": m.id, "seq": seq, "accepted": False, "utility": 0.0, "reward": 0.0,
                      "range_id": -1, "n_features": 0, "processing_ms": ms,
                      "latency_ms": (time.time() - cap.fi.received_at) * 1000.0, "mission_state": m.state,
                      "done": False, "end_reason": None, "next_view": m.next_view, "duplicate": False,
                      "stale": True, "capture_error_m": cap.error_m}
            s.add(FrameRecord(**self._record(core, cap, seq), accepted=False, utility=0.0, reward=0.0,
                              range_id=-1, n_features=0, processing_ms=ms, files={**files, "perception": "none"},
                              result=result, view_seq=None, stale=True))
            add_event(s, m.id, "stale_frame", {"seq": seq, "view_seq": cap.pending.seq,
                                               "capture_error_m": cap.error_m, "tolerance_m": self.tolerance,
                                               "position_enu": cap.pose[:3, 3].tolist(),
                                               "view_enu": cap.pending.enu})
        return result

    @staticmethod
    def _store_proposal(s, m: Mission, brain: Brain, view: View | None, rejected, end,
                        bov_changed: bool = True) -> None:
        for r in rejected:
            add_event(s, m.id, "view_rejected", r)
        m.next_view = view.to_dict() if view is not None else None
        if brain.coverage_estimate is not None:  # also when the planner stops: its last word on coverage
            m.coverage_estimate = brain.coverage_estimate
        m.pending_views = brain.pending
        m.planner_state = brain.planner.state_bytes()
        if bov_changed:  # a rejected view leaves the BoV as it was; its megabytes are not rewritten per frame
            m.bov_state = brain.bov.to_bytes()
        m.updated_at = time.time()
        if view is not None:
            m.views_proposed += 1
            s.add(ViewRecord(mission_id=m.id, seq=view.seq, data=view.to_dict()))
            add_event(s, m.id, "view", view.to_dict())
        if end is not None:
            m.state, m.end_reason = MissionState.COMPLETED, end
            add_event(s, m.id, "state", {"state": MissionState.COMPLETED, "reason": end})
