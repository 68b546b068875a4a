"""On-disk cache of one bench scene's ground truth, keyed by everything that made it.

A scene's ground truth — which surface samples the full scan has in line of sight (the reference), which of
them each dense candidate view covers, and the fusion metrics' reference points — is ~5 s of ray casting per
scene that a rerun of the same scene would repeat exactly. The key hashes the inputs themselves, not their
names: the scene's triangles, the surface samples and normals, every candidate and full-scan pose, the
criterion, the fusion camera and voxel, the numbers of points, Open3D's version and the source of the code that
computes it (planner/benchmarks/coverage.py, perception/metrics.py). A changed scene builder, sampler,
envelope or criterion therefore misses instead of serving stale truth.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def cache_key(scene: Any, cov: Any, poses: Sequence[Sequence[np.ndarray]], extras: dict) -> str:
    import open3d as o3d

    import perception.metrics
    import planner.benchmarks.coverage

    h = hashlib.sha256()
    for arr in (scene.arrays["vertices"], scene.arrays["triangles"], cov.points, cov.normals,
                *(np.stack([np.asarray(p, np.float64) for p in ps]) if len(ps) else np.zeros(0) for ps in poses)):
        a = np.ascontiguousarray(arr)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    h.update(json.dumps({**extras, "open3d": o3d.__version__}, sort_keys=True, default=str).encode())
    for mod in (planner.benchmarks.coverage, perception.metrics):
        h.update(Path(mod.__file__).read_bytes())
    return h.hexdigest()[:32]


class SceneCache:
    def __init__(self, directory: str | Path) -> None:
        self.dir = Path(directory)

    def load(self, key: str) -> dict[str, np.ndarray] | None:
        path = self.dir / f"{key}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path) as z:
                out = {k: z[k] for k in z.files}
        except (OSError, ValueError):  # a torn or foreign file: recompute (and overwrite it)
            return None
        for k in [k for k in out if k.endswith("__bits")]:
            n = int(out.pop(k[:-6] + "__cols"))
            out[k[:-6]] = np.unpackbits(out.pop(k), axis=-1, count=n).astype(bool)
        return out

    def save(self, key: str, **arrays: np.ndarray) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        packed: dict[str, np.ndarray] = {}
        for k, a in arrays.items():
            a = np.asarray(a)
            if a.dtype == bool:  # candidates × samples booleans: 8× smaller packed
                packed[k + "__bits"] = np.packbits(a, axis=-1)
                packed[k + "__cols"] = np.array(a.shape[-1])
            else:
                packed[k] = a
        tmp = self.dir / f".{key}.{os.getpid()}.npz"
        np.savez_compressed(tmp, **packed)
        os.replace(tmp, self.dir / f"{key}.npz")  # two workers may write the same key: last one wins, whole
