"""Fixtures of the service tests: a real app per test (tmp data dir, SQLite, classical perception)."""

from __future__ import annotations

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
