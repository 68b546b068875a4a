"""`uavscan bench setcover`: the set-cover training env's speed on one core (the bar: ≥ 10⁴ steps/s); and the
env's worlds, built from flightsim scenes and cached (``load_world``, ``training_worlds``, ``eval_worlds``:
here because the planner imports its simulator only in benchmarks and the old rendering env).

The env (planner.setcover_env) is stepped with uniform random actions on precomputed worlds (built and cached
first when missing, not timed), the process pinned to one core: ``steps_per_s`` counts the steps of
``n_envs`` missions batched, per second of this process's CPU time (the machine is shared: its wall clock
says how busy the others keep the core; ``steps_per_s_wall`` reports it too); a step is the action's
candidate, its coverage bits, the reward and the next observation (actor maps, state and the critic's
privileged maps). ``steps_per_s_single`` is the same for one mission at a time (the gymnasium env's path).
``coverage_greedy`` / ``coverage_random``: mean final coverage in the env of the model-based rule on the
env's own maps and of random actions (a sanity check that the maps carry what they should).
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.setcover_env import (
    AIM_LOOKS,
    CACHE_DIR,
    DEFAULT_SAMPLES,
    GRID_A,
    GRID_ELEVATIONS_DEG,
    GRID_OFFSETS_M,
    NUDGE_K,
    NUDGE_M,
    NUDGE_VIEWS,
    PRIOR_SAMPLES,
    PRIOR_WORDS,
    TRAIN_SEED0,
    World,
    _pack,
    grid_viewpoints,
)


# ---- the worlds: built from flightsim scenes (the planner's simulator imports stay in its benchmarks) -------
def _source_digest() -> str:
    """What made a world besides its arguments: this builder, the coverage code, the scene builders, Open3D."""
    import open3d as o3d

    import flightsim.scenes
    import planner.benchmarks.coverage
    import planner.inspection

    h = hashlib.sha256(o3d.__version__.encode())
    h.update(inspect.getsource(build_world).encode())
    h.update(inspect.getsource(grid_viewpoints).encode())
    h.update(inspect.getsource(prior_bits).encode())
    h.update(inspect.getsource(aimed_bits).encode())
    h.update(inspect.getsource(nudge_bits).encode())
    h.update(inspect.getsource(resolvable).encode())
    import planner.planners.nbv
    import planner.surface_model

    h.update(inspect.getsource(planner.planners.nbv.box_faces).encode())
    h.update(inspect.getsource(planner.planners.nbv.aimed_views_of).encode())
    h.update(inspect.getsource(planner.planners.nbv.surface_patches).encode())
    h.update(inspect.getsource(planner.surface_model.default_voxel).encode())
    for mod in (planner.benchmarks.coverage, planner.inspection):
        h.update(Path(mod.__file__).read_bytes())
    for p in sorted(Path(flightsim.scenes.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    h.update(Path(__file__).resolve().parents[2].joinpath("conventions", "envelope.py").read_bytes())
    return h.hexdigest()


def world_key(name: str, seed: int, mode: str, n_samples: int, budget: int | None,
              discovery_m: float | None = None, start_elevation_deg: float | None = None) -> str:
    h = hashlib.sha256(json.dumps([name, int(seed), mode, int(n_samples), budget, GRID_ELEVATIONS_DEG,
                                   GRID_OFFSETS_M, GRID_A, AIM_LOOKS, NUDGE_M, NUDGE_VIEWS, NUDGE_K]
                                  + ([] if discovery_m is None else [float(discovery_m)])
                                  + ([] if start_elevation_deg is None else
                                     ["start_el", float(start_elevation_deg)])).encode())
    h.update(_source_digest().encode())
    return h.hexdigest()[:24]


def scene_and_coverage(name: str, seed: int, mode: str = "inspection", n_samples: int = DEFAULT_SAMPLES,
                       budget: int | None = None) -> tuple[Any, Any, Any]:
    """(scene, PlanContext, SceneCoverage) of a training world, as the planner benchmark builds them."""
    from conventions.camera import Intrinsics
    from conventions.envelope import envelope
    from flightsim.scenes import load_scene
    from planner.benchmarks.coverage import CoverageCriterion, SceneCoverage
    from planner.policy.worlds import scene_shell

    # the texture atlas is ~95 % of a scene's build and coverage never looks at it: one atlas for every world
    scene = load_scene(name, int(seed), atlas_seed=TRAIN_SEED0)
    ctx = scene_shell(scene, Intrinsics.from_hfov(), budget, envelope=envelope(mode))
    cov = SceneCoverage(scene, n_samples, CoverageCriterion(mode), seed=int(seed))
    return scene, ctx, cov


def build_world(name: str, seed: int, mode: str = "inspection", n_samples: int = DEFAULT_SAMPLES,
                budget: int | None = None, discovery_m: float | None = None,
                start_elevation_deg: float | None = None) -> World:
    """Ray-casts one world's bit sets (~1–2 s): the reference is what some grid view sees at any range (the
    benchmark's full scan in inspection mode is the same candidate set). ``discovery_m`` (None: any range)
    thins what each view *sees* — the surface it makes known — to what a depth frame resolves (``resolvable``);
    what it covers, and the reference, stay as they are. ``start_elevation_deg`` (None: the band's lowest): the
    elevation of the far initial view per azimuth column, as the flown planner's ``initial_elevation_deg``."""
    from planner.benchmarks.coverage import CoverageCriterion

    _, ctx, cov = scene_and_coverage(name, seed, mode, n_samples, budget)
    grid = grid_viewpoints(ctx)
    el0 = ctx.el_min if start_elevation_deg is None else math.radians(float(start_elevation_deg))
    init = [ctx.clamp(Viewpoint(ctx.r_max, float(a), el0)) for a in np.arange(GRID_A) * 2 * math.pi / GRID_A]
    uniq = list(dict.fromkeys(grid))
    row = {v: i for i, v in enumerate(uniq)}
    rows = np.array([row[v] for v in grid])
    poses = [ctx.pose(v) for v in uniq] + [ctx.pose(v) for v in init]
    seen = cov.covered(poses, CoverageCriterion("thesis"))
    ref = seen[:len(uniq)].any(axis=0)
    known = resolvable(seen, poses, cov.points, discovery_m, int(seed))
    cov.restrict_to(ref)
    cover = cov.covered(poses)
    words = (len(cov.points) + 63) // 64
    cols = np.flatnonzero(ref)  # bits over the reference samples only

    def bits(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = _pack(m[:, cols], words)
        return p[rows], p[len(uniq):]

    (gc, ic), (gs, is_) = bits(cover), bits(known & ref)
    aim_cover, aim_seen = aimed_bits(ctx, cov, uniq, rows, cols, words, discovery_m, int(seed) + 1)
    nudge = nudge_bits(ctx, cov, uniq, seen[:len(uniq)], rows, cols, words, discovery_m, int(seed) + 2)
    pin, plook = prior_bits(ctx, poses, cov.criterion.max_range_m, cov.rs)
    prior_in, prior_look = _pack(pin, PRIOR_WORDS), _pack(plook, PRIOR_WORDS)
    r_lo = np.array([min(ctx.r_inner(float(a), math.radians(e)), ctx.r_max) for e in GRID_ELEVATIONS_DEG
                     for a in np.arange(GRID_A) * 2 * math.pi / GRID_A])
    if mode == "thesis":
        r_lo[:] = ctx.r_min
    return World(name=name, seed=int(seed), cover=gc, seen=gs, init_cover=ic, init_seen=is_,
                 vp=np.array([v.as_array() for v in grid]), init_vp=np.array([v.as_array() for v in init]),
                 r_lo=r_lo, r_min=float(ctx.r_min), r_max=float(ctx.r_max), n_ref=int(ref.sum()),
                 budget=int(ctx.budget_views), prior_in=prior_in[rows], prior_look=prior_look[rows],
                 init_prior_look=prior_look[len(uniq):], n_prior=int(pin.shape[1]),
                 aim_cover=aim_cover, aim_seen=aim_seen, **nudge)


def resolvable(seen: np.ndarray, poses: Sequence[np.ndarray], points: np.ndarray, discovery_m: float | None,
               seed: int) -> np.ndarray:
    """``seen`` (views, samples) as far as a depth frame puts it into the flight's model: the returns of a
    thinned depth image fall on the surface ever more sparsely with range, so a sample ``d`` from the camera
    is kept with probability min(1, (``discovery_m`` / d)²) — all of it within ``discovery_m``, about where
    the stride's returns are a voxel apart. None: everything seen, at any range."""
    if discovery_m is None:
        return seen
    origins = np.array([np.asarray(p, np.float64)[:3, 3] for p in poses]).reshape(-1, 3)
    d = np.linalg.norm(np.asarray(points, np.float64)[None] - origins[:, None], axis=2)
    p_keep = np.minimum(1.0, (float(discovery_m) / np.maximum(d, 1e-6)) ** 2)
    return seen & (np.random.default_rng(seed).random(d.shape) < p_keep)


def aimed_bits(ctx: Any, cov: Any, uniq: Sequence[Viewpoint], rows: np.ndarray, cols: np.ndarray,
               words: int, discovery_m: float | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(GRID, AIM_LOOKS, words) cover and seen bits of the looks a flown ``sac`` may take at each grid
    position (``NBVPlanner.aim_from``): facing the centre of one of the reference surface's patches (the
    planner's AIM_CELL_M grid) in range and within the incidence limit, the largest patches first. The flight
    picks among those of its model not yet covered; the env picks among these by the same rule."""
    from planner.benchmarks.coverage import CoverageCriterion
    from planner.planners.nbv import AIM_CELL_M

    if ctx.envelope.mode == "thesis":  # the shell's looks are fixed at the centre
        z = np.zeros((len(rows), AIM_LOOKS, words), np.uint64)
        return z, z.copy()
    pts, nrm = cov.points[cov.reference], cov.normals[cov.reference]
    _, inv, cnt = np.unique(np.floor(pts / AIM_CELL_M).astype(np.int64), axis=0, return_inverse=True,
                            return_counts=True)
    inv = inv.reshape(-1)
    centre = np.zeros((len(cnt), 3))
    np.add.at(centre, inv, pts)
    centre /= cnt[:, None]
    normal = np.zeros((len(cnt), 3))
    first = nrm[np.unique(inv, return_index=True)[1]]
    np.add.at(normal, inv, nrm * np.sign((nrm * first[inv]).sum(1, keepdims=True) + 1e-12))
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    crit = cov.criterion
    q = np.array([ctx.position(v) for v in uniq])
    ray = q[:, None] - centre[None]  # (views, patches, 3)
    dist = np.linalg.norm(ray, axis=2)
    ok = (dist > 1.0) & (dist <= crit.max_range_m) & (
        np.abs((ray * normal[None]).sum(2)) >= crit.min_cos * dist)
    score = np.where(ok, cnt[None].astype(float), -1.0)
    best = np.argsort(-score, axis=1, kind="stable")[:, :AIM_LOOKS]
    looks, where = [], []
    for i, v in enumerate(uniq):
        for k, j in enumerate(best[i]):
            if ok[i, j]:
                c = centre[j]
                looks.append(ctx.pose(Viewpoint(v.r, v.azimuth, v.elevation, (float(c[0]), float(c[1]),
                                                                            float(c[2])))))
                where.append((i, k))
    ac = np.zeros((len(uniq), AIM_LOOKS, words), np.uint64)
    as_ = np.zeros_like(ac)
    if looks:
        i, k = np.array(where).T
        ac[i, k] = _pack(cov.covered(looks)[:, cols], words)
        seen = resolvable(cov.covered(looks, CoverageCriterion("thesis")), looks, cov.points, discovery_m, seed)
        as_[i, k] = _pack(seen[:, cols], words)
    return ac[rows], as_[rows]


def nudge_bits(ctx: Any, cov: Any, uniq: Sequence[Viewpoint], seen: np.ndarray, rows: np.ndarray,
               cols: np.ndarray, words: int, discovery_m: float | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    """The world's aimed positions (World.nudge_*): ``nbv``'s generator (``aimed_views_of``) on the reference
    surface's patches — the flight generates them on its model's uncovered patches, largest first — with their
    cover / seen / box-prior bits and, per grid cell, the ones within NUDGE_M of it. A reference normal is a
    triangle's, of either sign: each is turned towards the grid views that see its sample (``seen``: unique
    views × samples), so a view aimed along it stands outside the wall."""
    from planner.benchmarks.coverage import CoverageCriterion
    from planner.planners.nbv import aimed_views_of, surface_patches

    a = NUDGE_VIEWS + 1  # the last row stays empty: the padding of nudge_near
    out = {"nudge_cover": np.zeros((a, words), np.uint64), "nudge_seen": np.zeros((a, words), np.uint64),
           "nudge_vp": np.zeros((a, 3)), "nudge_prior_look": np.zeros((a, PRIOR_WORDS), np.uint64),
           "nudge_near": np.full((len(rows), NUDGE_K), NUDGE_VIEWS, np.int32)}
    if ctx.envelope.mode == "thesis":  # the shell's views all face the centre
        return out
    ref = cov.reference
    pts, nrm = cov.points[ref], cov.normals[ref].copy()
    q = np.array([ctx.position(v) for v in uniq])
    s = seen[:, ref].astype(np.float64)
    towards = s.T @ q / np.maximum(s.sum(0), 1.0)[:, None] - pts
    nrm[(towards * nrm).sum(1) < 0] *= -1.0
    views = aimed_views_of(ctx, surface_patches(pts, nrm, min_count=2), cov.criterion.max_range_m, NUDGE_VIEWS)
    if not views:
        return out
    n = len(views)
    poses = [ctx.pose(v) for v in views]
    out["nudge_cover"][:n] = _pack(cov.covered(poses)[:, cols], words)
    out["nudge_seen"][:n] = _pack(resolvable(cov.covered(poses, CoverageCriterion("thesis")), poses, cov.points,
                                             discovery_m, seed)[:, cols], words)
    out["nudge_vp"][:n] = [v.as_array() for v in views]
    out["nudge_prior_look"][:n] = _pack(prior_bits(ctx, poses, cov.criterion.max_range_m, cov.rs)[1], PRIOR_WORDS)
    where = np.array([ctx.position(v) for v in views])
    d = np.linalg.norm(q[rows][:, None] - where[None], axis=2)  # (GRID, n)
    order = np.argsort(d, axis=1, kind="stable")[:, :NUDGE_K]
    near = np.take_along_axis(d, order, 1) <= NUDGE_M
    out["nudge_near"][:, :order.shape[1]] = np.where(near, order, NUDGE_VIEWS)
    return out


def prior_bits(ctx: Any, poses: Sequence[np.ndarray], range_m: float, rs: Any) -> tuple[np.ndarray, np.ndarray]:
    """(in, look) bool (views, prior samples) over the target box's face samples, as ``nbv`` keeps its box
    prior: ``in`` — the sample is in the view's frame within ``range_m`` and the incidence limit (what its
    prior term counts: the model holds nothing of the box yet, so no line of sight); ``look`` — in the frame
    and the scene's first return along the ray at the sample or behind it, or none (``rs``: the scene's
    RaycastingScene; what retires it once flown: a face hidden behind something stays, as in flight)."""
    import open3d as o3d

    from planner.inspection import INCIDENCE_MAX_DEG
    from planner.planners.nbv import box_faces
    from planner.surface_model import default_voxel

    bbox = ctx.target_bbox
    voxel = default_voxel(bbox)
    lo, hi = np.asarray(bbox, np.float64).reshape(2, 3)
    ext = hi - lo
    area = 2.0 * ext[2] * (ext[0] + ext[1]) + ext[0] * ext[1]
    spacing = max(2.0 * voxel, math.sqrt(area / PRIOR_SAMPLES))  # nbv's spacing, coarser where it needs more bits
    pts, nrm, _ = box_faces(bbox, spacing, voxel)
    if len(pts) > PRIOR_SAMPLES:  # the grid's rounding: an even thinning over every face
        keep = np.sort(np.random.default_rng(0).choice(len(pts), PRIOR_SAMPLES, replace=False))
        pts, nrm = pts[keep], nrm[keep]
    intr = ctx.intrinsics
    thesis = ctx.envelope.mode == "thesis"
    min_cos = -1.0 if thesis else math.cos(math.radians(INCIDENCE_MAX_DEG))
    look = np.zeros((len(poses), len(pts)), bool)
    inside = np.zeros_like(look)
    for k, pose in enumerate(poses):
        cam = (pts - pose[:3, 3]) @ pose[:3, :3]
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = intr.fx * cam[:, 0] / z + intr.cx, intr.fy * cam[:, 1] / z + intr.cy
        frame = (z > 0.1) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        ray = pts - pose[:3, 3]
        dist = np.linalg.norm(ray, axis=1)
        inside[k] = frame & (thesis | (dist <= range_m)) & (np.abs((ray * nrm).sum(1)) >= min_cos * dist)
        j = np.flatnonzero(frame)
        if len(j):
            rays = np.hstack([np.repeat(pose[None, :3, 3], len(j), 0), ray[j] / dist[j, None]]).astype(np.float32)
            t = rs.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
            look[k, j] = ~np.isfinite(t) | (t >= dist[j] - 2.0 * voxel)  # nbv's test, in ray distance
    return inside, look


def load_world(name: str, seed: int, mode: str = "inspection", n_samples: int = DEFAULT_SAMPLES,
               budget: int | None = None, cache_dir: str | Path | None = CACHE_DIR,
               discovery_m: float | None = None, start_elevation_deg: float | None = None) -> World:
    """``build_world`` through the on-disk cache (None: no cache)."""
    if cache_dir is None:
        return build_world(name, seed, mode, n_samples, budget, discovery_m, start_elevation_deg)
    key = world_key(name, seed, mode, n_samples, budget, discovery_m, start_elevation_deg)
    path = Path(cache_dir) / f"{name}_{seed}_{key}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                return World.from_arrays({k: z[k] for k in z.files})
        except (OSError, ValueError, KeyError):
            pass  # a torn file: rebuild it
    w = build_world(name, seed, mode, n_samples, budget, discovery_m, start_elevation_deg)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **w.arrays())
    tmp.replace(path)
    return w


def training_worlds(families: Sequence[str] | None = None, seeds: Sequence[int] | int = 8,
                    mode: str = "inspection", n_samples: int = DEFAULT_SAMPLES, budget: int | None = None,
                    cache_dir: str | Path | None = CACHE_DIR, say: Any = None,
                    discovery_m: float | None = None, start_elevation_deg: float | None = None) -> list[World]:
    """Worlds of every family (default: all 11) at ``seeds`` (an int n: TRAIN_SEED0 + 0…n−1)."""
    from flightsim.scenes import ALL_SCENES

    fams = list(families or ALL_SCENES)
    seeds = [TRAIN_SEED0 + k for k in range(seeds)] if isinstance(seeds, int) else list(seeds)
    out = []
    for s in seeds:
        for f in fams:
            out.append(load_world(f, s, mode, n_samples, budget, cache_dir, discovery_m, start_elevation_deg))
            if say:
                say(f"world {f}#{s}: {out[-1].n_ref} reference samples")
    return out


def eval_worlds(families: Sequence[str] | None = None, mode: str = "inspection",
                n_samples: int = DEFAULT_SAMPLES, budget: int | None = None,
                cache_dir: str | Path | None = CACHE_DIR, discovery_m: float | None = None,
                start_elevation_deg: float | None = None) -> list[World]:
    """One world per family at the planner benchmark's first seed (1000 + the family's index): never trained on."""
    from flightsim.scenes import ALL_SCENES

    fams = list(families or ALL_SCENES)
    return [load_world(f, 1000 + (ALL_SCENES.index(f) if f in ALL_SCENES else i), mode, n_samples, budget, cache_dir,
                       discovery_m, start_elevation_deg) for i, f in enumerate(fams)]


def _rate(batch, seconds: float, seed: int) -> tuple[float, float, int]:
    rng = np.random.default_rng(seed)
    for i in range(batch.n):
        batch.reset(i)
    steps = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - t0 < seconds:
        batch.step(rng.uniform(-1, 1, (batch.n, 3)).astype(np.float32))
        batch.observe()
        for i in np.flatnonzero(batch.done()):
            batch.reset(i)
        steps += batch.n
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return steps / max(cpu, 1e-9), steps / max(wall, 1e-9), steps


HEADROOM_RULES = ("greedy", "true_gain", "lookahead", "lookahead_known")


def headroom(worlds: Sequence[Any], k: int = 8, aim: bool = True, nudge: bool = True,
             predictor: Any = None) -> dict:
    """How far above the greedy rule planning on the env's maps can go: the AUC (mean coverage over the views)
    of one mission per world and initial column (``setcover_env.EVAL_START_COLUMNS``) under ``greedy`` (``greedy_actions``),
    ``true_gain`` (the same rule on the truth's gain: what knowing the unseen surface is worth),
    ``lookahead`` (``lookahead_cells``, ``k`` branches, the second step on what the first makes known) and
    ``lookahead_known`` (the second step on what is known now: the part of a lookahead a flight could do),
    with each rule's paired difference to greedy over the missions (mean, normal 95 % interval). With a
    ``predictor`` (a GainPredictor) also ``greedy_predicted``: the rule on half its prediction of the true gain
    and half its own score (``mixed_greedy_actions``, what a gain-predictor policy's demonstrations do)."""
    from planner import setcover_env as sc

    starts = sc.EVAL_START_COLUMNS
    m = len(worlds) * len(starts)
    curves = {}
    paths = {}
    rules = HEADROOM_RULES + (("greedy_predicted",) if predictor is not None else ())
    for rule in rules:
        rep = k if rule.startswith("lookahead") else 1
        b = sc.SetCoverBatch(worlds, m * rep, 0, 0.02, None, aim, nudge, 0, None, "far")
        for i in range(b.n):
            j = i // rep
            b.reset(i, world=j // len(starts), init_az=starts[j % len(starts)])
        curve = [b.coverage()[::rep]]
        while not b.done().all():
            if rule == "greedy":
                cells = sc.greedy_cells(b)
            elif rule == "true_gain":
                cells = sc.greedy_cells(b, score=b.scores()[2])
            elif rule == "greedy_predicted":
                from planner.policy.gain_predictor import mixed_score

                cells = sc.greedy_cells(b, score=mixed_score(b, predictor))
            else:
                cells = sc.lookahead_cells(b, k, discover=rule == "lookahead")
            b.step(sc.cell_actions(b, cells))
            curve.append(b.coverage()[::rep])
        curves[rule] = np.array(curve).mean(axis=0)  # (missions,)
        paths[rule] = float(b.path[::rep].mean())
    out: dict[str, Any] = {"missions": m, "k": k}
    for rule in rules:
        d = curves[rule] - curves["greedy"]
        half = 1.96 * float(d.std(ddof=1)) / math.sqrt(len(d)) if len(d) > 1 else 0.0
        out[rule] = {"auc": round(float(curves[rule].mean()), 4), "path_m": round(paths[rule], 1),
                     **({} if rule == "greedy" else {"minus_greedy": round(float(d.mean()), 4),
                                                     "ci95": [round(float(d.mean()) - half, 4),
                                                              round(float(d.mean()) + half, 4)]})}
    return out


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from flightsim.scenes import ALL_SCENES
    from planner import setcover_env as sc

    if meshes:
        raise ValueError("the setcover benchmark runs on its own training worlds; --mesh is not supported")
    from planner.benchmarks.options import SetcoverOptions

    o = SetcoverOptions.parse(options, quick)
    fams = list(o.families or ALL_SCENES)
    predictor = None
    if o.predictor:  # SetcoverOptions checked that its policy has one
        from planner.planners.sac import load_policy, weights_path
        from planner.policy.setcover_sb3 import actor_predictor

        predictor = actor_predictor(load_policy(str(weights_path(o.predictor)))[0])
    t0 = time.perf_counter()
    worlds = training_worlds(fams, o.seeds, o.mode, o.samples, None, o.cache_dir)
    prep = time.perf_counter() - t0
    if hasattr(os, "sched_setaffinity"):  # one core, as the issue states the target
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    seconds = float(o.seconds if o.seconds is not None else (1.5 if quick else 10.0))
    aim, nudge, snap = bool(o.aim), bool(o.nudge), int(o.snap)
    noise = sc.GainNoise.load(o.gain_noise) if o.gain_noise else None
    batch = sc.SetCoverBatch(worlds, o.n_envs, 0, 0.02, aim=aim, nudge=nudge, snap=snap, noise=noise)
    cpu_rate, wall_rate, steps = _rate(batch, seconds, 0)
    single_cpu, _, _ = _rate(sc.SetCoverBatch(worlds, 1, 1, 0.02, aim=aim, nudge=nudge, snap=snap, noise=noise),
                             seconds / 3, 1)
    covs = {}
    for rule in ("greedy", "random"):
        b = sc.SetCoverBatch(worlds, len(worlds), 2, 0.02, aim=aim, nudge=nudge, snap=snap, noise=noise)
        for i in range(b.n):
            b.reset(i, world=i, init_az=0)
        rng = np.random.default_rng(0)
        while not b.done().all():
            b.step(sc.greedy_actions(b) if rule == "greedy" else rng.uniform(-1, 1, (b.n, 3)))
        covs[rule] = float(b.coverage().mean())
    extra = {}
    if o.headroom:  # the validation worlds (base 3000, three seeds a family): never trained on, not the benchmark's
        val = [load_world(f, 3000 + ALL_SCENES.index(f) + 100 * j, o.mode, o.samples, None, o.cache_dir)
               for j in range(1 if quick else 3) for f in fams]
        extra["headroom"] = headroom(val, 4 if quick else 8, aim, nudge, predictor)
    return {**extra, "steps_per_s": round(cpu_rate, 1), "steps_per_s_wall": round(wall_rate, 1),
            "steps_per_s_single": round(single_cpu, 1), "target_steps_per_s": 10_000,
            "meets_target": bool(cpu_rate >= 10_000), "n_envs": o.n_envs, "steps": steps,
            "worlds": len(worlds), "families": fams, "samples": o.samples, "words": int(worlds[0].words),
            "grid": [sc.GRID_E, sc.GRID_A, sc.GRID_R], "prepare_s": round(prep, 2),
            "coverage_greedy": round(covs["greedy"], 4), "coverage_random": round(covs["random"], 4),
            "budget": int(worlds[0].budget), "aim": aim, "nudge": nudge, "snap": snap,
            "gain_noise": (noise or sc.GainNoise()).to_dict()}
