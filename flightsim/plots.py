"""Pictures of a survey: a contact sheet of frames (with their 2D boxes) and a 3D trajectory plot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from conventions.frames import Box, write_png

BOX_COLOURS = {1: (255, 220, 0), 2: (0, 200, 255), 3: (255, 60, 200)}  # by class id (RGB)


def draw_boxes(rgb: np.ndarray, boxes: Sequence[Box]) -> np.ndarray:
    out = np.ascontiguousarray(rgb.copy())
    for b in boxes:
        cv2.rectangle(out, (int(b.x0), int(b.y0)), (int(b.x1) - 1, int(b.y1) - 1),
                      BOX_COLOURS.get(b.class_id, (255, 255, 255)), 1)
    return out


def contact_sheet(images: Sequence[np.ndarray], path: Path, cols: int = 8, scale: float = 0.5,
                  labels: Sequence[str] | None = None) -> Path:
    """Thumbnails on a grid (row-major) written as one PNG."""
    if not images:
        raise ValueError("contact sheet needs at least one image")
    thumbs = []
    for i, im in enumerate(images):
        t = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        if labels is not None:
            cv2.putText(t, labels[i], (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        thumbs.append(t)
    h, w = thumbs[0].shape[:2]
    cols = min(cols, len(thumbs))
    rows = (len(thumbs) + cols - 1) // cols
    sheet = np.full((rows * (h + 2), cols * (w + 2), 3), 32, np.uint8)
    for i, t in enumerate(thumbs):
        r, c = divmod(i, cols)
        sheet[r * (h + 2):r * (h + 2) + h, c * (w + 2):c * (w + 2) + w] = t
    write_png(Path(path), sheet)
    return Path(path)


def trajectory_plot(positions: np.ndarray, center: np.ndarray, bbox: np.ndarray, path: Path,
                    flown: np.ndarray | None = None, title: str = "") -> Path:
    """3D plot of the camera positions (and the flown path, when there is one) around the target's bbox."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = np.asarray(positions, float)
    fig = plt.figure(figsize=(7, 6), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    lo, hi = np.asarray(bbox, float)
    xs, ys, zs = (lo[0], hi[0]), (lo[1], hi[1]), (lo[2], hi[2])
    for x in xs:  # the target's bounding box as 12 edges
        for y in ys:
            ax.plot([x, x], [y, y], zs, color="tab:red", lw=1)
    for x in xs:
        for z in zs:
            ax.plot([x, x], ys, [z, z], color="tab:red", lw=1)
    for y in ys:
        for z in zs:
            ax.plot(xs, [y, y], [z, z], color="tab:red", lw=1)
    if flown is not None and len(flown):
        f = np.asarray(flown, float)
        ax.plot(f[:, 0], f[:, 1], f[:, 2], color="0.5", lw=0.6, label="flown path")
    sc = ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=np.arange(len(p)), cmap="viridis", s=8, label="views")
    ax.scatter(*np.asarray(center, float), color="tab:red", marker="x", s=30)
    # viewing directions for a subset
    step = max(1, len(p) // 40)
    d = (np.asarray(center) - p[::step])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    q = p[::step]
    ax.quiver(q[:, 0], q[:, 1], q[:, 2], d[:, 0], d[:, 1], d[:, 2], length=3.0, color="tab:blue", lw=0.5)
    r = np.abs(np.concatenate([p, [lo, hi]]) - np.asarray(center)).max()
    c = np.asarray(center)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(0, 2 * r * 0.6 + c[2])
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("up (m)")
    ax.set_title(title or f"{len(p)} views")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="view index")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
