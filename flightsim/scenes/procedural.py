"""Every built-in structure by name, on its ground among clutter: the six classic families (houses.py,
infrastructure.py) and the planner benchmark's inspection families (inspection.py). Every dimension, material
choice and clutter position is drawn from the seed, so seeds 0..k train and unseen seeds test."""

from __future__ import annotations

import math

import numpy as np

from flightsim.materials import build_atlas
from flightsim.scenes.builder import MeshBuilder, rot_z
from flightsim.scenes.houses import build_chalet, build_ruin, build_tavern, build_temple
from flightsim.scenes.infrastructure import build_bridge, build_tower
from flightsim.scenes.inspection import FAMILIES
from flightsim.scenes.parts import TARGET_ID, apron, clutter, ground, place_target
from flightsim.scenes.scene import Scene, SceneObject

__all__ = ["BUILDERS", "TARGET_ID", "apron", "clutter", "ground", "make_scene"]

BUILDERS = {
    "tavern": (build_tavern, "building"), "chalet": (build_chalet, "building"),
    "temple": (build_temple, "building"), "ruin": (build_ruin, "building"),
    "bridge": (build_bridge, "bridge"), "tower": (build_tower, "tower"),
    **{name: (build, "building") for name, build in FAMILIES.items()},
}


def make_scene(name: str, seed: int = 0, clutter_on: bool = True, atlas_seed: int | None = None) -> Scene:
    """``atlas_seed`` picks the texture atlas (default: ``seed``). The atlas draws from its own generator and is
    ~95% of a build, so geometry-only callers pass a fixed one: vertices stay those of ``seed``."""
    build, cls = BUILDERS[name]
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    atlas = build_atlas(seed if atlas_seed is None else atlas_seed)
    mats = {n: i for i, n in enumerate(atlas.names)}
    b = MeshBuilder(mats)
    ground(b, rng)
    m = b.mark()
    river: list = []
    if name == "bridge":
        build_bridge(b, rng, TARGET_ID, river)
    else:
        build(b, rng, TARGET_ID)
    yaw = rng.uniform(0, 2 * np.pi)
    bb = place_target(b, m, yaw)
    objects = [SceneObject(TARGET_ID, cls, bb[0], bb[1], name)]
    foot = float(np.linalg.norm(bb[1, :2] - bb[0, :2]) / 2)
    keep_out = None
    if river:  # a stream under the bridge, across its axis
        half = river[0] / 2 - 0.3
        R = rot_z(yaw)

        def keep_out(x: float, y: float) -> bool:
            return abs(x * R[0, 0] + y * R[1, 0]) < half + 2.0
        m2 = b.mark()
        b.quad([-half, -120, 0.03], [half, -120, 0.03], [half, 120, 0.03], [-half, 120, 0.03], "water", 0)
        for s in (-1, 1):
            b.quad([s * half, -120, 0.035], [s * (half + 1.5), -120, 0.035], [s * (half + 1.5), 120, 0.035],
                   [s * half, 120, 0.035], "gravel", 0)
        b.transform_since(m2, R, np.zeros(3))
    else:
        apron(b, bb[0, 0] - 1.5, bb[1, 0] + 1.5, bb[0, 1] - 1.5, bb[1, 1] + 1.5,
              str(rng.choice(["gravel", "paving"])) if name != "ruin" else "gravel")
    if clutter_on:
        probe = Scene(name, seed, {"instance": np.zeros(1, np.int32)}, atlas, objects, np.array([0, 0, 1.0]), 0.3)
        r_min, r_max = probe.shell()
        clutter(b, rng, foot, r_min, r_max, objects, keep_out=keep_out)
    arrays = b.finish(np.asarray(atlas.texels_per_metre))
    az, el = rng.uniform(0, 2 * np.pi), math.radians(rng.uniform(30, 65))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return Scene(name=name, seed=seed, arrays=arrays, atlas=atlas, objects=objects, sun_direction=sun,
                 ambient=float(rng.uniform(0.3, 0.42)))
