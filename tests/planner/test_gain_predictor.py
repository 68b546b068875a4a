"""The gain predictor (planner.policy.gain_predictor): its samples, its fit, its unrolling onto the grid, and a
policy that reads it — trained, resumed, loaded and flown."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner import setcover_env as sc
from planner.benchmarks import setcover as bench
from planner.policy import gain_predictor as gp

SAMPLES = 384


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=tmp_path_factory.mktemp("setcover"))


@pytest.fixture(scope="module")
def samples(world):
    return gp.rollout_samples([world], seed=0, eps=(0.0, 0.5))


def test_samples_are_the_actors_inputs_and_the_critics_truth(world, samples):
    n = 2 * len(sc.EVAL_START_COLUMNS) * (world.budget - 1)  # two ε, three starts, a decision per view after the first
    assert samples["maps"].shape == (n, sc.N_MAP_CHANNELS, sc.GRID_E, sc.GRID_A)
    assert samples["state"].shape == (n, sc.STATE_DIM)
    assert samples["truth"].shape == (n, sc.N_TRUTH_CHANNELS, sc.GRID_E, sc.GRID_A)
    assert float(samples["truth"].max()) > 0.0  # some cell gains surface that is not known yet


def test_the_fit_beats_the_mean_and_is_seeded(world, samples):
    net, info = gp.fit_predictor(samples, epochs=80, seed=0, hidden=64, say=lambda _s: None)
    assert info["val_r2"] > 0.1 and info["samples"] == len(samples["maps"])
    assert not any(p.requires_grad for p in net.parameters())  # frozen: the actor's SAC updates leave it alone
    again, info2 = gp.fit_predictor(samples, epochs=80, seed=0, hidden=64, say=lambda _s: None)
    assert info2["val_mse"] == info["val_mse"]
    # the headroom weighs the rule on half the prediction beside the others, on the same missions
    h = bench.headroom([world], k=2, predictor=net)
    assert h["greedy_predicted"]["ci95"][0] <= h["greedy_predicted"]["minus_greedy"] <= h["greedy_predicted"]["ci95"][1]
    assert "greedy_predicted" not in bench.headroom([world], k=2)
    with pytest.raises(ValueError, match="too few"):
        gp.fit_predictor({k: v[:5] for k, v in samples.items()}, epochs=1)


class _Truth(torch.nn.Module):
    """A predictor that returns the batch's own truth channels (set before each call): the unrolling's check."""

    truth: torch.Tensor

    def predict(self, maps: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.truth


def test_predicted_gain_unrolls_onto_the_grid_cells_the_true_gain_counts(world):
    b = sc.SetCoverBatch([world], 3, 0, aim=True, nudge=True)
    for i, az in enumerate((0, 7, 20)):  # the maps are rolled by each mission's own azimuth column
        b.reset(i, world=0, init_az=az)
    b.step(sc.greedy_actions(b))
    o = b.observe()
    perfect = _Truth()
    perfect.truth = torch.as_tensor(o["truth"])
    got = gp.predicted_gain(perfect, b)
    true = b.scores()[2].astype(np.float64)
    unclipped = true / b.pool_nref[b.wid][:, None] * 10.0 < 1.0  # the truth channels stop at 10 % of the surface
    assert unclipped.mean() > 0.9
    assert np.allclose(got[unclipped], true[unclipped], atol=1e-3 * world.n_ref)
    # greedy on the truth itself is then the mixed rule with mix 1: it picks a cell of the best true gain
    cells = sc.greedy_cells(b, travel_weight=0.0, score=got)
    assert np.allclose(true[np.arange(3), cells], np.where(b.flown_mask, -1, true).max(1))


def test_a_policy_reading_the_predictor_trains_resumes_and_flies(world, tmp_path):
    from stable_baselines3 import SAC

    from planner.planners.sac import SACPlanner
    from planner.policy.setcover_sb3 import SetCoverSpec, evaluate_policy, load_setcover_actor, train_setcover

    spec = SetCoverSpec(steps=192, out=tmp_path / "g", n_envs=8, learning_starts=96, batch_size=32,
                        checkpoint_every=192, eval_every=0, seed=0, demo_episodes=1, bc_updates=10, aim=True,
                        nudge=True, gain_predictor=True, predictor_epochs=2)
    train_setcover(spec, [world], say=lambda _s: None)
    assert (tmp_path / "g" / "gain_predictor.json").is_file()
    model = SAC.load(tmp_path / "g" / "ckpt" / "model.zip", device="cpu")
    fitted = model.policy.actor.features_extractor.predictor.state_dict()
    assert model.policy.critic.features_extractor.predictor is None  # the asymmetric critic sees the truth
    spec.steps, spec.resume = 288, True  # a resume keeps the predictor it was trained with: no refit
    train_setcover(spec, [world], say=lambda _s: None)
    resumed = SAC.load(tmp_path / "g" / "ckpt" / "model.zip", device="cpu").policy.actor.features_extractor
    assert all(torch.equal(fitted[k], v) for k, v in resumed.predictor.state_dict().items())
    policy, meta = load_setcover_actor(tmp_path / "g")
    assert meta["env"]["gain_predictor"] is True
    assert all(torch.equal(fitted[k], v) for k, v in policy.actor.features_extractor.predictor.state_dict().items())
    assert 0.0 <= evaluate_policy(policy, [world], aim=True, nudge=True)["coverage"] <= 1.0
    from planner.benchmarks.missions import Sensor, fly

    scene, ctx, cov = bench.scene_and_coverage("cluster", 5000, n_samples=SAMPLES)
    ctx.budget_views = 3
    assert SACPlanner(ctx, seed=0, weights=str(tmp_path / "g")).policy.actor.features_extractor.predictor is not None
    r = fly("sac", ctx, Sensor(scene, ctx.intrinsics, "dense", 0, cov, 0.0), seed=0,
            options={"weights": str(tmp_path / "g")})
    assert len(r["views"]) == 3 and all(ctx.contains(v) for v in r["views"])
    # snap_mix: the snap weighs the predicted true gain; refused without a predictor or outside [0, 1]
    mixed = fly("sac", ctx, Sensor(scene, ctx.intrinsics, "dense", 0, cov, 0.0), seed=0,
                options={"weights": str(tmp_path / "g"), "snap": 2, "snap_mix": 0.5})
    assert len(mixed["views"]) == 3 and all(ctx.contains(v) for v in mixed["views"])
    with pytest.raises(ValueError, match="snap_mix"):
        SACPlanner(ctx, seed=0, weights=str(tmp_path / "g"), snap_mix=1.5)
    plain = tmp_path / "plain"
    train_setcover(SetCoverSpec(steps=96, out=plain, n_envs=8, learning_starts=48, batch_size=16,
                                checkpoint_every=96, eval_every=0, seed=0, demo_episodes=0, bc_updates=0),
                   [world], say=lambda _s: None)
    with pytest.raises(ValueError, match="gain predictor"):
        SACPlanner(ctx, seed=0, weights=str(plain), snap_mix=0.5)


def test_the_flown_snap_score_mixes_the_prediction_and_the_rule_in_one_unit():
    class Flat(torch.nn.Module):
        def predict(self, maps: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
            return torch.full((len(maps), sc.N_TRUTH_CHANNELS, sc.GRID_E, sc.GRID_A), 0.5)

    rng = np.random.default_rng(0)
    scores = sc.GridScores(rng.uniform(0, 50, sc.GRID), rng.uniform(0, 0.1, sc.GRID), 400.0, 0.2, 900.0)
    obs = {"maps": np.zeros((sc.N_MAP_CHANNELS, sc.GRID_E, sc.GRID_A), np.float16),
           "state": np.zeros(sc.STATE_DIM, np.float32)}
    got = gp.flight_snap_score(Flat(), obs, scores, 5, 0.25)
    # 0.5 in the truth channels is 5 % of the surface one prior share stands for (900 voxels): 45
    assert np.allclose(got, 0.25 * 45.0 + 0.75 * scores.snap_score())
