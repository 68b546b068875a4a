"""The `--set` options of the perception and fusion benchmarks: what each one reads, its type and default
(the modules beside this one read them; ``uavscan bench`` checks a run's ``--set`` against these first)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from conventions.bench import BenchOptions, Prefix, option


def check_gate_keys(keys: dict[str, str]) -> None:
    """Raises ValueError naming a ``gate.FIELD`` that perception.gate.CompletionGate lacks or a bad value."""
    from perception.gate import gate_from_options

    gate_from_options(keys)


GATE_KEYS = Prefix("one setting of the completion gate, perception.gate.CompletionGate (`none` turns a test "
                   "off), e.g. gate.edge_mode=near, gate.sigma_rel=none", check_gate_keys, name="FIELD")


@dataclass(frozen=True)
class PerceptionOptions(BenchOptions):
    data: str = option("data/perception", "cache of rendered test variants")
    variants: int | None = option(None, "unseen test variants per scene family", quick=1, full=2)
    frames_per_variant: int | None = option(None, "frames rendered per variant", quick=3, full=20)
    robustness: bool | None = option(None, "also the robustness table (noisier and sparser inputs) and the "
                                     "MC-dropout uncertainty", quick=False, full=True)
    robust_frames: int | None = option(None, "frames of the robustness table", quick=12, full=48)
    mc: int | None = option(None, "MC-dropout passes T of the uncertainty figures", quick=4, full=8)
    threads: int = option(2, "torch CPU threads")
    multi: str | None = option(None, "weights of the multi-task network (default: the shipped ones)")
    single: str | None = option(None, "weights of the single-task twin (default: the shipped ones)")
    runtimes: str = option("torch,onnx", "runtimes compared side by side (perception.infer.RUNTIMES, "
                           "comma-separated; torch, the reference, always runs)")


@dataclass(frozen=True)
class FusionOptions(BenchOptions):
    PREFIXES: ClassVar[dict[str, Prefix]] = {"gate.": GATE_KEYS}

    scenes: tuple[str, ...] = option(("tavern",), "built-in scenes (--mesh overrides)")
    views: int | None = option(None, "hemisphere views fused per scene", quick=24, full=288)
    use: str = option("depth", "depth fused: the dense sensor, the sparse one, or the perception network's "
                      "completion of the sparse one", choices=("depth", "sparse", "completed"))
    voxel: float | None = option(None, "TSDF voxel (m; default: the target box's diagonal / 200)")
    subset: int | None = option(None, "also fuse this many evenly spaced views of the scan (default: 15 with "
                                "use=completed, else 0: none)")
    weights: str | None = option(None, "with use=completed: the network's weights (default: the shipped ones)")
    mc: int = option(4, "with use=completed: MC-dropout passes T, as the service runs it")
    gate: bool = option(True, "with use=completed: pass the completion through perception.gate's default gate "
                        "(off: fuse it as it comes)")
