"""`uavscan bench voxel`: VAE reconstruction IoU from selective vs random 10-view sets on unseen variants
(thesis §2.4.3–2.4.4, Table 2.1, Fig. 2.7).

For every test object (variants never seen in training), the SAE scores each of its views by the IoU of its
single-view reconstruction against the ground truth (the thesis's view utility), selective sampling picks 10,
and the VAE reconstructs from them; the random baseline is the VAE on uniformly drawn 10-view sets from the
same pool (averaged over several draws). Full: all test variants; ``--quick``: the first test variant of each
class (same weights; if no weights exist, two tiny quickly-trained models on tiny data).

Options (``--set``): ``weights=DIR`` (default planner/voxel/weights), ``draws=N`` random sets per object,
``threshold=N`` ORB match threshold (default: calibrated here on training objects, never on the test split;
the value stored with the weights at training time is reported beside it),
``min_keypoints=N`` keypoint floor for admission (default: calibrated here on training objects, never on the
test split; ``0`` restores the plain match-count test).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np


def _voxel_picture(grid: np.ndarray, size: int = 96) -> np.ndarray:
    """Shaded oblique rendering of an occupancy grid (the Fig. 2.7 look), grey uint8 size×size."""
    import trimesh

    from conventions.camera import Viewpoint
    from planner.voxel.data import ViewSpec, render_views

    g = np.asarray(grid, bool)
    n = g.shape[0]
    if not g.any():
        return np.zeros((size, size), np.uint8)
    mesh = trimesh.voxel.VoxelGrid(g).as_boxes()
    mesh.apply_scale(1.0 / n)
    # a fixed camera for every picture so shapes compare; framed on the grid cube, not on the shape
    centre = np.array([0.5, 0.5, 0.3])
    spec = ViewSpec(Viewpoint(2.4, math.radians(225), math.radians(30)), 40.0, tuple(centre), False)
    # render_views centres on the mesh bounds: two tiny corner triangles pin those to the grid box
    pad = trimesh.Trimesh(vertices=np.array([[0, 0, 0], [0, 0, 1e-6], [1e-6, 0, 0],
                                             [1, 1, 0.6], [1, 1, 0.6 - 1e-6], [1 - 1e-6, 1, 0.6]]),
                          faces=np.array([[0, 1, 2], [3, 4, 5]]))
    mesh = trimesh.util.concatenate([mesh, pad])
    light = np.array([-0.4, -0.8, 0.9])
    return render_views(mesh, [spec], light, size=size)[0]


def _figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(rows), 5, figsize=(12, 2.5 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1, 1, 2.2, 2.2]})
    for r, row in enumerate(rows):
        panels = [(row["gt"], "ground truth"), (row["sel"], f"selective IoU {row['iou_sel']:.2f}"),
                  (row["rnd"], f"random IoU {row['iou_rnd']:.2f}"),
                  (row["sel_views"], "selective views (utility order)"), (row["rnd_views"], "random views")]
        for c, (img, title) in enumerate(panels):
            ax = axes[r, c]
            ax.imshow(img, cmap="gray", vmin=0, vmax=255)
            ax.set_title(title if c else f"{row['label']}: {title}", fontsize=8)
            ax.axis("off")
    fig.suptitle("VAE reconstructions from selective vs random 10-view sets (unseen variants)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _strip(views: np.ndarray) -> np.ndarray:
    top, bottom = np.concatenate(list(views[:5]), 1), np.concatenate(list(views[5:10]), 1)
    return np.concatenate([top, bottom], 0)


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    import torch
    from rich.progress import Progress

    from planner.voxel.data import build, downsample
    from planner.voxel.models import iou
    from planner.voxel.selective import (
        calibrate_min_keypoints,
        calibrate_threshold,
        orb_descriptors,
        pair_match_counts,
        random_sample,
        selective_sample,
    )
    from planner.voxel.train import WEIGHTS_DIR, data_config, load_weights, predict
    from planner.voxel.train import run as train_run

    if meshes:
        raise ValueError("the voxel benchmark runs on its own object classes; --mesh is not supported")
    torch.set_num_threads(min(2, torch.get_num_threads()))
    wdir = Path(options.get("weights", WEIGHTS_DIR))
    trained_here = False
    if not (wdir / "sae.pt").exists() or not (wdir / "vae.pt").exists():
        if not quick:
            raise FileNotFoundError(f"no trained weights in {wdir}: run `uavscan train voxel` first")
        wdir = out_dir / "quick_weights"
        train_run(["sae", "vae"], 0, wdir, quick=True, progress=False, cache_dir=out_dir / "cache")
        trained_here = True
    sae, sae_meta = load_weights(wdir / "sae.pt")
    vae, vae_meta = load_weights(wdir / "vae.pt")
    dcfg = data_config(vae_meta["data"])
    if quick and not trained_here:
        dcfg = replace(dcfg, test_variants=1)  # the first unseen variant of each class
    cache = Path(options["cache"]) if "cache" in options else (out_dir / "cache" if trained_here else None)
    test = build(dcfg, cache, progress=True, splits=("test",))["test"]
    # both calibrations on the training split only; --quick uses the first training variant of each class
    need_train = "min_keypoints" not in options or "threshold" not in options
    if need_train:
        tcfg = replace(dcfg, train_variants=1) if quick and not trained_here else dcfg
        train = build(tcfg, cache, progress=True, splits=("train",))["train"]
        cal = np.random.default_rng(0).choice(len(train), min(len(train), 60), replace=False)
    orb_auc = None
    if "threshold" in options:
        threshold, threshold_source = int(options["threshold"]), "option"
    else:
        threshold = calibrate_threshold(list(train.views[cal]), list(train.viewpoints[cal][:, :, 1]),
                                        list(train.outlier[cal]))
        threshold_source = f"train split, {len(cal)} objects (5 % false rejection of views > 90° apart)"
        same, other = pair_match_counts(list(train.views[cal]), list(train.viewpoints[cal][:, :, 1]),
                                        list(train.outlier[cal]))
        if same and other:
            from sklearn.metrics import roc_auc_score

            # how well the match count tells a view < 30° from an admitted one from a view > 90° away
            orb_auc = round(float(roc_auc_score([1] * len(same) + [0] * len(other), same + other)), 3)
    if "min_keypoints" in options:
        min_kp, min_kp_source = int(options["min_keypoints"]), "option"
    else:
        min_kp = calibrate_min_keypoints(list(train.views[cal]), list(train.outlier[cal]))
        min_kp_source = f"train split, {len(cal)} objects"
    draws = int(options.get("draws", 2 if quick else 5))
    rng = np.random.default_rng(int(options.get("seed", 0)))

    per_obj: list[dict] = []
    pictures: dict[str, dict] = {}
    firsts = [int(np.flatnonzero(test.labels == c)[0]) for c in dict.fromkeys(test.labels.tolist())]
    picture_idx = set(firsts[::2][: 3 if quick else 6])  # the first variant of every other class
    with Progress(transient=True) as bar:
        task = bar.add_task("voxel bench", total=len(test))
        for i in range(len(test)):
            views, gt = test.views[i], downsample(test.grids[i], vae_meta["grid"])
            util = np.asarray(iou(predict(sae, views), np.broadcast_to(gt, (len(views),) + gt.shape),
                                  sae_meta["theta"]))
            des = [orb_descriptors(v) for v in views]
            sel = selective_sample(views, util, 10, threshold, descriptors=des, min_keypoints=min_kp)
            rnd_sets = [random_sample(len(views), 10, rng) for _ in range(draws)]
            # ablation: the 10 best views by utility with no ORB test, to show what the test itself adds
            top = [int(j) for j in np.argsort(-util, kind="stable")[:10]]
            batch = np.stack([views[sel.indices], views[top]] + [views[s] for s in rnd_sets])
            prob = predict(vae, batch)
            ious = np.asarray(iou(prob, np.broadcast_to(gt, (len(batch),) + gt.shape), vae_meta["theta"]))
            label = str(test.labels[i])
            per_obj.append({"label": label, "sel": float(ious[0]), "top": float(ious[1]),
                            "rnd": float(np.mean(ious[2:])),
                            "filled": sel.filled, "out_sel": float(test.outlier[i][sel.indices].mean()),
                            "out_rnd": float(np.mean([test.outlier[i][s].mean() for s in rnd_sets])),
                            "sae_iou": float(util.mean()), "featureless": sel.featureless})
            if i in picture_idx:
                th = vae_meta["theta"]
                pictures[label] = {"label": label, "gt": _voxel_picture(gt), "sel": _voxel_picture(prob[0] > th),
                                   "rnd": _voxel_picture(prob[2] > th), "iou_sel": float(ious[0]),
                                   "iou_rnd": float(ious[2]), "sel_views": _strip(views[sel.indices]),
                                   "rnd_views": _strip(views[rnd_sets[0]])}
            bar.advance(task)

    labels = sorted({o["label"] for o in per_obj})
    classes = {c: {"iou_selective": round(float(np.mean([o["sel"] for o in per_obj if o["label"] == c])), 4),
                   "iou_random": round(float(np.mean([o["rnd"] for o in per_obj if o["label"] == c])), 4)}
               for c in labels}
    gain = np.array([o["sel"] - o["rnd"] for o in per_obj])
    png = out_dir / ("voxel_quick.png" if quick else "voxel.png")
    _figure(list(pictures.values()), png)
    return {
        "iou_selective": round(float(np.mean([o["sel"] for o in per_obj])), 4),
        "iou_random": round(float(np.mean([o["rnd"] for o in per_obj])), 4),
        "iou_utility_top10": round(float(np.mean([o["top"] for o in per_obj])), 4),
        "classes": classes,
        "classes_selective_better": sum(v["iou_selective"] > v["iou_random"] for v in classes.values()),
        "objects": len(per_obj),
        "objects_selective_better": sum(o["sel"] > o["rnd"] for o in per_obj),
        # paired per-object difference selective − random and its standard error: is the gap beyond noise?
        "gain_mean": round(float(np.mean(gain)), 4),
        "gain_sem": round(float(np.std(gain, ddof=1) / np.sqrt(len(gain))) if len(gain) > 1 else 0.0, 4),
        # selective − utility top-10 (same utility, no ORB test): what the ORB test itself adds
        "gain_vs_top10_mean": round(float(np.mean([o["sel"] - o["top"] for o in per_obj])), 4),
        "gain_vs_top10_sem": round(float(np.std([o["sel"] - o["top"] for o in per_obj], ddof=1)
                                         / np.sqrt(len(per_obj))) if len(per_obj) > 1 else 0.0, 4),
        "random_draws": draws,
        "orb_threshold": threshold,
        "orb_threshold_source": threshold_source,
        "orb_threshold_at_training": vae_meta["orb_threshold"],
        "orb_same_vs_other_side_auc": orb_auc,
        "min_keypoints": min_kp,
        "min_keypoints_source": min_kp_source,
        "featureless_refused": sum(o["featureless"] for o in per_obj),
        "theta": vae_meta["theta"],
        "sets_filled": sum(o["filled"] for o in per_obj),
        "outlier_share_selective": round(float(np.mean([o["out_sel"] for o in per_obj])), 4),
        "outlier_share_random": round(float(np.mean([o["out_rnd"] for o in per_obj])), 4),
        "sae_iou_mean": round(float(np.mean([o["sae_iou"] for o in per_obj])), 4),
        "weights": "quick-trained tiny models (no committed weights found)" if trained_here else str(wdir),
        "png": str(png),
    }
