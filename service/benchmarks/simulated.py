"""Perception benchmarks on simulator-made data: flightsim renders the dataset directories, perception scores
them (perception never imports the simulator; this layer above both hands the data over)."""

from __future__ import annotations

from functools import partial
from pathlib import Path

from flightsim.datasets import build_split
from flightsim.survey import cached_hemisphere_survey
from perception.benchmarks import fusion as fusion_bench
from perception.benchmarks import perception as perception_bench


def perception(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    def test_split(root: Path, variants: int, frames_per_variant: int) -> list[Path]:
        return build_split(root, "test", variants, frames_per_variant)

    return perception_bench.run(quick, meshes, out_dir, options, test_split=test_split)


def fusion(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    return fusion_bench.run(quick, meshes, out_dir, options, survey=partial(cached_hemisphere_survey, seed=0))
