"""`uavscan bench service --set replicas=2` (tiny sizes, classical perception): one run measures the single
process and two replicas on a throwaway PostgreSQL server, side by side, and both are sane: every posted frame
acknowledged and stored, every mission's frames all there, no stale frame, positive throughput and latency."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from service.benchmarks.local_cluster import pg_bin

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="no PostgreSQL binaries here (scripts/setup.sh installs them)")
FIGURES = {"frames_per_s", "p95_frame_ms", "p50_frame_ms", "p95_roundtrip_ms", "p95_saturated_ms", "lost_frames",
           "failed_posts", "stale_frames", "frames_posted", "frames_acked", "missions_complete", "missions_run"}


def test_bench_service_replicas_beside_the_single_process(tmp_path):
    pytest.importorskip("psycopg2")
    missions, frames = 2, 3
    exe = Path(sys.executable).parent / "uavscan"
    p = subprocess.run([str(exe), "bench", "service", "--quick", "--artifacts", str(tmp_path), "--set", "replicas=2",
                        "--set", f"missions={missions}", "--set", f"frames={frames}", "--set", "period_s=0.5",
                        "--set", "perception=classical"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["bench"] == "service" and res["replicas"] == 2 and res["perception_method"] == "classical"
    many, one = {k: res[k] for k in FIGURES}, res["single"]
    assert FIGURES <= set(one), FIGURES - set(one)
    for fig in (one, many):  # paced and saturated phases: 2 × missions × frames each
        assert fig["frames_posted"] == fig["frames_acked"] == 2 * missions * frames, fig
        assert fig["missions_complete"] == fig["missions_run"] == 2 * missions, fig
        assert fig["lost_frames"] == fig["failed_posts"] == fig["stale_frames"] == 0, fig
        assert fig["frames_per_s"] > 0 and 0 < fig["p50_frame_ms"] <= fig["p95_frame_ms"] < 60_000, fig
    assert res["frames"] == many["frames_posted"]
    assert res["speedup_frames_per_s"] == pytest.approx(many["frames_per_s"] / one["frames_per_s"], abs=0.01)
    print(json.dumps(res))
