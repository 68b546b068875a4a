"""The demo's comparison: the same target flown by the orbit (what people fly today) beside the mission's
planner, and both missions' coverage after every view.

The orbit mission is created from the same detection frame (so its target is estimated the same way), planned
by the service like any mission, and flown in ground-station mode (the demo renders each proposed view: no
second vehicle flight, which doubles the demo's time; `bench mission` measures flown vs teleported coverage
within 0.05). Coverage after each view is the planner benchmark's ground-truth rule in the service's (thesis)
envelope: a reference-surface sample counts once a view sees it, out of the samples the demo's full scan sees
(planner.benchmarks.coverage, the figure `bench planner` reports as `coverage_at`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def coverage_curves(scene, poses: dict[str, Sequence[np.ndarray]], full_poses: Sequence[np.ndarray],
                    samples: int = 4000) -> dict[str, list[float]]:
    """{name: coverage after views 1..n} for each set of camera poses (scene frame, world_from_camera)."""
    from planner.benchmarks.coverage import CoverageCriterion, SceneCoverage, coverage_curve

    cov = SceneCoverage(scene, n_samples=samples, criterion=CoverageCriterion(mode="thesis"))
    cov.restrict_to(cov.covered(list(full_poses)).any(axis=0))
    return {name: [round(float(x), 4) for x in coverage_curve(cov.covered(list(ps)), cov.n_reference)]
            for name, ps in poses.items()}


def fly_orbit_beside(c, det, meta: dict, mission_opts: dict, health: dict, scene, renderer, sensor, origin: dict,
                     opts, echo) -> dict:
    """Creates, flies (ground-station mode) and reconstructs the orbit mission; returns its figures and the
    poses of its frames (scene frame)."""
    from conventions.geo import geodetic_to_enu
    from service.demo import _create_from_detection, _fly_teleport, _wait_job

    mopts = {k: v for k, v in mission_opts.items() if k != "vehicle_url"}
    mopts.update(planner="orbit", name=f"{mission_opts.get('name', 'demo')}-orbit")
    m = _create_from_detection(c, det, meta, mopts, health, scene, echo)
    mid = m["id"]
    poses = _fly_teleport(c, mid, renderer, sensor, origin, opts, None)
    m = c.get(f"/v1/missions/{mid}").json()
    shift = geodetic_to_enu(origin["lat_deg"], origin["lon_deg"], origin["alt_m"], m["target"]["origin"])
    r = c.post(f"/v1/missions/{mid}/reconstruction", json={"reference_offset_enu": shift.tolist()})
    job = _wait_job(c, mid) if r.status_code == 202 else {"state": "failed", "error": r.text[:300]}
    frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
    echo(f"orbit beside it (mission {mid}, ground-station mode): {m['frames']} frames, "
         f"path {m['path_m']:.0f} m, reconstruction {job['state']}")
    return {"mission_id": mid, "planner": "orbit", "state": m["state"], "frames": m["frames"],
            "path_m": round(m["path_m"], 1), "end_reason": m["end_reason"], "flown": "ground-station (teleport)",
            "reconstruction": job, "positions_enu": [list(np.asarray(f["position_enu"]) - shift) for f in frames],
            "_poses": poses}
