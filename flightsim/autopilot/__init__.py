"""The simulated vehicle's autopilot (docs/vehicle.md): ``Autopilot`` assembles the units in this package."""

from __future__ import annotations

from flightsim.autopilot.capture import RenderFn
from flightsim.autopilot.core import Autopilot
from flightsim.autopilot.items import MissionRejected, MissionValidator, RawItem

__all__ = ["Autopilot", "MissionRejected", "MissionValidator", "RawItem", "RenderFn", "scene_render_fn",
           "standoff_home_enu"]

STANDOFF_M = 30.0


def standoff_home_enu(target_bbox, standoff_m: float = STANDOFF_M) -> tuple[float, float, float]:
    """A take-off pad ``standoff_m`` south of the target's bounding box (its centre line): a vehicle whose home
    is the target's centre would take off inside the building."""
    lo, hi = target_bbox
    return (float((lo[0] + hi[0]) / 2.0), float(lo[1] - standoff_m), 0.0)


def scene_render_fn(scene: str, seed: int = 0, sparse_fraction: float = 0.007) -> RenderFn:
    """render_fn for a built-in scene name or mesh path: flightsim.render's camera + the sparse depth sensor."""
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    renderer = Renderer(load_scene(scene, seed=seed))
    sensor = SparseDepthSensor(fraction=sparse_fraction, seed=seed)

    def render(pose):
        return renderer.frame(pose, sensor)

    render.scene = renderer.scene  # type: ignore[attr-defined]  # callers place the home pad from it
    return render
