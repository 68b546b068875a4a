"""`uavscan bench mission --quick`: one mission flown end to end (serve process, MAVLink JSBSim vehicle with
wind, HTTP frames, perception) in the inspection envelope prints the contract's JSON line, and the flown loop
meets its bars; the track's distance to the structure and the per-view summary are the bench's own sums."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

KEYS = {"missions", "envelope", "coverage_rule", "coverage", "teleport_coverage", "dense", "chamfer_m",
        "completed", "teleport_dense", "path_m", "flight_s", "frames", "capture_error_p95_m",
        "min_track_distance_m", "coverage_estimate_mae", "stale_frames", "rtl_landed"}
BARS = {"flown_within_0.05_of_teleport", "capture_error_p95_le_0.5m", "min_track_distance_ge_1.5m",
        "no_stale_frames", "all_landed"}


def test_bench_mission_quick(tmp_path):
    exe = Path(sys.executable).parent / "uavscan"
    p = subprocess.run([str(exe), "bench", "mission", "--quick", "--artifacts", str(tmp_path),
                        "--set", "perception=classical"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["bench"] == "mission" and res["quick"] is True and res["envelope"] == "inspection"
    (name, row), = res["planners"].items()
    assert name == "nbv"  # the service's default planner, in the inspection envelope
    assert KEYS <= set(row), set(row) ^ KEYS
    assert row["missions"] == 1 and 0 < row["frames"] <= res["views"]  # nbv may stop on its own
    assert row["stale_frames"] == 0 and row["rtl_landed"] == 1
    assert row["capture_error_p95_m"] <= 0.5 and row["min_track_distance_m"] >= 1.5
    assert 0.0 < row["coverage"] <= 1.0 and 0.0 < row["teleport_coverage"] <= 1.0
    assert abs(row["coverage"] - row["teleport_coverage"]) <= 0.05
    assert 0.0 < row["dense"]["coverage"] <= 1.0 and row["coverage_estimate_mae"] is not None
    assert row["flight_s"] > 0 and row["path_m"] > 0
    assert BARS == set(res["bars"]) and all(res["bars"].values()), res["bars"]
    (m,) = res["missions"]
    assert len(m["view_coverage"]) == len(m["coverage_estimates"]) == row["frames"]


def test_the_tracks_distance_to_the_surface_follows_the_track_between_samples():
    """Two samples either side of a box, 20 m apart: the straight line between them passes 1 m from a wall, and
    the distance says so although both samples are far from it."""
    import open3d as o3d

    from service.benchmarks.mission_fly import World

    w = World.__new__(World)
    box = o3d.geometry.TriangleMesh.create_box(2.0, 2.0, 2.0)  # [0, 2]³
    w._surface = o3d.t.geometry.RaycastingScene()
    w._surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    track = np.array([[-9.0, 1.0, 3.0], [11.0, 1.0, 3.0]])
    assert w.min_distance_m(track) == pytest.approx(1.0, abs=0.02)
    assert w.min_distance_m(track[:1]) == pytest.approx(np.hypot(9.0, 1.0), abs=0.02)
    assert w.min_distance_m(np.zeros((0, 3))) is None


def test_the_summary_takes_the_inspection_coverage_flown_and_teleported():
    from service.benchmarks.mission import summarise

    def run(flown, tele, dist, err, landed=True):
        return {"state": "completed", "capture_errors_m": err, "dense": {"coverage": 0.7, "chamfer_m": 0.2},
                "completed": {"coverage": 0.6, "chamfer_m": 0.3}, "teleport": {"coverage": 0.72, "chamfer_m": 0.2},
                "view_coverage": flown, "teleport_view_coverage": tele, "estimate_errors": [0.1, 0.3],
                "min_track_distance_m": dist, "path_m": 100.0, "flight_s": 60.0, "frames": len(flown),
                "stale_frames": 0, "landed": landed}

    runs = [run([0.2, 0.5], [0.2, 0.52], 2.5, [0.1, 0.2]), run([0.3, 0.6], [0.3, 0.6], 1.9, [0.3])]
    s = summarise(runs, "inspection", "inspection (GSD ≤ 0.05 m)")
    assert s["coverage"] == pytest.approx(0.55) and s["teleport_coverage"] == pytest.approx(0.56)
    assert s["dense"] == {"coverage": 0.7, "chamfer_m": 0.2} and s["teleport_dense"]["coverage"] == 0.72
    assert s["min_track_distance_m"] == 1.9 and s["coverage_estimate_mae"] == pytest.approx(0.2)
    assert s["rtl_landed"] == 2 and s["coverage_rule"] == "inspection (GSD ≤ 0.05 m)"
    thesis = summarise(runs, "thesis")
    assert thesis["coverage"] == 0.7 and thesis["teleport_coverage"] == 0.72  # the fused figures
