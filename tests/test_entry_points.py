"""The commands the README tells a user to run, run as a user runs them (the installed `uavscan` in a
subprocess, in a temp directory): `uavscan demo --quick` and the `flight`, `perception` and `service`
benchmarks' `--quick` contracts — the JSON line's keys and types, and one figure each must reach."""

from __future__ import annotations

import json
import re
from pathlib import Path

from helpers import last_json_line, run_uavscan


def _bench(name: str, tmp_path: Path, *sets: str, timeout: float = 600) -> dict:
    args = ["bench", name, "--quick", "--artifacts", str(tmp_path / "art"), "--out", str(tmp_path / "r.json")]
    for s in sets:
        args += ["--set", s]
    p = run_uavscan(args, cwd=tmp_path, timeout=timeout)
    r = last_json_line(p.stdout)
    assert json.loads((tmp_path / "r.json").read_text()) == r  # --out writes the same line
    assert r["bench"] == name and r["quick"] is True and r["wall_s"] > 0
    return r


def _typed(r: dict, spec: dict[str, type | tuple]) -> None:
    for k, t in spec.items():
        assert k in r, f"missing key {k!r}"
        assert isinstance(r[k], t) and not isinstance(r[k], bool), (k, r[k])


def test_demo_quick_flies_a_mission_and_writes_the_report(tmp_path):
    out = tmp_path / "demo"
    p = run_uavscan(["demo", "--quick", "--out", str(out)], cwd=tmp_path, timeout=900)
    line = last_json_line(p.stdout)
    assert line["state"] == "completed" and line["vehicle"] == "JSBSim F450 over MAVSDK"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["state"] == "completed" and summary["reconstruction"]["state"] == "completed"
    assert summary["perception"] == "network"  # the shipped net, not the classical fallback
    frames = summary["frames"]
    assert 4 <= frames <= 8 and line["frames"] == frames  # --quick: 8 views (a full pass may end it early)
    # the mission's frames are on the service's disk: one RGB image per frame
    mdir = next(d for d in (out / "service").rglob(summary["mission_id"]) if d.is_dir())
    rgb = list(mdir.rglob("rgb/*.png")) + list(mdir.rglob("rgb/*.jpg"))
    assert len(rgb) == frames, sorted(map(str, rgb))[:3]
    # the reconstruction measured against the scene's reference: the figure the demo must reach
    m = summary["reconstruction"]["metrics"]
    assert m["chamfer_m"] < 1.0 and m["coverage"] > 0.3, m
    html = (out / "report.html").read_text()
    assert "<html" in html.lower() and summary["mission_id"] in html
    for src in re.findall(r'src="([^"]+\.png)"', html):  # every image the report shows is there
        assert (out / src).is_file() or src.startswith("data:"), src
    for name in ("mesh.ply", "mesh.glb", "preview.png", "mission.plan", "coverage_curve.png"):
        assert (out / name).stat().st_size > 100, name
    # the default planner (nbv) beside structure_scan, what people fly today: same target, same budget, one
    # coverage curve each under the inspection criterion
    base, curves = summary["baseline"], summary["coverage_curve"]
    assert summary["planner"] == "nbv" and base["planner"] == "structure_scan"
    assert base["state"] == "completed" and base["reconstruction"]["state"] == "completed"
    assert set(curves) == {"nbv", "structure_scan"} and len(curves["structure_scan"]) == base["frames"]
    for ys in curves.values():  # a running union: never falls, a share of what the full scan sees
        assert all(0 <= a <= b <= 1 for a, b in zip(ys, ys[1:], strict=False)), ys
    assert curves["nbv"][-1] > 0.2 and curves["nbv"][-1] > curves["structure_scan"][-1], curves
    assert "structure_scan" in html and "coverage_curve.png" in html


def test_bench_flight_quick_contract(tmp_path):
    r = _bench("flight", tmp_path)
    _typed(r, {"hover_max_err_m": float, "waypoints": int, "waypoints_reached": int, "max_track_err_m": float,
               "realtime_factor": (int, float), "plot": str})
    # the README's bars: hover ≤ 0.5 m, every waypoint, cross-track ≤ 2 m, faster than real time
    assert r["hover_max_err_m"] <= 0.5 and r["waypoints_reached"] == r["waypoints"] == 8
    assert r["max_track_err_m"] <= 2.0 and r["realtime_factor"] >= 1.0
    assert Path(r["plot"]).stat().st_size > 10_000


def test_bench_perception_quick_contract(tmp_path):
    r = _bench("perception", tmp_path, f"data={tmp_path / 'data'}", "threads=1")
    _typed(r, {"frames": int, "rmse_m": float, "rmse_ipbasic_m": float, "rmse_nearest_m": float,
               "rmse_single_task_m": float, "map50": float, "ms_per_frame": float, "ms_per_frame_mc4": float,
               "bars": dict})
    # both passes are timed on frames spread through the split (every frame of a run this short), not one frame
    assert r["timed_frames"] == r["frames"] and r["ms_per_frame_mc4"] > 0 and r["ms_per_frame_in_loop"] > 0
    assert r["frames"] >= 6 and set(r["bars"]) >= {"rmse_le_0.7_ipbasic", "rmse_le_0.25_ipbasic", "map50_ge_0.9",
                                                    "every_ap50_ge_0.8", "ms_le_150"}
    # the shipped network's bar on unseen variants (speed is not asserted: the test machine is shared)
    assert r["rmse_m"] <= 0.7 * r["rmse_ipbasic_m"] and r["rmse_m"] < r["rmse_nearest_m"]
    assert r["map50"] >= 0.5  # 18 quick frames give 0.60 (the full 240-frame run 0.975)


def test_bench_service_quick_contract(tmp_path):
    # classical perception keeps it short; the served process says so, and mc_samples is the server's (0),
    # not the environment's default (4)
    r = _bench("service", tmp_path, "missions=2", "frames=3", "period_s=0.5", "perception=classical")
    _typed(r, {"missions": int, "frames": int, "frames_per_s": float, "p95_frame_ms": float,
               "p95_roundtrip_ms": float, "lost_frames": int, "stale_frames": int, "mc_samples": int})
    assert r["missions"] == 2 and r["frames"] == 12 and r["perception"] == "classical" and r["mc_samples"] == 0
    # every frame acknowledged and stored, and each answered the view it was taken for
    assert r["lost_frames"] == 0 and r["failed_posts"] == 0 and r["stale_frames"] == 0
    assert r["frames_per_s"] > 0 and r["p95_roundtrip_ms"] >= r["p95_frame_ms"] > 0
