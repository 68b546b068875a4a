"""The §4.3.3 networks, their SB3 SAC wiring, training entry and the shipped policies' inference."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch

from conventions.camera import Intrinsics, viewpoint_pose
from planner.base import Observation, PlanContext, make_planner
from planner.env import BoxWorld, box_world_factory
from planner.policy.networks import ActorEncoder, ConvLSTM, CriticFrameEncoder, QHead


def test_network_shapes() -> None:
    torch.manual_seed(0)
    frames, loc = torch.rand(3, 5, 32, 32), torch.rand(3, 5, 3) * 2 - 1
    assert ConvLSTM(1, 4, 3)(frames.unsqueeze(2)).shape == (3, 4, 32, 32)
    assert ActorEncoder(32)(frames, loc).shape == (3, 128)
    code = CriticFrameEncoder(5, 32)(frames)
    assert code.shape == (3, 128)
    assert QHead(18)(code, torch.rand(3, 18)).shape == (3, 1)
    # the ConvLSTM keeps memory: the last state depends on earlier frames, not only the newest
    f2 = frames.clone()
    f2[:, 0] = 0.0
    enc = ConvLSTM(1, 4, 3)
    assert not torch.allclose(enc(frames.unsqueeze(2)), enc(f2.unsqueeze(2)))


def test_sb3_sac_learns_a_few_steps(tmp_path) -> None:
    from stable_baselines3 import SAC

    from planner.policy.sb3 import TABLE_4_1, BranchCritic, ThesisSACPolicy
    from planner.train_policy import TrainSpec, make_env

    torch.set_num_threads(1)
    spec = TrainSpec(scenes=["box"], frame_size=16, render_size=(96, 72), out=tmp_path)
    env = make_env(spec, world_factory=box_world_factory)
    hp = {**TABLE_4_1, "buffer_size": 200}
    model = SAC(ThesisSACPolicy, env, learning_starts=8, seed=0, device="cpu", **hp)
    assert isinstance(model.policy.critic, BranchCritic) and model.batch_size == 8 and model.tau == 0.01
    assert model.target_update_interval == 20 and model.gamma == 0.99 and float(model.ent_coef) == 0.2
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(24)
    after = model.policy.state_dict()
    changed = [k for k in before if before[k].dtype.is_floating_point and not torch.equal(before[k], after[k])]
    assert any(k.startswith("actor.features_extractor.net.convlstm") for k in changed)
    assert any(k.startswith("critic.qf1") for k in changed)
    obs, _ = env.reset(seed=0)
    a, _ = model.predict(obs, deterministic=True)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1.0)


def test_train_command_checkpoints_and_resumes(tmp_path) -> None:
    from planner.train_policy import TrainSpec, train

    spec = TrainSpec(scenes=["box"], frame_size=16, render_size=(96, 72), out=tmp_path, steps=24,
                     learning_starts=8, checkpoint_every=10)
    r1 = train(spec, progress=False, world_factory=box_world_factory)
    assert r1["steps"] == 24 and (tmp_path / "ckpt" / "model.zip").exists() and (tmp_path / "progress.csv").exists()
    meta = json.loads((tmp_path / "policy.json").read_text())
    assert meta["env"]["frame_size"] == 16 and meta["steps"] == 24
    spec.steps, spec.resume = 34, True
    r2 = train(spec, progress=False, world_factory=box_world_factory)
    assert r2["steps"] == 34  # continued from 24, did not restart
    # the saved actor drives the SAC planner
    ctx = PlanContext.from_bbox(np.array([[-5, -4, 0], [5, 4, 8.0]]), Intrinsics.from_hfov(96, 72, 70))
    p = make_planner("sac", ctx, seed=0, weights=str(tmp_path))
    world = BoxWorld(intrinsics=ctx.intrinsics)
    for v in p.initial_views():
        pose = viewpoint_pose(ctx.center, v)
        rgb, d = world.render(pose)
        p.observe(Observation(rgb, d, pose, v))
    assert ctx.contains(p.next_view())


@pytest.mark.parametrize("weights", ["mixed", "tavern"])
def test_shipped_policy_inference(weights: str) -> None:
    ctx = PlanContext.from_bbox(np.array([[-5, -4, 0], [5, 4, 8.0]]), budget_views=15)
    world = BoxWorld(intrinsics=ctx.intrinsics)
    p = make_planner("sac", ctx, seed=1, weights=weights)
    views = p.initial_views()
    assert len(views) == 5
    times = []
    # CPU time of this process, not wall-clock: under `pytest -n 2` on a shared machine the wall clock
    # measures the neighbours; the CPU a decision costs does not depend on them
    clock = time.process_time

    def see(v):
        pose = viewpoint_pose(ctx.center, v)
        rgb, d = world.render(pose)
        t = clock()
        p.observe(Observation(rgb, d, pose, v))
        return clock() - t

    for v in views:
        see(v)
    blob = None
    while True:
        t = clock()
        v = p.next_view()
        dt = clock() - t
        if v is None:
            break
        times.append(dt + see(v))
        views.append(v)
        if len(views) == 6:
            blob = p.state_bytes()
    assert 6 <= len(views) <= 15 and all(ctx.contains(v) for v in views)
    assert np.median(times) < 0.1  # the bar: next viewpoint in ≤ 100 ms of CPU
    q = type(p).from_state(blob)
    assert q.issued == views[:6]
    # the restored planner continues the same mission (or ends it the same way)
    assert q.next_view() == (views[6] if len(views) > 6 else None)


def test_memory_policy_trains_on_coverage_and_flies_with_its_history(tmp_path) -> None:
    from conventions.envelope import INSPECTION
    from planner.policy.memory import MEMORY_DIM
    from planner.train_policy import TrainSpec, train

    spec = TrainSpec(scenes=["box"], frame_size=16, render_size=(48, 36), out=tmp_path, steps=16, learning_starts=8,
                     checkpoint_every=100, envelope="inspection", reward="coverage", memory=True,
                     termination="budget", samples=400)
    train(spec, progress=False, world_factory=box_world_factory)
    meta = json.loads((tmp_path / "policy.json").read_text())
    assert meta["env"]["memory"] and meta["env"]["envelope"]["mode"] == "inspection"
    ctx = PlanContext.from_bbox(np.array([[-5, -4, 0], [5, 4, 8.0]]), Intrinsics.from_hfov(48, 36, 70),
                                envelope=INSPECTION)
    p = make_planner("sac", ctx, seed=0, weights=str(tmp_path))
    assert p.envelope_note is None and p.memory
    world = BoxWorld(intrinsics=ctx.intrinsics)

    def see(planner, v):
        pose = ctx.pose(v)
        rgb, d = world.render(pose)
        planner.observe(Observation(rgb, d, pose, v))

    for v in p.initial_views():
        see(p, v)
    for _ in range(4):
        see(p, p.next_view())
    obs = p.builder.observation()
    assert obs["memory"].shape == (MEMORY_DIM,)
    # the memory spans every view flown, beyond the 5-view window, and survives a restart
    assert len(p.builder.history) == len(p.issued) > len(p.builder.views)
    q = type(p).from_state(p.state_bytes())
    assert np.allclose(q.builder.observation()["memory"], obs["memory"])
    assert q.next_view() == p.next_view()
