"""The view-planning gymnasium env: API conformance, action/observation mapping, episode ends."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from conventions.camera import Viewpoint
from planner.env import N_FRAMES, ObservationBuilder, ViewPlanningEnv, box_world_factory


def _env(**kw) -> ViewPlanningEnv:
    kw.setdefault("render_size", (96, 72))
    kw.setdefault("frame_size", 16)
    return ViewPlanningEnv(scenes=["box"], world_factory=box_world_factory, **kw)


def test_check_env_clean() -> None:
    env = _env()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert obs["frames"].shape == (N_FRAMES, 16, 16) and obs["frames"].dtype == np.uint8
    # BoV initialisation: 5 views 5° apart in azimuth, 2° in elevation
    views = info["views"]
    assert len(views) == N_FRAMES
    assert np.allclose(np.diff(np.unwrap(views[:, 1])), math.radians(5))
    assert np.allclose(np.diff(views[:, 2]), math.radians(2))


def test_full_pass_terminates_and_budget_truncates() -> None:
    env = _env(budget_views=15)
    env.reset(seed=0)
    steps, done = 0, False
    while not done:  # 45° per view: all 8 sectors seen within 7 steps, before the 15-view budget
        _, r, term, trunc, info = env.step(np.array([0.0, 0.25, 0.0], np.float32))
        steps += 1
        done = term or trunc
    assert term and not trunc and steps <= 7 and info["sectors_seen"] == 8
    assert info["swept"] <= 2 * math.pi + 1e-9
    env.reset(seed=0)
    steps, done = 0, False
    while not done:  # standing still never completes a pass: the budget ends it
        _, r, term, trunc, _ = env.step(np.array([0.0, 0.0, 0.0], np.float32))
        steps += 1
        done = term or trunc
    assert trunc and not term and steps == 15 - N_FRAMES
    assert r == -1.0  # the same view again adds nothing to the BoV: eq. 4.23's constant −1


def test_reward_is_bov_reward_and_new_ranges_pay() -> None:
    env = _env()
    env.reset(seed=1)
    _, r_new, *_ , info = env.step(np.array([0.0, 0.5, 0.0], np.float32))  # 90° away: a fresh vocabulary
    assert info["bov_accepted"] and r_new == pytest.approx(info["bov_reward"]) and r_new > 0
    env_p = _env(path_weight=1.0)
    env_p.reset(seed=1)
    _, r_pen, *_ = env_p.step(np.array([0.0, 0.5, 0.0], np.float32))
    assert r_pen < r_new  # the optional travel penalty is off by default and lowers the reward when on


@pytest.mark.parametrize("mode", ["relative", "absolute"])
def test_actions_map_onto_the_shell(mode: str) -> None:
    env = _env(action_mode=mode)
    env.reset(seed=2)
    b: ObservationBuilder = env.builder
    rng = np.random.default_rng(0)
    for a in rng.uniform(-1, 1, (50, 3)):
        vp = b.action_to_viewpoint(a)
        assert env.ctx.contains(vp)
        assert np.allclose(b.viewpoint_to_action(vp), a, atol=1e-5)
    lo = b.action_to_viewpoint(np.array([-1, 0, -1]))
    hi = b.action_to_viewpoint(np.array([1, 0, 1]))
    assert lo.r == pytest.approx(env.ctx.r_min) and hi.r == pytest.approx(env.ctx.r_max)
    assert lo.elevation == pytest.approx(math.radians(5)) and hi.elevation == pytest.approx(math.radians(80))


def test_relative_locations_turn_with_the_camera() -> None:
    env = _env()
    env.reset(seed=4)
    b = env.builder
    loc = b.observation()["locations"]
    assert loc[-1, 1] == pytest.approx(0.0)  # the newest view is the azimuth reference
    assert np.allclose(np.diff(loc[:, 1]), math.radians(5) / math.pi, atol=1e-5)
    b2 = ObservationBuilder(env.ctx, 16, "relative")
    for v in list(b.views):  # the same window rotated about the vertical axis: same observation
        b2.push(np.zeros((8, 8, 3), np.uint8), Viewpoint(v.r, v.azimuth + 1.0, v.elevation))
    assert np.allclose(b2.observation()["locations"], loc, atol=1e-5)


def test_mesh_file_scene(tmp_path) -> None:
    import open3d  # a required dependency: missing, the test fails instead of skipping
    mesh = open3d.geometry.TriangleMesh.create_box(6.0, 4.0, 5.0).translate((-3.0, -2.0, 0.0))
    mesh.compute_vertex_normals()
    path = tmp_path / "hut.ply"
    open3d.io.write_triangle_mesh(str(path), mesh)
    env = ViewPlanningEnv(scenes=[str(path)], render_size=(96, 72), frame_size=16)
    obs, info = env.reset(seed=0)
    assert info["scene"] == str(path)
    assert np.all(env.ctx.target_bbox[1] - env.ctx.target_bbox[0] > 3.0)
    obs, r, *_ = env.step(np.zeros(3, np.float32))
    assert env.observation_space.contains(obs) and np.isfinite(r)


def test_surface_reward_pays_for_new_surface_only() -> None:
    env = _env(reward="surface")
    env.reset(seed=1)
    assert env.surface.initial > 0
    _, r_new, *_, info = env.step(np.array([0.0, 0.5, 0.0], np.float32))  # 90° away: another side of the box
    assert info["new_surface_voxels"] > 0 and r_new == pytest.approx(
        100.0 * info["new_surface_voxels"] / env.surface.initial)
    _, r_same, *_, info = env.step(np.array([0.0, 0.0, 0.0], np.float32))  # the same view again
    assert info["new_surface_voxels"] == 0 and r_same == 0.0
    with pytest.raises(ValueError, match="unknown reward"):
        _env(reward="novelty")


def _inspect_env(**kw) -> ViewPlanningEnv:
    return _env(envelope="inspection", reward="coverage", memory=True, termination="budget", **kw)


def test_coverage_reward_is_ground_truth_surface_newly_covered() -> None:
    env = _inspect_env()
    check_env(env, skip_render_check=True)
    _, info = env.reset(seed=1)
    assert 0.0 < info["coverage"] < 0.5  # the initial views see part of the box, closely enough
    b = env.builder
    cur = env.views[-1]
    _, r_same, *_, i_same = env.step(b.viewpoint_to_action(cur))  # the same view again: nothing new, no travel
    assert i_same["new_coverage"] == 0.0 and r_same == pytest.approx(0.0, abs=1e-9)
    close = Viewpoint(0.0, cur.azimuth + math.pi / 4, cur.elevation)  # between two initial views, at the standoff
    _, r_new, *_, i_new = env.step(b.viewpoint_to_action(env.ctx.clamp(close)))
    assert i_new["new_coverage"] > 0 and r_new == pytest.approx(100.0 * i_new["new_coverage"])
    assert i_new["coverage"] == pytest.approx(i_same["coverage"] + i_new["new_coverage"])


def test_surface_samples_respect_occlusion_range_and_incidence() -> None:
    from conventions.camera import Intrinsics, look_at_pose
    from planner.policy.coverage import CoverageRule, SurfaceSamples
    from planner.policy.worlds import BoxWorld

    w = BoxWorld((10.0, 8.0, 8.0))
    target, scene = w.coverage_meshes()
    s = SurfaceSamples(target, scene, 3000, seed=0)
    # the footprint on the ground (a sixth of the box's area) is unreachable: all but a sliver is dropped
    assert len(s) < 2700 and np.mean(s.points[:, 2] < 1e-6) < 0.03
    intr = Intrinsics.from_hfov(64, 48, 70)
    pose = look_at_pose(np.array([30.0, 0.0, 4.0]), np.array([0.0, 0.0, 4.0]))  # facing the +x wall
    vis = s.visible(pose, intr, CoverageRule())
    front = np.abs(s.points[:, 0] - 5.0) < 1e-6
    back = np.abs(s.points[:, 0] + 5.0) < 1e-6
    assert vis[front].mean() > 0.9 and not vis[back].any()  # the far wall is hidden by the box itself
    assert not s.visible(pose, intr, CoverageRule(max_range_m=20.0)).any()  # 25 m away: too far for detail
    # grazing: the ±y walls are seen at ~90° incidence from here and do not count under a 60° rule
    side = np.abs(np.abs(s.points[:, 1]) - 4.0) < 1e-6
    assert not s.visible(pose, intr, CoverageRule(max_incidence_deg=60.0))[side].any()


def test_memory_remembers_views_older_than_the_window_and_budget_ends() -> None:
    env = _inspect_env(budget_views=14)
    obs, _ = env.reset(seed=2)
    first = obs["memory"].copy()
    assert env.observation_space.contains(obs)
    done, n = False, 0
    while not done:  # creep 10° a view: the window's last 5 views forget the start, the memory does not
        obs, _, term, trunc, _ = env.step(np.array([0.0, 10 / 180, 0.0], np.float32))
        n, done = n + 1, term or trunc
    assert term and not trunc and n == 14 - env.envelope.n_initial  # the budget is a true end: it is observed
    assert obs["memory"][-2] == pytest.approx(1.0)  # the budget share is full
    from planner.policy.memory import AZ_BINS, EL_BINS

    visited = obs["memory"][: AZ_BINS * EL_BINS]
    assert (visited > -1).sum() > (first[: AZ_BINS * EL_BINS] > -1).sum()
    # the initial views (spread round the target) are still in the memory though the window lost them
    assert (visited > -1).sum() >= env.envelope.n_initial
