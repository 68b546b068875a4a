"""The benchmark contract's shared helpers (DESIGN.md: `uavscan bench NAME`): which scenes a run covers and
JSON-safe numbers."""

from __future__ import annotations

import math
from pathlib import Path


def scene_list(meshes: list[Path], options: dict[str, str], default: str) -> list[str]:
    """The scenes a bench runs on: ``--mesh`` files if given, else ``--set scenes=a,b``, else ``default``."""
    if meshes:
        return [str(m) for m in meshes]
    return [s.strip() for s in options.get("scenes", default).split(",") if s.strip()]


def scene_tag(scene: str) -> str:
    return Path(scene).stem if any(c in scene for c in "/.\\") else scene


def finite(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)
