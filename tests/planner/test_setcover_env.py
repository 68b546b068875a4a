"""The set-cover training env (planner.setcover_env): gymnasium API, bits equal to the benchmark's ground truth,
reward = coverage increase − path cost, reproducibility, the flight-time observation, a tiny training run."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from conventions.camera import Viewpoint
from planner import setcover_env as sc
from planner.base import travel_m
from planner.benchmarks import setcover as bench

SAMPLES = 384


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=tmp_path_factory.mktemp("setcover"))


def test_env_checker(world):
    from gymnasium.utils.env_checker import check_env

    env = sc.SetCoverEnv([world])
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs["maps"].shape == (sc.N_MAP_CHANNELS, sc.GRID_E, sc.GRID_A)
    assert env.observation_space.contains(obs)


def test_cache_roundtrip(world, tmp_path_factory):
    d = tmp_path_factory.mktemp("again")
    a = bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=d)
    t = time.perf_counter()
    b = bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=d)
    assert time.perf_counter() - t < 1.0  # served from the cache
    for k in ("cover", "seen", "init_cover", "vp", "r_lo", "prior_in", "prior_look", "aim_cover", "aim_seen",
              *sc.NUDGE_KEYS):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
        assert np.array_equal(getattr(a, k), getattr(world, k)), k  # deterministic build


def test_coverage_bits_equal_scene_coverage(world):
    from planner.benchmarks.coverage import CoverageCriterion

    _, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    grid = sc.grid_viewpoints(ctx)
    uniq = list(dict.fromkeys(grid))
    ref = cov.covered([ctx.pose(v) for v in uniq], CoverageCriterion("thesis")).any(axis=0)
    cov.restrict_to(ref)
    assert int(ref.sum()) == world.n_ref
    cells = np.random.default_rng(0).choice(sc.GRID, 40, replace=False)
    truth = cov.covered([ctx.pose(grid[c]) for c in cells])[:, ref]
    bits = sc.unpack(world.cover[cells], world.n_ref)
    assert truth.any()
    assert np.array_equal(bits, truth)
    # the candidate grid is the benchmark's candidate set (planner.inspection.candidate_views)
    from planner.inspection import candidate_views

    assert set(uniq) == set(candidate_views(ctx))


def test_aimed_looks_face_surface_and_the_step_takes_the_best_known_one(world):
    """Each grid position's aimed looks are real views of the reference (what they cover they see; the
    cluster's walls off the level look's line give most positions some); with ``aim`` a step takes, at the
    chosen position, the look covering the most known surface not yet covered — the flown sac's rule — and
    without it the level look, as before."""
    ac, as_ = world.aim_cover, world.aim_seen
    assert ac.shape == (sc.GRID, sc.AIM_LOOKS, world.words)
    assert not (ac & ~as_).any()  # covered implies seen
    assert (sc.popcount(ac) > 0).any(axis=1).mean() > 0.3
    rng = np.random.default_rng(3)
    acts = rng.uniform(-1, 1, (12, 3)).astype(np.float32)
    plain, aimed = sc.SetCoverBatch([world], 1, 0, 0.0), sc.SetCoverBatch([world], 1, 0, 0.0, aim=True)
    for b in (plain, aimed):
        b.reset(0, world=0, init_az=0)
    for a in acts:
        known, covered = aimed.known.copy(), aimed.covered.copy()
        _, caz = sc.direction_cell(aimed.cur[:, 1], aimed.cur[:, 2])
        cell = sc.action_cells(a[None], caz, world.r_lo[None], np.array([world.r_max]), world.vp[None, :, 0])[0]
        looks = np.concatenate([world.cover[cell][None], ac[cell]])
        best = sc.popcount(looks & known[0] & ~covered[0]).max()
        aimed.step(a[None])
        assert sc.popcount((aimed.covered[0] & ~covered[0]) & known[0]) == best
        before = plain.covered.copy()
        _, caz = sc.direction_cell(plain.cur[:, 1], plain.cur[:, 2])
        cell = sc.action_cells(a[None], caz, world.r_lo[None], np.array([world.r_max]), world.vp[None, :, 0])[0]
        plain.step(a[None])
        assert np.array_equal(plain.covered[0], before[0] | world.cover[cell])
    assert aimed.coverage()[0] > plain.coverage()[0]
    bare = sc.World(**{**world.__dict__, "aim_cover": None, "aim_seen": None})
    with pytest.raises(ValueError, match="aimed looks"):
        sc.SetCoverBatch([bare], 1, aim=True)


def test_nudged_gain_weighs_the_k_nearest_in_reach():
    """Cells with more than NUDGE_K aimed views in reach take the best of the NUDGE_K nearest (a sort), the
    others the best of all in reach: the same as sorting every cell."""
    rng = np.random.default_rng(2)
    fg = object.__new__(sc.FlightGrid)  # only its grid positions take part
    fg.positions = rng.uniform(-20, 20, (200, 3))
    where = np.vstack([rng.uniform(-20, 20, (60, 3)), rng.normal(0, 2, (40, 3))])  # a crowd at the origin
    ag, level = rng.uniform(0, 50, len(where)), rng.uniform(0, 30, 200)
    d = np.linalg.norm(fg.positions[:, None] - where[None], axis=2)
    order = np.argsort(d, axis=1, kind="stable")[:, :sc.NUDGE_K]
    near = np.take_along_axis(d, order, 1) <= sc.NUDGE_M
    want = np.maximum(level, np.where(near, ag[order], 0.0).max(axis=1))
    assert ((d <= sc.NUDGE_M).sum(axis=1) > sc.NUDGE_K).any()
    assert np.array_equal(fg.nudged_gain(level, where, ag, sc.NUDGE_M), want)


def test_nudged_positions_are_aimed_views_and_the_step_takes_the_best_near_one(world):
    """The world's aimed positions are real views of the reference, in the envelope, listed per grid cell
    only within NUDGE_M of it; with ``nudge`` a step takes the level look or the near aimed view covering the
    most known surface not yet covered, the gain maps show that view's gain per cell, and the flight's
    ``FlightGrid.nudged_gain`` computes the same maps from the same gains."""
    _, ctx, _ = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    n = int((world.nudge_vp[:, 0] > 0).sum())
    assert 10 < n <= sc.NUDGE_VIEWS and world.nudge_cover.shape == (sc.NUDGE_VIEWS + 1, world.words)
    assert not world.nudge_cover[sc.NUDGE_VIEWS].any()  # the padding row
    assert not (world.nudge_cover & ~world.nudge_seen).any()
    assert (sc.popcount(world.nudge_cover[:n]) > 0).mean() > 0.5
    assert all(ctx.contains(Viewpoint(*map(float, v))) for v in world.nudge_vp[:n])
    grid_pos = np.array([ctx.position(Viewpoint(*map(float, v))) for v in world.vp])
    where = np.array([ctx.position(Viewpoint(*map(float, v))) for v in world.nudge_vp[:n]])
    near = world.nudge_near
    real = near < sc.NUDGE_VIEWS
    assert real.any(axis=1).mean() > 0.5
    rows, ks = np.nonzero(real)
    assert np.linalg.norm(grid_pos[rows] - where[near[rows, ks]], axis=1).max() <= sc.NUDGE_M + 1e-6
    b = sc.SetCoverBatch([world], 1, 0, 0.0, nudge=True)
    b.reset(0, world=0, init_az=0)
    rng = np.random.default_rng(4)
    fg = sc.FlightGrid(ctx, sc.grid_viewpoints(ctx))
    for a in rng.uniform(-1, 1, (10, 3)).astype(np.float32):
        known, covered = b.known[0].copy(), b.covered[0].copy()
        gain, _, _ = b.scores()
        level = sc.popcount(world.cover & known & ~covered)
        assert (gain[0] >= level).all()
        ngain = sc.popcount(world.nudge_cover[:n] & known & ~covered)
        assert np.array_equal(fg.nudged_gain(level.astype(float), where, ngain, sc.NUDGE_M), gain[0])
        _, caz = sc.direction_cell(b.cur[:, 1], b.cur[:, 2])
        cell = sc.action_cells(a[None], caz, world.r_lo[None], np.array([world.r_max]), world.vp[None, :, 0])[0]
        b.step(a[None])
        assert sc.popcount((b.covered[0] & ~covered) & known) == gain[0, cell]
        moved = ctx.position(Viewpoint(*map(float, b.cur[0])))
        assert np.linalg.norm(moved - grid_pos[cell]) <= sc.NUDGE_M + 1e-6
    auc = {}
    for nudge in (False, True):
        g = sc.SetCoverBatch([world] * 6, 6, 0, 0.0, nudge=nudge)
        for i in range(6):
            g.reset(i, world=i, init_az=6 * i)
        curve = [g.coverage()]
        while not g.done().all():
            g.step(sc.greedy_actions(g))
            curve.append(g.coverage())
        auc[nudge] = float(np.mean(curve))
    assert auc[True] > auc[False]  # the cluster's walls off the grid's level looks: nearer, aimed views gain
    bare = sc.World(**{**world.__dict__, **{k: None for k in sc.NUDGE_KEYS}})
    with pytest.raises(ValueError, match="aimed positions"):
        sc.SetCoverBatch([bare], 1, nudge=True)


def test_reward_is_coverage_increase_minus_path_cost(world):
    pw = 0.05
    b = sc.SetCoverBatch([world], 4, seed=1, path_weight=pw)
    for i in range(4):
        b.reset(i)
    rng = np.random.default_rng(2)
    half = math.pi * 0.5 * (world.r_min + world.r_max)
    for _ in range(6):
        before = b.coverage().copy()
        prev = [Viewpoint(*map(float, v)) for v in b.cur]
        r, gained, leg = b.step(rng.uniform(-1, 1, (4, 3)))
        after = b.coverage()
        new = [Viewpoint(*map(float, v)) for v in b.cur]
        legs = np.array([travel_m(np.zeros(3), a, c) for a, c in zip(prev, new, strict=True)])
        assert np.allclose(leg, legs)
        assert np.allclose(gained, after - before)
        assert np.allclose(r, after - before - pw * legs / half)


def test_reproducible_from_seed(world):
    def rollout(seed):
        env = sc.SetCoverEnv([world])
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = [obs["maps"].copy()]
        rewards = []
        for _ in range(5):
            obs, r, *_ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            out.append(obs["maps"].copy())
            rewards.append(r)
        return np.stack(out), rewards

    a, ra = rollout(7)
    b, rb = rollout(7)
    assert np.array_equal(a, b) and ra == rb


def test_actions_select_cells_and_greedy_beats_random(world):
    b = sc.SetCoverBatch([world] * 3, 3, seed=0, path_weight=0.0)
    for i in range(3):
        b.reset(i, world=i, init_az=5 * i)
    cells = np.array([0, 400, sc.GRID - 1])
    b.step(sc.cell_actions(b, cells))
    assert np.allclose(b.cur, world.vp[cells])  # a waypoint maps onto the candidate it names
    cov = {}
    for rule in ("greedy", "random"):
        b = sc.SetCoverBatch([world], 6, seed=0, path_weight=0.0)
        for i in range(6):
            b.reset(i, init_az=6 * i)
        rng = np.random.default_rng(0)
        while not b.done().all():
            b.step(sc.greedy_actions(b) if rule == "greedy" else rng.uniform(-1, 1, (6, 3)))
        cov[rule] = float(b.coverage().mean())
    assert cov["greedy"] > cov["random"] + 0.1


def test_flight_observation_is_the_training_observation(world):
    """FlightGrid.observation (what sac builds from an NBVPlanner's scores) equals the env's own observation
    when handed the env's gain and prior share."""
    _, ctx, _ = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    b = sc.SetCoverBatch([world], 1, seed=3, path_weight=0.0)
    b.reset(0)
    issued = [Viewpoint(*map(float, b.cur[0]))]
    rng = np.random.default_rng(0)
    for _ in range(3):
        b.step(rng.uniform(-1, 1, (1, 3)))
        issued.append(Viewpoint(*map(float, b.cur[0])))
    gain, front, _ = b.scores()
    grid = sc.grid_viewpoints(ctx)
    fg = sc.FlightGrid(ctx, grid)  # candidates = the grid itself
    n_known = float(sc.popcount(b.known)[0])
    obs = b.observe()
    est = float((obs["state"][0, 2] + 1) / 2)
    f = fg.observation(gain[0], b.prior_share(front)[0], n_known, est, issued, float(b.path[0]), b.budget)
    assert np.allclose(f["maps"].astype(np.float32), obs["maps"][0], atol=1e-3)
    assert np.allclose(f["state"], obs["state"][0], atol=1e-5)
    # the action maps onto the same grid viewpoint in flight as in the env
    a = np.array([0.3, -0.4, 0.6], np.float32)
    vp = fg.viewpoint(a, issued[-1])
    b.step(a[None])
    assert np.allclose(vp.as_array(), b.cur[0])


def test_the_env_prior_is_the_one_a_flight_computes(world):
    """The prior channel the policy trains on matches what ``nbv`` computes in flight from real depth after the
    same views (box faces in range and incidence that no frame has looked at), candidate by candidate."""
    from planner.base import Observation
    from planner.planners.nbv import NBVPlanner

    _, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    b = sc.SetCoverBatch([world], 1, seed=5, path_weight=0.0)
    b.reset(0, init_az=0)
    p = NBVPlanner(ctx, 0, range_m=cov.criterion.max_range_m)
    rng = np.random.default_rng(1)
    for k in range(3):
        vp = Viewpoint(*map(float, b.cur[0]))
        pose = ctx.pose(vp)
        p.observe(Observation(np.zeros((4, 4, 3), np.uint8), cov.depth(pose, ctx.intrinsics), pose, vp))
        if k < 2:
            b.step(rng.uniform(-1, 1, (1, 3)))
    live = float(sc.popcount(b.prior_live)[0]) / world.n_prior
    assert abs(live - p._prior_live.mean()) < 0.05  # the same share of the box is still unseen
    env = b.prior_share(b.scores()[1])[0]
    flight = p.score_terms()[2] / (p.prior_weight * p._prior_area * len(p._prior_pts))
    flight = flight[sc.FlightGrid(ctx, p.candidates).cand_index]
    assert env.max() > 0.005 and flight.max() > 0.005  # some box face is still unseen
    assert np.corrcoef(env, flight)[0, 1] > 0.8


def _frame(ctx, cov, vp):
    """What the flown sac reads of a view: the depth, at the context's camera (the frame's colours unused)."""
    from planner.base import Observation

    pose = ctx.pose(vp)
    return Observation(np.zeros((ctx.intrinsics.height, ctx.intrinsics.width, 3), np.uint8),
                       cov.depth(pose, ctx.intrinsics), pose, vp)


def _fly(p, ctx, cov) -> list:
    """Flies planner ``p`` to its end on the scene's depth; the views it proposed after its initial ones."""
    for vp in p.initial_views():
        p.observe(_frame(ctx, cov, vp))
    views = []
    while (vp := p.next_view()) is not None:
        views.append(vp)
        p.observe(_frame(ctx, cov, vp))
    return views


def test_tiny_training_run_resumes_and_flies(world, tmp_path):
    from planner.policy.setcover_sb3 import SetCoverSpec, evaluate_policy, load_setcover_actor, train_setcover

    t = time.perf_counter()
    spec = SetCoverSpec(steps=480, out=tmp_path / "p", n_envs=8, learning_starts=160, batch_size=32,
                        checkpoint_every=240, eval_every=0, seed=0, demo_episodes=1, bc_updates=20)
    r = train_setcover(spec, [world], say=lambda _s: None)
    assert r["steps"] >= 480
    assert (tmp_path / "p" / "ckpt" / "model.zip").is_file()
    spec.steps, spec.resume = 640, True
    r2 = train_setcover(spec, [world], say=lambda _s: None)
    assert r2["steps"] >= 640
    policy, meta = load_setcover_actor(tmp_path / "p")
    assert meta["env"]["kind"] == "setcover" and meta["steps"] >= 640
    ev = evaluate_policy(policy, [world])
    assert 0.0 <= ev["coverage"] <= 1.0 and ev["missions"] == 3
    assert time.perf_counter() - t < 20.0 + 10.0  # (+ torch's first optimizer import on a loaded machine)
    # the SAC planner flies the weights on an nbv surface model of the mission's own depth
    from planner.planners.sac import SACPlanner

    _, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    ctx.budget_views = 3
    p = SACPlanner(ctx, seed=0, weights=str(tmp_path / "p"))

    views = _fly(p, ctx, cov)
    assert len(views) == 2 and all(ctx.contains(v) for v in views)
    # nudged: the model's own views within 8 m of the policy's position are weighed too; still in the envelope
    pn = SACPlanner(ctx, seed=0, weights=str(tmp_path / "p"), nudge_m=8.0)
    assert pn.nudge_m == 8.0 and "nudge_m" not in pn.setcover.options
    for vp in pn.initial_views():
        pn.observe(_frame(ctx, cov, vp))
    vp = pn.next_view()  # the same model and policy as the first proposal above: at most 8 m from it
    assert ctx.contains(vp) and np.linalg.norm(ctx.position(vp) - ctx.position(views[0])) <= 8.0
    q = SACPlanner.from_state(p.state_bytes())
    assert q.issued == p.issued
    # what it reads: the depth into its model, not the frames — and the benchmark's flight hands it just that
    assert p.needs_depth and not p.needs_rgb and p.setcover.model.frames == 3
    from planner.benchmarks.missions import Sensor, fly

    r = fly("sac", ctx, Sensor(bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)[0], ctx.intrinsics,
                               "dense", 0, cov, 0.0), seed=0, options={"weights": str(tmp_path / "p")})
    assert len(r["views"]) == 3 and all(f[2] is None for f in r["frames"])  # no frame rendered for it


def test_a_policy_trained_with_nudged_views_flies_them(world, tmp_path):
    """``nudge``: the policy's metadata carries the radius, the flown sac defaults to it and observes each
    grid cell's gain as the best of its own and the model's aimed views near it; its views stay in the
    envelope."""
    from planner.planners.sac import SACPlanner
    from planner.policy.setcover_sb3 import SetCoverSpec, evaluate_policy, load_setcover_actor, train_setcover

    spec = SetCoverSpec(steps=160, out=tmp_path / "n", n_envs=4, learning_starts=80, batch_size=16,
                        checkpoint_every=1000, eval_every=0, seed=0, demo_episodes=1, bc_updates=10, nudge=True)
    train_setcover(spec, [world], say=lambda _s: None)
    policy, meta = load_setcover_actor(tmp_path / "n")
    assert meta["env"]["nudge_m"] == sc.NUDGE_M
    assert 0.0 <= evaluate_policy(policy, [world], nudge=True)["coverage"] <= 1.0
    _, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    ctx.budget_views = 4
    p = SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"))
    assert p.nudge_m == p.trained_nudge_m == sc.NUDGE_M
    assert SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), nudge_m=0).nudge_m == 0.0
    assert p.setcover.aimed_views == 192  # the model shows it more aimed views than nbv's own 48
    # a policy's own flight options (policy.json "flight") are its defaults; the mission's options win
    import json
    import shutil

    alt = tmp_path / "alt"
    shutil.copytree(tmp_path / "n", alt)
    meta_alt = json.loads((alt / "policy.json").read_text())
    (alt / "policy.json").write_text(json.dumps({**meta_alt, "flight": {"nudge_m": 4.0, "aimed_views": 96}}))
    q = SACPlanner(ctx, seed=0, weights=str(alt))
    assert q.nudge_m == 4.0 and q.setcover.aimed_views == 96
    assert SACPlanner(ctx, seed=0, weights=str(alt), nudge_m=6).nudge_m == 6.0
    # the far start: at the band's lowest elevation, at the elevation it was trained from, or as the mission asks
    assert p.initial_views()[0].elevation == pytest.approx(ctx.el_min)
    high = tmp_path / "high"  # (load_policy caches by directory)
    shutil.copytree(tmp_path / "n", high)
    meta_alt["env"]["start_elevation_deg"] = 45.0
    (high / "policy.json").write_text(json.dumps(meta_alt))
    assert SACPlanner(ctx, seed=0, weights=str(high)).initial_views()[0].elevation == pytest.approx(math.radians(45))
    flown = SACPlanner(ctx, seed=0, weights=str(high), initial_elevation_deg=30).initial_views()[0]
    assert flown.elevation == pytest.approx(math.radians(30))

    views = _fly(p, ctx, cov)
    assert len(views) == 3 and all(ctx.contains(v) for v in views)
    # the observation's gain channels are never below the level looks' own
    gain, prior, aimed, ag = p.setcover.gain_terms()
    assert aimed and len(aimed) == len(ag) and (ag >= 0).all()  # patches of all the uncovered surface
    where = np.array([ctx.position(v) for v in aimed]).reshape(-1, 3)
    level = gain[p.grid.cand_index]
    assert (p.grid.nudged_gain(level, where, ag, sc.NUDGE_M) >= level).all()
    # snap: the flight takes the best cell around the action's, never one chosen before; a restart keeps them
    with pytest.raises(ValueError, match="snap"):
        SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), snap=-1)
    ps = SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), snap=1)
    assert ps.snap == 1 and p.snap == 0  # the policy was trained without one: off unless asked
    snapped = _fly(ps, ctx, cov)
    assert len(snapped) == 3 and all(ctx.contains(v) for v in snapped)
    assert len(ps.cells) == 3 and len(set(ps.cells)) == 3
    assert SACPlanner.from_state(ps.state_bytes()).cells == ps.cells
    # snap_travel: a share in [0, 1); the flight still flies distinct cells inside the envelope
    with pytest.raises(ValueError, match="snap_travel"):
        SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), snap=1, snap_travel=1.0)
    pt = SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), snap=1, snap_travel=0.5)
    near = _fly(pt, ctx, cov)
    assert len(near) == 3 and all(ctx.contains(v) for v in near) and len(set(pt.cells)) == 3
    # avoid_repeats (on unless asked): no view is flown twice
    assert pt.avoid_repeats and not SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), avoid_repeats=0).avoid_repeats
    keys = [(tuple(np.round(ctx.position(v), 1)), v.look) for v in pt.issued]
    assert len(set(keys)) == len(keys)
    # the model reads every other depth pixel unless the mission says otherwise
    assert p.setcover.depth_stride == 2
    assert SACPlanner(ctx, seed=0, weights=str(tmp_path / "n"), depth_stride=4).setcover.depth_stride == 4


def test_symmetric_critic_ablation_sees_what_the_actor_sees(world, tmp_path):
    """--critic symmetric: the critic's features take the actor's observation only, and the run says so."""
    import json

    from stable_baselines3 import SAC

    from planner.policy.setcover_sb3 import SetCoverSpec, train_setcover

    spec = SetCoverSpec(steps=192, out=tmp_path / "s", n_envs=8, learning_starts=96, batch_size=32,
                        checkpoint_every=192, eval_every=0, seed=0, demo_episodes=0, bc_updates=0,
                        privileged_critic=False)
    train_setcover(spec, [world], say=lambda _s: None)
    meta = json.loads((tmp_path / "s" / "policy.json").read_text())
    assert meta["privileged_critic"] is False and "asymmetric" not in meta["algorithm"]
    model = SAC.load(tmp_path / "s" / "ckpt" / "model.zip", device="cpu")
    assert model.policy.critic.features_extractor.privileged is False
    assert model.policy.actor.features_extractor.privileged is False
    spec2 = SetCoverSpec(steps=192, out=tmp_path / "a", n_envs=8, learning_starts=96, batch_size=32,
                         checkpoint_every=192, eval_every=0, seed=0, demo_episodes=0, bc_updates=0)
    train_setcover(spec2, [world], say=lambda _s: None)
    assert SAC.load(tmp_path / "a" / "ckpt" / "model.zip", device="cpu").policy.critic.features_extractor.privileged


def test_auc_reward_returns_the_missions_auc_less_path(world):
    """``reward="auc"``: an episode's undiscounted return is its coverage AUC over the budget (less the initial
    view's share, which no action earns) minus the path cost; "coverage": the final coverage minus it."""
    from planner.policy.setcover_sb3 import SetCoverVecEnv

    pw, scale = 0.02, 10.0
    for reward in ("auc", "coverage"):
        env = SetCoverVecEnv([world], 3, seed=4, path_weight=pw, reward_scale=scale, reward=reward)
        env.reset()
        b = env.batch
        rng = np.random.default_rng(0)
        curve, ret = [b.coverage()], np.zeros(3)
        for _ in range(b.budget - 1):
            env.step_async(rng.uniform(-1, 1, (3, 3)).astype(np.float32))
            _, r, done, infos = env.step_wait()
            ret += r
            # the last step's coverage and path come in the infos: the missions have reset by then
            curve.append(np.array([i["coverage"] if d else c for i, d, c in zip(infos, done, b.coverage(),
                                                                                 strict=True)]))
            legs = np.array([i["path_m"] if d else p for i, d, p in zip(infos, done, b.path, strict=True)])
        c = np.array(curve)  # (budget, missions)
        cost = pw * legs / b.pool_half[b.wid]
        want = (c.mean(axis=0) - c[0]) if reward == "auc" else (c[-1] - c[0])
        assert np.allclose(ret / scale, want - cost, atol=1e-6), (reward, ret / scale, want - cost)
    with pytest.raises(ValueError, match="reward"):
        SetCoverVecEnv([world], 1, reward="bov")


def test_snap_cells_take_the_best_cell_around_the_chosen_one():
    score = np.zeros((3, sc.GRID))
    cell = lambda e, a, k: (e * sc.GRID_A + a % sc.GRID_A) * sc.GRID_R + k  # noqa: E731
    banned = np.zeros((3, sc.GRID), bool)
    chosen = np.array([cell(2, 0, 0), cell(0, 10, 1), cell(4, 20, 2)])
    score[0, cell(3, -1, 2)] = 5.0  # one row up, one column back across azimuth 0, another radius
    score[0, cell(2, 3, 0)] = 9.0  # three columns away: outside radius 1
    score[1, cell(0, 10, 1)] = 1.0  # the chosen cell is best, but flown: the best other one
    score[1, cell(1, 11, 0)] = 0.5
    banned[1, cell(0, 10, 1)] = True
    got = sc.snap_cells(chosen, score, 1, banned)
    assert got[0] == cell(3, -1, 2) and got[1] == cell(1, 11, 0)
    assert got[2] == chosen[2]  # all equal: the chosen cell stays
    assert sc.snap_cells(chosen, score, 3, banned)[0] == cell(2, 3, 0)
    banned[2] = True  # nothing allowed: the chosen cell
    assert sc.snap_cells(chosen, score, 1, banned)[2] == chosen[2]


def test_a_travel_tolerant_snap_takes_the_nearest_cell_among_near_best():
    """``tolerance``: among the cells scoring within that share of the best, the one the shortest leg away;
    a cell below the share, or flown, never wins on its leg."""
    cell = lambda e, a, k: (e * sc.GRID_A + a % sc.GRID_A) * sc.GRID_R + k  # noqa: E731
    score = np.zeros((1, sc.GRID))
    legs = np.full((1, sc.GRID), 50.0)
    chosen = np.array([cell(2, 0, 0)])
    score[0, cell(2, 1, 0)] = 10.0  # the best, far
    legs[0, cell(2, 1, 0)] = 40.0
    score[0, cell(3, 0, 1)] = 9.5  # within 10 % of it, nearer
    legs[0, cell(3, 0, 1)] = 10.0
    score[0, cell(1, 0, 0)] = 8.0  # nearest of all, but 20 % below the best
    legs[0, cell(1, 0, 0)] = 1.0
    banned = np.zeros((1, sc.GRID), bool)
    assert sc.snap_cells(chosen, score, 1, banned)[0] == cell(2, 1, 0)  # no tolerance: the best
    assert sc.snap_cells(chosen, score, 1, banned, legs, 0.1)[0] == cell(3, 0, 1)
    assert sc.snap_cells(chosen, score, 1, banned, legs, 0.25)[0] == cell(1, 0, 0)
    banned[0, cell(3, 0, 1)] = True
    assert sc.snap_cells(chosen, score, 1, banned, legs, 0.1)[0] == cell(2, 1, 0)
    assert sc.snap_cells(chosen, score, 1, banned, legs, 0.0)[0] == cell(2, 1, 0)


def test_a_snapped_step_flies_the_best_cell_and_the_flight_snaps_alike(world):
    """``snap``: the env flies the best cell (gain + prior) around the action's, never one flown; the flight's
    ``FlightGrid.snap`` picks the same cell from the same scores."""
    _, ctx, _ = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    plain, snapped = (sc.SetCoverBatch([world], 1, seed=3, path_weight=0.0, snap=s) for s in (0, 2))
    for b in (plain, snapped):
        b.reset(0, init_az=4)
    a = np.array([[0.1, 0.5, -0.2]], np.float32)
    gain, front, _ = snapped.scores()
    score = gain + sc.SNAP_PRIOR * snapped.prior_share(front) * snapped.pool_nref[0]
    fg = sc.FlightGrid(ctx, sc.grid_viewpoints(ctx))
    cur = Viewpoint(*map(float, snapped.cur[0]))
    raw = fg.cell(a[0], cur)
    gs = sc.GridScores(gain[0].astype(float), snapped.prior_share(front)[0], 1.0, 0.0, float(snapped.pool_nref[0]))
    want = fg.snap(raw, gs, 2, [])
    plain.step(a)
    snapped.step(a)
    assert plain.flown[0] == [raw] and snapped.flown[0] == [want]
    assert score[0, want] >= score[0, raw] and want != raw  # a better cell was within two rows / columns
    # snap_travel: the env and the flight take the same nearer cell among the near-best
    near = sc.SetCoverBatch([world], 1, seed=3, path_weight=0.0, snap=2, snap_travel=0.5)
    near.reset(0, init_az=4)
    want_near = fg.snap(raw, gs, 2, [], None, cur, 0.5)
    near.step(a)
    assert near.flown[0] == [want_near] and score[0, want_near] >= 0.5 * score[0, want]
    assert snapped.coverage()[0] >= plain.coverage()[0]
    for _ in range(12):  # never the same cell twice
        snapped.step(a)
    assert len(set(snapped.flown[0])) == len(snapped.flown[0])


def test_a_prior_start_flies_the_best_prior_cell_and_covers(world, tmp_path):
    """``start="prior"``: the first view is the grid cell nearest the start side among those whose prior term is
    ≥ 90 % of the best cell's, already flown and counted; the far start covers nothing in detail."""
    with pytest.raises(ValueError, match="start must be one of"):
        sc.SetCoverBatch([world], 1, 0, start="near")
    far = sc.SetCoverBatch([world], 2, 0)
    prior = sc.SetCoverBatch([world], 2, 0, start="prior")
    counts = sc.popcount(prior.pool["prior_in"][0])
    for az in (0, 18):
        far.reset(0, world=0, init_az=az)
        prior.reset(0, world=0, init_az=az)
        cell = prior.flown[0][0]
        assert prior.t[0] == 1 and prior.flown_mask[0, cell] and prior.flown_mask[0].sum() == 1
        assert counts[cell] >= sc.START_SHARE * counts.max()
        np.testing.assert_allclose(prior.cur[0], prior.pool["vp"][0, cell])
        assert prior.coverage()[0] >= far.coverage()[0]  # (the cluster's box faces are air between houses)
        assert prior.path[0] == 0.0 and prior.visits[0].sum() == 1
    # nearest the start side: starting from the opposite side picks a cell on that side when one qualifies
    cols = (np.flatnonzero(counts >= sc.START_SHARE * counts.max()) // sc.GRID_R) % sc.GRID_A
    for az in (0, 18):
        col = (prior.prior_start_cell(0, az) // sc.GRID_R) % sc.GRID_A
        d = min(abs(col - az), sc.GRID_A - abs(col - az))
        assert d == min(min(abs(c - az), sc.GRID_A - abs(c - az)) for c in cols)
    # a tower's faces are its walls: the first view covers them in detail, the far one does not
    tower = bench.load_world("tower", 5000, n_samples=SAMPLES, cache_dir=tmp_path)
    b = {k: sc.SetCoverBatch([tower], 1, 0, start=k) for k in sc.STARTS}
    for v in b.values():
        v.reset(0, world=0, init_az=0)
    assert b["prior"].coverage()[0] > 0.02 > b["far"].coverage()[0]
    # the rest of the episode runs as from any start: a step, a budget
    prior.reset(1, world=0, init_az=5)
    r, gained, _ = prior.step(sc.greedy_actions(prior))
    assert np.all(gained >= 0) and np.all(prior.t == 2)


def test_a_policy_trained_from_the_prior_start_flies_nbvs_first_pick(world, tmp_path):
    import json
    import shutil

    from planner.planners.nbv import NBVPlanner
    from planner.planners.sac import SACPlanner, weights_path

    w = tmp_path / "w"
    shutil.copytree(weights_path("inspection"), w)
    meta = json.loads((w / "policy.json").read_text())
    meta["env"]["start"] = "prior"
    (w / "policy.json").write_text(json.dumps(meta))
    _, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    ctx.budget_views = 3
    p = SACPlanner(ctx, seed=0, weights=str(w))
    assert p.initial_views() == []
    views = _fly(p, ctx, cov)
    first = NBVPlanner(ctx, 0, **{**p.setcover.options}).next_view()  # the rule's own pick, nothing seen yet
    assert len(views) == 3 and views[0] == first
    # the far-trained shipped policy flies the rule's first pick (its policy.json flight options: initial 0);
    # a mission that asks for initial 1 gets the far view it was trained after
    assert SACPlanner(ctx, seed=0, weights="inspection").initial_views() == []
    q = SACPlanner(ctx, seed=0, weights="inspection", initial=1)
    assert len(q.initial_views()) == 1 and q.initial_views()[0].r == pytest.approx(ctx.r_max)
    far_trained = tmp_path / "far"
    shutil.copytree(weights_path("inspection"), far_trained)
    meta_far = json.loads((far_trained / "policy.json").read_text())
    meta_far.pop("flight", None)  # without flight options: the far view it was trained after
    (far_trained / "policy.json").write_text(json.dumps(meta_far))
    r = SACPlanner(ctx, seed=0, weights=str(far_trained))
    assert len(r.initial_views()) == 1 and r.initial_views()[0].r == pytest.approx(ctx.r_max)


def test_resolvable_keeps_what_is_near_and_thins_with_range() -> None:
    seen = np.ones((2, 400), bool)
    pts = np.zeros((400, 3))
    pts[:200, 0] = 5.0  # near: 5 m from the first camera
    pts[200:, 0] = 40.0  # far: 40 m
    poses = [np.eye(4), np.eye(4)]
    assert bench.resolvable(seen, poses, pts, None, 0) is seen  # None: all it sees, at any range
    kept = bench.resolvable(seen, poses, pts, 10.0, 0)
    assert kept[:, :200].all()  # within discovery_m all of it
    share = kept[:, 200:].mean()  # beyond it (10 / 40)² of it
    assert 0.03 < share < 0.10
    assert np.array_equal(kept, bench.resolvable(seen, poses, pts, 10.0, 0))  # seeded
    assert not (bench.resolvable(~seen, poses, pts, 10.0, 0)).any()  # never more than seen


def test_discovery_thins_what_views_make_known_and_nothing_else(world, tmp_path) -> None:
    near = bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=tmp_path, discovery_m=8.0)
    assert bench.world_key("cluster", 5000, "inspection", SAMPLES, None, 8.0) != bench.world_key(
        "cluster", 5000, "inspection", SAMPLES, None)
    for k in ("cover", "init_cover", "aim_cover", "vp", "r_lo", "prior_in", "nudge_cover", "nudge_vp"):
        assert np.array_equal(getattr(near, k), getattr(world, k)), k  # coverage and geometry unchanged
    assert near.n_ref == world.n_ref
    for k in ("seen", "init_seen", "aim_seen", "nudge_seen"):
        a, b = getattr(world, k), getattr(near, k)
        assert not (b & ~a).any(), k  # a subset of what the view sees
    # the far views, which see a whole side, make the least of it known
    pc = sc.popcount
    assert pc(near.init_seen).sum() < 0.9 * pc(world.init_seen).sum()
    from planner.policy.setcover_sb3 import SetCoverSpec

    assert SetCoverSpec(discovery_m=8.0).env_config()["discovery_m"] == 8.0  # policy.json records it
    assert "discovery_m" not in SetCoverSpec().env_config()


def test_a_far_start_at_another_elevation_changes_only_the_initial_views(world, tmp_path) -> None:
    high = bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=tmp_path, start_elevation_deg=45.0)
    assert bench.world_key("cluster", 5000, "inspection", SAMPLES, None, None, 45.0) != bench.world_key(
        "cluster", 5000, "inspection", SAMPLES, None)
    for k in ("cover", "seen", "aim_cover", "vp", "r_lo", "prior_in", "nudge_cover", "nudge_vp"):
        assert np.array_equal(getattr(high, k), getattr(world, k)), k
    assert np.allclose(high.init_vp[:, 2], np.radians(45.0)) and np.allclose(world.init_vp[:, 2], np.radians(5.0))
    assert np.allclose(high.init_vp[:, :2], world.init_vp[:, :2])  # the same radius and azimuths
    assert not np.array_equal(high.init_seen, world.init_seen)  # the high view sees other surface
    from planner.policy.setcover_sb3 import SetCoverSpec

    assert SetCoverSpec(start_elevation_deg=45.0).env_config()["start_elevation_deg"] == 45.0
    assert "start_elevation_deg" not in SetCoverSpec().env_config()


def test_rows_copy_and_restore_and_the_lookahead_weighs_its_branches(world):
    b = sc.SetCoverBatch([world], 6, 0, aim=True, nudge=True)
    for i in range(6):
        b.reset(i, world=0, init_az=(0, 18)[i // 3])
    b.step(sc.greedy_actions(b))
    saved = b.state()
    before = b.scores()[0].copy()
    b.step(sc.greedy_actions(b))
    b.set_state(saved)
    assert np.array_equal(b.scores()[0], before) and b.t.tolist() == saved["t"].tolist()
    # one branch is the greedy rule itself
    one = sc.SetCoverBatch([world], 2, 0, aim=True, nudge=True)
    for i in range(2):
        one.reset(i, world=0, init_az=(0, 18)[i])
    one.take_rows(np.array([0, 1]))
    assert np.array_equal(sc.lookahead_cells(one, 1), sc.greedy_cells(one))
    # three branches a mission: each group of rows gets one choice, among its three best greedy cells, none flown
    b.take_rows(np.array([0, 0, 0, 3, 3, 3]))
    cells = sc.lookahead_cells(b, 3)
    assert (cells[:3] == cells[0]).all() and (cells[3:] == cells[3]).all()
    top = np.argsort(-sc.travel_score(b, b.rule_score(0.3)), axis=1, kind="stable")[:, :3]
    assert cells[0] in top[0] and cells[3] in top[3] and not b.flown_mask[np.arange(6), cells].any()
    assert np.array_equal(b.state()["covered"], b.covered)  # the branches' steps were undone
    with pytest.raises(ValueError, match="k = 4"):
        sc.lookahead_cells(b, 4)


def test_the_headroom_compares_each_rule_with_greedy_on_the_same_missions(world):
    h = bench.headroom([world], k=2)
    assert h["missions"] == len(sc.EVAL_START_COLUMNS)
    for rule in bench.HEADROOM_RULES[1:]:
        r = h[rule]
        assert r["ci95"][0] <= r["minus_greedy"] <= r["ci95"][1]
        assert r["auc"] == pytest.approx(h["greedy"]["auc"] + r["minus_greedy"], abs=2e-4)
