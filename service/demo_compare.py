"""The demo's comparison: both missions' coverage after every view, the mission's planner beside a baseline
(``structure_scan``, the QGC-style pattern people fly today; service.demo flies it from the same detection frame
in ground-station mode: no second vehicle flight, which doubles the demo's time; `bench mission` measures flown
vs teleported coverage within 0.05). Coverage after each view is the planner benchmark's ground-truth rule for
the mission's envelope: in the ``inspection`` envelope a reference-surface sample counts once a view sees it in
detail (range ≤ gsd × fx of the mission camera, incidence ≤ 60°, line of sight: planner.inspection's
CoverageCriterion), in the ``thesis`` envelope once a view sees it at all; out of the samples the demo's full
scan has in line of sight (planner.benchmarks.coverage, the figure `bench planner` reports as `coverage_at`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

GSD_M = 0.05  # the missions' default ground-sampling distance (service.models.MissionOptions.gsd_m)


def criterion(envelope: str = "inspection", gsd_m: float = GSD_M):
    """The coverage rule of a mission's envelope (planner.inspection.CoverageCriterion)."""
    from planner.inspection import CoverageCriterion

    if envelope == "inspection":
        return CoverageCriterion("inspection", gsd_max_m=float(gsd_m))
    return CoverageCriterion("thesis")


def describe(envelope: str = "inspection", gsd_m: float = GSD_M) -> str:
    """The rule in words, for the report and the summary."""
    crit = criterion(envelope, gsd_m)
    if crit.mode == "thesis":
        return "thesis (seen, line of sight)"
    return (f"inspection (GSD ≤ {crit.gsd_max_m:g} m: range ≤ {crit.max_range_m:.1f} m, incidence ≤ "
            f"{crit.incidence_max_deg:g}°, line of sight)")


def scene_coverage(scene, full_poses: Sequence[np.ndarray], samples: int = 4000, envelope: str = "inspection",
                   gsd_m: float = GSD_M):
    """The scene's surface samples under the envelope's rule, the reference being what the full scan has in line
    of sight (at any range: docs/design.md's "could see")."""
    from planner.benchmarks.coverage import SceneCoverage

    cov = SceneCoverage(scene, n_samples=samples, criterion=criterion(envelope, gsd_m))
    cov.restrict_to(cov.covered(list(full_poses), criterion("thesis")).any(axis=0))
    return cov


def coverage_curves(scene, poses: dict[str, Sequence[np.ndarray]], full_poses: Sequence[np.ndarray],
                    samples: int = 4000, envelope: str = "inspection", gsd_m: float = GSD_M,
                    ) -> dict[str, list[float]]:
    """{name: coverage after views 1..n} for each set of camera poses (scene frame, world_from_camera)."""
    from planner.benchmarks.coverage import coverage_curve

    cov = scene_coverage(scene, full_poses, samples, envelope, gsd_m)
    return {name: [round(float(x), 4) for x in coverage_curve(cov.covered(list(ps)), cov.n_reference)]
            for name, ps in poses.items()}
