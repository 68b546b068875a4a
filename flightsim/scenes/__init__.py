"""Scenes: seeded procedural structures on textured ground among clutter, or any mesh file.

``SCENE_NAMES`` are the six classic families (perception's train/test splits iterate them, so they stay six);
``PLANNER_SCENES`` are the five families the planner benchmark adds because an orbit cannot inspect them
(flightsim/scenes/inspection.py). ``load_scene`` builds both.

>>> scene = load_scene("tavern", seed=3)          # doctest: +SKIP
>>> scene = load_scene("model.glb", up="y")       # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from flightsim.scenes.scene import Scene, SceneObject

SCENE_NAMES: tuple[str, ...] = ("tavern", "chalet", "temple", "ruin", "bridge", "tower")
PLANNER_SCENES: tuple[str, ...] = ("courtyard", "cluster", "arcade", "annex_tower", "grove")
ALL_SCENES: tuple[str, ...] = SCENE_NAMES + PLANNER_SCENES

__all__ = ["ALL_SCENES", "PLANNER_SCENES", "SCENE_NAMES", "Scene", "SceneObject", "load_scene"]


def load_scene(name_or_path: str | Path, seed: int = 0, up: str = "z", clutter: bool = True,
               scale: float | None = None, atlas_seed: int | None = None) -> Scene:
    """A built-in scene by name, or a mesh file (OBJ, PLY, STL, GLB, …) by path.

    Unknown names raise ValueError listing the known scenes; a missing mesh file raises FileNotFoundError and an
    unreadable one ValueError, both naming the file. ``up`` is the file's up axis; ``scale`` overrides the unit
    guess (see flightsim.scenes.loader). ``atlas_seed`` fixes a built-in scene's texture atlas (geometry-only
    callers: see flightsim.scenes.procedural.make_scene).
    """
    from flightsim.scenes.loader import MESH_SUFFIXES, load_mesh_scene
    from flightsim.scenes.procedural import make_scene

    if isinstance(name_or_path, str) and name_or_path in ALL_SCENES:
        return make_scene(name_or_path, seed=int(seed), clutter_on=clutter, atlas_seed=atlas_seed)
    p = Path(name_or_path)
    if p.suffix.lower() in MESH_SUFFIXES or p.exists() or isinstance(name_or_path, Path):
        return load_mesh_scene(p, seed=int(seed), up=up, clutter_on=clutter, scale=scale)
    raise ValueError(f"unknown scene {str(name_or_path)!r}; known scenes: {', '.join(ALL_SCENES)} "
                     f"(or the path of a mesh file: {', '.join(MESH_SUFFIXES)})")
