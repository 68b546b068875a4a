"""What `uavscan demo` shows a person: one line per view (view k/N, where, the coverage so far: the report's
coverage curve under the envelope's rule, and the planner's own estimate), then the summary with the baseline
flown beside it, both coverage curves and the JSON line; the vehicle's and MAVSDK's logs go to
DIR/vehicle.log."""

import json
import logging
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from conventions.camera import Viewpoint, viewpoint_pose


def test_a_view_line_says_where_the_view_was_taken():
    from service.demo import ViewLog

    centre = np.array([1.0, 2.0, 3.0])
    p = centre + 20.0 * np.array([0.0, math.cos(math.radians(30)), math.sin(math.radians(30))])
    line = ViewLog.line(3, 8, p, centre, 0.4567)
    assert line.startswith("view 3/8: az  90.0° el 30.0° r  20.0 m")
    assert "(E +1.0 N +19.3 U 13.0)" in line and line.endswith("coverage 0.46")
    with_estimate = ViewLog.line(3, 8, p, centre, 0.4567, 0.412)
    assert with_estimate == line + " (planner's estimate 0.41)"


def test_the_coverage_so_far_is_the_reports_curve():
    from flightsim.scenes import load_scene
    from service.demo import DemoOptions, ViewLog, _full_scan_poses
    from service.demo_compare import coverage_curves

    scene = load_scene("tower", seed=2)
    full = _full_scan_poses(scene, DemoOptions(quick=True))
    assert len(full) == 24
    r = scene.default_radius()
    poses = [viewpoint_pose(scene.target_center, Viewpoint(r, az, math.radians(25)))
             for az in (0.0, 0.5, 1.0, 3.0)]
    lines = []
    log = ViewLog(scene, full, 4, lines.append, samples=1500, envelope="thesis")
    got = [log.add(p) for p in poses]
    want = coverage_curves(scene, {"m": poses}, full, samples=1500, envelope="thesis")["m"]
    assert got == pytest.approx(want, abs=1e-4) and got[-1] > got[0] > 0.0
    assert [ln.split(":")[0] for ln in lines] == ["view 1/4", "view 2/4", "view 3/4", "view 4/4"]
    assert lines[-1].endswith(f"coverage {got[-1]:.2f}")


def test_in_the_inspection_envelope_coverage_is_the_inspection_criterion():
    """Views at the inspection envelope's standoff, looking level at the wall: the curve counts what they see
    within the GSD range (≤ 0.05 × fx ≈ 11.4 m) and ≤ 60° incidence; the far full-scan ring covers less than it
    sees, and a view beyond the GSD range covers nothing."""
    from conventions.envelope import INSPECTION
    from flightsim.scenes import load_scene
    from planner.inspection import MISSION_CAMERA
    from service.demo import DemoOptions, ViewLog, _full_scan_poses
    from service.demo_compare import coverage_curves, criterion

    assert criterion("inspection").max_range_m == pytest.approx(0.05 * MISSION_CAMERA.fx)
    assert criterion("thesis").mode == "thesis"
    scene = load_scene("tower", seed=2)
    full = _full_scan_poses(scene, DemoOptions(quick=True))
    bbox, c = np.asarray(scene.target_bbox), np.asarray(scene.target_center)
    near = []
    for az in (0.0, 1.6, 3.2, 4.7):
        r = INSPECTION.inner_radius(bbox, c, 0.0, az, math.radians(20)) + 2.0
        near.append(INSPECTION.pose(bbox, c, Viewpoint(r, az, math.radians(20))))
    far = [viewpoint_pose(c, Viewpoint(40.0, az, math.radians(20))) for az in (0.0, 1.6, 3.2, 4.7)]
    got = coverage_curves(scene, {"near": near, "far": far}, full, samples=1500)
    thesis = coverage_curves(scene, {"near": near, "far": far}, full, samples=1500, envelope="thesis")
    assert 0.0 < got["near"][-1] <= thesis["near"][-1] and got["far"][-1] == 0.0 < thesis["far"][-1]
    lines = []
    log = ViewLog(scene, full, 4, lines.append, samples=1500)
    assert [log.add(p, est) for p, est in zip(near, (0.1, 0.2, 0.3, 0.4), strict=True)] == pytest.approx(
        got["near"], abs=1e-4)
    assert lines[-1].endswith(f"coverage {got['near'][-1]:.2f} (planner's estimate 0.40)")
    assert log.estimates == [0.1, 0.2, 0.3, 0.4]


def test_the_vehicles_and_mavsdks_logs_go_to_a_file_beside_the_report(tmp_path, monkeypatch, capsys):
    import service.demo as demo

    def fake_run(opts, out, echo, t0):
        logging.getLogger("flightsim.autopilot").info("mode MISSION")
        logging.getLogger("mavsdk").debug("MAVLink: info: chatter")
        echo("view 1/2: …")
        return {"ok": True}

    monkeypatch.setattr(demo, "_run", fake_run)
    handler = logging.StreamHandler()  # a console, as the CLI's root handler is
    logging.getLogger().addHandler(handler)
    try:
        assert demo.run_demo(demo.DemoOptions(out=tmp_path / "demo"), echo=print) == {"ok": True}
    finally:
        logging.getLogger().removeHandler(handler)
    text = (tmp_path / "demo" / "vehicle.log").read_text()
    assert "flightsim.autopilot: mode MISSION" in text and "mavsdk: MAVLink: info: chatter" in text
    seen = capsys.readouterr()
    assert "mode MISSION" not in seen.err + seen.out and "chatter" not in seen.err + seen.out
    assert "view 1/2" in seen.out
    assert logging.getLogger("flightsim").propagate  # routed for the demo only


def test_the_command_prints_the_view_lines_the_summary_and_the_json_line(tmp_path, monkeypatch):
    import service.demo as demo
    from service.cli import app

    def fake(opts, echo):
        for k in (1, 2):
            echo(f"view {k}/{opts.views}: az   0.0° el 30.0° r  20.0 m (E +0.0 N +0.0 U 10.0), "
                 f"coverage 0.{k}0")
        assert opts.envelope == "inspection" and opts.baseline == "structure_scan"
        return {"scene": opts.scene, "planner": "nbv", "state": "completed", "frames": 2, "path_m": 40.0,
                "wall_s": 12.0, "vehicle": "teleport (ground-station mode)", "envelope": "inspection",
                "coverage_rule": "inspection (GSD ≤ 0.05 m)",
                "reconstruction": {"state": "completed", "metrics": {"coverage": 0.61, "chamfer_m": 0.2}},
                "full_scan": {"coverage": 0.97, "chamfer_m": 0.1},
                "baseline": {"planner": "structure_scan", "frames": 2, "path_m": 55.0,
                             "reconstruction": {"state": "completed", "metrics": {"coverage": 0.5, "chamfer_m": 0.3}}},
                "coverage_curve": {"nbv": [0.1, 0.2], "structure_scan": [0.05, 0.15]},
                "coverage_estimate": [0.12, 0.25]}

    monkeypatch.setattr(demo, "run_demo", fake)
    r = CliRunner().invoke(app, ["demo", "--quick", "--teleport", "--out", str(tmp_path / "d")])
    assert r.exit_code == 0, r.output
    lines = r.output.strip().splitlines()
    assert [ln[:8] for ln in lines[:2]] == ["view 1/8", "view 2/8"]
    assert lines[2].startswith("nbv on tavern: mission completed, 2 frames, path 40 m, view coverage 0.20 "
                               "(planner's estimate 0.25)")
    assert "coverage 0.610, Chamfer 0.200 m (full scan 0.970 / 0.100 m)" in lines[2]
    assert lines[3].startswith("structure_scan beside it: 2 frames, path 55 m, view coverage 0.15")
    assert lines[4:6] == ["coverage curve nbv: 0.10 0.20", "coverage curve structure_scan: 0.05 0.15"]
    assert lines[6] == "coverage rule: inspection (GSD ≤ 0.05 m)"
    assert lines[7] == f"report: {tmp_path / 'd' / 'report.html'}"
    js = json.loads(lines[-1])
    assert js["coverage"] == 0.61 and len(lines) == 9 and "orbit" not in js
    assert js["baseline"] == {"planner": "structure_scan", "frames": 2, "path_m": 55.0, "chamfer_m": 0.3,
                              "coverage": 0.5}
    assert js["view_coverage"] == {"nbv": 0.2, "structure_scan": 0.15} and js["coverage_estimate"] == 0.25
