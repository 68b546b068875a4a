"""Replica mode: several `uavscan serve` processes on one PostgreSQL database and one shared data store.

Each running mission is driven by exactly one replica, the holder of its lease (service.lease). A replica's
heartbeat (every ``takeover_s / 4`` seconds) keeps its leases valid for ``3/4 · takeover_s``; a replica that
dies stops beating, and within ``takeover_s`` another one takes its missions over through the runner's resume
path (a vehicle in the air is taken over as it flies, never armed again). Requests that drive a mission
(frames, posted or streamed; start, abort, delete) reach its holder through service.replica_http, whichever
replica they hit. Reconstruction jobs name their replica too: a beat also takes over the unfinished jobs of
dead replicas and reruns them (service.recon).

The fence: every database transaction of the frame pipeline first locks its mission's lease row and checks
that this replica still holds it, so a replica that lost its lease (it stalled past the deadline) cannot
write a frame, a file or a proposal after the takeover, and a takeover waits for a commit in flight."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
import uuid
from pathlib import Path

from sqlalchemy import event

from service.config import Settings
from service.db import Database
from service.lease import LeaseMoved, Leases

log = logging.getLogger(__name__)
STORE_MARKER = ".uavscan-store"
CLAIMS_PER_BEAT = 8  # several survivors share a dead replica's missions: each takes a few per beat
JOB_CLAIMS_PER_BEAT = 2  # reconstruction jobs run one at a time per replica: take few, leave the rest to others
_fence = threading.local()  # the mission whose pipeline work this thread is doing


class StoreMismatch(RuntimeError):
    pass


def store_id(data_dir: Path) -> str:
    """The shared data store's identity, kept in a marker file in it (made on first use). Replicas that see
    different identities write to different stores: one's frames would be missing on the other."""
    path = Path(data_dir) / STORE_MARKER
    if not path.is_file():
        tmp = path.with_name(f"{STORE_MARKER}.{uuid.uuid4().hex}")
        tmp.write_text(uuid.uuid4().hex)
        with contextlib.suppress(FileExistsError):
            os.link(tmp, path)  # atomic: of two replicas creating it at once, one wins and both read the winner
        tmp.unlink()
    return path.read_text().strip()


def advertise_url(settings: Settings) -> str:
    """Where the other replicas reach this one: UAVSCAN_ADVERTISE_URL, else this host and port."""
    if settings.advertise_url:
        return settings.advertise_url.rstrip("/")
    if settings.port == 0:
        raise ValueError("replica mode needs a fixed --port (or UAVSCAN_ADVERTISE_URL): the other replicas "
                         "forward this one's missions' requests to it")
    import socket

    host = settings.host
    if host in ("0.0.0.0", "::", ""):
        host = socket.getfqdn()
    return f"http://{host}:{settings.port}"


class FencedPipeline:
    """The frame pipeline with every transaction fenced by the mission's lease; losing the lease drops the
    mission's runtime here (the new holder drives it)."""

    def __init__(self, inner, coordinator: ReplicaCoordinator):
        self.inner, self.coordinator = inner, coordinator

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def _fenced(self, fn, core, *args):
        _fence.mission = core.id
        try:
            return fn(core, *args)
        except LeaseMoved:
            self.coordinator.lost(core.id)
            raise
        finally:
            _fence.mission = None

    def init(self, core) -> None:
        return self._fenced(self.inner.init, core)

    def process(self, core, fi) -> dict:
        return self._fenced(self.inner.process, core, fi)

    def reload(self, core) -> None:
        return self._fenced(self.inner.reload, core)


class ReplicaCoordinator:
    def __init__(self, settings: Settings, db: Database):
        self.settings, self.db = settings, db
        self.id = uuid.uuid4().hex[:12]
        self.takeover_s = float(settings.takeover_s)
        self.beat_s = self.takeover_s / 4.0
        # expiry + one beat of the survivors' polling stays within the deadline
        self.leases = Leases(db, self.id, ttl_s=self.takeover_s - self.beat_s)
        self.url = advertise_url(settings)
        self.store = store_id(settings.data_dir)
        self.manager = None
        self.recon = None  # the ReconService, which reruns the jobs this replica takes over
        self.loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        event.listen(db._sessions, "after_begin", self._after_begin)

    # ---- the fence ---------------------------------------------------------------------------------------
    def _after_begin(self, _session, _transaction, connection) -> None:
        mid = getattr(_fence, "mission", None)
        if mid is not None and not self.leases.holds(connection, mid):
            raise LeaseMoved(mid, why=f"mission {mid}: this replica no longer holds its lease (taken over)")

    def attach(self, manager) -> None:
        self.manager = manager
        manager.pipeline = FencedPipeline(manager.pipeline, self)

    def lost(self, mission_id: str) -> None:
        """From a pipeline thread: the lease went to another replica; stop driving the mission here."""
        if self.loop is not None and self.manager is not None:
            self.loop.call_soon_threadsafe(lambda: asyncio.ensure_future(
                self.manager.drop(mission_id, LeaseMoved(mission_id, why="the mission's lease moved"))))

    # ---- lifecycle ---------------------------------------------------------------------------------------
    async def start(self) -> None:
        """Registers this replica, takes the running missions nobody holds, and starts the heartbeat."""
        self.loop = asyncio.get_running_loop()
        await asyncio.to_thread(self.leases.register, self.url, self.store)
        others = await asyncio.to_thread(self.leases.other_stores, self.store)
        if others:
            o = others[0]
            raise StoreMismatch(
                f"replica {o.id} at {o.url} (host {o.host}) writes to another data store than {self.settings.data_dir}"
                f" (store id {o.store_id}, ours {self.store}): every replica's UAVSCAN_DATA_DIR must be the same "
                "shared directory (docs/deployment.md)")
        log.info("replica %s at %s (takeover within %.1f s)", self.id, self.url, self.takeover_s)
        await self.beat()
        self._task = asyncio.create_task(self._beats(), name="replica-heartbeat")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        with contextlib.suppress(Exception):
            await asyncio.to_thread(self.leases.release_all)

    async def _beats(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            t0 = loop.time()
            await asyncio.sleep(self.beat_s)
            try:
                await self.beat()
                if (late := loop.time() - t0 - self.beat_s) > self.beat_s:  # the leases lapse at ttl
                    log.warning("replica heartbeat %.1f s late (lease period %.1f s)", late, self.leases.ttl)
            except asyncio.CancelledError:
                raise
            except Exception:  # the database is away: the leases lapse, and whoever reaches it takes over
                log.exception("replica heartbeat failed")

    async def beat(self) -> None:
        """Renew ours; drop the missions whose lease we lost; adopt expired ones and any of ours not running."""
        mine = await asyncio.to_thread(self.leases.heartbeat)
        m = self.manager
        for mid in [k for k in m.runtimes if k not in mine]:
            h = await asyncio.to_thread(self.leases.holder, mid)
            if h is not None and h.replica_id == self.id:  # taken (start, a frame) after the heartbeat read
                continue
            log.warning("mission %s: lease lost to another replica; no longer driving it", mid)
            await m.drop(mid, LeaseMoved(mid, why="the mission's lease moved"))
        claimed = await asyncio.to_thread(self.leases.claim_expired, CLAIMS_PER_BEAT)
        for mid in claimed:
            log.info("mission %s: taken over (its lease expired)", mid)
        for mid in sorted(mine | set(claimed)):
            if mid not in m.runtimes:
                await m.adopt(mid)
        if self.recon is not None:
            for jid in await asyncio.to_thread(self.leases.claim_jobs, JOB_CLAIMS_PER_BEAT):
                log.info("reconstruction %s: taken over (its replica is gone); run again", jid)
                self.recon.rerun(jid)

    async def acquire(self, mission_id: str) -> None:
        """Before a runtime starts here: this replica must hold the mission's lease (LeaseMoved otherwise)."""
        await asyncio.to_thread(self.leases.acquire, mission_id)

    def holder(self, mission_id: str):
        return self.leases.holder(mission_id)
