"""planner.policy.checkpoint: a checkpoint interrupted while it is written leaves the previous one whole."""

import gymnasium as gym
import pytest
from stable_baselines3 import SAC

from planner.policy.checkpoint import save_checkpoint, write_atomic


def test_write_atomic_replaces_the_file_whole_or_not_at_all(tmp_path):
    p = tmp_path / "f.bin"
    write_atomic(p, lambda f: f.write(b"old"))
    assert p.read_bytes() == b"old"

    def stopped(f):
        f.write(b"half of the new")
        raise KeyboardInterrupt  # the run is stopped in the middle of the write

    with pytest.raises(KeyboardInterrupt):
        write_atomic(p, stopped)
    assert p.read_bytes() == b"old"
    assert [x.name for x in tmp_path.iterdir()] == ["f.bin"]  # no part left behind
    write_atomic(p, lambda f: f.write(b"new"))
    assert p.read_bytes() == b"new"


def test_a_run_stopped_while_checkpointing_resumes_from_the_last_whole_checkpoint(tmp_path):
    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), buffer_size=500, learning_starts=10, batch_size=16, seed=0,
                device="cpu")
    model.learn(40)
    save_checkpoint(model, tmp_path)
    model.learn(30, reset_num_timesteps=False)

    def stopped(f):  # the process is stopped once the buffer is partly written
        f.write(b"\x80\x04partial")
        raise KeyboardInterrupt

    model.save_replay_buffer = stopped
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(model, tmp_path)
    resumed = SAC.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"), device="cpu")
    resumed.load_replay_buffer(tmp_path / "replay.pkl")
    assert resumed.num_timesteps == 40 and resumed.replay_buffer.size() == 40
    resumed.learn(10, reset_num_timesteps=False)
    assert resumed.num_timesteps == 50
