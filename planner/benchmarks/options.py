"""The `--set` options of the planner, refine, voxel, setcover and gain-noise benchmarks: what each one reads, its type and default
(the modules beside this one read them; ``uavscan bench`` checks a run's ``--set`` against these first)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from conventions.bench import BenchOptions, Prefix, option
from perception.benchmarks.options import GATE_KEYS


@dataclass(frozen=True)
class PlannerOptions(BenchOptions):
    PREFIXES: ClassVar[dict[str, Prefix]] = {"gate.": GATE_KEYS}

    mode: str = option("inspection", "mission envelope: inspection (detail coverage, 30 views) or thesis (the "
                       "full-frame shell, 15 views)", choices=("inspection", "thesis"))
    budget: int | None = option(None, "views per mission (default: inspection quick 12, full 30; thesis quick 8, "
                                "full 15)")
    planners: tuple[str, ...] | None = option(None, "planners flown (default: planner.benchmarks.planner's "
                                              "DEFAULT_PLANNERS, THESIS_PLANNERS in thesis mode); "
                                              "NAME:KEY=VALUE:… flies a planner with options "
                                              "(nbv:travel_weight=0.4), beside the plain one")
    scenes: tuple[str, ...] | None = option(None, "scene families (default: quick cluster, thesis tavern; full: "
                                            "every family of the mode)")
    seeds: int | None = option(None, "seeds per scene (default: 1 quick or thesis, else 3)")
    seed_base: int = option(1000, "family i's k-th world is seed seed_base + i + 100·k: 1000 is the benchmark's; "
                            "3000 (or any base below 5000, the training worlds) flies unseen validation worlds, "
                            "where a planner's options can be chosen without selecting on the benchmark")
    depth: str = option("dense", "depth fused: the dense sensor or perception's completion of the sparse one",
                        choices=("dense", "completed"))
    pose_noise: float = option(0.0, "σ of the noise on the fused poses (m and degrees)")
    full_views: int | None = option(None, "views of the full scan in thesis mode", quick=48, full=288)
    points: int | None = option(None, "fusion metric points", quick=4000, full=12000)
    samples: int | None = option(None, "ground-truth surface samples", quick=1500, full=3000)
    workers: int = option(2, "scene processes (2 at most; 1 runs in process)")
    pin: bool = option(True, "pin each scene process to one core")
    up: str = option("z", "up axis of the --mesh files (set by --up)", choices=("z", "y"))
    cache: bool = option(True, "cache the scenes' ground truth under cache_dir (planner/benchmarks/scene_cache.py)")
    cache_dir: str | None = option(None, "ground-truth cache directory", quick=None, full="out/cache/bench_planner")
    fuse_res: str | None = option(None, "full: fuse 320×240 depth in a full inspection run (default: 160×120)",
                                  choices=("full", "reduced"))
    figures: str | None = option(None, "all: a trajectory figure for every family (default: the families an "
                                 "orbit cannot inspect and the tavern)", choices=("all", "families"))
    gate: bool = option(True, "with depth=completed: pass the completion through the service's gate (off: fuse "
                        "it as it comes)")
    photo: bool = option(True, "with depth=completed: the service's multi-view photometric refinement before "
                         "fusion (perception.photo_refine)")

    def __post_init__(self) -> None:
        from planner.benchmarks.planner_scene import planner_variant

        if self.seed_base < 0 or self.seed_base + 99 + 100 * ((self.seeds or 3) - 1) >= 5000:
            # setcover_env.TRAIN_SEED0: a validation world must not be one the policies were trained on
            raise ValueError(f"seed_base {self.seed_base} with {self.seeds or 3} seeds reaches the training worlds "
                             "(5000+): take a base below 5000 − 100 × seeds")
        for name in self.planners or ():
            planner_variant(name)  # NAME:KEY=VALUE:…: a malformed option is refused before the run


@dataclass(frozen=True)
class RefineOptions(BenchOptions):
    scenes: tuple[str, ...] | None = option(None, "built-in scenes (--mesh overrides)", quick=("tavern",),
                                            full=("tavern", "chalet"))
    views: int | None = option(None, "hemisphere views surveyed per scene", quick=36, full=288)
    ranges: int = option(8, "azimuth ranges N of Algorithm 1")
    words: int = option(50, "visual words W per range")
    extractor: str = option("sift", "feature extractor (planner.bov.EXTRACTORS: sift, orb, …)")
    elevation_bins: int = option(1, "elevation bins per range (one vocabulary each)")
    centre: bool = option(False, "centre the descriptors before the cosine")
    random_seeds: int | None = option(None, "random subsets of the kept size averaged", quick=2, full=5)
    study: bool = option(False, "also the N ∈ {4, 8, 16} × W ∈ {10, 50, 100} size study with its PNG grid")


@dataclass(frozen=True)
class VoxelOptions(BenchOptions):
    weights: str | None = option(None, "directory of sae.pt and vae.pt (default: planner/voxel/weights)")
    cache: str | None = option(None, "data cache directory (default: none; under the artifacts when --quick "
                               "trains its own weights)")
    threshold: int | None = option(None, "ORB match threshold (default: calibrated on the training objects)")
    min_keypoints: int | None = option(None, "keypoint floor for admission (default: calibrated on the training "
                                       "objects; 0: the plain match-count test)")
    draws: int | None = option(None, "random view sets per object", quick=2, full=5)
    seed: int = option(0, "seed of the random view sets")


@dataclass(frozen=True)
class SetcoverOptions(BenchOptions):
    families: tuple[str, ...] | None = option(None, "scene families of the worlds", quick=("tavern", "cluster"),
                                              full=None)
    seeds: int = option(1, "worlds per family (seeds 5000, 5001, …: the training worlds)")
    n_envs: int = option(64, "missions stepped at once")
    seconds: float | None = option(None, "timed seconds per measurement", quick=1.5, full=10.0)
    samples: int = option(1024, "surface samples per world")
    mode: str = option("inspection", "mission envelope", choices=("inspection", "thesis"))
    cache_dir: str = option("out/cache/setcover", "world cache directory")
    aim: bool = option(False, "each view takes the look the flown sac's aim picks, as `train policy --aim` "
                       "trains (0: the envelope's level look)")
    nudge: bool = option(False, "a view may move to the world's aimed positions near the chosen grid cell, as "
                         "`train policy --nudge` trains")
    snap: int = option(0, "a step flies the best grid cell within this many rows / columns of the action's, as "
                       "`train policy --snap` trains (0: the action's own cell)")
    gain_noise: str | None = option(None, "a gain_noise.json (`bench gain-noise`): the actor's maps get the flown "
                                    "model's noise, as `train policy --gain-noise` trains")
    headroom: bool = option(False, "also the planning headroom on the validation worlds (seeds 3000+): the greedy "
                            "rule against itself on the true gain and a two-step lookahead, with and without "
                            "what its first step would discover")
    predictor: str | None = option(None, "with headroom: a policy directory trained with --gain-predictor; the "
                                   "greedy rule on half its predicted true gain is weighed too")

    def __post_init__(self) -> None:
        if self.predictor and not self.headroom:
            raise ValueError("predictor is weighed in the headroom: set headroom=1 with it")
        if self.predictor:
            import json

            from planner.planners.sac import weights_path

            try:
                meta = weights_path(self.predictor) / "policy.json"
            except FileNotFoundError as e:
                raise ValueError(f"predictor {self.predictor!r}: {e}") from None
            if not json.loads(meta.read_text()).get("env", {}).get("gain_predictor"):
                raise ValueError(f"predictor {self.predictor!r}: its policy reads no gain predictor (trained "
                                 "without --gain-predictor)")


@dataclass(frozen=True)
class GainNoiseOptions(BenchOptions):
    families: tuple[str, ...] | None = option(None, "training families flown (default: all 11)",
                                              quick=("tavern", "cluster"), full=None)
    seeds: tuple[int, ...] = option((5000,), "training-world seeds per family (5000+: never a benchmark seed)")
    views: int | None = option(None, "views per mission (default: the envelope's budget)", quick=10, full=None)
    weights: str = option("inspection", "the set-cover sac policy flown (planner/weights/NAME or a directory)")
    depth: str = option("dense", "the depth the flight's model is built from: the dense sensor's (as bench planner "
                        "flies by default) or perception's completion of the sparse one (as missions fly)",
                        choices=("dense", "completed"))
    cache_dir: str = option("out/cache/setcover", "world cache directory")

    def __post_init__(self) -> None:
        if any(s < 5000 for s in self.seeds):  # setcover_env.TRAIN_SEED0: the benchmarks' seeds are 1000+
            raise ValueError(f"seeds must be training worlds (5000+), got {', '.join(map(str, self.seeds))}")
