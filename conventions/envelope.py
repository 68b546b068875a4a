"""The mission envelope: where a planner may put the camera and how a mission's views are counted.

One definition read by the planner's training env (``planner.env``), every planner's ``PlanContext``, the
benchmarks, the demo, the service and the perception training data (``flightsim.datasets``), so that a policy
is flown in the frame it was trained in. It lives in conventions because flightsim cannot import planner.

- **Shell radii**: in ``thesis`` mode the target's projected box fills ``fill_near`` of the frame at ``r_min``
  and ``fill_far`` at ``r_max`` (``conventions.camera.shell_radius_range``). In ``inspection`` mode
  (``standoff_m`` > 0) the camera may come down to ``standoff_m`` from the target box: the inner radius
  depends on the direction (``safe_radius``), and ``r_max`` stays the thesis shell's near radius, where the
  whole target just fits the frame.
- **Elevation band** ``[el_min_deg, el_max_deg]`` above the target centre's horizontal plane.
- **Look-at**: ``center`` (the thesis: every view looks at the target centre) or ``level`` (inspection: at the
  point of the target box's vertical axis at the camera's height, clipped into the box, so close views face
  the wall instead of tilting down to the centre).
- **Initial views** flown before a learned planner's loop: ``cluster`` (thesis §4.4.2: ``n_initial`` views
  5° apart in azimuth and 2° in elevation at a random place) or ``spread`` (``n_initial`` views evenly
  spaced in azimuth at mid band and mid radius; ``n_initial=1`` is one first look, i.e. no initialisation).
- **Budget**: ``budget_views`` counts every view the vehicle flies, initial views included; a planner stops
  when it is spent, at its own termination, or when the next leg would exceed the mission's path limit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from conventions.camera import Intrinsics, Viewpoint, look_at_pose, shell_radius_range, viewpoint_position

MODES = ("thesis", "inspection")
LOOK_AT = ("center", "level")
INITIAL_VIEWS = ("cluster", "spread")
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class Envelope:
    mode: str = "thesis"
    el_min_deg: float = 5.0
    el_max_deg: float = 80.0
    fill_near: float = 0.9
    fill_far: float = 0.4
    standoff_m: float = 0.0
    look_at: str = "center"
    initial_views: str = "cluster"
    n_initial: int = 5
    budget_views: int = 15

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"envelope mode must be one of {MODES}, got {self.mode!r}")
        if self.look_at not in LOOK_AT:
            raise ValueError(f"envelope look_at must be one of {LOOK_AT}, got {self.look_at!r}")
        if self.initial_views not in INITIAL_VIEWS:
            raise ValueError(f"envelope initial_views must be one of {INITIAL_VIEWS}, got {self.initial_views!r}")
        if not -90.0 <= self.el_min_deg <= self.el_max_deg <= 90.0:
            raise ValueError(f"need -90 <= el_min_deg <= el_max_deg <= 90, got {self.el_min_deg}, {self.el_max_deg}")
        if not 0.0 < self.fill_far <= self.fill_near:
            raise ValueError(f"need 0 < fill_far <= fill_near, got {self.fill_far}, {self.fill_near}")
        if self.standoff_m < 0 or (self.mode == "inspection") != (self.standoff_m > 0):
            raise ValueError("standoff_m must be > 0 exactly in inspection mode")
        if self.n_initial < 1 or self.budget_views < 1:
            raise ValueError("need n_initial >= 1 (a planner needs a first view) and budget_views >= 1")

    # ---- geometry ----------------------------------------------------------------------------------------
    @property
    def el_min(self) -> float:
        return math.radians(self.el_min_deg)

    @property
    def el_max(self) -> float:
        return math.radians(self.el_max_deg)

    def radii(self, bbox: np.ndarray, intr: Intrinsics | None = None,
              center: np.ndarray | None = None) -> tuple[float, float]:
        """(r_min, r_max) about ``center``: the bounds a normalised radius is scaled over. In inspection mode
        r_min is the closest any direction in the band may come (``safe_radius``'s minimum)."""
        near, far = shell_radius_range(bbox, intr, self.fill_near, self.fill_far, center)
        if self.mode == "thesis":
            return near, far
        c = np.asarray(bbox, np.float64).mean(axis=0) if center is None else np.asarray(center, np.float64)
        az, el = np.meshgrid(np.linspace(0, TWO_PI, 72, endpoint=False),
                             np.linspace(self.el_min, self.el_max, 9))
        r_lo = min(safe_radius(bbox, c, a, e, self.standoff_m) for a, e in zip(az.ravel(), el.ravel(), strict=True))
        return float(min(r_lo, near)), float(near)

    def inner_radius(self, bbox: np.ndarray, center: np.ndarray, r_min: float, azimuth: float,
                     elevation: float) -> float:
        """The smallest radius allowed along one direction: ``r_min`` (thesis) or the standoff (inspection)."""
        if self.mode == "thesis":
            return r_min
        return max(r_min, safe_radius(bbox, center, azimuth, elevation, self.standoff_m))

    def inner_radii(self, bbox: np.ndarray, center: np.ndarray, r_min: float, azimuth: np.ndarray,
                    elevation: np.ndarray) -> np.ndarray:
        """``inner_radius`` for arrays of directions."""
        if self.mode == "thesis":
            return np.full(np.shape(azimuth), float(r_min))
        return np.maximum(r_min, safe_radii(bbox, center, azimuth, elevation, self.standoff_m))

    def look_at_point(self, bbox: np.ndarray, center: np.ndarray, position: np.ndarray) -> np.ndarray:
        c = np.asarray(center, np.float64)
        if self.look_at == "center":
            return c
        lo, hi = np.asarray(bbox, np.float64)
        return np.array([c[0], c[1], float(np.clip(position[2], lo[2], hi[2]))])

    def pose(self, bbox: np.ndarray, center: np.ndarray, vp: Viewpoint) -> np.ndarray:
        """world_from_camera of a viewpoint in this envelope: facing its own look-at point when it has one."""
        pos = viewpoint_position(center, vp)
        if vp.look is not None:
            return look_at_pose(pos, np.asarray(vp.look, np.float64))
        return look_at_pose(pos, self.look_at_point(bbox, center, pos))

    def initial_viewpoints(self, r_min: float, r_max: float, rng: np.random.Generator,
                           az0: float | None = None) -> list[Viewpoint]:
        """The views flown before a learned planner's loop (clamping to the inner radius is the caller's)."""
        n = self.n_initial
        a0 = float(rng.uniform(0.0, TWO_PI)) if az0 is None else float(az0)
        if self.initial_views == "spread":
            el = 0.5 * (self.el_min + self.el_max)
            r = 0.5 * (r_min + r_max)
            return [Viewpoint(r, (a0 + i * TWO_PI / n) % TWO_PI, el) for i in range(n)]
        d_az, d_el = math.radians(5.0), math.radians(2.0)
        el0 = float(rng.uniform(self.el_min, max(self.el_min, self.el_max - (n - 1) * d_el)))
        r0 = float(rng.uniform(r_min, r_max))
        return [Viewpoint(r0, (a0 + i * d_az) % TWO_PI, min(self.el_max, el0 + i * d_el)) for i in range(n)]

    # ---- identity ----------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict | None) -> Envelope:
        """Unknown keys are refused (a typo must not silently fall back); ``None`` is the thesis envelope,
        which every policy trained before envelopes existed was trained in."""
        if d is None:
            return THESIS
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown envelope field(s): {', '.join(bad)}")
        return cls(**d)

    def with_(self, **kw: object) -> Envelope:
        return replace(self, **kw)

    def differences(self, other: Envelope, ignore: tuple[str, ...] = ("budget_views",)) -> list[str]:
        """Human-readable fields in which two envelopes differ (the budget is ignored by default: a mission's
        budget does not change the frame a policy acts in)."""
        out = []
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name not in ignore and a != b:
                out.append(f"{f.name} {a!r} vs {b!r}")
        return out


def safe_radius(bbox: np.ndarray, center: np.ndarray, azimuth: float, elevation: float, standoff: float) -> float:
    """Distance from ``center`` along a direction to where the camera leaves the target box grown by
    ``standoff`` on every side (a superset of the true standoff set, so it is always safe)."""
    lo, hi = np.asarray(bbox, np.float64)
    lo, hi = lo - standoff, hi + standoff
    c = np.asarray(center, np.float64)
    d = np.array([math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth),
                  math.sin(elevation)])
    t = math.inf
    for k in range(3):
        if d[k] > 1e-12:
            t = min(t, (hi[k] - c[k]) / d[k])
        elif d[k] < -1e-12:
            t = min(t, (lo[k] - c[k]) / d[k])
    return float(max(t, 0.0))


def safe_radii(bbox: np.ndarray, center: np.ndarray, azimuth: np.ndarray, elevation: np.ndarray,
               standoff: float) -> np.ndarray:
    """``safe_radius`` for arrays of directions."""
    lo, hi = np.asarray(bbox, np.float64)
    lo, hi = lo - standoff, hi + standoff
    c = np.asarray(center, np.float64)
    az, el = np.asarray(azimuth, np.float64), np.asarray(elevation, np.float64)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 1e-12, (hi - c) / d, np.where(d < -1e-12, (lo - c) / d, np.inf))
    return np.maximum(t.min(-1), 0.0)


THESIS = Envelope()
# The benchmark's default: detail needs the camera close (≤ 5 cm/px at 320×240 and 70° is within ~11 m), so
# the camera may come down to a 3 m standoff and faces the wall; 30 views; the initial views spread round.
INSPECTION = Envelope(mode="inspection", el_min_deg=5.0, el_max_deg=80.0, standoff_m=3.0, look_at="level",
                      initial_views="spread", n_initial=4, budget_views=30)
ENVELOPES = {"thesis": THESIS, "inspection": INSPECTION}
DEFAULT = THESIS  # what the service flies (its vehicle points the gimbal at the target centre)


def envelope(name_or_dict: str | dict | Envelope | None) -> Envelope:
    """An envelope by name (``thesis``, ``inspection``), from its dict, or itself."""
    if isinstance(name_or_dict, Envelope):
        return name_or_dict
    if isinstance(name_or_dict, str):
        if name_or_dict not in ENVELOPES:
            raise ValueError(f"unknown envelope {name_or_dict!r}; known: {', '.join(ENVELOPES)}")
        return ENVELOPES[name_or_dict]
    return Envelope.from_dict(name_or_dict)
