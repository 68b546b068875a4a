"""The service's internal records: what pydantic validated at the edge, typed for the modules behind it.

The database keeps these as JSON (``Mission.spec``, ``Mission.target``, ``Mission.next_view``,
``ViewRecord.data``); every module reads them through these classes instead of indexing dicts."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from conventions.camera import Intrinsics


class MissionState(StrEnum):
    """A mission's state: `created` (not started yet), `running`, `paused` (its vehicle link is lost; it runs
    again on reconnection), then one of the terminal `completed` (it ended by its own rule: a full pass, its
    budget, or no view left to propose; `end_reason` says which), `aborted` (POST …/abort) or `failed` (the
    vehicle link failed or stayed lost, or it could not start). The same words in the database, the API, the
    events and every module between."""

    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"


FINISHED_STATES = frozenset({MissionState.COMPLETED, MissionState.ABORTED, MissionState.FAILED})
LIVE_STATES = frozenset({MissionState.RUNNING, MissionState.PAUSED})


class JobState(StrEnum):
    """A reconstruction job's state, in the mission's words: `none` (the mission has no job yet), `queued`,
    `running`, then one of the terminal `completed` (mesh, preview and metrics are ready) or `failed`
    (`error` says why)."""

    NONE = "none"
    QUEUED = "queued"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"


JOB_ACTIVE_STATES = frozenset({JobState.QUEUED, JobState.RUNNING})
JOB_FINISHED_STATES = frozenset({JobState.COMPLETED, JobState.FAILED})
# words a stored job or event may hold from before the vocabulary was the mission's
LEGACY_JOB_STATES = {"done": JobState.COMPLETED}


def job_state(value: str) -> JobState:
    """A stored job state as a JobState: an older database's `done` reads `completed`."""
    return LEGACY_JOB_STATES.get(value) or JobState(value)


def default_intrinsics() -> dict:
    return Intrinsics.from_hfov().to_dict()


class FrameRejected(ValueError):
    """Bad frame input: answered 422, naming the field."""


class MissionConflict(Exception):
    """The mission's state forbids the request: answered 409."""


class LinkState(StrEnum):
    """What the service knows of its vehicle link; ``returning`` always ends in ``landed`` or ``failed``."""

    NONE = "none"  # the client flies the drone itself
    IDLE = "idle"
    CONNECTING = "connecting"
    WAITING = "waiting"
    CONNECTED = "connected"
    FLYING = "flying"
    LOST = "lost"
    RETURNING = "returning"
    LANDED = "landed"
    FAILED = "failed"


@dataclass
class FrameIn:
    rgb: bytes
    depth: bytes | None
    depth_kind: str  # png | npy
    meta: dict
    received_at: float = field(default_factory=time.time)


@dataclass(frozen=True)
class Budget:
    max_views: int
    max_path_m: float


@dataclass(frozen=True)
class Safety:
    standoff_m: float
    min_alt_m: float
    max_alt_m: float
    geofence_radius_m: float


@dataclass(frozen=True)
class Spec:
    """A mission's normalised creation request: the one record of it behind the HTTP edge (which builds it
    from service.models.MissionOptions and answers with MissionOut), stored as ``to_dict()`` in
    ``Mission.spec``."""

    planner: str
    seed: int
    budget: Budget
    safety: Safety
    intrinsics: Intrinsics
    home: dict | None  # geodetic {lat_deg, lon_deg, alt_m}
    vehicle_url: str | None
    reference_mesh: str | None
    name: str = ""
    envelope: str = "thesis"  # inspection | thesis (conventions.envelope); a record older than the field: thesis
    gsd_m: float = 0.05

    @classmethod
    def from_dict(cls, d: dict) -> Spec:
        """Reads every stored spec, those persisted before a key existed included."""
        return cls(planner=d["planner"], seed=int(d.get("seed", 0)), budget=Budget(**d["budget"]),
                   safety=Safety(**d["safety"]), intrinsics=Intrinsics.from_dict(d.get("intrinsics")
                                                                                 or default_intrinsics()),
                   home=d.get("home"), vehicle_url=d.get("vehicle_url"),
                   reference_mesh=d.get("reference_mesh"), name=str(d.get("name", "")),
                   envelope=str(d.get("envelope", "thesis")), gsd_m=float(d.get("gsd_m", 0.05)))

    def to_dict(self) -> dict:
        return {"name": self.name, "planner": self.planner, "seed": self.seed, "budget": asdict(self.budget),
                "safety": asdict(self.safety), "intrinsics": self.intrinsics.to_dict(), "home": self.home,
                "vehicle_url": self.vehicle_url, "reference_mesh": self.reference_mesh, "envelope": self.envelope,
                "gsd_m": self.gsd_m}


@dataclass(frozen=True)
class Target:
    """The target in the mission's ENU frame about ``origin``."""

    origin: dict
    center: np.ndarray
    bbox: np.ndarray

    @classmethod
    def from_dict(cls, d: dict) -> Target:
        return cls(origin=d["origin"], center=np.asarray(d["center_enu"], dtype=np.float64),
                   bbox=np.asarray(d["bbox_enu"], dtype=np.float64))


@dataclass
class View:
    """A proposed view: where to fly (ENU and geodetic), where to look, and the safety gate's verdict."""

    seq: int
    kind: str  # initial | planned
    r_m: float
    azimuth_rad: float
    elevation_rad: float
    enu: list[float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    rel_alt_m: float
    yaw_deg: float
    gimbal_pitch_deg: float
    via: list[list[float]]
    safety: dict[str, Any]
    coverage_estimate: float | None = None  # a model-based planner's own figure when it proposed the view
    look_enu: list[float] | None = None  # the point an aimed view faces; None: where the envelope points it

    @classmethod
    def from_dict(cls, d: dict | None) -> View | None:
        if d is None:
            return None
        names = cls.__dataclass_fields__
        return cls(**{k: v for k, v in d.items() if k in names})

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self.enu, dtype=np.float64)

    @property
    def home_z(self) -> float:
        """ENU height of home, which the view's relative altitude is measured from."""
        return float(self.enu[2] - self.rel_alt_m)
