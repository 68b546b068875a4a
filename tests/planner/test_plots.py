"""Planner figures that the docs show: each writes a readable picture of the data it is given."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from planner.plots import training_curve_png


def _curve(path: Path, rows: list[tuple]) -> Path:
    path.write_text("steps,wall_s,ep_return,ep_coverage,eval_coverage,eval_path_m\n"
                    + "".join(",".join("" if v is None else str(v) for v in r) + "\n" for r in rows))
    return path


def test_training_curve_png_draws_a_run_and_its_baseline(tmp_path):
    import matplotlib.image as mpimg

    run = _curve(tmp_path / "a.csv", [(10000, 20, 4.0, 0.5, None, None), (50000, 90, 4.4, 0.55, 0.30, 108.0),
                                      (100000, 180, 4.6, 0.58, 0.33, 115.0)])
    base = _curve(tmp_path / "b.csv", [(50000, 245, 3.0, 0.43, 0.19, 84.0), (100000, 533, 3.4, 0.45, 0.26, 94.0)])
    out = training_curve_png(tmp_path / "c.png", run, "t", base, "before")
    img = mpimg.imread(out)
    assert img.shape[0] > 200 and img.shape[1] > 400
    assert np.ptp(img[..., :3]) > 0.5  # lines drawn, not a blank canvas
