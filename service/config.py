"""Service configuration: every option reads from a ``UAVSCAN_*`` environment variable (pydantic-settings)."""

from __future__ import annotations

import ipaddress
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="UAVSCAN_", extra="ignore")

    host: str = Field("127.0.0.1", description="Address to bind; non-loopback needs at least one API key.")
    port: int = Field(8000, ge=0, le=65535)
    data_dir: Path = Field(Path("data/service"), description="Frames, mission state and meshes live here.")
    database_url: str | None = Field(None, description="SQLAlchemy URL; default SQLite (WAL) in data_dir.")
    max_upload_bytes: int = Field(16 * 1024 * 1024, ge=1024, description="Larger uploads (frames, reference "
                                  "meshes) get 413.")
    reference_dir: Path | None = Field(None, description="Reference meshes by name: the operator's files in it, "
                                       "API uploads under uploads/<key>/ (default: data_dir/references).")
    perception_threads: int = Field(2, ge=1, description="Torch threads of the perception network (capped at "
                                    "the CPU count; torch's setting is process-wide).")
    perception_mc_samples: int = Field(4, ge=0, le=32, description="MC-dropout decoder passes per frame for the "
                                       "depth uncertainty (uncertainty.png); 0 or 1 = none.")
    workers: int = Field(4, ge=1, le=64, description="Frame-pipeline threads shared by all missions (their heavy "
                         "work — SIFT, completion, PNG, SQLite — releases the GIL).")
    perception: str = Field("auto", description="auto (network if weights exist, else classical), network, "
                            "classical; or ray://HOST:PORT (Ray Client) / ray:ADDRESS: perception_replicas Ray "
                            "actors (service.perception_ray)")
    perception_replicas: int = Field(2, ge=1, le=256, description="Ray perception: actors shared by every "
                                     "service replica on the cluster.")
    perception_ray_mode: str = Field("auto", description="Ray perception: what each actor runs (auto, network, "
                                     "classical).")
    perception_weights: Path | None = Field(None, description="Network weights file (default: the shipped "
                                            "perception/weights/ for perception_config).")
    perception_config: str = Field("default", max_length=64, description="Network configuration name of the weights.")
    capture_tolerance_m: float = Field(2.0, gt=0, description="A frame taken farther than this from the view it "
                                       "answers is stored as stale and not counted as that view.")
    detection_min_score: float = Field(0.25, ge=0, le=1, description="A mission from a detection needs one "
                                       "scored at least this (the detector reports its noise too).")
    detection_min_depth_points: int = Field(5, ge=0, description="Measured (sparse) depth points a detection box "
                                            "must hold: completion extrapolates into the sky.")
    link_connect_timeout_s: float = Field(20.0, gt=0)
    link_reconnect_s: float = Field(2.0, gt=0)
    link_lost_timeout_s: float = Field(30.0, gt=0, le=86400, description="A mission whose vehicle link stays "
                                       "lost this long fails with that reason (it is paused meanwhile). The "
                                       "default is a little past the vehicle's own data-link failsafe (PX4 "
                                       "COM_DL_LOSS_T, 20 s), which flies it home on its own.")
    takeover_s: float = Field(10.0, ge=1.0, le=3600, description="Replica mode (a database other than SQLite): "
                              "a dead replica's missions are taken over within this many seconds.")
    advertise_url: str | None = Field(None, max_length=300, description="Replica mode: the URL other replicas "
                                      "forward this one's missions' requests to (default http://HOST:PORT).")

    @model_validator(mode="after")
    def _default_reference_dir(self) -> Settings:
        if self.reference_dir is None:
            self.reference_dir = self.data_dir / "references"
        return self

    def replicated(self) -> bool:
        """Replica mode: on a shared database server (not SQLite) several services may share the database and
        the data directory, each mission driven by one of them under a lease (service.replica); on SQLite one
        service holds the data directory's lock."""
        return not self.resolved_database_url().startswith("sqlite")

    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'uavscan.db').resolve()}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
