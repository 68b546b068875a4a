"""`bench mission --set ray=…` and the perception data generation (`train perception --ray`) on a real Ray head
on loopback (`ray start --head`, a throwaway token; stopped by signalling that process, never `ray stop`): the
scenes' missions fly as Ray tasks with the local run's JSON and missions, and the variants rendered by Ray
tasks are the local run's files byte for byte."""

import os
from pathlib import Path

import pytest
from helpers import last_json_line, run_uavscan

ray = pytest.importorskip("ray")

# two scenes × one orbit mission of 3 views, a 12-view reference survey: the smallest run that flies two tasks
MISSION = ["bench", "mission", "--quick", "--set", "planners=orbit", "--set", "scenes=tavern,chalet", "--set",
           "views=3", "--set", "full_views=12", "--set", "perception=classical"]
# per mission, what the seeded simulation fixes whatever the timing
EXACT = ("planner", "scene", "state", "end_reason", "frames", "stale_frames", "landed", "link")


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """`ray start --head --block` on 127.0.0.1 with 4 logical CPUs: both scenes' tasks (2 CPUs each) at once."""
    from service.benchmarks.local_cluster import ray_head as head

    log = tmp_path_factory.mktemp("ray") / "head.log"
    with head(4, log) as h:
        saved = {k: os.environ.get(k) for k in h["env"]}
        os.environ.update(h["env"])  # this process's drivers and the commands it runs
        try:
            yield {**h, "log": log}
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def test_ray_pool_reserves_the_cpus_asked(ray_head):
    import concurrent.futures

    from service.benchmarks.ray_map import RayExecutor, on_ray, process_pool

    local = process_pool(1, ray_cpus=2)
    assert type(local) is concurrent.futures.ProcessPoolExecutor  # not on Ray: an ordinary pool
    local.shutdown()
    with on_ray(ray_head["gcs"]) as info:
        pool = process_pool(1, ray_cpus=2)
        assert isinstance(pool, RayExecutor)
        got = pool.submit(lambda: ray.get_runtime_context().get_assigned_resources()).result(timeout=300)
        default = concurrent.futures.ProcessPoolExecutor(max_workers=2)  # what bench planner gets: one CPU each
        one = default.submit(lambda: ray.get_runtime_context().get_assigned_resources()).result(timeout=300)
    assert got.get("CPU") == 2.0 and one.get("CPU") == 1.0, (got, one)
    assert info["ray_tasks"] == 2
    assert concurrent.futures.ProcessPoolExecutor is not RayExecutor  # restored


def test_bench_mission_on_ray_flies_the_local_missions(ray_head, tmp_path):
    """The same two missions, locally (one after the other) and as two Ray tasks (at once). The flight runs in
    real time at speedup 20, so when each command reaches JSBSim — hence the gusts met, the path, the capture
    poses — differs between any two runs, two local ones included (seen: flight_s 6 %, path 0.03 %, coverage
    0.001 apart); what the seeded simulation fixes (states, frames, landings) must be equal, the figures close."""
    local = last_json_line(run_uavscan([*MISSION, "--artifacts", str(tmp_path / "local"), "--out",
                                        str(tmp_path / "local.json")], tmp_path, 900).stdout)
    on_ray = last_json_line(run_uavscan([*MISSION, "--artifacts", str(tmp_path / "ray"), "--out",
                                         str(tmp_path / "ray.json"), "--set", f"ray={ray_head['gcs']}"],
                                        tmp_path, 900).stdout)
    assert on_ray["ray"] == ray_head["gcs"] and on_ray["ray_tasks"] == 2, on_ray  # one task per scene
    assert set(on_ray) - {"ray", "ray_tasks"} == set(local)
    for k in ("scenes", "views", "perception", "speedup", "wind_enu", "full_views", "bars"):
        assert on_ray[k] == local[k], k
    assert [{k: m.get(k) for k in EXACT} for m in on_ray["missions"]] == \
        [{k: m.get(k) for k in EXACT} for m in local["missions"]]
    assert [m["scene"] for m in local["missions"]] == ["tavern", "chalet"]
    assert all(m["state"] == "completed" and m["frames"] == 3 and m["landed"] for m in local["missions"])
    (name, row), = local["planners"].items()
    other = on_ray["planners"][name]
    assert other.keys() == row.keys()
    for k in ("missions", "completed_missions", "frames", "stale_frames", "rtl_landed"):
        assert other[k] == row[k], k
    for k in ("coverage", "teleport_coverage"):  # 3 views a scene: one pose 0.5 m off moves it by ~0.01
        assert other[k] == pytest.approx(row[k], abs=0.03), k
    assert other["completed"]["coverage"] == pytest.approx(row["completed"]["coverage"], abs=0.03)
    for k in ("chamfer_m", "teleport_chamfer_m"):
        assert other[k] == pytest.approx(row[k], rel=0.1), k
    assert other["path_m"] == pytest.approx(row["path_m"], rel=0.05)
    # not a seeded figure: simulated seconds start to landing include the hovers while the service answers,
    # and at speedup 20 each wall second of latency is 20 of them, so it follows the machine's load (seen here
    # at load 7-9: 302 s a mission locally, 387 s with both scenes at once)
    assert 0.5 * row["flight_s"] < other["flight_s"] < 2.0 * row["flight_s"]
    for run in ("local", "ray"):  # each scene had its own service and data
        for scene in ("tavern", "chalet"):
            assert (tmp_path / run / "mission" / scene / "service-data").is_dir(), (run, scene)
    print({"local_s": local["seconds"], "ray_s": on_ray["seconds"]})


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_train_perception_renders_its_variants_on_ray_as_the_local_files(ray_head, tmp_path):
    """`train perception --ray` at the smallest size (one 1-frame variant per scene family and split, a relative
    --data as the default is: the tasks' working directory is not the caller's): every variant is a Ray task,
    training and evaluation run here, and the variants are the local generation's files byte for byte."""
    from flightsim import dataset_pool
    from flightsim.datasets import PERCEPTION_SCENES, build_split
    from service.benchmarks.ray_map import RayExecutor, on_ray

    out = run_uavscan(["train", "perception", "--config", "tiny", "--epochs", "1", "--frames", "1",
                       "--test-frames", "1", "--frames-per-variant", "1", "--data", "data", "--out", "out",
                       "--ray", ray_head["gcs"]], tmp_path, 900).stdout
    n = 2 * len(PERCEPTION_SCENES)
    assert f"data: {n} of {n} variants rendered by the pool (0 cached)" in out, out[-2000:]
    assert f"data: {n} Ray tasks on {ray_head['gcs']}" in out, out[-2000:]
    assert last_json_line(out)["train_frames"] == len(PERCEPTION_SCENES)
    scenes = ["tower", "tavern"]
    local = build_split(tmp_path / "local", "train", 1, 1, scenes=scenes)
    for d in local:
        a, b = _files(d), _files(tmp_path / "data" / "train" / d.name)
        assert len(a) > 5 and a.keys() == b.keys(), d.name
        assert [k for k in a if a[k] != b[k]] == [], d.name  # every image, mask and record: identical bytes
    with on_ray(ray_head["gcs"]) as again:  # all cached: the same directories, nothing sent to the cluster
        pooled = dataset_pool.build_split(tmp_path / "data", "train", 1, 1, scenes=scenes, executor=RayExecutor())
    assert again["ray_tasks"] == 0 and [d.name for d in pooled] == [d.name for d in local]
