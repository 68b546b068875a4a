"""Mission lifecycle: start, abort, resume after a restart, finish, the vehicle link's state. One asyncio task
per running mission consumes its frames in order and hands each to the frame pipeline (service.pipeline)
in a worker thread; every database session of an async method runs in a thread too, never on the loop."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from sqlalchemy import select

from service import engines
from service.db import Database, Mission
from service.lease import LeaseMoved
from service.pipeline import CAPTURE_TOLERANCE_M, FramePipeline, MissionCore
from service.records import (
    FINISHED_STATES,
    LIVE_STATES,
    FrameIn,
    FrameRejected,
    LinkState,
    MissionConflict,
    MissionState,
)
from service.store import MissionFiles, add_event

__all__ = ["FrameIn", "FrameRejected", "MissionConflict", "MissionManager", "Runtime"]

log = logging.getLogger(__name__)
T = TypeVar("T")
# a little past the vehicle's own data-link failsafe (PX4 COM_DL_LOSS_T, 20 s by default), which has flown it home
LINK_LOST_TIMEOUT_S = 30.0


def _m(mission_id: str) -> dict:
    """``extra`` of a mission's log records: a JSON line (--log-format json) carries the id as a field."""
    return {"extra": {"mission_id": mission_id}}


def view_text(v: dict | None) -> str:
    """One proposed view, as a person reads it in the log."""
    if not v:
        return "no view"
    return (f"view {v['seq']} (r {v['r_m']:.1f} m, azimuth {math.degrees(v['azimuth_rad']):.0f}°, elevation "
            f"{math.degrees(v['elevation_rad']):.0f}°; {v['lat_deg']:.6f}, {v['lon_deg']:.6f}, "
            f"{v['rel_alt_m']:.1f} m above home)")


class Runtime:
    """A running mission: its frame queue and task, its vehicle link task, and the events they share."""

    def __init__(self, mission_id: str):
        self.id = mission_id
        self.core = MissionCore(mission_id)
        self.queue: asyncio.Queue = asyncio.Queue()
        self.task: asyncio.Task | None = None
        self.link_task: asyncio.Task | None = None
        self.ready = asyncio.Event()
        self.home_known = asyncio.Event()  # a vehicle mission plans from the vehicle's home
        self.view_changed = asyncio.Event()
        self.frames_in = 0  # submitted; frames_out: answered (either way). Equal: no frame is in the pipeline
        self.frames_out = 0
        self.last_answer = 0.0  # loop time of the last answer
        self.pending_seq: int | None = None  # the proposed view the next frame answers (for the log)

    def quiet_for(self) -> float:
        """Seconds since the last frame was answered, 0 while one is in the pipeline: the vehicle link re-flies
        a view only when no frame of it can still be on its way."""
        if self.frames_in != self.frames_out:
            return 0.0
        return asyncio.get_running_loop().time() - self.last_answer


class MissionManager:
    def __init__(self, db: Database, data_dir: Path, perception: engines.PerceptionEngine, threads: int = 2,
                 link_factory=None, metrics=None, capture_tolerance_m: float = CAPTURE_TOLERANCE_M,
                 replica=None, link_lost_timeout_s: float = LINK_LOST_TIMEOUT_S):
        self.db = db
        self.data_dir = Path(data_dir)
        self.perception = perception
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mission")
        self.runtimes: dict[str, Runtime] = {}
        self.link_factory = link_factory
        self.metrics = metrics
        self.loop: asyncio.AbstractEventLoop | None = None
        self.notify: dict[str, asyncio.Event] = {}
        self.pipeline = FramePipeline(db, self.data_dir, perception, metrics, capture_tolerance_m, self.wake)
        self.returning: set[asyncio.Task] = set()  # link tasks still following a vehicle home
        self.link_lost_timeout_s = float(link_lost_timeout_s)
        self.lost_timers: dict[str, asyncio.Task] = {}  # a mission whose link is lost fails when its timer fires
        # replica mode (service.replica): missions run here only under this replica's lease
        self.replica = replica
        if replica is not None:
            replica.attach(self)

    async def _db(self, fn: Callable[[], T]) -> T:
        """A synchronous database call, off the event loop."""
        return await asyncio.to_thread(fn)

    def _get(self, mission_id: str) -> Mission | None:
        with self.db.session() as s:
            return s.get(Mission, mission_id)

    async def mission(self, mission_id: str) -> Mission | None:
        """The mission row as it is now (detached; its deferred planner/BoV state is not loaded)."""
        return await self._db(lambda: self._get(mission_id))

    def decode(self, fi: FrameIn):
        """Decodes an uploaded frame (FrameRejected names the bad field): for routes that need the image."""
        return self.pipeline.decode(fi)

    # ---- lifecycle --------------------------------------------------------------------------------------
    async def resume_all(self) -> None:
        self.loop = asyncio.get_running_loop()
        if self.replica is not None:  # only the missions no live replica holds; the heartbeat adopts later ones
            await self.replica.start()
            return

        def live() -> list[str]:
            with self.db.session() as s:
                return list(s.scalars(select(Mission.id).where(Mission.state.in_(list(LIVE_STATES)))))

        for mid in await self._db(live):
            log.info("resuming mission %s", mid)
            await self._spawn(mid)

    async def shutdown(self) -> None:
        if self.replica is not None:  # hand the missions over: another replica flies them, not home
            for mid in list(self.runtimes):
                await self.drop(mid, LeaseMoved(mid, why="this replica is shutting down; retry"))
        tasks = [t for rt in self.runtimes.values() for t in (rt.task, rt.link_task) if t is not None]
        tasks += list(self.returning) + list(self.lost_timers.values())
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        self.runtimes.clear()
        self.pool.shutdown(wait=True, cancel_futures=True)

    def wake(self, mission_id: str) -> None:
        """Wakes the mission's event streams and its vehicle link (from any thread)."""
        ev = self.notify.get(mission_id)
        if ev is not None and self.loop is not None:
            self.loop.call_soon_threadsafe(ev.set)
        rt = self.runtimes.get(mission_id)
        if rt is not None and self.loop is not None:
            self.loop.call_soon_threadsafe(rt.view_changed.set)

    def waiter(self, mission_id: str) -> asyncio.Event:
        return self.notify.setdefault(mission_id, asyncio.Event())

    def running_count(self) -> int:
        return len(self.runtimes)

    def link_alive(self, mission_id: str) -> bool:
        """Whether this service still follows the mission's vehicle (flying it, or following it home)."""
        rt = self.runtimes.get(mission_id)
        if rt is not None and rt.link_task is not None and not rt.link_task.done():
            return True
        return any(t.get_name() == f"link-{mission_id}" and not t.done() for t in list(self.returning))

    # ---- commands ---------------------------------------------------------------------------------------
    async def start(self, mission_id: str) -> None:
        def mark() -> str | None:
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m.state in FINISHED_STATES:
                    raise MissionConflict(f"mission is {m.state}; it cannot be started again")
                if m.state in LIVE_STATES:
                    return None
                m.state, m.updated_at = MissionState.RUNNING, time.time()
                add_event(s, mission_id, "state", {"state": MissionState.RUNNING})
                return m.spec_rec.vehicle_url or ""

        if (url := await self._db(mark)) is not None:
            log.info("mission %s started: %s", mission_id, f"flying the vehicle at {url}" if url else
                     "the client flies the drone (next view from the API)", **_m(mission_id))
            self.wake(mission_id)
        rt = await self._spawn(mission_id)
        m = await self.mission(mission_id)
        if not m.spec_rec.vehicle_url:
            await asyncio.wait_for(rt.ready.wait(), timeout=120)

    async def abort(self, mission_id: str, reason: str = "aborted by client") -> None:
        m = await self.mission(mission_id)
        if m.state in FINISHED_STATES:
            raise MissionConflict(f"mission is already {m.state}")
        await self.finish(mission_id, MissionState.ABORTED, reason)

    async def delete(self, mission_id: str) -> None:
        self._cancel_lost_timer(mission_id)
        rt = self.runtimes.pop(mission_id, None)
        if rt is not None:
            self._stop_runtime(rt)

        def remove() -> None:
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m is not None:
                    s.delete(m)
            MissionFiles(self.data_dir, mission_id).remove()

        await self._db(remove)

    async def submit(self, mission_id: str, frame: FrameIn) -> dict:
        m = await self.mission(mission_id)
        if m.state in FINISHED_STATES:
            raise MissionConflict(f"mission is {m.state}; it takes no more frames")
        if m.state == MissionState.CREATED:
            raise MissionConflict("mission is not started: POST /v1/missions/{id}/start first")
        rt = self.runtimes.get(mission_id) or await self._spawn(mission_id)
        fut = asyncio.get_running_loop().create_future()
        rt.frames_in += 1
        await rt.queue.put((frame, fut))
        return await fut

    # ---- runtime ----------------------------------------------------------------------------------------
    async def _spawn(self, mission_id: str) -> Runtime:
        rt = self.runtimes.get(mission_id)
        if rt is not None:
            return rt
        if self.replica is not None:
            await self.replica.acquire(mission_id)  # LeaseMoved while another live replica drives it
            if (rt := self.runtimes.get(mission_id)) is not None:  # spawned meanwhile
                return rt
        rt = Runtime(mission_id)
        self.runtimes[mission_id] = rt
        rt.task = asyncio.create_task(self._run(rt), name=f"mission-{mission_id}")
        m = await self.mission(mission_id)
        url = m.spec_rec.vehicle_url if m is not None else None
        if url and self.link_factory is not None:
            rt.link_task = asyncio.create_task(self.link_factory(self, rt, url), name=f"link-{mission_id}")
        return rt

    async def _run(self, rt: Runtime) -> None:
        loop = asyncio.get_running_loop()
        spec = (await self.mission(rt.id)).spec_rec
        if spec.vehicle_url and not spec.home and self.link_factory is not None:
            await rt.home_known.wait()
        try:
            await loop.run_in_executor(self.pool, self.pipeline.init, rt.core)
        except Exception as e:
            log.exception("mission %s could not start", rt.id)
            await self.finish(rt.id, MissionState.FAILED, f"could not start: {e}")
            rt.ready.set()
            return
        rt.ready.set()
        rt.view_changed.set()
        first = await self.mission(rt.id)
        if first is not None and first.next_view:
            rt.pending_seq = first.next_view.get("seq")
            log.info("mission %s: proposed %s", rt.id, view_text(first.next_view), **_m(rt.id))
        while True:
            frame, fut = await rt.queue.get()
            if fut.cancelled():
                rt.frames_out += 1
                continue
            try:
                res = await loop.run_in_executor(self.pool, self.pipeline.process, rt.core, frame)
            except Exception as e:  # answered to the poster; the mission goes on
                if not fut.done():
                    fut.set_exception(e)
                rt.frames_out, rt.last_answer = rt.frames_out + 1, loop.time()
                continue
            if not fut.done():
                fut.set_result(res)
            rt.frames_out, rt.last_answer = rt.frames_out + 1, loop.time()
            self._log_frame(rt, res)
            if res["done"] and not res.get("duplicate"):
                self.runtimes.pop(rt.id, None)
                self._stop_runtime(rt, cancel_self=False)
                self._drain(rt, MissionConflict(f"mission is {res['mission_state']}; it takes no more frames"))
                return

    async def adopt(self, mission_id: str) -> None:
        """Replica mode: drive a running mission this replica now holds (taken over, or resumed)."""
        m = await self.mission(mission_id)
        if m is not None and m.state in LIVE_STATES:
            await self._spawn(mission_id)

    async def drop(self, mission_id: str, exc: Exception) -> None:
        """Replica mode: stop driving a mission without ending it (its lease moved, or this replica stops):
        its tasks are cancelled until they are gone, so the vehicle link cannot command the return to launch
        a normal cancellation runs; queued frames are answered with ``exc``, the one in the pipeline is let
        finish (its poster gets its answer; the fence refuses its commit if the lease has moved)."""
        self._cancel_lost_timer(mission_id)  # the replica that drives it now keeps its own
        rt = self.runtimes.pop(mission_id, None)
        if rt is None:
            return
        loop = asyncio.get_running_loop()
        await _cancel_hard(rt.link_task)
        queued = rt.queue.qsize()
        self._drain(rt, exc)
        until = loop.time() + 60.0
        while rt.frames_in - rt.frames_out > queued and not rt.task.done() and loop.time() < until:
            await asyncio.sleep(0.05)
        await _cancel_hard(rt.task)

    def _log_frame(self, rt: Runtime, res: dict) -> None:
        """The story of one answered frame: the view it flew (and how close it came), the next one or the end."""
        if res.get("duplicate"):
            log.debug("mission %s: frame %s repeated (answered from the stored result)", rt.id, res["seq"],
                      **_m(rt.id))
            return
        err = res.get("capture_error_m")
        err_s = f"capture error {err:.2f} m" if err is not None else "no view was pending"
        if res.get("stale"):
            log.info("mission %s: frame %d stale: %s from view %s (over the capture tolerance); the view stays "
                     "pending", rt.id, res["seq"], err_s, rt.pending_seq, **_m(rt.id))
            return
        log.info("mission %s: view %s flown, frame %d, %s, utility %.4g, %s", rt.id, rt.pending_seq, res["seq"],
                 err_s, res["utility"], "accepted" if res["accepted"] else "not accepted", **_m(rt.id))
        if res.get("next_view"):
            rt.pending_seq = res["next_view"].get("seq")
            log.info("mission %s: proposed %s", rt.id, view_text(res["next_view"]), **_m(rt.id))
        if res.get("done"):
            log.info("mission %s completed: %s", rt.id, res.get("end_reason") or "done", **_m(rt.id))

    @staticmethod
    def _drain(rt: Runtime, exc: Exception) -> None:
        while not rt.queue.empty():
            _, fut = rt.queue.get_nowait()
            if not fut.done():
                fut.set_exception(exc)

    # ---- finishing --------------------------------------------------------------------------------------
    async def finish(self, mission_id: str, state: MissionState, reason: str) -> None:
        """Ends a live mission (aborted, failed…); its vehicle, if any, returns to launch."""

        def mark() -> bool:
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m is not None and m.state not in FINISHED_STATES:
                    m.state, m.end_reason, m.next_view, m.updated_at = state, reason, None, time.time()
                    add_event(s, mission_id, "state", {"state": state, "reason": reason})
                    return True
                return False

        if await self._db(mark):
            log.log(logging.WARNING if state == MissionState.FAILED else logging.INFO, "mission %s %s: %s",
                    mission_id, state, reason, **_m(mission_id))
        self._cancel_lost_timer(mission_id)
        self.wake(mission_id)
        rt = self.runtimes.pop(mission_id, None)
        if rt is not None:
            self._stop_runtime(rt)
            self._drain(rt, MissionConflict(f"mission is {state}; it takes no more frames"))

    def _stop_runtime(self, rt: Runtime, cancel_self: bool = True) -> None:
        """The link sees the finished state and flies the vehicle home; it is not awaited (a request that
        aborts a mission does not wait for the landing), and shutdown cancels it if it is still out."""
        rt.view_changed.set()
        if rt.link_task is not None and not rt.link_task.done():
            self.returning.add(rt.link_task)
            rt.link_task.add_done_callback(self.returning.discard)
        if cancel_self and rt.task is not None and rt.task is not asyncio.current_task():
            rt.task.cancel()

    async def set_link(self, mission_id: str, link: dict, state: MissionState | None = None,
                       event: bool = True) -> None:
        """Link status from the vehicle task; the mission pauses on link loss and runs again on reconnect."""
        link = {**link, "state": LinkState(link["state"])}

        def write() -> tuple[dict, MissionState | None] | None:
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m is None:
                    return None
                before = dict(m.link or {})
                m.link = link
                if state and m.state not in FINISHED_STATES and m.state != state:
                    m.state = state
                    add_event(s, mission_id, "state", {"state": state, "reason": link.get("detail", "")})
                if event:
                    add_event(s, mission_id, "link", link)
                return before, MissionState(m.state)

        got = await self._db(write)
        ev = self.notify.get(mission_id)
        if ev is not None:
            ev.set()
        if got is None:
            return
        before, now = got
        if event:
            self._log_link(mission_id, before, link, now)
        if link["state"] == LinkState.LOST and now in LIVE_STATES:
            self._start_lost_timer(mission_id)
        elif link["state"] != LinkState.LOST:
            self._cancel_lost_timer(mission_id)

    @staticmethod
    def _log_link(mission_id: str, before: dict, link: dict, mission_state: MissionState) -> None:
        new, old = link["state"], before.get("state")
        detail = link.get("detail") or ""
        if new == old and (new != LinkState.FLYING or detail == (before.get("detail") or "") or not detail):
            return
        quiet = detail in ("", "return to launch")
        text = {LinkState.LOST: f"vehicle link lost ({detail}); mission {mission_state}",
                LinkState.RETURNING: "vehicle returning to launch" + ("" if quiet else f" ({detail})"),
                LinkState.LANDED: f"vehicle {detail}" if detail.startswith("landed") else
                "vehicle landed" + (f" ({detail})" if detail else ""),
                LinkState.FAILED: f"vehicle link failed: {detail}"}.get(new)
        if text is None and old == LinkState.LOST:
            text = f"vehicle link back ({detail}); mission {mission_state}"
        if text is None:
            text = (f"vehicle {detail}" if new == LinkState.FLYING and detail else
                    f"vehicle link {new}" + (f": {detail}" if detail else ""))
        level = logging.WARNING if new in (LinkState.LOST, LinkState.FAILED) else logging.INFO
        log.log(level, "mission %s: %s", mission_id, text, **_m(mission_id))

    def _start_lost_timer(self, mission_id: str) -> None:
        t = self.lost_timers.get(mission_id)
        if t is None or t.done():
            self.lost_timers[mission_id] = asyncio.create_task(self._lost_timeout(mission_id),
                                                               name=f"link-lost-{mission_id}")

    def _cancel_lost_timer(self, mission_id: str) -> None:
        t = self.lost_timers.pop(mission_id, None)
        if t is not None and t is not asyncio.current_task():
            t.cancel()

    async def _lost_timeout(self, mission_id: str) -> None:
        """A vehicle heard from no more: after ``link_lost_timeout_s`` the mission fails (the vehicle's own
        failsafe has flown it home by then); the link keeps listening, to see it land if it comes back."""
        timeout = self.link_lost_timeout_s
        await asyncio.sleep(timeout)
        m = await self.mission(mission_id)
        if m is None or m.state not in LIVE_STATES or (m.link or {}).get("state") != LinkState.LOST:
            return
        self.lost_timers.pop(mission_id, None)
        await self.finish(mission_id, MissionState.FAILED, f"vehicle link lost for {timeout:g} s "
                          "(link_lost_timeout_s): the vehicle's own link-loss failsafe returns it to launch")

    async def set_home_if_unset(self, mission_id: str, home: dict) -> None:
        def write() -> None:
            with self.db.session() as s:
                m = s.get(Mission, mission_id)
                if m is not None and not m.spec_rec.home:
                    m.spec = {**m.spec, "home": home}

        await self._db(write)
        rt = self.runtimes.get(mission_id)
        if rt is not None:
            rt.home_known.set()


async def _cancel_hard(t: asyncio.Task | None) -> None:
    """Cancels ``t`` again whenever it catches one (a link's ``finally`` flies the vehicle home) until it is done."""
    while t is not None and not t.done() and t is not asyncio.current_task():
        t.cancel()
        await asyncio.wait({t}, timeout=0.05)
