"""The flown model's gain-map noise in the set-cover env (setcover_env.GainNoise) and its measurement
(planner.benchmarks.gain_noise, `uavscan bench gain-noise`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import setcover_env as sc
from planner.benchmarks import gain_noise as gn
from planner.benchmarks import setcover as bench

SAMPLES = 384
NOISE = sc.GainNoise(sigma=0.5, persist=0.6, p_spurious=0.1, spurious_mean=0.3, p_miss=0.15)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("setcover")


@pytest.fixture(scope="module")
def world(cache):
    return bench.load_world("cluster", 5000, n_samples=SAMPLES, cache_dir=cache)


def _rollout(world, noise, steps=8, seed=3):
    b = sc.SetCoverBatch([world] * 4, 4, seed=seed, aim=True, nudge=True, noise=noise)
    for i in range(b.n):
        b.reset(i, world=i, init_az=9 * i)
    rng = np.random.default_rng(0)
    obs, rewards, clean = [], [], []
    for _ in range(steps):
        o = b.observe()
        obs.append({k: v.copy() for k, v in o.items()})
        clean.append(b.clean_gain.copy())
        rewards.append(b.step(rng.uniform(-1, 1, (b.n, 3)).astype(np.float32))[0])
    return obs, np.array(rewards), clean


def test_noise_off_is_the_clean_env(world):
    a, ra, _ = _rollout(world, None)
    b, rb, _ = _rollout(world, sc.GainNoise())
    assert np.array_equal(ra, rb)
    assert all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)


def test_noise_changes_the_actors_maps_not_the_truth_nor_the_reward(world):
    a, ra, _ = _rollout(world, None)
    b, rb, _ = _rollout(world, NOISE)
    assert np.array_equal(ra, rb)  # the same actions cover the same samples: the reward is ground truth
    assert all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in ("truth", "truth_state"))
    assert not all(np.array_equal(x["maps"], y["maps"]) for x, y in zip(a, b, strict=True))


def test_calibration_recovers_the_noise_the_env_was_given(world):
    """The env's noisy maps fitted as flight-vs-env maps are, then calibrated from that fit alone: the noise
    comes back (the fit alone reads it through its own lens: rounded counts, gains under the positive share)."""
    runs = gn.simulate([world] * 12, NOISE)
    f = gn.fit(runs)
    assert 0 < f["sigma"] <= NOISE.sigma + 0.05 and f["p_miss"] >= NOISE.p_miss - 0.02
    assert f["rank_corr_env_true"] > f["rank_corr_flight_true"]
    noise, sim = gn.calibrate(f, [world] * 12, rounds=10, seed=11)
    assert abs(noise.sigma - NOISE.sigma) < 0.15 and abs(noise.persist - NOISE.persist) < 0.15
    assert abs(noise.p_miss - NOISE.p_miss) < 0.06 and abs(noise.p_spurious - NOISE.p_spurious) < 0.04
    assert abs(noise.spurious_mean - NOISE.spurious_mean) < 0.1
    assert abs(sim["flight_best_true_share"] - f["flight_best_true_share"]) < 0.08
    assert abs(sim["p_spurious"] - f["p_spurious"]) < 0.03 and abs(sim["p_miss"] - f["p_miss"]) < 0.04
    exact = gn.fit([{**r, "flight": r["env"]} for r in runs])
    assert exact["sigma"] == exact["p_miss"] == exact["p_spurious"] == exact["sigma_late"] == 0


def test_noise_that_grows_over_the_mission_is_fitted_per_half(world):
    growing = sc.GainNoise(sigma=0.3, persist=0.5, sigma_late=0.9, p_spurious=0.05, p_spurious_late=0.3,
                           spurious_mean=0.2)
    assert growing.at("sigma", np.array([0.25, 0.75])).tolist() == pytest.approx([0.3, 0.9])
    assert growing.at("sigma", np.array([0.0]))[0] == pytest.approx(0.0) and growing.at("p_spurious", 5.0) == 1.0
    f = gn.fit(gn.simulate([world] * 12, growing))
    assert f["sigma"] < f["sigma_late"] and f["p_spurious"] < f["p_spurious_late"]
    # calibrated from that fit alone, the env's maps fit alike in each half in what a decision reads
    noise, sim = gn.calibrate(f, [world] * 12, rounds=10, seed=11)
    assert noise.sigma_late is not None and noise.p_spurious < noise.p_spurious_late
    for ph in ("", "_late"):
        assert abs(sim["flight_best_true_share" + ph] - f["flight_best_true_share" + ph]) < 0.15
        assert abs(sim["p_spurious" + ph] - f["p_spurious" + ph]) < 0.06


def test_gain_noise_round_trips_and_checks_its_fields():
    assert sc.GainNoise.from_dict({**NOISE.to_dict(), "bench": "gain-noise", "decisions": 3}) == NOISE
    assert sc.GainNoise().off and not NOISE.off
    with pytest.raises(ValueError, match="p_miss"):
        sc.GainNoise(p_miss=1.5)
    from planner.policy.setcover_sb3 import SetCoverSpec

    assert SetCoverSpec(gain_noise=NOISE.to_dict()).env_config()["gain_noise"] == NOISE.to_dict()
    assert SetCoverSpec().env_config()["gain_noise"] == sc.GainNoise().to_dict()


def test_measured_on_a_flown_mission(world, cache):
    """A flown set-cover sac mission on a training world: the env's maps for its states are the flight's own
    state's (the reference the mission has covered is the env's covered bits), one per decision."""
    r = gn.measure_world("cluster", 5000, views=7, cache_dir=cache, n_samples=SAMPLES)
    assert r["flight"].shape == r["env"].shape == r["true"].shape and r["flight"].shape[1] == sc.GRID
    assert 1 <= len(r["flight"]) <= 7
    assert (r["env"] <= r["true"]).all()  # the env's gain counts known surface, a part of the reference
    f = gn.fit([r])
    assert f["decisions"] == len(r["flight"]) and f["pairs"] > 0 and f["sigma"] > 0


def test_train_refuses_a_bad_noise_file(tmp_path):
    bad = tmp_path / "noise.json"
    bad.write_text(json.dumps({"sigma": 0.3, "p_miss": 2.0}))
    p = subprocess.run([sys.executable, "-m", "service.cli", "train", "policy", "--env", "setcover", "--gain-noise",
                        str(bad), "--out", str(tmp_path / "p")], capture_output=True, text=True, timeout=120,
                       cwd=Path(__file__).resolve().parents[2])
    assert p.returncode == 2 and "gain noise" in p.stderr and not (tmp_path / "p").exists()


def test_bench_gain_noise_writes_the_noise_train_reads(tmp_path):
    """`uavscan bench gain-noise` on one training world: its JSON is a GainNoise file for `train policy
    --gain-noise`; a benchmark seed is refused."""
    root = Path(__file__).resolve().parents[2]
    base = [sys.executable, "-m", "service.cli", "bench", "gain-noise", "--set", "families=cluster",
            "--set", "views=4", "--set", f"cache_dir={tmp_path / 'cache'}", "--artifacts", str(tmp_path / "a")]
    subprocess.run(base + ["--out", str(tmp_path / "r.json")], check=True, capture_output=True, timeout=300, cwd=root)
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["worlds"] == ["cluster#5000"] and 1 <= r["measured"]["decisions"] <= 4 and r["sigma_late"] is None
    assert all(0.0 < r["final_coverage"][k] <= 1.0 for k in ("flight", "env_clean", "env_noisy"))
    noise = sc.GainNoise.from_dict(json.loads((tmp_path / "a" / "gain-noise" / "gain_noise.json").read_text()))
    assert noise.sigma == r["sigma"] and not noise.off
    p = subprocess.run(base + ["--set", "seeds=1007"], capture_output=True, text=True, timeout=120, cwd=root)
    assert p.returncode == 2 and "training worlds" in p.stderr and "Traceback" not in p.stderr
