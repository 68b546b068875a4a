"""PNG panel of one frame: RGB, sparse input, completed depth, ground truth, error, uncertainty, boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from conventions.frames import CLASS_NAMES, Frame


def render_panel(frame: Frame, pred, out: Path, title: str = "", ipbasic: np.ndarray | None = None) -> Path:
    """``pred`` is a perception.infer.Prediction; ``ipbasic`` an optional classical completion shown beside it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as patches
    import matplotlib.pyplot as plt
    from scipy import ndimage

    gt = frame.depth
    sparse = frame.sparse_depth if frame.sparse_depth is not None else np.zeros(frame.rgb.shape[:2], np.float32)
    ref = gt if gt is not None and (gt > 0).any() else pred.depth
    vmax = float(np.percentile(ref[ref > 0], 99)) if (ref > 0).any() else 1.0
    vmin = float(np.percentile(ref[ref > 0], 1)) if (ref > 0).any() else 0.0
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.4))
    ax = axes.ravel()

    def show(i: int, img, name: str, **kw) -> None:
        im = ax[i].imshow(img, **kw)
        ax[i].set_title(name, fontsize=10)
        ax[i].axis("off")
        if img.ndim == 2:
            fig.colorbar(im, ax=ax[i], fraction=0.035, pad=0.02)

    depth_kw = {"cmap": "turbo_r", "vmin": vmin, "vmax": vmax}
    show(0, frame.rgb, "RGB")
    # samples are single pixels: grow each to a 3×3 dot so the sparse input is visible at print size
    dots = ndimage.grey_dilation(sparse, size=3)
    show(1, np.ma.masked_where(dots <= 0, dots), f"sparse input ({(sparse > 0).mean():.2%})", **depth_kw)
    show(2, np.ma.masked_where(pred.depth <= 0, pred.depth), "completed depth", **depth_kw)
    if gt is not None:
        show(3, np.ma.masked_where(gt <= 0, gt), "ground truth", **depth_kw)
        err = np.abs(pred.depth - gt)
        rmse = float(np.sqrt((err[gt > 0] ** 2).mean())) if (gt > 0).any() else float("nan")
        show(4, np.ma.masked_where(gt <= 0, err), f"|error| (RMSE {rmse:.2f} m)", cmap="magma", vmin=0,
             vmax=max(1e-3, float(np.percentile(err[gt > 0], 99)) if (gt > 0).any() else 1.0))
    if pred.variance is not None:
        show(5, np.sqrt(pred.variance), "MC-dropout std (m)", cmap="viridis")
    else:
        ax[5].set_title("uncertainty: run with --mc T", fontsize=10)
        ax[5].axis("off")
    ax[6].imshow(frame.rgb)
    ax[6].set_title("detections (solid) / ground truth (dashed)", fontsize=10)
    ax[6].axis("off")
    for b in frame.boxes:
        if b.class_id > 0:
            ax[6].add_patch(patches.Rectangle((b.x0, b.y0), b.x1 - b.x0, b.y1 - b.y0, fill=False, ec="white",
                                              ls="--", lw=1.2))
    for (x0, y0, x1, y1), c, s in zip(pred.boxes, pred.labels, pred.scores, strict=True):
        if s < 0.5:
            continue
        ax[6].add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="lime", lw=1.6))
        ax[6].text(x0, y0 - 2, f"{CLASS_NAMES[int(c)]} {s:.2f}", color="lime", fontsize=8)
    if ipbasic is not None:
        show(7, np.ma.masked_where(ipbasic <= 0, ipbasic), "IP-Basic (classical)", **depth_kw)
    else:
        ax[7].axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
