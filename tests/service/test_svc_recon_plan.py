import json
import math

import numpy as np
from helpers import free_udp_port
from svc_helpers import INTR, fly, frame_at, mission_body, textured, wait_reconstruction

from conventions.camera import Viewpoint, viewpoint_pose
from conventions.wire import encode_frame


def test_reconstruction_and_downloads(client, tmp_path):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 4, "max_path_m": 2000})).json()["id"]
    assert client.post(f"/v1/missions/{mid}/reconstruction").status_code == 409  # nothing to fuse yet
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 4)
    r = client.post(f"/v1/missions/{mid}/reconstruction", json={"voxel_size_m": 0.25})
    assert r.status_code == 202, r.text
    j = wait_reconstruction(client, mid)
    assert j["state"] == "completed", j
    m = j["metrics"]
    assert m["frames"] == m["frames_integrated"] == 4
    # the gated completions were re-estimated against each other's colour before fusion (perception.photo_refine)
    assert m["depth"] == "completed" and m["photo_refine"]["neighbours"] >= 1
    assert 0.0 <= m["photo_refine"]["moved"] <= 1.0 and m["photo_refine"]["s"] >= 0.0
    ply = client.get(f"/v1/missions/{mid}/reconstruction/mesh.ply")
    assert ply.status_code == 200 and ply.content.startswith(b"ply")
    # the served mesh is the one measured: its vertices lie in the target box (+ fusion margin), and the
    # reference-free coverage is the share of the 36 azimuth sectors about the target centre that they fill
    import open3d as o3d

    (tmp_path / "mesh.ply").write_bytes(ply.content)
    verts = np.asarray(o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply")).vertices)
    assert len(verts) == m["vertices"] > 100
    target = client.get(f"/v1/missions/{mid}").json()["target"]
    lo, hi = np.asarray(target["bbox_enu"])
    pad = 6.01 * m["voxel_size_m"]  # perception.tsdf keeps the box + truncation (4 voxels) + 2 voxels
    assert np.all(verts >= lo - pad) and np.all(verts <= hi + pad)
    from service.recon import azimuth_coverage

    cams = np.array([f["position_enu"] for f in client.get(f"/v1/missions/{mid}/frames").json()["frames"]])
    assert m["coverage_estimate"] == azimuth_coverage(verts, np.asarray(target["center_enu"]), cams) > 0.1

    glb = client.get(f"/v1/missions/{mid}/reconstruction/mesh.glb")
    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
    assert client.get(f"/v1/missions/{mid}/reconstruction/preview.png").content[:4] == b"\x89PNG"
    assert client.get(f"/v1/missions/{mid}/reconstruction/other.txt").status_code == 404


def test_azimuth_coverage_counts_sectors_about_the_centre():
    from service.recon import azimuth_coverage

    c = np.array([5.0, -3.0, 0.0])
    az = np.linspace(0, 2 * math.pi, 3600, endpoint=False)  # a whole ring of surface about c
    ring = np.stack([c[0] + 4 * np.cos(az), c[1] + 4 * np.sin(az), np.ones_like(az)], axis=1)
    around = c + 20 * np.stack([np.cos(az[::300]), np.sin(az[::300]), np.zeros(12)], axis=1)
    assert azimuth_coverage(ring, c, around) == 1.0
    # photographed from the east only: surface everywhere, but only the sectors within 45° of it count
    east = azimuth_coverage(ring, c, c + np.array([[20.0, 0.0, 5.0]]))
    assert 0.2 < east < 0.35
    half = ring[(az > 0.1) & (az < math.pi - 0.1)]  # surface on the north half only, cameras all round
    assert 0.4 < azimuth_coverage(half, c, around) <= 0.5
    assert azimuth_coverage(np.zeros((0, 3)), c, around) == 0.0


def test_plan_export_loads_in_mavsdk(client):
    import asyncio

    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 3)
    r = client.get(f"/v1/missions/{mid}/plan")
    assert r.status_code == 200
    plan = json.loads(r.text)
    assert plan["fileType"] == "Plan" and {"mission", "geoFence", "rallyPoints"} <= set(plan)
    items = plan["mission"]["items"]
    assert all(len(it["params"]) == 7 for it in items) and items[-1]["command"] == 20
    assert sum(it["command"] == 16 for it in items) >= 3

    async def parse():
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        port = free_udp_port()
        # a bare MAVSDK autopilot (it heartbeats by itself) gives the ground station a system to import with
        ap = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            await ap.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=10)
            assert system is not None
            return await MissionRawAsync(system).import_qgroundcontrol_mission_from_string(r.text)
        finally:
            gcs.destroy()
            ap.destroy()

    got = asyncio.run(parse())
    assert len(got.mission_items) == len(items)
    assert got.mission_items[0].command == 16 and got.mission_items[-1].command == 20


def test_websocket_stream(client):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    view = client.post(f"/v1/missions/{mid}/start").json()["next_view"]
    with client.websocket_connect(f"/v1/missions/{mid}/stream") as ws:
        for i in range(3):
            files, data = encode_frame(frame_at(view, i), {"has_depth": True})
            ws.send_text(data["meta"])
            ws.send_bytes(files["rgb"][1])
            ws.send_bytes(files["sparse_depth"][1])
            res = ws.receive_json()
            assert res["seq"] == i, res
            view = res["next_view"]
        assert res["done"]
        files, data = encode_frame(frame_at({"r_m": 15, "azimuth_rad": 0, "elevation_rad": 0.3,
                                             "enu": [14.3, 0, 7.4]}, 9))
        ws.send_text(data["meta"])
        ws.send_bytes(files["rgb"][1])
        assert ws.receive_json()["status"] == 409


def test_mission_from_detection_with_given_box(client):
    # a camera 20 m south of a wall-like target, looking north; completed depth = 20 m inside the box
    pose = viewpoint_pose(np.array([0.0, 0.0, 3.0]), Viewpoint(20.0, -math.pi / 2, 0.0))
    sparse = np.zeros((INTR.height, INTR.width), np.float32)
    sparse[30:90:3, 50:110:3] = 20.0
    from conventions.frames import Frame

    f = Frame(rgb=textured(3), depth=None, pose=pose, intrinsics=INTR, sparse_depth=sparse)
    files, data = encode_frame(f, {"origin": {"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0}})
    data["box"] = json.dumps([50, 30, 110, 90])
    data["mission"] = json.dumps({"planner": "orbit", "budget": {"max_views": 5}})
    r = client.post("/v1/missions/from-detection", files=files, data=data)
    assert r.status_code == 201, r.text
    t = r.json()["target"]
    assert t["source"] == "detection" and t["detection"]["box"] == [50.0, 30.0, 110.0, 90.0]
    assert t["detection"]["points"] > 100
    # the visible face is ~20 m north of the camera, i.e. near the scene origin; the estimate sits behind it
    c = t["center"]
    assert abs(c["lat_deg"] - 47.0) < 1e-4 and abs(c["lon_deg"] - 8.0) < 1e-4
    assert t["bbox_enu"][0][2] <= 0.5 and t["height_m"] > 2.0
    # no box and (classical perception) no detections: 422 naming the problem
    data.pop("box")
    r = client.post("/v1/missions/from-detection", files=files, data=data)
    assert r.status_code == 422 and "detection" in r.text


def test_a_failed_job_says_why_without_internal_text(client, monkeypatch):
    import service.recon as recon

    assert recon.job_error(recon.ReconFailed("the reconstruction is empty: …")) == "the reconstruction is empty: …"
    assert "No space left" in recon.job_error(OSError(28, "No space left on device"))
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 2, "max_path_m": 2000})).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 2)

    def broken(*_a, **_k):
        raise TypeError("'NoneType' object is not subscriptable")

    monkeypatch.setattr(recon, "fuse_mission", broken)
    assert client.post(f"/v1/missions/{mid}/reconstruction").status_code == 202
    j = wait_reconstruction(client, mid)
    assert j["state"] == "failed"
    assert "log" in j["error"] and "TypeError" not in j["error"] and "NoneType" not in j["error"], j["error"]
