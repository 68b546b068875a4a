"""The simulated vehicle's autopilot (docs/vehicle.md): ``Autopilot`` assembles the units in this package."""

from __future__ import annotations

from flightsim.autopilot.capture import RenderFn
from flightsim.autopilot.core import Autopilot
from flightsim.autopilot.items import MissionRejected, MissionValidator, RawItem

__all__ = ["Autopilot", "MissionRejected", "MissionValidator", "RawItem", "RenderFn", "scene_render_fn"]


def scene_render_fn(scene: str, seed: int = 0, sparse_fraction: float = 0.007) -> RenderFn:
    """render_fn for a built-in scene name or mesh path: flightsim.render's camera + the sparse depth sensor."""
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    renderer = Renderer(load_scene(scene, seed=seed))
    sensor = SparseDepthSensor(fraction=sparse_fraction, seed=seed)
    return lambda pose: renderer.frame(pose, sensor)
