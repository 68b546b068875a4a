"""Held-out evaluation of planners in the training env's metric: ground-truth surface coverage
(planner.policy.coverage) after every view, flown through the ``Planner`` interface exactly as a mission flies.

Per planner: ``auc`` (mean coverage over views 1..B; a planner that stops early keeps its last coverage),
``coverage`` (after the budget), ``coverage_at`` {5, 10, 15, 30}, ``path_m``, ``views``; and ``paired``: sac's
AUC minus each other planner's, paired by world, with a 95 % bootstrap interval. This is the env's own metric
for choosing whether to ship a policy; the product benchmark (``uavscan bench planner``) is separate.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from planner.base import Observation, make_planner, path_length_m


def fly(env: Any, name: str, variant: int, planner: str, seed: int, options: dict | None = None) -> dict:
    """One mission of ``planner`` over world (name, variant) of ``env`` (a ViewPlanningEnv, for its worlds,
    samples, envelope and renders); returns its coverage curve and path."""
    from planner.policy.coverage import CoverageTracker
    from planner.policy.worlds import scene_shell

    world = env._world(name, variant)
    ctx = scene_shell(world, env.intrinsics, env.budget_views, env.envelope)
    cov = CoverageTracker(env.surface_samples(name, variant), env.intrinsics, env.rule)
    p = make_planner(planner, ctx, seed=seed, **(options or {}))

    def see(vp) -> None:
        pose = ctx.pose(vp)
        rgb, depth = world.render(pose)
        cov.add(pose)
        p.observe(Observation(rgb=rgb, depth=depth, pose=pose, viewpoint=vp))

    for vp in p.initial_views():
        see(vp)
    while (vp := p.next_view()) is not None:
        see(vp)
    curve = cov.curve + [cov.coverage] * (ctx.budget_views - len(cov.curve))
    return {"curve": curve, "path_m": path_length_m(ctx, p.issued), "views": len(p.issued)}


def _ci(diffs: np.ndarray, rng: np.random.Generator, n: int = 2000) -> list[float]:
    if len(diffs) < 2:
        return [float(diffs.mean()), float(diffs.mean())] if len(diffs) else [0.0, 0.0]
    boots = diffs[rng.integers(0, len(diffs), (n, len(diffs)))].mean(axis=1)
    return [float(np.quantile(boots, 0.025)), float(np.quantile(boots, 0.975))]


def compare(env: Any, worlds: Sequence[tuple[str, int]], planners: dict[str, tuple[str, dict]],
            seeds: Sequence[int] = (0,), reference: str = "sac") -> dict:
    """``planners``: label → (planner name, options). Every planner flies every world with every seed."""
    per: dict[str, list[dict]] = {label: [] for label in planners}
    for name, variant in worlds:
        for seed in seeds:
            for label, (pname, opts) in planners.items():
                r = fly(env, name, variant, pname, seed, opts)
                r.update(world=f"{name}#{variant}", seed=seed)
                per[label].append(r)
    out: dict[str, Any] = {"planners": {}, "paired": {}, "worlds": [f"{n}#{v}" for n, v in worlds],
                           "seeds": list(seeds), "budget": env.budget_views, "envelope": env.envelope.to_dict()}
    for label, runs in per.items():
        curves = np.array([r["curve"] for r in runs])
        out["planners"][label] = {
            "auc": float(curves.mean()), "coverage": float(curves[:, -1].mean()),
            "coverage_at": {str(k): float(curves[:, k - 1].mean()) for k in (5, 10, 15, 30) if k <= curves.shape[1]},
            "path_m": float(np.mean([r["path_m"] for r in runs])), "views": float(np.mean([r["views"] for r in runs])),
            "per_world_auc": {r["world"] + f"/s{r['seed']}": float(np.mean(r["curve"])) for r in runs}}
    if reference in per:
        rng = np.random.default_rng(0)
        ref = np.array([np.mean(r["curve"]) for r in per[reference]])
        for label, runs in per.items():
            if label == reference:
                continue
            d = ref - np.array([np.mean(r["curve"]) for r in runs])
            out["paired"][label] = {"auc_diff": float(d.mean()), "ci95": _ci(d, rng)}
    return out
