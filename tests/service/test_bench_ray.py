"""`bench mission --set ray=…` and the perception data generation (`train perception --ray`) on a real Ray head
on loopback (`ray start --head`, a throwaway token; stopped by signalling that process, never `ray stop`): the
scenes' missions fly as Ray tasks with the local run's JSON and missions, and the variants rendered by Ray
tasks are the local run's files byte for byte. (`train perception --ray` end to end renders 22 variants, about
two minutes here: checked by hand, not in the suite.)"""

from pathlib import Path

import pytest
from helpers import last_json_line, run_uavscan

ray = pytest.importorskip("ray")

# two scenes × one orbit mission of 3 views, a 12-view reference survey: the smallest run that flies two tasks
MISSION = ["bench", "mission", "--quick", "--set", "planners=orbit", "--set", "scenes=tavern,chalet", "--set",
           "views=3", "--set", "full_views=12", "--set", "perception=classical"]
# per mission, what the seeded simulation fixes whatever the timing
EXACT = ("planner", "scene", "state", "end_reason", "frames", "stale_frames", "landed", "link")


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
    """The same two missions, locally and as two Ray tasks. The flight runs in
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
    # at load 7-9: 302 s a mission locally, 387 s with both scenes at once on a 4-CPU head)
    assert 0.5 * row["flight_s"] < other["flight_s"] < 2.0 * row["flight_s"]
    for run in ("local", "ray"):  # each scene had its own service and data
        for scene in ("tavern", "chalet"):
            assert (tmp_path / run / "mission" / scene / "service-data").is_dir(), (run, scene)
    print({"local_s": local["seconds"], "ray_s": on_ray["seconds"]})


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_perception_variants_rendered_on_ray_are_the_local_files(ray_head, tmp_path, monkeypatch):
    """What `train perception --ray` runs (flightsim.dataset_pool) for a tiny split of two variants: both are Ray
    tasks and their directories are the local generation's, file for file and byte for byte. The root is
    relative, as the CLI's default --data is, while the tasks' working directory is the head's."""
    from flightsim import dataset_pool
    from flightsim.datasets import build_split
    from service.benchmarks.ray_map import RayExecutor, on_ray

    scenes = ["tower", "tavern"]
    local = build_split(tmp_path / "local", "train", 1, 2, scenes=scenes)
    monkeypatch.chdir(tmp_path)
    with on_ray(ray_head["gcs"]) as info:
        pooled = dataset_pool.build_split(Path("ray"), "train", 1, 2, scenes=scenes, executor=RayExecutor())
    assert info["ray_tasks"] == 2  # both variants rendered by Ray tasks
    assert [d.name for d in pooled] == [d.name for d in local] and not pooled[0].is_absolute()
    a, b = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert len(a) > 10 and a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []  # every image, mask and record: identical bytes
    with on_ray(ray_head["gcs"]) as again:  # cached: nothing goes to the cluster
        dataset_pool.build_split(Path("ray"), "train", 1, 2, scenes=scenes, executor=RayExecutor())
    assert again["ray_tasks"] == 0
