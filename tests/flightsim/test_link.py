"""`bench link` end to end (quick size): MAVSDK upload, pymavlink download on a second link, frames at the sink;
and the HTTP sink against a real local server."""

import json
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer

import numpy as np
import pymavlink  # noqa: F401 - required: a missing install must fail, not skip

from conventions.frames import Dataset  # noqa: E402
from flightsim.benchmarks.link import run, synthetic_render  # noqa: E402
from flightsim.frame_sink import DatasetSink, HttpSink, make_sink  # noqa: E402


def test_bench_link_quick(tmp_path):
    # speedup 20 as the other vehicle tests: at 50 the sim loop left the transport too little time on a loaded
    # 2-core CI machine (an upload_mission can time out there)
    res = run(quick=True, meshes=[], out_dir=tmp_path, options={"speedup": "20"})
    for k in ("upload_ok", "independent_download_ok", "mission_completed"):
        assert res[k] is True, (k, res)
    assert res["items"] == 10 and res["frames"] == 10 and res["seconds"] > 0
    ds = Dataset(tmp_path / "frames")
    poses = np.array([ds.pose(i)[:3, 3] for i in range(len(ds))])
    assert np.allclose(np.linalg.norm(poses[:, :2], axis=1), 20.0, atol=1.2)  # on the 20 m orbit
    assert np.allclose(poses[:, 2], 10.0, atol=0.5)


class _Receiver(BaseHTTPRequestHandler):
    got: list = []

    def do_POST(self):  # noqa: N802 - http.server's naming
        body = self.rfile.read(int(self.headers["Content-Length"]))
        _Receiver.got.append((self.headers.get("X-API-Key"), self.headers["Content-Type"], body))
        self.send_response(201 if self.headers.get("X-API-Key") == "k1" else 401)
        self.end_headers()

    def log_message(self, *a):
        pass


def test_http_sink_posts_multipart_with_api_key():
    srv = HTTPServer(("127.0.0.1", 0), _Receiver)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{srv.server_port}/v1/frames"
        sink = make_sink(url, api_key="k1")
        assert isinstance(sink, HttpSink)
        frame = synthetic_render(np.eye(4))
        sink.deliver(frame, {"mission_seq": 4})
        assert sink.delivered == 1 and sink.failed == 0
        key, ctype, body = _Receiver.got[-1]
        assert key == "k1" and ctype.startswith("multipart/form-data")
        for part in (b'name="rgb"', b'name="sparse_depth"', b'name="meta"', b"\x89PNG"):
            assert part in body
        bad = HttpSink(url, api_key="wrong", retries=1)
        bad.deliver(frame, {"mission_seq": 5})  # refused: counted, logged, never raised
        assert bad.failed == 1 and "401" in bad.last_error
        sink.close()
        bad.close()
    finally:
        srv.shutdown()


def test_dataset_sink_and_callback_sink(tmp_path):
    sink = make_sink(tmp_path / "ds")
    assert isinstance(sink, DatasetSink)
    sink.deliver(synthetic_render(np.eye(4)), {"origin": {"lat_deg": 1.0, "lon_deg": 2.0, "alt_m": 3.0}})
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 1 and ds.meta["scene"]["origin"]["alt_m"] == 3.0
    got = []
    cb = make_sink(lambda f, m: got.append(json.dumps(m)))
    cb.deliver(synthetic_render(np.eye(4)), {"a": 1})
    assert got == ['{"a": 1}'] and cb.delivered == 1


def test_http_sink_outlasts_a_server_restart():
    """The receiver is down for 4 s (a service restart): the frame is retried with backoff and arrives."""
    import socket
    import time

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    _Receiver.got = []
    sink = HttpSink(f"http://127.0.0.1:{port}/v1/frames", api_key="k1", timeout_s=2.0)
    t = threading.Thread(target=sink.deliver, args=(synthetic_render(np.eye(4)), {"mission_seq": 1}))
    t0 = time.monotonic()
    t.start()
    time.sleep(4.0)
    srv = HTTPServer(("127.0.0.1", port), _Receiver)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        t.join(timeout=30)
        assert not t.is_alive()
        assert sink.delivered == 1 and sink.failed == 0 and sink.attempts > 2, sink.last_error
        assert len(_Receiver.got) == 1 and time.monotonic() - t0 >= 4.0
    finally:
        srv.shutdown()
        sink.close()
