"""Perception and a planner sweep on a real Ray head on loopback (`ray start --head`, token authentication with
a throwaway token), stopped afterwards: two perception actors answer frames batched across missions with the
in-process engine's depth, `uavscan serve --perception ray:HOST:PORT` flies missions through them (the GCS
address: Ray Client, `ray://`, failed here under load once in two runs — "SpecificServer startup failed"), and
`bench planner --set ray=…` returns the local run's figures."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import free_tcp_port, last_json_line, run_uavscan
from svc_helpers import INTR, sparse_depth, textured

ray = pytest.importorskip("ray")


def _inputs(n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(textured(i), sparse_depth(d=8.0 + i, seed=i)) for i in range(n)]


def test_two_perception_actors_batch_frames_with_the_in_process_depth(ray_head):
    from service.engines import PerceptionEngine
    from service.perception_ray import RayPerceptionEngine

    eng = RayPerceptionEngine(ray_head["gcs"], replicas=2, mode="auto", threads=1, mc_samples=0, max_batch=4)
    local = PerceptionEngine("auto", 1, 0)
    try:
        assert len(set(eng.pids)) == 2  # two actor processes
        frames = _inputs(12)
        out: list = [None] * len(frames)

        def post(i: int) -> None:  # twelve missions' pipeline threads at once
            out[i] = eng.perceive(frames[i][0], frames[i][1], INTR, detect=False)

        threads = [threading.Thread(target=post, args=(i,)) for i in range(len(frames))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=600)
        assert all(o is not None for o in out)
        assert eng.method == local.method and {o.method for o in out} == {local.method}
        for (rgb, sp), o in zip(frames, out, strict=True):
            ref = local.perceive(rgb, sp, INTR, detect=False)
            np.testing.assert_allclose(o.depth, ref.depth, atol=1e-3)
        assert sum(eng.per_actor.values()) == 12 and len(eng.per_actor) == 2, eng.per_actor  # both served
        assert max(eng.batches) > 1, eng.batches  # frames that queued went together
        with pytest.raises(Exception):  # noqa: B017, PT011 - one frame's bad input fails that frame only
            eng.perceive(frames[0][0], np.zeros((3, 3), np.float32), INTR, detect=False)
        assert eng.perceive(frames[1][0], frames[1][1], INTR, detect=False).depth.shape == (INTR.height, INTR.width)
    finally:
        eng.close()
        eng.kill_actors()  # detached: they would hold the head's CPUs for the tests after this one
        local.close()
        ray.shutdown()


def test_serve_with_ray_perception_flies_missions(ray_head, tmp_path):
    import httpx
    from svc_helpers import frame_at, mission_body

    from conventions.wire import encode_frame

    port = free_tcp_port()
    log = tmp_path / "serve.log"
    p = subprocess.Popen([str(Path(sys.executable).with_name("uavscan")), "serve", "--port", str(port),
                          "--data-dir", str(tmp_path / "data"), "--perception", f"ray:{ray_head['gcs']}",
                          "--log-level", "warning"], env={**os.environ, "OMP_NUM_THREADS": "1",
                                                           "UAVSCAN_PERCEPTION_MC_SAMPLES": "0",
                                                           "UAVSCAN_PERCEPTION_THREADS": "1"},
                         stdout=subprocess.DEVNULL, stderr=open(log, "wb"))  # noqa: SIM115
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                if httpx.get(f"{base}/healthz", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert p.poll() is None and time.monotonic() - t0 < 300, log.read_text()[-3000:]
            time.sleep(0.5)
        mids = [httpx.post(f"{base}/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000}),
                           timeout=30).json()["id"] for _ in range(2)]
        errors: list = []

        def fly(mid: str) -> None:
            view = httpx.post(f"{base}/v1/missions/{mid}/start", timeout=120).json()["next_view"]
            for i in range(3):
                files, data = encode_frame(frame_at(view, i), {"mission_seq": i})
                r = httpx.post(f"{base}/v1/missions/{mid}/frames", files=files, data=data, timeout=300)
                if r.status_code != 200:
                    errors.append(r.text)
                    return
                view = r.json()["next_view"]

        ts = [threading.Thread(target=fly, args=(m,)) for m in mids]
        for t in ts:
            t.start()
        for t in ts:
            t.join(timeout=600)
        assert not errors, errors
        health = httpx.get(f"{base}/healthz", timeout=10).json()
        for mid in mids:
            m = httpx.get(f"{base}/v1/missions/{mid}", timeout=10).json()
            assert m["state"] == "completed" and m["frames"] == 3, m
            frames = httpx.get(f"{base}/v1/missions/{mid}/frames", timeout=10).json()["frames"]
            assert {f["perception"] for f in frames} == {health["perception"]}
        ray.init(address=ray_head["gcs"], namespace="uavscan", log_to_driver=False)
        served = [ray.get(ray.get_actor(f"uavscan-perception-{i}").info.remote())["frames"] for i in range(2)]
        assert sum(served) >= 6, served  # the service's frames went through the shared actors
    except AssertionError:
        print(log.read_text(errors="replace")[-4000:])
        raise
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)
        if not ray.is_initialized():
            ray.init(address=ray_head["gcs"], namespace="uavscan", log_to_driver=False)
        for i in range(2):  # detached: they would hold the head's CPUs, and the sweep's tasks would wait forever
            try:
                ray.kill(ray.get_actor(f"uavscan-perception-{i}", namespace="uavscan"))
            except ValueError:  # never created
                pass
        ray.shutdown()


def test_planner_sweep_on_ray_returns_the_local_figures(ray_head, tmp_path):
    """Two scenes (tavern, two seeds) go to the cluster as two Ray tasks; the JSON has the local run's keys and
    its figures exactly: view sequences, coverage curves, AUCs and the fused-mesh metrics (Open3D's extraction
    order follows the worker's thread count, which Ray sets to one per task; the metrics sample a canonical
    order, so they do not)."""
    args = ["bench", "planner", "--quick", "--set", "scenes=tavern", "--set", "seeds=2"]
    local = last_json_line(run_uavscan([*args, "--artifacts", str(tmp_path / "local")], tmp_path, 900).stdout)
    on_ray = last_json_line(run_uavscan([*args, "--artifacts", str(tmp_path / "ray"), "--set",
                                         f"ray={ray_head['gcs']}"], tmp_path, 900).stdout)
    assert on_ray["ray"] == ray_head["gcs"] and on_ray["ray_tasks"] == 2, on_ray  # both scenes on the cluster
    assert set(on_ray) - {"ray", "ray_tasks"} == set(local)
    assert on_ray["headroom_auc_to_oracle"] == local["headroom_auc_to_oracle"]
    per = [json.loads((tmp_path / run / "planner" / "per_scene.partial.json").read_text()) for run in ("local", "ray")]
    assert per[0].keys() == per[1].keys() and len(per[0]) == 2
    for scene, planners in per[0].items():
        for name, row in planners.items():
            other = per[1][scene][name]
            assert row.keys() == other.keys()
            for k, v in row.items():
                if not k.endswith("_ms"):  # timings aside, every figure is the same number
                    assert other[k] == v, (scene, name, k)
    print(json.dumps({"local_wall_s": local["wall_s"], "ray_wall_s": on_ray["wall_s"], "workers": local["workers"]}))
