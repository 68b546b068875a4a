"""Property-based fuzzing of every documented operation (the served document equals the committed one, which
test_committed_openapi_is_current checks): no input may produce a 5xx. The endless SSE stream is left out."""

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings

from service.app import create_app
from service.config import Settings

_DATA = Path(tempfile.mkdtemp(prefix="uavscan-fuzz-"))
APP = create_app(Settings(data_dir=_DATA, perception="classical", perception_threads=1,
                          max_upload_bytes=1_000_000))
schema = schemathesis.openapi.from_asgi("/openapi.json", APP).exclude(path_regex=r".*/events$")


@schema.parametrize()
@settings(max_examples=6, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    resp = case.call()
    assert resp.status_code < 500, f"{case.method} {case.formatted_path} → {resp.status_code}: {resp.text[:300]}"
