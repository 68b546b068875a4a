"""How far the flown model's gain maps are from the training env's: measured in flight, fitted as the env's noise.

The set-cover env (planner.setcover_env) scores a grid cell by the reference samples some view so far has seen
that the cell would newly cover; in flight the same map comes from the ``nbv`` surface model the mission's depth
builds (``nbv_grid_scores``): voxels instead of samples, its own ray casts, a subsample of the surface. A policy
trained only on the env's clean maps trusts them more than the flight should.

``measure_world`` flies the shipped set-cover ``sac`` policy (teleported, the planner benchmark's sensor) on a
training world's scene — never a benchmark seed — and at every decision puts the env's own maps for that
mission's state (the flown views' line of sight and coverage over the world's reference samples, scored by
``SetCoverBatch.scores``) beside the flight's. ``fit`` turns the pairs into ``setcover_env.GainNoise``:

- where both maps are positive, the log ratio of the flight's map to the env's less its mean over the decision's
  cells (each map is shown over its own maximum, so a decision's common scale is no error): its spread
  ``sigma`` and the share of it that stays with a cell from one decision to the next (``persist``);
- where the env's map is zero, how often the flight's is not (``p_spurious``) and how large it then is
  (``spurious_mean``, over the map's maximum);
- where the env's map is positive, how often the flight's is zero (``p_miss``).

``uavscan bench gain-noise`` runs it on training worlds and writes the fitted noise (``gain_noise.json``), which
``uavscan train policy --gain-noise FILE`` applies to the env's maps.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner import setcover_env as sc

POSITIVE = sc.POSITIVE


def measure_world(name: str, seed: int, weights: str = "inspection", views: int | None = None,
                  cache_dir: str | Path | None = sc.CACHE_DIR, n_samples: int = sc.DEFAULT_SAMPLES
                  ) -> dict[str, np.ndarray]:
    """One flown mission of the set-cover ``sac`` on training world ``name``#``seed``: per decision (D, GRID)
    the flight's gain map (``flight``), the env's for the same state (``env``) and the ground truth's (``true``,
    reference not yet covered), each in its own units."""
    from conventions.camera import Intrinsics
    from planner.base import Observation
    from planner.benchmarks.coverage import CoverageCriterion
    from planner.benchmarks.missions import Sensor
    from planner.benchmarks.setcover import load_world, scene_and_coverage
    from planner.planners.sac import SACPlanner

    world = load_world(name, seed, n_samples=n_samples, cache_dir=cache_dir)
    scene, ctx, cov = scene_and_coverage(name, seed, n_samples=n_samples)
    grid = sc.grid_viewpoints(ctx)
    uniq = list(dict.fromkeys(grid))
    ref = cov.covered([ctx.pose(v) for v in uniq], CoverageCriterion("thesis")).any(axis=0)
    cov.restrict_to(ref)
    if int(ref.sum()) != world.n_ref:
        raise RuntimeError(f"{name}#{seed}: the world's reference ({world.n_ref}) is not this scene's ({ref.sum()})")
    cols = np.flatnonzero(ref)
    batch = sc.SetCoverBatch([world], 1, 0, aim=True, nudge=True)
    batch.reset(0, world=0, init_az=0)
    sensor = Sensor(scene, Intrinsics.from_hfov(), "dense", seed, cov)
    p = SACPlanner(ctx, seed=seed, weights=weights)
    thesis = CoverageCriterion("thesis")
    out: dict[str, list] = {"flight": [], "env": [], "true": [], "visits": []}
    covered = np.zeros(len(cov.points), bool)
    known = np.zeros(len(cov.points), bool)

    def take(vp: Any) -> None:
        nonlocal covered, known
        pose = ctx.pose(vp)
        _, depth, _, _, _ = sensor.capture(pose, False, True)
        p.observe(Observation(np.zeros((ctx.intrinsics.height, ctx.intrinsics.width, 3), np.uint8), depth,
                              pose, vp))
        covered |= cov.covered([pose])[0]
        known |= cov.covered([pose], thesis)[0]

    for vp in p.initial_views():
        take(vp)
    budget = views or ctx.budget_views
    while len(p.issued) < budget:
        # the env's maps for this state: its bits set to what the flown views have covered and seen
        batch.covered[0] = sc._pack(covered[cols], world.words)[: batch.W]
        batch.known[0] = sc._pack(known[cols], world.words)[: batch.W]
        batch._scores = batch._obs = None
        gain, _, true = batch.scores()
        vp = p.next_view()
        if vp is None:
            break
        out["flight"].append(np.asarray(p.last_scores.gain, np.float64))
        out["env"].append(gain[0].astype(np.float64))
        out["true"].append(true[0].astype(np.float64))
        take(vp)
    return {k: np.array(v) for k, v in out.items() if v}


def _unit(m: np.ndarray) -> np.ndarray:
    """Each map (row) over its own maximum, as the observation shows it."""
    return m / np.maximum(m.max(axis=1, keepdims=True), 1e-9)


def fit(runs: Sequence[dict[str, np.ndarray]]) -> dict:
    """``GainNoise``'s parameters from ``measure_world`` runs, and how well each map ranks the truth."""
    logs, persist_pairs, spur, spur_val, miss = [], [], [], [], []
    rank_flight, rank_env, top_agree = [], [], []
    for r in runs:
        f, e, t = _unit(r["flight"]), _unit(r["env"]), r["true"]
        fp, ep = f > POSITIVE, e > POSITIVE
        both = fp & ep
        lr = np.where(both, np.log(np.maximum(f, 1e-9)) - np.log(np.maximum(e, 1e-9)), np.nan)
        # each map is shown over its own maximum: a decision's common scale says nothing, its spread does
        has = both.any(axis=1)
        lr[has] -= np.nanmean(lr[has], axis=1, keepdims=True)
        logs.append(lr[both])
        # the same cell at consecutive decisions, both times positive in both maps
        a, b = lr[:-1], lr[1:]
        ok = np.isfinite(a) & np.isfinite(b)
        persist_pairs.append(np.stack([a[ok], b[ok]], axis=1))
        spur.append(fp[~ep])
        spur_val.append(f[~ep & fp])
        miss.append(~fp[ep])
        for k in range(len(f)):
            if t[k].max() > 0:
                rank_flight.append(_spearman(f[k], t[k]))
                rank_env.append(_spearman(e[k], t[k]))
                top_agree.append(float(t[k, np.argmax(f[k])] / t[k].max()))
    lr = np.concatenate(logs)
    pp = np.concatenate(persist_pairs)
    sigma = float(lr.std())
    steady = len(pp) > 2 and pp.std(axis=0).min() > 0
    persist = float(np.corrcoef(pp[:, 0], pp[:, 1])[0, 1]) if steady else 0.0
    sv = np.concatenate(spur_val)
    return {
        "sigma": round(sigma, 4), "persist": round(max(0.0, persist), 4),
        "p_spurious": round(float(np.concatenate(spur).mean()), 4),
        "spurious_mean": round(float(sv.mean()) if len(sv) else 0.0, 4),
        "p_miss": round(float(np.concatenate(miss).mean()), 4),
        "rank_corr_flight_true": round(float(np.nanmean(rank_flight)), 4),
        "rank_corr_env_true": round(float(np.nanmean(rank_env)), 4),
        "flight_best_true_share": round(float(np.mean(top_agree)), 4),
        "decisions": int(sum(len(r["flight"]) for r in runs)), "pairs": int(len(lr)),
    }


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if a.std() == 0 or b.std() == 0:
        return float("nan")
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    """`uavscan bench gain-noise`: the flight-vs-env map noise on training worlds (--quick: two, ten views)."""
    from rich.progress import Progress

    from flightsim.scenes import ALL_SCENES
    from planner.benchmarks.options import GainNoiseOptions

    if meshes:
        raise ValueError("bench gain-noise measures on training worlds; it takes no --mesh")
    o = GainNoiseOptions.parse(options, quick)
    fams = list(o.families or ALL_SCENES)
    runs, t0 = [], time.perf_counter()
    with Progress(transient=True) as bar:
        task = bar.add_task("gain noise", total=len(fams) * len(o.seeds))
        for s in o.seeds:
            for f in fams:
                bar.update(task, description=f"{f}#{s}")
                runs.append(measure_world(f, s, o.weights, o.views, o.cache_dir))
                bar.advance(task)
    noise = fit(runs)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = {"bench": "gain-noise", "worlds": [f"{f}#{s}" for s in o.seeds for f in fams], "weights": o.weights,
              **noise, "wall_s": round(time.perf_counter() - t0, 1)}
    (out_dir / "gain_noise.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
