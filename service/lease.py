"""Mission leases in the shared database: which replica drives which running mission.

Every running mission has one row in ``mission_leases`` naming its holder. A lease is valid while its holder's
heartbeat (one row per replica in ``replicas``, one write per beat however many missions it drives) is younger
than the lease period; after that, or once the holder stopped and released it, any replica may take the row
over. Time is the database server's clock (``clock_timestamp()`` on PostgreSQL), so replicas on hosts with
skewed clocks still agree on who holds what.

Takeovers select claimable rows ``FOR UPDATE SKIP LOCKED``: two survivors never block on each other, and a row
whose holder is committing a frame right now (the fence in service.replica locks the row for every pipeline
transaction) is skipped this round instead of being taken from under the commit. The heartbeat touches only
the replica's own row, so a long pipeline transaction never delays it. Every change of holder bumps
``epoch`` and writes a ``lease`` event on the mission. All methods are synchronous (run them in a thread)."""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass

from sqlalchemy import or_, select, text, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db import Database, Mission, MissionLease, ReconJob, ReplicaRecord
from service.records import JOB_ACTIVE_STATES, LIVE_STATES
from service.store import add_event


class LeaseMoved(Exception):
    """Another live replica drives this mission (or took it over from us): answered 503 with its URL, and the
    forwarding middleware routes the request there."""

    def __init__(self, mission_id: str, owner: str | None = None, url: str | None = None, why: str = ""):
        self.mission_id, self.owner, self.url = mission_id, owner, url
        super().__init__(why or f"mission {mission_id} is driven by replica {owner} ({url})")


@dataclass(frozen=True)
class Holder:
    replica_id: str
    url: str
    live: bool  # its heartbeat is fresh: the lease holds
    age_s: float  # of its last heartbeat


def db_now(s: Session) -> float:
    """The database server's clock (seconds since the epoch); the process's own where the database has none."""
    if s.get_bind().dialect.name == "postgresql":
        return float(s.scalar(text("SELECT EXTRACT(EPOCH FROM clock_timestamp())")))
    return time.time()


class Leases:
    def __init__(self, db: Database, replica_id: str, ttl_s: float):
        self.db, self.me, self.ttl = db, replica_id, float(ttl_s)

    # ---- this replica ------------------------------------------------------------------------------------
    def register(self, url: str, store_id: str) -> None:
        with self.db.session() as s:
            now = db_now(s)
            s.merge(ReplicaRecord(id=self.me, url=url, host=socket.gethostname(), pid=os.getpid(),
                                  store_id=store_id, started_at=now, heartbeat_at=now, stopped=False))

    def other_stores(self, store_id: str) -> list[ReplicaRecord]:
        """Live replicas that write to another data store than ours: frames would be split between stores."""
        with self.db.session() as s:
            now = db_now(s)
            return list(s.scalars(select(ReplicaRecord).where(
                ReplicaRecord.id != self.me, ReplicaRecord.stopped.is_(False),
                ReplicaRecord.heartbeat_at > now - self.ttl, ReplicaRecord.store_id != store_id)))

    def heartbeat(self) -> set[str]:
        """Renews this replica's heartbeat (and with it all its leases); returns the running missions it holds."""
        with self.db.session() as s:
            now = db_now(s)
            s.execute(update(ReplicaRecord).where(ReplicaRecord.id == self.me).values(heartbeat_at=now,
                                                                                    stopped=False))
            return set(s.scalars(select(MissionLease.mission_id).join(Mission, Mission.id == MissionLease.mission_id)
                                 .where(MissionLease.replica_id == self.me, Mission.state.in_(list(LIVE_STATES)))))

    def release_all(self) -> None:
        """A graceful stop: this replica's leases are claimable now, by another replica on its next beat."""
        with self.db.session() as s:
            s.execute(update(ReplicaRecord).where(ReplicaRecord.id == self.me).values(stopped=True))

    def _alive(self, now: float):
        """SQL condition: the replica row (outer-joined) belongs to a live replica."""
        return (ReplicaRecord.stopped.is_(False)) & (ReplicaRecord.heartbeat_at > now - self.ttl)

    # ---- one mission -------------------------------------------------------------------------------------
    def holder(self, mission_id: str) -> Holder | None:
        with self.db.session() as s:
            now = db_now(s)
            row = s.execute(select(MissionLease.replica_id, ReplicaRecord.url, ReplicaRecord.heartbeat_at,
                                   ReplicaRecord.stopped)
                            .join(ReplicaRecord, ReplicaRecord.id == MissionLease.replica_id, isouter=True)
                            .where(MissionLease.mission_id == mission_id)).first()
        if row is None:
            return None
        age = now - float(row[2]) if row[2] is not None else float("inf")
        return Holder(row[0], row[1] or "", row[1] is not None and not row[3] and age < self.ttl, age)

    def acquire(self, mission_id: str) -> bool:
        """Holds the mission's lease for this replica: a new lease, ours renewed, or an expired one taken
        over. True when the holder changed. Raises LeaseMoved while another replica's lease is live."""
        for _ in range(3):
            try:
                with self.db.session() as s:
                    return self._acquire(s, mission_id)
            except IntegrityError:  # another replica inserted the first lease at the same moment: look again
                continue
        raise LeaseMoved(mission_id, why=f"mission {mission_id}: another replica took its lease at the same moment; retry")

    def _acquire(self, s: Session, mission_id: str) -> bool:
        now = db_now(s)
        lease = s.scalar(select(MissionLease).where(MissionLease.mission_id == mission_id).with_for_update())
        if lease is None:
            s.add(MissionLease(mission_id=mission_id, replica_id=self.me, acquired_at=now, epoch=1))
            add_event(s, mission_id, "lease", {"replica": self.me, "previous": None, "epoch": 1, "reason": "start"})
            s.flush()
            return True
        if lease.replica_id == self.me:
            return False
        other = s.get(ReplicaRecord, lease.replica_id) if lease.replica_id else None
        if other is not None and not other.stopped and other.heartbeat_at > now - self.ttl:
            raise LeaseMoved(mission_id, other.id, other.url)
        self._take(s, lease, now, "released" if other is not None and other.stopped else "expired",
                   other.heartbeat_at if other is not None else None)
        return True

    def _take(self, s: Session, lease: MissionLease, now: float, reason: str, beat_at: float | None) -> None:
        add_event(s, lease.mission_id, "lease", {
            "replica": self.me, "previous": lease.replica_id or None, "epoch": lease.epoch + 1, "reason": reason,
            "holder_silent_s": round(now - beat_at, 3) if beat_at is not None else None})
        lease.replica_id, lease.acquired_at = self.me, now
        lease.epoch += 1

    def claim_expired(self, limit: int = 8) -> list[str]:
        """Takes over up to ``limit`` running missions whose holder is dead (silent for a lease period) or has
        stopped. Rows another transaction holds are skipped, never waited for."""
        with self.db.session() as s:
            now = db_now(s)
            self._adopt_orphans(s, now)
            rows = s.execute(
                select(MissionLease, ReplicaRecord.heartbeat_at, ReplicaRecord.stopped)
                .join(Mission, Mission.id == MissionLease.mission_id)
                .join(ReplicaRecord, ReplicaRecord.id == MissionLease.replica_id, isouter=True)
                .where(Mission.state.in_(list(LIVE_STATES)), MissionLease.replica_id != self.me,
                       ~self._alive(now) | ReplicaRecord.id.is_(None))
                .order_by(MissionLease.acquired_at).limit(limit)
                .with_for_update(skip_locked=True, of=MissionLease)).all()
            for lease, beat_at, stopped in rows:
                self._take(s, lease, now, "released" if stopped else "expired", beat_at)
            return [r[0].mission_id for r in rows]

    def _adopt_orphans(self, s: Session, now: float) -> None:
        """Running missions with no lease at all (started before replica mode, or by a replica that died
        between marking it running and taking its lease) get an expired one, which claim_expired takes. Only
        missions quiet for a whole lease period: a replica starting one right now takes its lease itself."""
        q = (select(Mission.id).outerjoin(MissionLease, MissionLease.mission_id == Mission.id)
             .where(MissionLease.mission_id.is_(None), Mission.state.in_(list(LIVE_STATES)),
                    Mission.updated_at < now - self.ttl).limit(32))
        for mid in list(s.scalars(q)):
            try:
                with s.begin_nested():  # a concurrent insert of the same lease is fine: someone holds it
                    s.add(MissionLease(mission_id=mid, replica_id="", acquired_at=now, epoch=0))
            except IntegrityError:
                pass

    # ---- reconstruction jobs: the same rules, the holder named on the job's row --------------------------
    def claim_jobs(self, limit: int = 2) -> list[str]:
        """Takes over up to ``limit`` unfinished reconstruction jobs whose replica is dead (silent for a lease
        period) or stopped, or that name none; each is rerun from the start by the caller. Rows locked by
        their holder's own update right now are skipped, never waited for."""
        with self.db.session() as s:
            now = db_now(s)
            rows = s.execute(
                select(ReconJob, ReplicaRecord.heartbeat_at, ReplicaRecord.stopped)
                .join(ReplicaRecord, ReplicaRecord.id == ReconJob.replica_id, isouter=True)
                .where(ReconJob.state.in_(list(JOB_ACTIVE_STATES)),
                       or_(ReconJob.replica_id.is_(None), ReconJob.replica_id != self.me),
                       ~self._alive(now) | ReplicaRecord.id.is_(None))
                .order_by(ReconJob.created_at).limit(limit)
                .with_for_update(skip_locked=True, of=ReconJob)).all()
            for job, beat_at, stopped in rows:
                add_event(s, job.mission_id, "reconstruction", {
                    "job": job.id, "state": job.state, "replica": self.me, "previous": job.replica_id,
                    "reason": "released" if stopped else "expired",
                    "holder_silent_s": round(now - beat_at, 3) if beat_at is not None else None})
                job.replica_id = self.me
            return [r[0].id for r in rows]

    def holds_job(self, s: Session, job_id: str) -> ReconJob | None:
        """The job's fence: its row locked on ``s``'s transaction, or None when another replica took it over."""
        j = s.get(ReconJob, job_id, with_for_update=True)
        return j if j is not None and j.replica_id == self.me else None

    def holds(self, conn, mission_id: str) -> bool:
        """The fence: on ``conn``'s open transaction, locks the mission's lease row until that transaction
        ends and says whether this replica holds it. A takeover cannot happen while the lock is held."""
        stmt = (select(MissionLease.replica_id).where(MissionLease.mission_id == mission_id).with_for_update())
        row = conn.execute(stmt).first()
        return row is not None and row[0] == self.me
