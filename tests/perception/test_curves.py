import json

import numpy as np
from PIL import Image

from perception.curves import plot_training, read_metrics


def _write(path, rows, cut=False):
    text = "".join(json.dumps(r) + "\n" for r in rows)
    path.write_text(text + ('{"epoch": 9, "ste' if cut else ""))


def test_read_metrics_splits_steps_and_epochs_and_keeps_the_last_of_a_repeated_step(tmp_path):
    p = tmp_path / "metrics.jsonl"
    rows = [{"epoch": 0, "step": s, "depth_rmse": 2.0 - 0.1 * s, "detection": 0.5} for s in (10, 20, 30)]
    rows += [{"epoch": 0, "step": 30, "epoch_end": True, "mean_depth_rmse": 1.8},
             {"epoch": 1, "step": 20, "depth_rmse": 0.123},  # logged again after a resume
             {"final": True, "steps": 30, "rmse_m": 1.0}]
    _write(p, rows, cut=True)
    steps, epochs = read_metrics(p)
    assert [s["step"] for s in steps] == [10, 20, 30] and steps[1]["depth_rmse"] == 0.123
    assert [e["epoch"] for e in epochs] == [0]


def test_plot_training_draws_both_runs(tmp_path):
    for name, det in (("multi", True), ("single", False)):
        rows = []
        for s in range(10, 410, 10):
            r = {"epoch": s // 100, "step": s, "depth_rmse": 3.0 / (1 + s / 100) + 0.05 * np.sin(s)}
            if det:
                r["detection"] = 1.0 / (1 + s / 50)
            rows.append(r)
        rows += [{"epoch": e, "step": 100 * (e + 1), "epoch_end": True, "mean_depth_rmse": 3.0 / (2 + e)}
                 for e in range(4)]
        (tmp_path / name).mkdir()
        _write(tmp_path / name / "metrics.jsonl", rows)
    out = plot_training([("multi-task", tmp_path / "multi" / "metrics.jsonl"),
                         ("single-task", tmp_path / "single" / "metrics.jsonl")], tmp_path / "c" / "curves.png")
    im = np.asarray(Image.open(out).convert("RGB"))
    assert im.shape[1] > im.shape[0] > 300  # two panels side by side
    assert len(np.unique(im.reshape(-1, 3), axis=0)) > 50  # drawn, not blank
