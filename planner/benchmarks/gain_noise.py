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
- where the env's map is positive, how often the flight's is zero (``p_miss``);

each over the decisions of the budget's first half, and again over its second (the ``_late`` fields: the model
drifts from the truth as the mission goes on).

The fit reads a map through its own lens (a gain pushed under the positive share counts as missed, not scaled),
so ``calibrate`` moves the injected fields until the env's noisy maps fit as the flight's did in what a decision
reads: the map's order, its top cell, its false and missed gain. ``uavscan bench
gain-noise`` runs both on training worlds and writes the noise (``gain_noise.json``: the calibrated fields, the
flight's fit under ``measured``, the calibrated env's under ``simulated``), which ``uavscan train policy
--gain-noise FILE`` applies to the env's maps.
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
                  cache_dir: str | Path | None = sc.CACHE_DIR, n_samples: int = sc.DEFAULT_SAMPLES,
                  depth: str = "dense") -> dict[str, np.ndarray]:
    """One flown mission of the set-cover ``sac`` on training world ``name``#``seed`` (its model built from
    ``depth``: the dense sensor's, or perception's completion of the sparse one, as the planner benchmark's
    ``depth`` option flies it): per decision (D, GRID)
    the flight's gain map (``flight``), the env's for the same state (``env``) and the ground truth's (``true``,
    reference not yet covered), each in its own units; (D,) the views flown over the budget (``progress``); and
    the mission's final coverage of the reference (``coverage``)."""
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
    sensor = Sensor(scene, Intrinsics.from_hfov(), depth, seed, cov)
    p = SACPlanner(ctx, seed=seed, weights=weights)
    thesis = CoverageCriterion("thesis")
    out: dict[str, list] = {"flight": [], "env": [], "true": [], "progress": []}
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
        batch.set_sets(0, covered[cols], known[cols])
        gain, _, true = batch.scores()
        vp = p.next_view()
        if vp is None:
            break
        if p.last_scores is None:  # a first view the model-based rule picked (``initial`` 0): no maps to compare
            take(vp)
            continue
        out["flight"].append(np.asarray(p.last_scores.gain, np.float64))
        out["env"].append(gain[0].astype(np.float64))
        out["true"].append(true[0].astype(np.float64))
        out["progress"].append((len(p.issued) - 1) / ctx.budget_views)  # views flown before this one
        take(vp)
    res = {k: np.array(v) for k, v in out.items() if v}
    res["coverage"] = np.array(covered[cols].mean())  # the flight's final coverage of the world's reference
    return res


def _unit(m: np.ndarray) -> np.ndarray:
    """Each map (row) over its own maximum, as the observation shows it."""
    return m / np.maximum(m.max(axis=1, keepdims=True), 1e-9)


def _stats(runs: Sequence[dict[str, np.ndarray]], late: bool | None) -> dict | None:
    """The noise's fields over the decisions of ``runs`` in the budget's first half (``late`` False), its
    second (True) or all (None); None where there are none."""
    logs, persist_pairs, spur, spur_val, miss = [], [], [], [], []
    rank_flight, rank_env, top_agree = [], [], []
    for r in runs:
        keep = np.ones(len(r["flight"]), bool)
        if late is not None:
            keep = (r.get("progress", np.zeros(len(keep))) >= 0.5) == late
        if not keep.any():
            continue
        f, e, t = _unit(r["flight"][keep]), _unit(r["env"][keep]), r["true"][keep]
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
    if not logs:
        return None
    lr = np.concatenate(logs)
    pp = np.concatenate(persist_pairs)
    steady = len(pp) > 2 and pp.std(axis=0).min() > 0
    persist = float(np.corrcoef(pp[:, 0], pp[:, 1])[0, 1]) if steady else 0.0
    sv = np.concatenate(spur_val)
    return {
        "sigma": float(lr.std()) if len(lr) else 0.0, "persist": max(0.0, persist),
        "p_spurious": float(np.concatenate(spur).mean()), "spurious_mean": float(sv.mean()) if len(sv) else 0.0,
        "p_miss": float(np.concatenate(miss).mean()),
        "rank_corr_flight_true": float(np.nanmean(rank_flight)), "rank_corr_env_true": float(np.nanmean(rank_env)),
        "flight_best_true_share": float(np.mean(top_agree)),
        "pairs": int(len(lr)),
    }


def fit(runs: Sequence[dict[str, np.ndarray]]) -> dict:
    """``GainNoise``'s fields from ``measure_world`` runs (the budget's first half, and its second as the
    ``_late`` fields where there are such decisions), and how well each map ranks the truth (all decisions)."""
    every, early, late = _stats(runs, None), _stats(runs, False), _stats(runs, True)
    if every is None:
        raise ValueError("no decisions to fit")
    early = early or every
    out = {k: round(early[k], 4) for k in sc.GainNoise.PHASED}
    out["persist"] = round(every["persist"], 4)
    out.update({f"{k}_late": None if late is None else round(late[k], 4) for k in sc.GainNoise.PHASED})
    for k in ("rank_corr_flight_true", "rank_corr_env_true", "flight_best_true_share"):
        out[k] = round(every[k], 4)
        if late is not None:
            out[k + "_late"] = round(late[k], 4)
    out["decisions"] = int(sum(len(r["flight"]) for r in runs))
    out["pairs"] = every["pairs"]
    return out


def simulate(worlds: Sequence[sc.World], noise: sc.GainNoise, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """The env's own noisy maps beside its clean ones, one mission per world flown by the model-based rule on the
    noisy maps (``greedy_actions``, the flight's kind of choice), in ``measure_world``'s form."""
    b = sc.SetCoverBatch(worlds, len(worlds), seed, aim=True, nudge=True, noise=noise)
    for i in range(b.n):
        b.reset(i, world=i, init_az=int(b.rng.integers(sc.GRID_A)))
    out: dict[str, list] = {"flight": [], "env": [], "true": [], "progress": []}
    while not b.done().all():
        g, _, t = b.scores()
        out["flight"].append(g.astype(np.float64))
        out["env"].append(b.clean_gain.astype(np.float64))
        out["true"].append(t.astype(np.float64))
        out["progress"].append(b.t / b.budget)
        b.step(sc.greedy_actions(b))
    st = {k: np.stack(v, axis=1) for k, v in out.items()}  # (mission, decision, ...)
    return [{k: v[i] for k, v in st.items()} for i in range(b.n)]


# what each injected field is moved by, and how hard: (the fit's figure it matches, step per unit of its miss).
# The spread leads by the top cell's share: a decision acts on a map's top, and a lognormal's log spread
# under the positive share reads as misses, not as spread.
CALIBRATION = {"sigma": ("flight_best_true_share", 2.0), "spurious_mean": ("spurious_mean", -1.0),
               "p_spurious": ("p_spurious", -1.0), "p_miss": ("p_miss", -1.0), "persist": ("persist", -1.0)}


def calibrate(target: dict, worlds: Sequence[sc.World], rounds: int = 12, seed: int = 0) -> tuple[sc.GainNoise, dict]:
    """The ``GainNoise`` whose env maps ``fit`` as the flight's did (``target``, a ``fit`` result) in what a
    decision reads: how much of the best true gain its top cell holds, how often and how much it sees gain where
    there is none, how often it misses gain that is there (``CALIBRATION``).
    The fields start at the fit's own and move by each simulation's miss, a few rounds (the fit reads a noisy
    map through its own lens: a gain scaled under the positive share counts as missed). The rank correlation
    with the truth is not matched, only reported. Returns the noise and its simulation's fit."""
    phases = [""] + (["_late"] if target.get("sigma_late") is not None else [])
    def of(k: str) -> list[str]:
        return [""] if k == "persist" else phases  # the lasting share is one figure over the mission

    cur = {k + ph: float(target[k + ph]) for k in CALIBRATION for ph in of(k)}
    kept = []
    for r in range(rounds):
        got = fit(simulate(worlds, sc.GainNoise.from_dict(_clamped(cur)), seed + r))
        for k, (stat, step) in CALIBRATION.items():
            for ph in of(k):
                cur[k + ph] += step * (float(got[stat + ph]) - float(target[stat + ph]))
        cur = _clamped(cur)
        if r >= rounds // 2:  # each round's figures are a draw: the later rounds' mean is the estimate
            kept.append(dict(cur))
    noise = sc.GainNoise.from_dict({k: round(float(np.mean([c[k] for c in kept])), 4) for k in cur})
    return noise, fit(simulate(worlds, noise, seed + rounds))


def _clamped(d: dict) -> dict:
    return {k: min(max(v, 0.0), 1.0 if k.startswith("p") else 10.0) for k, v in d.items()}


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    if a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)  # average ranks: a map's many empty cells tie


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    """`uavscan bench gain-noise`: the flight-vs-env map noise on training worlds (--quick: two, ten views)."""
    from rich.progress import Progress

    from flightsim.scenes import ALL_SCENES
    from planner.benchmarks.options import GainNoiseOptions
    from planner.benchmarks.setcover import load_world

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
                runs.append(measure_world(f, s, o.weights, o.views, o.cache_dir, depth=o.depth))
                bar.advance(task)
    measured = fit(runs)
    worlds = [load_world(f, s, cache_dir=o.cache_dir) for s in o.seeds for f in fams]
    noise, sim = calibrate(measured, worlds)
    # the same policy on the same worlds in the env, clean and noisy, beside its flight: which one the flight is like
    from planner.planners.sac import weights_path
    from planner.policy.setcover_sb3 import evaluate_policy, load_setcover_actor

    actor, meta = load_setcover_actor(weights_path(o.weights))
    flight = meta.get("flight", {})
    snap = int(flight.get("snap", meta["env"].get("snap", 0)))
    snap_travel = float(flight.get("snap_travel", 0.0))
    # a flight that starts from the rule's own pick (``initial`` 0) is the env's "prior" start
    start = "prior" if int(flight.get("initial", 1)) == 0 else meta["env"].get("start", "far")
    outcome = {"flight": round(float(np.mean([r["coverage"] for r in runs])), 4)}
    for key, nz in (("env_clean", None), ("env_noisy", noise)):
        ev = evaluate_policy(actor, worlds, budget=o.views, aim=True, nudge=True, snap=snap, noise=nz,
                             snap_travel=snap_travel, start=start)
        outcome[key] = round(ev["coverage"], 4)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = {"bench": "gain-noise", "worlds": [f"{f}#{s}" for s in o.seeds for f in fams], "weights": o.weights,
              "depth": o.depth,
              **noise.to_dict(), "final_coverage": outcome, "measured": measured,
              "simulated": {k: sim[k] for k in measured if k in sim}, "wall_s": round(time.perf_counter() - t0, 1)}
    (out_dir / "gain_noise.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
