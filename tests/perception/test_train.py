import json
from pathlib import Path

import torch

from perception.data import write_synthetic
from perception.infer import Perceptor, load_weights
from perception.train import CHECKPOINT, METRICS, TrainSpec, train


def _spec(tmp_path, run, **kw):
    tr = write_synthetic(tmp_path / "train", 8, seed=0)
    te = write_synthetic(tmp_path / "test", 3, seed=1)
    base = dict(config="tiny", seed=3, out=tmp_path / run, epochs=2, train_dirs=[tr], test_dirs=[te], batch=4,
                lr=2e-3, log_every=1)
    base.update(kw)
    return TrainSpec(**base)


def quiet(s):
    return None


def test_train_tiny_resume_continues_and_reproduces(tmp_path):
    straight = train(_spec(tmp_path, "a", epochs=2), progress=False, say=quiet)
    assert straight["steps"] == 4 and straight["epochs_done"] == 2
    first = train(_spec(tmp_path, "b", epochs=1), progress=False, say=quiet)
    ck = torch.load(tmp_path / "b" / CHECKPOINT, weights_only=False)
    assert first["steps"] == 2 and ck["epoch"] == 0 and ck["step"] == 2
    n_lines = len((tmp_path / "b" / METRICS).read_text().splitlines())
    with open(tmp_path / "b" / METRICS, "a") as f:  # what a run killed mid-epoch had logged past its checkpoint
        f.write(json.dumps({"epoch": 1, "step": 3, "depth_rmse": 9.9}) + "\n")
    resumed = train(_spec(tmp_path, "b", epochs=2, resume=True), progress=False, say=quiet)
    assert resumed["steps"] == 4 and resumed["epochs_done"] == 2  # continued: 2 more steps, not 4 from scratch
    lines = [json.loads(x) for x in (tmp_path / "b" / METRICS).read_text().splitlines()]
    assert len(lines) > n_lines and lines[-1]["final"]  # appended to, not truncated
    assert sum(1 for x in lines if x.get("epoch_end")) == 2
    steps = [x["step"] for x in lines if "step" in x and not x.get("final")]
    assert steps == sorted(steps) and 9.9 not in [x.get("depth_rmse") for x in lines]  # the killed run's lines went
    assert sum(1 for x in lines if x.get("final")) == 1  # the 1-epoch run's final record is not the run's result
    assert abs(straight["rmse_m"] - resumed["rmse_m"]) < 1e-4  # same seed: split run == straight run
    assert {"rmse_m", "rmse_object_m", "map50"} <= set(resumed)
    assert "scene" in resumed["calibration"] and load_weights(resumed["weights"]).calibration  # fitted and shipped
    p = Perceptor(resumed["weights"], config="tiny", threads=1)
    assert p.model.detection


def test_single_task_twin_trains(tmp_path):
    r = train(_spec(tmp_path, "s", epochs=1, single_task=True), progress=False, say=quiet)
    assert r["single_task"] and "map50" not in r
    assert Path(r["curves"]).name == "curves.png" and Path(r["curves"]).stat().st_size > 5_000
    assert not Perceptor(r["weights"], config="tiny", threads=1, detection=False).model.detection


def test_resume_refuses_when_the_training_data_changed(tmp_path):
    import pytest

    spec = _spec(tmp_path, "c", epochs=1)
    train(spec, progress=False, say=quiet)
    write_synthetic(tmp_path / "train", 8, seed=5)  # the split re-rendered by other code / settings
    with pytest.raises(ValueError, match="training data changed"):
        train(TrainSpec(**{**spec.__dict__, "epochs": 2, "resume": True}), progress=False, say=quiet)
