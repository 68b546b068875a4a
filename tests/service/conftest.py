"""Fixtures of the service tests: a real app per test (tmp data dir, SQLite, classical perception)."""

from __future__ import annotations

import os

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.config import Settings


@pytest.fixture
def settings(tmp_path):
    return Settings(data_dir=tmp_path / "data", perception="classical", perception_threads=1,
                    max_upload_bytes=2_000_000)


@pytest.fixture
def client(settings):
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(scope="session")
def ray_head(tmp_path_factory):
    """`ray start --head --block` on 127.0.0.1 with 2 CPUs and a fresh token (service/benchmarks/local_cluster.py),
    stopped by signalling that process: never `ray stop`, which would stop every Ray cluster on the machine.
    One head per test process for the whole session: Ray reads its token once per process, so a second head
    with another token in the same process (the next module's) refused every connection.
    2 CPUs: a bench-mission task reserves both (its default ray_cpus), so two scenes fly one after the other
    as locally; at once on these 2 cores they landed up to 3.6 m off the pad (bar 3 m)."""
    from service.benchmarks.local_cluster import ray_head as head

    log = tmp_path_factory.mktemp("ray") / "head.log"
    with head(2, log) as h:
        saved = {k: os.environ.get(k) for k in h["env"]}
        os.environ.update(h["env"])  # this process's drivers and the services it starts
        try:
            yield {**h, "log": log}
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
