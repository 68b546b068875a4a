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
    open3d = pytest.importorskip("open3d")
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
        _env(reward="coverage")
