"""Perception data generation spread over a pool of workers (`uavscan train perception --ray ADDRESS`).

:mod:`flightsim.datasets` renders one variant after another. Here the variants a split (or both training
splits) needs and does not have cached are submitted to a ``concurrent.futures.Executor`` (a process pool, or
the Ray executor of service/benchmarks/ray_map.py) and rendered at once, each by the same
:func:`flightsim.datasets.generate_variant` into the same directory with the same cache record. The datasets'
own build functions then run as before and find every variant cached: the directories, names and files are
the local run's, and a variant no worker made is rendered here as it would be without a pool.

This lives beside datasets.py, not in it: datasets.py is part of the data's cache key (GENERATOR_SOURCES), so
a code edit there would re-render every cached variant.

Every worker writes under ``root`` and the caller reads there: all of them must see it at the same absolute
path (on a cluster, a shared file system)."""

from __future__ import annotations

import concurrent.futures
import math
from collections.abc import Callable, Iterable
from pathlib import Path

from conventions.camera import Intrinsics
from flightsim import datasets
from flightsim.datasets import PERCEPTION_SCENES, cached, generate_variant, generator_params, variant_seeds


def split_jobs(root: Path, split: str, variants_per_scene: int, frames_per_variant: int,
               scenes: Iterable[str] | None = None) -> list[tuple[Path, str, int]]:
    """The variants :func:`flightsim.datasets.build_split` makes, as (directory, scene, seed), in its order."""
    names = list(PERCEPTION_SCENES if scenes is None else scenes)
    return [(Path(root) / split / f"{name}-{seed:06d}-n{frames_per_variant}", name, seed)
            for seed in variant_seeds(split, variants_per_scene) for name in names]


def render_all(executor: concurrent.futures.Executor, jobs: list[tuple[Path, str, int]], frames_per_variant: int,
               intr: Intrinsics | None = None) -> int:
    """Renders the ``jobs`` that are not cached yet on ``executor``, all submitted at once; returns how many
    went to it. A worker's failure is raised here, and so is a variant a worker made where this process does not
    see it (the workers' file system is not the caller's)."""
    intr = intr or Intrinsics.from_hfov()
    todo = [(d, n, s) for d, n, s in jobs
            if not cached(d / "generator.json", generator_params(n, s, frames_per_variant, intr), what=str(d))]
    # absolute: a worker's working directory is its own
    futures = [executor.submit(generate_variant, d.resolve(), n, s, frames_per_variant, intr) for d, n, s in todo]
    for f in futures:
        f.result()
    unseen = [str(d) for d, n, s in todo
              if not cached(d / "generator.json", generator_params(n, s, frames_per_variant, intr), what=str(d))]
    if unseen:  # else the caller would quietly render them all again
        raise RuntimeError(f"the pool's workers wrote {len(unseen)} variants this process does not see (e.g. "
                           f"{unseen[0]}): every worker must see the data root at the same absolute path")
    return len(futures)


def build_split(root: Path, split: str, variants_per_scene: int, frames_per_variant: int,
                scenes: Iterable[str] | None = None, intr: Intrinsics | None = None,
                progress: Callable[[str], None] | None = None,
                executor: concurrent.futures.Executor | None = None) -> list[Path]:
    """:func:`flightsim.datasets.build_split`, its missing variants rendered on ``executor`` first."""
    scenes = None if scenes is None else list(scenes)
    if executor is not None:
        render_all(executor, split_jobs(root, split, variants_per_scene, frames_per_variant, scenes),
                   frames_per_variant, intr)
    return datasets.build_split(root, split, variants_per_scene, frames_per_variant, scenes, intr, progress)


def training_splits(root: Path, frames: int, test_frames: int, frames_per_variant: int,
                    say: Callable[[str], None] = print, executor: concurrent.futures.Executor | None = None
                    ) -> tuple[list[Path], list[Path]]:
    """:func:`flightsim.datasets.training_splits`, both splits' missing variants rendered on ``executor``
    first (the variant counts are that function's: whole variants of every scene family)."""
    if executor is not None:
        per = len(PERCEPTION_SCENES) * frames_per_variant
        jobs = (split_jobs(root, "train", max(1, math.ceil(frames / per)), frames_per_variant)
                + split_jobs(root, "test", max(1, math.ceil(test_frames / per)), frames_per_variant))
        n = render_all(executor, jobs, frames_per_variant)
        say(f"data: {n} of {len(jobs)} variants rendered by the pool ({len(jobs) - n} cached)")
    return datasets.training_splits(root, frames, test_frames, frames_per_variant, say)
