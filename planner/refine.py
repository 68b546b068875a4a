"""Offline dataset refinement (thesis Algorithm 1): pass the captured views through a Bag-of-Views in dataset
order, keep those it accepts, and write them as a new dataset in the same format."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from conventions.camera import Viewpoint, position_to_viewpoint
from conventions.frames import Dataset, read_png, write_subset
from planner.bov import BagOfViews


@dataclass
class RefineResult:
    views_full: int
    kept: list[int]
    utilities: list[float] = field(default_factory=list)
    range_ids: list[int] = field(default_factory=list)
    n_features: list[int] = field(default_factory=list)
    update_ms: list[float] = field(default_factory=list)
    config: dict = field(default_factory=dict)

    @property
    def views_kept(self) -> int:
        return len(self.kept)

    @property
    def kept_fraction(self) -> float:
        return self.views_kept / self.views_full if self.views_full else 0.0

    def summary(self) -> dict:
        d = asdict(self)
        d.update(views_kept=self.views_kept, kept_fraction=self.kept_fraction,
                 bov_update_ms_median=float(np.median(self.update_ms)) if self.update_ms else None)
        return d


def viewpoint_of(ds: Dataset, i: int) -> Viewpoint:
    """The frame's recorded viewpoint, else the one its camera position implies about the target centre."""
    vp = ds.records[i].get("viewpoint")
    if vp:
        return Viewpoint(float(vp[0]), float(vp[1]), float(vp[2]))
    centre = ds.target.get("center")
    if centre is None:
        raise ValueError(f"{ds.root}: frame {i} has no viewpoint and meta.json has no target.center")
    return position_to_viewpoint(np.asarray(centre, dtype=np.float64), ds.pose(i)[:3, 3])


def refine_dataset(ds: Dataset, n_ranges: int = 8, words: int = 50, extractor: str = "sift",
                   elevation_bins: int = 1, seed: int = 0, order: list[int] | None = None,
                   progress: Callable[[int], None] | None = None, **bov_kwargs) -> RefineResult:
    """Algorithm 1 over ``ds`` (in ``order``, default the dataset's): returns the kept frame indices, ascending."""
    bov = BagOfViews(n_ranges=n_ranges, words=words, extractor=extractor, elevation_bins=elevation_bins,
                     seed=seed, **bov_kwargs)
    idx = list(range(len(ds))) if order is None else [int(i) for i in order]
    res = RefineResult(views_full=len(idx), kept=[], config={
        "n_ranges": n_ranges, "words": words, "extractor": extractor, "elevation_bins": elevation_bins,
        "seed": seed, **bov_kwargs})
    for k, i in enumerate(idx):
        rgb = read_png(ds.root / "rgb" / f"{ds.records[i]['name']}.png", rgb=True)
        u = bov.update(rgb, viewpoint_of(ds, i))
        if u.accepted:
            res.kept.append(i)
        res.utilities.append(u.utility)
        res.range_ids.append(u.range_id)
        res.n_features.append(u.n_features)
        res.update_ms.append(u.ms)
        if progress is not None:
            progress(k + 1)
    res.kept.sort()
    return res


def write_refined(ds: Dataset, result: RefineResult, out: Path) -> Path:
    """The kept frames as a dataset at ``out`` plus ``refine_summary.json`` beside meta.json."""
    out = Path(out)
    write_subset(ds, result.kept, out)
    summary = result.summary()
    summary["source"] = str(ds.root)
    (out / "refine_summary.json").write_text(json.dumps(summary, indent=1))
    return out
