"""`uavscan bench mission --quick`: one mission flown end to end (serve process, MAVLink JSBSim vehicle with
wind, HTTP frames, perception) prints the contract's JSON line, and the flown loop meets its bars."""

import json
import subprocess
import sys
from pathlib import Path

KEYS = {"missions", "coverage", "chamfer_m", "path_m", "flight_s", "frames", "capture_error_p95_m",
        "stale_frames", "rtl_landed", "teleport_coverage"}


def test_bench_mission_quick(tmp_path):
    exe = Path(sys.executable).parent / "uavscan"
    p = subprocess.run([str(exe), "bench", "mission", "--quick", "--artifacts", str(tmp_path),
                        "--set", "perception=classical"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["bench"] == "mission" and res["quick"] is True
    (name, row), = res["planners"].items()
    assert KEYS <= set(row), set(row) ^ KEYS
    assert row["missions"] == 1 and row["frames"] == res["views"]
    assert row["stale_frames"] == 0 and row["rtl_landed"] == 1
    assert row["capture_error_p95_m"] <= 2.0
    assert 0.0 < row["coverage"] <= 1.0 and 0.0 < row["teleport_coverage"] <= 1.0
    assert row["flight_s"] > 0 and row["path_m"] > 0
