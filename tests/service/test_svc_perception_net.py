"""Network perception in the service: a real (tiny, untrained) Perceptor with MC dropout stores the depth
uncertainty per frame, lists it in the frame's files and in the SSE `frame` event."""

import io
import json

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient
from PIL import Image

from perception.models import build_model
from perception.train import export_weights
from service.app import create_app
from service.config import Settings
from tests.service.svc_helpers import fly, mission_body


@pytest.fixture
def net_client(tmp_path):
    torch.manual_seed(0)
    w = export_weights(build_model("tiny"), tmp_path / "tiny.pt")
    s = Settings(data_dir=tmp_path / "data", perception="network", perception_weights=w, perception_config="tiny",
                 perception_threads=1, perception_mc_samples=3)
    with TestClient(create_app(s)) as c:
        yield c


def test_uncertainty_png_listed_and_served(net_client):
    c = net_client
    assert c.get("/healthz").json()["perception"] == "network"
    mid = c.post("/v1/missions", json=mission_body(budget={"max_views": 2, "max_path_m": 2000})).json()["id"]
    c.post(f"/v1/missions/{mid}/start")
    fly(c, mid, 2)
    frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
    assert len(frames) == 2
    assert all("uncertainty" in f["files"] and f["perception"] == "network" for f in frames)
    r = c.get(f"/v1/missions/{mid}/frames/0/uncertainty.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = np.asarray(Image.open(io.BytesIO(r.content)))
    assert img.dtype == np.uint16 and img.shape == (120, 160)  # σ in millimetres, like depth
    with c.stream("GET", f"/v1/missions/{mid}/events?follow=false") as ev:
        text = "".join(ev.iter_text())
    lines = text.splitlines()
    data = [json.loads(ln[6:]) for prev, ln in zip(lines, lines[1:], strict=False)
            if prev == "event: frame" and ln.startswith("data: ")]
    assert len(data) == 2
    assert data[0]["files"] == frames[0]["files"] and len(data[0]["viewpoint"]) == 3
    assert np.allclose(data[0]["position_enu"], frames[0]["position_enu"])


def test_uncertainty_is_sigma_in_millimetres(tmp_path):
    from conventions.frames import read_png
    from service.store import MissionFiles

    var = np.full((4, 6), 0.04, np.float32)  # σ = 0.2 m
    var[0, 0] = -1e-9  # Welford's rounding can leave tiny negatives: σ 0, not NaN
    files = MissionFiles(tmp_path, "m").write_frame(0, b"x", "png", None, None, np.ones((4, 6), np.float32), var)
    sigma = read_png(tmp_path / "missions" / "m" / files["uncertainty"])
    assert sigma.dtype == np.uint16 and sigma[1, 1] == 200 and sigma[0, 0] == 0


def test_classical_frames_have_no_uncertainty(client):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 1, "max_path_m": 2000})).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 1)
    f = client.get(f"/v1/missions/{mid}/frames").json()["frames"][0]
    assert "uncertainty" not in f["files"] and f["perception"] == "classical"
    assert client.get(f"/v1/missions/{mid}/frames/0/uncertainty.png").status_code == 404
    assert "uavscan_perception_mc_samples 0.0" in client.get("/metrics").text  # classical samples nothing


def test_events_accept_api_key_query(client, settings):
    from service import apikeys
    from service.db import Database

    db = Database(settings.resolved_database_url())
    _, key = apikeys.create_key(db, "alice")
    db.dispose()
    c = client
    mid = c.post("/v1/missions", json=mission_body(), headers={"X-API-Key": key}).json()["id"]
    assert c.get(f"/v1/missions/{mid}/events?follow=false").status_code == 401
    assert c.get(f"/v1/missions/{mid}/events?follow=false&api_key=wrong").status_code == 401
    r = c.get(f"/v1/missions/{mid}/events?follow=false&api_key={key}")
    assert r.status_code == 200 and "event: state" in r.text
    assert c.get(f"/v1/missions/{mid}?api_key={key}").status_code == 401  # only the event stream


def test_default_perception_is_the_shipped_network(tmp_path):
    """The service as shipped (perception=auto, MC dropout T=4, the committed perception/weights) on rendered
    tavern frames: the network serves, not the classical fallback that a missing or corrupt weights file
    falls back to with only a log line, and its completion beats IP-Basic on the same sparse samples."""
    from dashboard_helpers import TARGET, GroundStation
    from svc_helpers import post_frame

    from conventions.frames import png16_to_depth
    from perception.baselines import ip_basic
    from perception.models.metrics import DepthAccumulator

    gs = GroundStation(160, 120)  # renders the tavern in a thread while the app loads
    s = Settings(data_dir=tmp_path / "data", perception_threads=1)
    assert s.perception == "auto" and s.perception_weights is None and s.perception_mc_samples == 4
    net, ipb = DepthAccumulator(), DepthAccumulator()
    with TestClient(create_app(s)) as c:
        assert c.get("/healthz").json()["perception"] == "network"
        assert "uavscan_perception_mc_samples 4.0" in c.get("/metrics").text  # what bench service reports
        body = mission_body(target=dict(TARGET), budget={"max_views": 2, "max_path_m": 2000})
        m = c.post("/v1/missions", json=body).json()
        c.post(f"/v1/missions/{m['id']}/start")
        for i in range(2):
            view = c.get(f"/v1/missions/{m['id']}/next-view").json()["view"]
            f = gs.frame(view, m["target"]["center_enu"], seed=i)
            assert post_frame(c, m["id"], f, {"mission_seq": i}).status_code == 200
            r = c.get(f"/v1/missions/{m['id']}/frames/{i}/completed.png")
            near = f.depth < 60.0  # the far ground beyond the 16-bit PNG's range is not scored (like the bench)
            net.add(png16_to_depth(np.asarray(Image.open(io.BytesIO(r.content)))), f.depth, near)
            ipb.add(ip_basic(f.sparse_depth), f.depth, near)
        frames = c.get(f"/v1/missions/{m['id']}/frames").json()["frames"]
    assert [f["perception"] for f in frames] == ["network", "network"]
    assert all("uncertainty" in f["files"] for f in frames)
    assert net.rmse < 0.7 * ipb.rmse, (net.rmse, ipb.rmse)  # the perception bench's bar
