"""Persistence (SQLAlchemy 2): API keys, missions with their planner/BoV state, frames, views, events, jobs.

SQLite runs in WAL mode so readers (SSE, list) never block the writer and a SIGKILL loses nothing that
was committed; any other SQLAlchemy URL (PostgreSQL for many workers) works unchanged.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Enum,
    Float,
    ForeignKey,
    Integer,
    LargeBinary,
    String,
    TypeDecorator,
    UniqueConstraint,
    create_engine,
    event,
    inspect,
    text,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column, sessionmaker

from service.records import LEGACY_JOB_STATES, JobState, MissionState, Spec, Target, View, job_state


class JobStateColumn(TypeDecorator):
    """A job's state as its string value; a value an older database holds (``done``) reads as today's word, so
    no code path sees the old vocabulary even before the start-up migration has rewritten the rows."""

    impl = String(16)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        return None if value is None else job_state(value).value

    def process_result_value(self, value, dialect):
        return None if value is None else job_state(value)


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class ApiKey(Base):
    __tablename__ = "api_keys"
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    key_hash: Mapped[str] = mapped_column(String(128), unique=True, index=True)
    created_at: Mapped[float] = mapped_column(Float, default=time.time)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)


class Mission(Base):
    __tablename__ = "missions"
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    owner: Mapped[str] = mapped_column(String(32), index=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    # stored as the enum's values (the strings databases written before the enum hold)
    state: Mapped[MissionState] = mapped_column(
        Enum(MissionState, native_enum=False, length=16, values_callable=lambda e: [x.value for x in e]),
        default=MissionState.CREATED, index=True)
    planner: Mapped[str] = mapped_column(String(32))
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)  # normalised creation request (service.records.Spec)
    target: Mapped[dict[str, Any]] = mapped_column(JSON)  # origin, centre, bbox (ENU), source
    created_at: Mapped[float] = mapped_column(Float, default=time.time)
    updated_at: Mapped[float] = mapped_column(Float, default=time.time)
    frames: Mapped[int] = mapped_column(Integer, default=0)
    accepted: Mapped[int] = mapped_column(Integer, default=0)
    views_proposed: Mapped[int] = mapped_column(Integer, default=0)
    path_m: Mapped[float] = mapped_column(Float, default=0.0)
    coverage_estimate: Mapped[float | None] = mapped_column(Float, nullable=True)  # the planner's, live
    last_position: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    next_view: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    pending_views: Mapped[list[Any]] = mapped_column(JSON, default=list)  # initial views not yet flown
    end_reason: Mapped[str | None] = mapped_column(String(200), nullable=True)
    link: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)  # vehicle link status/telemetry
    # deferred: a BoV state is megabytes, and a status read or a frame's commit must not load it
    planner_state: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)
    bov_state: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)

    @property
    def spec_rec(self) -> Spec:
        return Spec.from_dict(self.spec)

    @property
    def target_rec(self) -> Target:
        return Target.from_dict(self.target)

    @property
    def next_view_rec(self) -> View | None:
        return View.from_dict(self.next_view)


class FrameRecord(Base):
    __tablename__ = "frames"
    __table_args__ = (UniqueConstraint("mission_id", "seq"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    client_seq: Mapped[int | None] = mapped_column(Integer, nullable=True)
    received_at: Mapped[float] = mapped_column(Float)
    timestamp: Mapped[float] = mapped_column(Float)
    pose: Mapped[list[Any]] = mapped_column(JSON)
    intrinsics: Mapped[dict[str, Any]] = mapped_column(JSON)
    viewpoint: Mapped[list[Any]] = mapped_column(JSON)
    geo: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    accepted: Mapped[bool] = mapped_column(Boolean)
    utility: Mapped[float] = mapped_column(Float)
    reward: Mapped[float] = mapped_column(Float)
    range_id: Mapped[int] = mapped_column(Integer)
    n_features: Mapped[int] = mapped_column(Integer)
    processing_ms: Mapped[float] = mapped_column(Float)
    files: Mapped[dict[str, Any]] = mapped_column(JSON)  # relative paths under the mission directory
    result: Mapped[dict[str, Any]] = mapped_column(JSON)  # the acknowledged response, replayed on retry
    # the proposed view this frame answered; None when it was taken off that view (stale) or none was pending
    view_seq: Mapped[int | None] = mapped_column(Integer, nullable=True)
    capture_error_m: Mapped[float | None] = mapped_column(Float, nullable=True)
    stale: Mapped[bool] = mapped_column(Boolean, default=False)


class ViewRecord(Base):
    __tablename__ = "views"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    seq: Mapped[int] = mapped_column(Integer)
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="proposed")  # proposed, rejected, flown
    created_at: Mapped[float] = mapped_column(Float, default=time.time)


class EventRecord(Base):
    __tablename__ = "events"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    type: Mapped[str] = mapped_column(String(32))
    data: Mapped[dict[str, Any]] = mapped_column(JSON)
    ts: Mapped[float] = mapped_column(Float, default=time.time)


class ReconJob(Base):
    __tablename__ = "recon_jobs"
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), index=True)
    state: Mapped[JobState] = mapped_column(JobStateColumn(), default=JobState.QUEUED)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    metrics: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    error: Mapped[str | None] = mapped_column(String(2000), nullable=True)
    created_at: Mapped[float] = mapped_column(Float, default=time.time)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    # replica mode: the replica running the job, rerun by another once its heartbeat is dead (service.lease)
    replica_id: Mapped[str | None] = mapped_column(String(32), nullable=True)


class MissionLease(Base):
    """Which replica drives a running mission (service.lease): valid while that replica's heartbeat is fresh,
    taken over once it is older than the lease period (the database's clock). ``epoch`` counts owner changes."""

    __tablename__ = "mission_leases"
    mission_id: Mapped[str] = mapped_column(ForeignKey("missions.id", ondelete="CASCADE"), primary_key=True)
    replica_id: Mapped[str] = mapped_column(String(32), index=True)
    acquired_at: Mapped[float] = mapped_column(Float)
    epoch: Mapped[int] = mapped_column(Integer, default=1)


class ReplicaRecord(Base):
    """A `uavscan serve` process in replica mode: where the others forward its missions' requests."""

    __tablename__ = "replicas"
    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    url: Mapped[str] = mapped_column(String(300))
    host: Mapped[str] = mapped_column(String(200), default="")
    pid: Mapped[int] = mapped_column(Integer, default=0)
    store_id: Mapped[str] = mapped_column(String(64), default="")  # the shared data store it writes to
    started_at: Mapped[float] = mapped_column(Float)
    heartbeat_at: Mapped[float] = mapped_column(Float, index=True)
    stopped: Mapped[bool] = mapped_column(Boolean, default=False)


class Database:
    def __init__(self, url: str):
        self.url = url
        kwargs: dict[str, Any] = {"json_serializer": lambda o: json.dumps(o, allow_nan=False)}
        if url.startswith("sqlite:///") and ":memory:" not in url:
            Path(url[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
        if url.startswith("sqlite"):
            kwargs["connect_args"] = {"check_same_thread": False, "timeout": 30}
        self.engine: Engine = create_engine(url, **kwargs)
        if url.startswith("sqlite"):
            event.listen(self.engine, "connect", _sqlite_pragmas)
        with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":  # replicas starting at once: one creates the schema, others wait
                conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": SCHEMA_LOCK})
            Base.metadata.create_all(conn)
            _add_missing_columns(conn)
            _rename_job_states(conn)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self._sessions() as s, s.begin():
            yield s

    def dispose(self) -> None:
        self.engine.dispose()


# columns added after the first release: create_all does not alter existing tables
_ADDED = {"frames": {"view_seq": "INTEGER", "capture_error_m": "FLOAT", "stale": "BOOLEAN DEFAULT FALSE"},
          "missions": {"coverage_estimate": "FLOAT"},
          "recon_jobs": {"replica_id": "VARCHAR(32)"}}


SCHEMA_LOCK = 0x75617673  # PostgreSQL advisory lock key held while the schema is created or extended


def _add_missing_columns(conn) -> None:
    insp = inspect(conn)
    for table, cols in _ADDED.items():
        have = {c["name"] for c in insp.get_columns(table)}
        for name, ddl in cols.items():
            if name not in have:
                conn.execute(text(f"ALTER TABLE {table} ADD COLUMN {name} {ddl}"))


def _rename_job_states(conn) -> None:
    """A reconstruction job that succeeded was once stored ``done``; it is ``completed``, the mission's word."""
    for old, new in LEGACY_JOB_STATES.items():
        conn.execute(text("UPDATE recon_jobs SET state = :new WHERE state = :old"), {"new": new.value, "old": old})


def _sqlite_pragmas(dbapi_conn, _record) -> None:
    cur = dbapi_conn.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL survives a process kill (not a power cut)
    cur.execute("PRAGMA foreign_keys=ON")
    cur.close()
