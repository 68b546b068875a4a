"""Mission orchestration: one asyncio task per running mission consumes its frames in order; perception,
BoV and planner run in a thread pool off the event loop; every acknowledged frame is on disk and in the
database (with the planner and BoV state) before its answer leaves."""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from sqlalchemy import select

from conventions.camera import Intrinsics, Viewpoint, position_to_viewpoint, viewpoint_position, yaw_towards
from conventions.geo import enu_to_geodetic, geodetic_to_enu, origin_offset, yaw_to_heading_deg
from service import engines
from service.db import Database, FrameRecord, Mission, ViewRecord
from service.models import FINISHED_STATES
from service.safety import SafetyGate
from service.store import MissionFiles, add_event, default_intrinsics, image_kinds

log = logging.getLogger(__name__)

MAX_PROPOSALS = 8  # unsafe proposals tolerated per step before the mission ends for want of a safe view


class FrameRejected(ValueError):
    """Bad frame input: answered 422, naming the field."""


class MissionConflict(Exception):
    """The mission's state forbids the request: answered 409."""


@dataclass
class FrameIn:
    rgb: bytes
    depth: bytes | None
    depth_kind: str  # png | npy
    meta: dict
    received_at: float = field(default_factory=time.time)


class Brain:
    """A mission's planner, Bag of Views and safety gate, rebuilt from the database after a restart."""

    def __init__(self, m: Mission):
        spec, target = m.spec, m.target
        self.center = np.asarray(target["center_enu"], dtype=np.float64)
        self.bbox = np.asarray(target["bbox_enu"], dtype=np.float64)
        self.intr = Intrinsics.from_dict(spec.get("intrinsics") or default_intrinsics())
        self.origin = target["origin"]
        home = spec.get("home")
        self.home = (geodetic_to_enu(home["lat_deg"], home["lon_deg"], home["alt_m"], self.origin)
                     if home else np.array([self.center[0], self.center[1], self.bbox[0][2]]))
        self.gate = SafetyGate(self.bbox, self.home, spec["safety"], spec["budget"]["max_path_m"])
        if m.planner_state:
            self.planner = engines.planner_from_state(m.planner_state)
        else:
            start = np.asarray(m.last_position) if m.last_position else self.home
            ctx = engines.make_context(target, self.intr, spec["budget"], start)
            self.planner = engines.new_planner(m.planner, ctx, spec.get("seed", 0))
        self.bov = engines.bov_from_bytes(m.bov_state) if m.bov_state else engines.new_bov(spec.get("seed", 0))
        self.pending: list[list[float]] = list(m.pending_views or [])
        self.fresh = not m.planner_state

    def init_views(self) -> None:
        self.pending = [v.as_array().tolist() for v in self.planner.initial_views()]

    def view_dict(self, seq: int, kind: str, pos: np.ndarray, verdict) -> dict:
        vp = position_to_viewpoint(self.center, pos)
        lat, lon, alt = enu_to_geodetic(pos, self.origin)
        return {
            "seq": seq, "kind": kind, "r_m": vp.r, "azimuth_rad": vp.azimuth, "elevation_rad": vp.elevation,
            "enu": [float(x) for x in pos], "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
            "rel_alt_m": float(pos[2] - self.home[2]),
            "yaw_deg": yaw_to_heading_deg(yaw_towards(pos, self.center)),
            "gimbal_pitch_deg": -math.degrees(vp.elevation),
            "via": [[float(x) for x in v] for v in verdict.via],
            "safety": {"ok": True, "adjusted": verdict.adjusted, "reasons": verdict.reasons},
        }

    def propose(self, seq: int, current: np.ndarray | None, path_m: float) -> tuple[dict | None, list, str | None]:
        """Next safe view, the rejected proposals on the way, and the end reason when there is none."""
        rejected = []
        for _ in range(MAX_PROPOSALS):
            if self.pending:
                vp, kind = Viewpoint(*self.pending.pop(0)), "initial"
            else:
                vp, kind = self.planner.next_view(), "planned"
                if vp is None:
                    return None, rejected, "planner finished (budget, path or full pass)"
            pos = viewpoint_position(self.center, vp)
            verdict = self.gate.check(current, pos, path_m, self.center)
            if verdict.ok:
                return self.view_dict(seq, kind, verdict.position, verdict), rejected, None
            rejected.append({"r": vp.r, "azimuth": vp.azimuth, "elevation": vp.elevation,
                             "reasons": verdict.reasons})
        return None, rejected, "no safe view: the planner kept proposing unsafe views"


class Runtime:
    def __init__(self, mission_id: str):
        self.id = mission_id
        self.queue: asyncio.Queue = asyncio.Queue()
        self.brain: Brain | None = None
        self.task: asyncio.Task | None = None
        self.link_task: asyncio.Task | None = None
        self.ready = asyncio.Event()
        self.home_known = asyncio.Event()  # a vehicle mission plans from the vehicle's home
        self.view_changed = asyncio.Event()
        self.lock = threading.Lock()


class MissionManager:
    def __init__(self, db: Database, data_dir: Path, perception: engines.PerceptionEngine, threads: int = 2,
                 link_factory=None, metrics=None):
        self.db = db
        self.data_dir = Path(data_dir)
        self.perception = perception
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mission")
        self.runtimes: dict[str, Runtime] = {}
        self.link_factory = link_factory
        self.metrics = metrics
        self.loop: asyncio.AbstractEventLoop | None = None
        self.notify: dict[str, asyncio.Event] = {}

    # ---- lifecycle --------------------------------------------------------------------------------------
    async def resume_all(self) -> None:
        self.loop = asyncio.get_running_loop()
        with self.db.session() as s:
            ids = list(s.scalars(select(Mission.id).where(Mission.state.in_(("running", "paused")))))
        for mid in ids:
            log.info("resuming mission %s", mid)
            await self._spawn(mid)

    async def shutdown(self) -> None:
        for rt in list(self.runtimes.values()):
            for t in (rt.task, rt.link_task):
                if t is not None:
                    t.cancel()
        for rt in list(self.runtimes.values()):
            for t in (rt.task, rt.link_task):
                if t is not None:
                    try:
                        await t
                    except (asyncio.CancelledError, Exception):
                        pass
        self.runtimes.clear()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def wake(self, mission_id: str) -> None:
        ev = self.notify.get(mission_id)
        if ev is not None and self.loop is not None:
            self.loop.call_soon_threadsafe(ev.set)

    def waiter(self, mission_id: str) -> asyncio.Event:
        return self.notify.setdefault(mission_id, asyncio.Event())

    def running_count(self) -> int:
        return len(self.runtimes)

    # ---- commands ---------------------------------------------------------------------------------------
    async def start(self, mission_id: str) -> None:
        def _mark():
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m.state in FINISHED_STATES:
                    raise MissionConflict(f"mission is {m.state}; it cannot be started again")
                if m.state in ("running", "paused"):
                    return False
                m.state, m.updated_at = "running", time.time()
                add_event(s, mission_id, "state", {"state": "running"})
                return True

        if await asyncio.get_running_loop().run_in_executor(self.pool, _mark):
            self.wake(mission_id)
        rt = await self._spawn(mission_id)
        with self.db.session() as s:
            has_vehicle = bool(s.get(Mission, mission_id).spec.get("vehicle_url"))
        if not has_vehicle:
            await asyncio.wait_for(rt.ready.wait(), timeout=120)

    async def abort(self, mission_id: str, reason: str = "aborted by client") -> None:
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            if m.state in FINISHED_STATES:
                raise MissionConflict(f"mission is already {m.state}")
        await self._finish(mission_id, "aborted", reason)

    async def delete(self, mission_id: str) -> None:
        rt = self.runtimes.pop(mission_id, None)
        if rt is not None:
            await self._stop_runtime(rt, rtl=True)
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            if m is not None:
                s.delete(m)
        MissionFiles(self.data_dir, mission_id).remove()

    async def submit(self, mission_id: str, frame: FrameIn) -> dict:
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            state = m.state
        if state in FINISHED_STATES:
            raise MissionConflict(f"mission is {state}; it takes no more frames")
        if state == "created":
            raise MissionConflict("mission is not started: POST /v1/missions/{id}/start first")
        rt = self.runtimes.get(mission_id) or await self._spawn(mission_id)
        fut = asyncio.get_running_loop().create_future()
        await rt.queue.put((frame, fut))
        return await fut

    # ---- runtime ----------------------------------------------------------------------------------------
    async def _spawn(self, mission_id: str) -> Runtime:
        rt = self.runtimes.get(mission_id)
        if rt is not None:
            return rt
        rt = Runtime(mission_id)
        self.runtimes[mission_id] = rt
        rt.task = asyncio.create_task(self._run(rt), name=f"mission-{mission_id}")
        with self.db.session() as s:
            url = s.get(Mission, mission_id).spec.get("vehicle_url")
        if url and self.link_factory is not None:
            rt.link_task = asyncio.create_task(self.link_factory(self, rt, url), name=f"link-{mission_id}")
        return rt

    async def _run(self, rt: Runtime) -> None:
        loop = asyncio.get_running_loop()
        with self.db.session() as s:
            spec = s.get(Mission, rt.id).spec
        if spec.get("vehicle_url") and not spec.get("home") and self.link_factory is not None:
            await rt.home_known.wait()
        try:
            await loop.run_in_executor(self.pool, self._init_brain, rt)
        except Exception as e:
            log.exception("mission %s could not start", rt.id)
            await self._finish(rt.id, "failed", f"could not start: {e}")
            rt.ready.set()
            return
        rt.ready.set()
        while True:
            frame, fut = await rt.queue.get()
            if fut.cancelled():
                continue
            try:
                res = await loop.run_in_executor(self.pool, self._process, rt, frame)
            except Exception as e:  # answered to the poster; the mission goes on
                if not fut.done():
                    fut.set_exception(e)
                continue
            if not fut.done():
                fut.set_result(res)
            if res["done"] and not res.get("duplicate"):
                self.runtimes.pop(rt.id, None)
                await self._stop_runtime(rt, rtl=True, cancel_self=False)
                self._drain(rt, MissionConflict(f"mission is {res['mission_state']}; it takes no more frames"))
                return

    @staticmethod
    def _drain(rt: Runtime, exc: Exception) -> None:
        while not rt.queue.empty():
            _, fut = rt.queue.get_nowait()
            if not fut.done():
                fut.set_exception(exc)

    def _init_brain(self, rt: Runtime) -> None:
        with self.db.session() as s:
            m = s.get(Mission, rt.id)
            brain = Brain(m)
            if brain.fresh:
                brain.init_views()
                view, rejected, end = brain.propose(0, brain.home, m.path_m)
                self._store_proposal(s, m, brain, view, rejected, end)
            rt.brain = brain
        self.wake(rt.id)
        rt.view_changed.set()

    def _store_proposal(self, s, m: Mission, brain: Brain, view, rejected, end, bov_changed: bool = True) -> None:
        for r in rejected:
            add_event(s, m.id, "view_rejected", r)
        m.next_view = view
        m.pending_views = brain.pending
        m.planner_state = brain.planner.state_bytes()
        if bov_changed:  # a rejected view leaves the BoV as it was; its megabytes are not rewritten per frame
            m.bov_state = brain.bov.to_bytes()
        m.updated_at = time.time()
        if view is not None:
            m.views_proposed += 1
            s.add(ViewRecord(mission_id=m.id, seq=view["seq"], data=view))
            add_event(s, m.id, "view", view)
        if end is not None:
            m.state, m.end_reason = "completed", end
            add_event(s, m.id, "state", {"state": "completed", "reason": end})

    def _process(self, rt: Runtime, fi: FrameIn) -> dict:
        t0 = time.perf_counter()
        with rt.lock:
            cseq = fi.meta.get("mission_seq")
            if cseq is not None:
                with self.db.session() as s:
                    # a vehicle restarts item numbering with every upload: the capture time disambiguates
                    dup = s.scalar(select(FrameRecord).where(
                        FrameRecord.mission_id == rt.id, FrameRecord.client_seq == cseq,
                        FrameRecord.timestamp == float(fi.meta.get("timestamp", 0.0))).limit(1))
                    if dup is not None:
                        return {**dup.result, "duplicate": True}
            frame, sparse = self._decode(fi)
            try:
                perceived = self.perception.perceive(frame.rgb, sparse, frame.intrinsics, detect=False)
            except ValueError as e:
                raise FrameRejected(str(e)) from e
            try:
                result, ms, accepted = self._commit(rt, fi, frame, sparse, perceived, cseq, t0)
            except (FrameRejected, MissionConflict):
                raise
            except BaseException:
                # the BoV/planner may already hold this frame; rebuild them from the last committed state
                self._reload(rt)
                raise
        if self.metrics is not None:
            self.metrics.observe_frame(ms / 1000.0, accepted)
        self.wake(rt.id)
        rt.view_changed.set()
        return result

    def _commit(self, rt: Runtime, fi: FrameIn, frame, sparse, perceived, cseq, t0: float):
        brain = rt.brain
        with self.db.session() as s:
            m = s.get(Mission, rt.id)
            if m.state in FINISHED_STATES:
                raise MissionConflict(f"mission is {m.state}; it takes no more frames")
            pose = np.asarray(frame.pose, dtype=np.float64).copy()
            pose[:3, 3] += origin_offset(fi.meta.get("origin"), brain.origin)
            pos = pose[:3, 3]
            try:
                vp = position_to_viewpoint(brain.center, pos)
            except ValueError as e:
                raise FrameRejected(f"meta.pose: {e}") from e
            upd = brain.bov.update(frame.rgb, vp)
            brain.planner.observe(engines.observation(frame.rgb, perceived.depth, pose, vp, upd))
            seq = m.frames
            kind = "jpg" if fi.rgb[:3] == b"\xff\xd8\xff" else "png"
            files = MissionFiles(self.data_dir, rt.id).write_frame(
                seq, fi.rgb, kind, fi.depth if fi.depth_kind == "png" else None, sparse, perceived.depth,
                perceived.variance)
            leg = float(np.linalg.norm(pos - np.asarray(m.last_position))) if m.last_position else 0.0
            m.path_m += leg
            m.frames += 1
            m.accepted += int(upd.accepted)
            m.last_position = pos.tolist()
            if m.next_view is not None:
                s.execute(ViewRecord.__table__.update()
                          .where(ViewRecord.mission_id == m.id, ViewRecord.seq == m.next_view["seq"])
                          .values(status="flown"))
            if m.frames >= m.spec["budget"]["max_views"]:
                view, rejected, end = None, [], "budget: max_views reached"
            else:
                view, rejected, end = brain.propose(m.views_proposed, pos, m.path_m)
            ms = (time.perf_counter() - t0) * 1000.0
            result = {
                "mission_id": m.id, "seq": seq, "accepted": bool(upd.accepted),
                "utility": float(upd.utility), "reward": float(upd.reward), "range_id": int(upd.range_id),
                "n_features": int(upd.n_features), "processing_ms": ms,
                "latency_ms": (time.time() - fi.received_at) * 1000.0,
                "mission_state": "completed" if end else m.state, "done": end is not None,
                "end_reason": end, "next_view": view, "duplicate": False,
            }
            lat, lon, alt = enu_to_geodetic(pos, brain.origin)
            s.add(FrameRecord(
                mission_id=m.id, seq=seq, client_seq=cseq, received_at=fi.received_at,
                timestamp=float(frame.timestamp), pose=pose.tolist(), intrinsics=frame.intrinsics.to_dict(),
                viewpoint=vp.as_array().tolist(),
                geo={"lat_deg": lat, "lon_deg": lon, "alt_m": alt}, accepted=bool(upd.accepted),
                utility=float(upd.utility), reward=float(upd.reward), range_id=int(upd.range_id),
                n_features=int(upd.n_features), processing_ms=ms,
                files={**files, "perception": perceived.method}, result=result))
            add_event(s, m.id, "frame", {**{k: result[k] for k in ("seq", "accepted", "utility", "reward",
                                                                   "range_id")},
                                         "viewpoint": vp.as_array().tolist(), "position_enu": pos.tolist(),
                                         "files": image_kinds(files), "perception": perceived.method})
            add_event(s, m.id, "progress", {"frames": m.frames, "max_views": m.spec["budget"]["max_views"],
                                            "accepted": m.accepted, "path_m": m.path_m})
            self._store_proposal(s, m, brain, view, rejected, end, bov_changed=bool(upd.accepted))
        return result, ms, bool(upd.accepted)

    def _reload(self, rt: Runtime) -> None:
        with self.db.session() as s:
            rt.brain = Brain(s.get(Mission, rt.id))

    def _decode(self, fi: FrameIn):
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

    # ---- finishing --------------------------------------------------------------------------------------
    async def _finish(self, mission_id: str, state: str, reason: str) -> None:
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            if m is not None and m.state not in FINISHED_STATES:
                m.state, m.end_reason, m.next_view, m.updated_at = state, reason, None, time.time()
                add_event(s, mission_id, "state", {"state": state, "reason": reason})
        self.wake(mission_id)
        rt = self.runtimes.pop(mission_id, None)
        if rt is not None:
            await self._stop_runtime(rt, rtl=True)
            self._drain(rt, MissionConflict(f"mission is {state}; it takes no more frames"))

    async def _stop_runtime(self, rt: Runtime, rtl: bool, cancel_self: bool = True) -> None:
        rt.view_changed.set()  # the link sees the finished state and returns to launch
        if rt.link_task is not None:
            try:
                await asyncio.wait_for(asyncio.shield(rt.link_task), timeout=30)
            except (TimeoutError, asyncio.CancelledError, Exception):
                rt.link_task.cancel()
        if cancel_self and rt.task is not None and rt.task is not asyncio.current_task():
            rt.task.cancel()

    def set_link(self, mission_id: str, link: dict, state: str | None = None, event: bool = True) -> None:
        """Link status from the vehicle task; 'paused' on link loss, back to 'running' on reconnect."""
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            if m is None:
                return
            m.link = link
            if state and m.state not in FINISHED_STATES and m.state != state:
                m.state = state
                add_event(s, mission_id, "state", {"state": state, "reason": link.get("detail", "")})
            if event:
                add_event(s, mission_id, "link", link)
        self.wake(mission_id)

    def set_home_if_unset(self, mission_id: str, home: dict) -> None:
        with self.db.session() as s:
            m = s.get(Mission, mission_id)
            if m is not None and not m.spec.get("home"):
                m.spec = {**m.spec, "home": home}
        rt = self.runtimes.get(mission_id)
        if rt is not None:
            rt.home_known.set()
