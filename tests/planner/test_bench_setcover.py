"""`uavscan bench setcover` (planner/benchmarks/setcover.py): the env's speed benchmark measures what it names."""

import json
import subprocess
import sys
from pathlib import Path


def test_bench_setcover_measures_the_env_it_names(tmp_path):
    """`uavscan bench setcover --quick` (its own process: it pins itself to one core) steps the env with the
    options it is given and says so; the greedy rule beats random actions in it."""
    out = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "service.cli", "bench", "setcover", "--quick", "--set", "seconds=0.2",
           "--set", f"cache_dir={tmp_path / 'cache'}", "--set", "snap=1", "--set", "aim=1", "--out", str(out), "--artifacts", str(tmp_path / "art")]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300, cwd=Path(__file__).resolve().parents[2])
    r = json.loads(out.read_text())
    assert r["snap"] == 1 and r["aim"] and not r["nudge"] and r["worlds"] == 2
    assert r["steps"] > 0 and r["steps_per_s"] > 0
    assert r["coverage_greedy"] > r["coverage_random"]
