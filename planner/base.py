"""The planner interface every next-best-view planner implements, and the registry the service selects from.

A mission drives a planner like this::

    p = make_planner("sac", ctx, seed=0)
    for vp in p.initial_views():            # flown before the loop (BoV initialisation), may be empty
        p.observe(capture(vp))
    while (vp := p.next_view()) is not None:
        p.observe(capture(vp))

The budget (``ctx.budget_views``) counts every view a planner makes the vehicle fly, initial views included;
``next_view`` returns ``None`` once it is spent, when the planner's own termination holds (a full pass, a
finished pattern), or when flying the next view would exceed ``ctx.max_path_m``. The context is the one
referee of that budget (``PlanContext.leg_m`` / ``leg_fits`` / ``budget_spent``): the service's frame pipeline
and safety gate count a mission's views and path with it too.
"""

from __future__ import annotations

import importlib
import io
import json
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from conventions.angles import TWO_PI, wrap_angle  # noqa: F401 - planners import them from here
from conventions.camera import Intrinsics, Viewpoint, position_to_viewpoint, viewpoint_position
from conventions.envelope import DEFAULT as DEFAULT_ENVELOPE
from conventions.envelope import Envelope
from conventions.envelope import envelope as envelope_of


@dataclass
class PlanContext:
    """Where a planner may fly: a shell about the target centre (ENU) within a mission envelope
    (``conventions.envelope``: elevation band, inner radius rule, look-at, initial views, budget) plus the
    mission's own limits. ``el_min``/``el_max``/``budget_views`` left as None come from the envelope."""

    center: np.ndarray
    target_bbox: np.ndarray
    r_min: float
    r_max: float
    el_min: float | None = None
    el_max: float | None = None
    budget_views: int | None = None
    max_path_m: float = math.inf
    start_position: np.ndarray | None = None
    intrinsics: Intrinsics = field(default_factory=Intrinsics.from_hfov)
    envelope: Envelope = DEFAULT_ENVELOPE

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(3)
        self.target_bbox = np.asarray(self.target_bbox, dtype=np.float64).reshape(2, 3)
        if self.start_position is not None:
            self.start_position = np.asarray(self.start_position, dtype=np.float64).reshape(3)
        self.envelope = envelope_of(self.envelope)
        self.el_min = self.envelope.el_min if self.el_min is None else float(self.el_min)
        self.el_max = self.envelope.el_max if self.el_max is None else float(self.el_max)
        self.budget_views = self.envelope.budget_views if self.budget_views is None else int(self.budget_views)
        if not 0 < self.r_min <= self.r_max:
            raise ValueError(f"need 0 < r_min <= r_max, got {self.r_min}, {self.r_max}")
        if not self.el_min <= self.el_max:
            raise ValueError(f"need el_min <= el_max, got {self.el_min}, {self.el_max}")
        if self.budget_views < 1:
            raise ValueError(f"budget_views must be >= 1, got {self.budget_views}")

    @classmethod
    def from_bbox(cls, target_bbox: np.ndarray, intrinsics: Intrinsics | None = None,
                  center: np.ndarray | None = None, envelope: Envelope | str | dict | None = None,
                  **kw: Any) -> PlanContext:
        """The envelope's shell (``Envelope.radii``) about the target, centred on the bbox centre unless given."""
        intr = intrinsics or Intrinsics.from_hfov()
        env = DEFAULT_ENVELOPE if envelope is None else envelope_of(envelope)
        bbox = np.asarray(target_bbox, dtype=np.float64).reshape(2, 3)
        c = bbox.mean(axis=0) if center is None else np.asarray(center, dtype=np.float64)
        r_min, r_max = env.radii(bbox, intr, c)
        return cls(center=c, target_bbox=bbox, r_min=r_min, r_max=r_max, intrinsics=intr, envelope=env, **kw)

    def r_inner(self, azimuth: float, elevation: float) -> float:
        """The closest allowed radius along a direction (r_min, or the standoff rule in inspection mode)."""
        return self.envelope.inner_radius(self.target_bbox, self.center, self.r_min, azimuth, elevation)

    def clamp(self, vp: Viewpoint) -> Viewpoint:
        """The nearest allowed viewpoint: elevation clipped, azimuth wrapped to [0, 2π), radius clipped to
        [r_inner(direction), r_max]."""
        az = float(vp.azimuth % TWO_PI)
        el = float(np.clip(vp.elevation, self.el_min, self.el_max))
        return Viewpoint(float(np.clip(vp.r, min(self.r_inner(az, el), self.r_max), self.r_max)), az, el, vp.look)

    def contains(self, vp: Viewpoint, tol: float = 1e-6) -> bool:
        return bool(self.contains_many(vp.r, vp.azimuth, vp.elevation, tol))

    def contains_many(self, r: np.ndarray, azimuth: np.ndarray, elevation: np.ndarray,
                      tol: float = 1e-6) -> np.ndarray:
        """``contains`` for arrays of radii, azimuths and elevations."""
        r, azimuth, elevation = (np.asarray(x, np.float64) for x in (r, azimuth, elevation))
        inner = self.envelope.inner_radii(self.target_bbox, self.center, self.r_min, azimuth, elevation)
        return ((np.minimum(inner, self.r_max) - tol <= r) & (r <= self.r_max + tol)
                & (self.el_min - tol <= elevation) & (elevation <= self.el_max + tol))

    def pose(self, vp: Viewpoint) -> np.ndarray:
        """world_from_camera of a viewpoint: facing its look-at point when it has one, else where the envelope
        points it (the centre in thesis mode, level at the wall in inspection mode)."""
        return self.envelope.pose(self.target_bbox, self.center, vp)

    def position(self, vp: Viewpoint) -> np.ndarray:
        return viewpoint_position(self.center, vp)

    def viewpoint_of(self, position: np.ndarray) -> Viewpoint:
        return position_to_viewpoint(self.center, position)

    # ---- the budget: the one referee of views and path, for the planners and for the service behind them --
    def leg_m(self, a: Viewpoint | None, b: Viewpoint) -> float:
        """The path metric of every budget: from view ``a`` to view ``b`` around the target on the shell
        (``travel_m``); the first leg (``a`` None) is straight from ``start_position`` (0 without one)."""
        if a is not None:
            return travel_m(self.center, a, b)
        if self.start_position is not None:
            return float(np.linalg.norm(self.position(b) - self.start_position))
        return 0.0

    def leg_fits(self, path_m: float, leg_m: float) -> bool:
        """Whether a leg of ``leg_m`` after ``path_m`` flown stays within ``max_path_m``."""
        return path_m + leg_m <= self.max_path_m

    def budget_spent(self, views: int, path_m: float) -> str | None:
        """Why the budget is spent after ``views`` views and ``path_m`` metres (``leg_m``), or None."""
        if views >= self.budget_views:
            return "budget: max_views reached"
        if path_m >= self.max_path_m:
            return "budget: max_path_m reached"
        return None

    def to_dict(self) -> dict:
        return {
            "center": self.center.tolist(), "target_bbox": self.target_bbox.tolist(),
            "r_min": self.r_min, "r_max": self.r_max, "el_min": self.el_min, "el_max": self.el_max,
            "budget_views": self.budget_views,
            "max_path_m": None if math.isinf(self.max_path_m) else self.max_path_m,
            "start_position": None if self.start_position is None else self.start_position.tolist(),
            "intrinsics": self.intrinsics.to_dict(), "envelope": self.envelope.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> PlanContext:
        return cls(
            center=np.asarray(d["center"]), target_bbox=np.asarray(d["target_bbox"]),
            r_min=float(d["r_min"]), r_max=float(d["r_max"]),
            el_min=d.get("el_min"), el_max=d.get("el_max"), budget_views=d.get("budget_views"),
            max_path_m=math.inf if d.get("max_path_m") is None else float(d["max_path_m"]),
            start_position=None if d.get("start_position") is None else np.asarray(d["start_position"]),
            intrinsics=Intrinsics.from_dict(d["intrinsics"]) if "intrinsics" in d else Intrinsics.from_hfov(),
            envelope=Envelope.from_dict(d.get("envelope")),
        )


@dataclass
class Observation:
    """One captured frame as a planner sees it (``pose`` is world_from_camera)."""

    rgb: np.ndarray
    depth: np.ndarray | None
    pose: np.ndarray
    viewpoint: Viewpoint
    bov: Any | None = None  # planner.bov.BoVUpdate of this frame, when the caller keeps a BoV


def travel_m(center: np.ndarray, a: Viewpoint, b: Viewpoint) -> float:
    """Flight distance between two viewpoints, flying around the target on the shell rather than through it:
    great-circle arc at the mean radius combined with the radial change (≥ the straight chord)."""
    da = np.array([math.cos(a.elevation) * math.cos(a.azimuth), math.cos(a.elevation) * math.sin(a.azimuth),
                   math.sin(a.elevation)])
    db = np.array([math.cos(b.elevation) * math.cos(b.azimuth), math.cos(b.elevation) * math.sin(b.azimuth),
                   math.sin(b.elevation)])
    ang = math.acos(float(np.clip(da @ db, -1.0, 1.0)))
    return math.hypot(0.5 * (a.r + b.r) * ang, a.r - b.r)


def path_length_m(ctx: PlanContext, views: list[Viewpoint]) -> float:
    """Total flight distance through ``views`` in order, from ``ctx.start_position`` when it is set."""
    total = 0.0
    if ctx.start_position is not None and views:
        total += float(np.linalg.norm(ctx.position(views[0]) - ctx.start_position))
    for a, b in zip(views[:-1], views[1:], strict=True):
        total += travel_m(ctx.center, a, b)
    return total


def bov_initial_views(ctx: PlanContext, rng: np.random.Generator) -> list[Viewpoint]:
    """The envelope's initial views (thesis §4.4.2: 5 views 5° apart in azimuth and 2° in elevation at a random
    place), facing the start position when the mission gives one, clamped to the shell."""
    az0 = None
    if ctx.start_position is not None:
        az0 = ctx.viewpoint_of(ctx.start_position + np.array([0, 0, 1e-3])).azimuth
    return [ctx.clamp(v) for v in ctx.envelope.initial_viewpoints(ctx.r_min, ctx.r_max, rng, az0)]


class Planner(ABC):
    """Base of every planner: budget, path-length limit, view history and persistence are handled here;
    a subclass supplies ``_initial_views``, ``_propose`` and optionally ``_observe`` / ``_extra_state``."""

    name: ClassVar[str]

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        self.ctx = ctx
        self.seed = int(seed)
        self.options = dict(options)
        self.rng = np.random.default_rng(self.seed)
        self._initial: list[Viewpoint] | None = None
        self.issued: list[Viewpoint] = []       # every view handed out, initial ones first
        self.observed: list[Viewpoint] = []     # viewpoints of the frames received
        self.path_m = 0.0
        self.done = False

    # ---- subclass hooks -------------------------------------------------------------------------------
    def _initial_views(self) -> list[Viewpoint]:
        return []

    @abstractmethod
    def _propose(self) -> Viewpoint | None:
        """The next viewpoint (clamped to the shell by the caller), or None when the planner is finished."""

    def _observe(self, obs: Observation) -> None:  # noqa: B027 - optional hook
        pass

    def _extra_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {}, {}

    def _load_extra_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:  # noqa: B027
        pass

    @property
    def budget(self) -> int:
        return self.ctx.budget_views

    # ---- public API -----------------------------------------------------------------------------------
    def initial_views(self) -> list[Viewpoint]:
        """Views to fly before the loop; computed once (repeat calls return the same list), within budget."""
        if self._initial is None:
            init = [self.ctx.clamp(v) for v in self._initial_views()][: self.budget]
            self._initial = init
            for v in init:
                self._issue(v)
        return list(self._initial)

    def observe(self, obs: Observation) -> None:
        self.observed.append(obs.viewpoint)
        self._observe(obs)

    def next_view(self) -> Viewpoint | None:
        if self._initial is None:
            self.initial_views()
        if self.done or len(self.issued) >= self.budget:  # ctx.budget_views unless a reference planner
            self.done = True
            return None
        vp = self._propose()
        if vp is None:
            self.done = True
            return None
        vp = self.ctx.clamp(vp)
        if not self.ctx.leg_fits(self.path_m, self._leg_m(vp)):
            self.done = True
            return None
        self._issue(vp)
        return vp

    def _leg_m(self, vp: Viewpoint) -> float:
        return self.ctx.leg_m(self.issued[-1] if self.issued else None, vp)

    def _issue(self, vp: Viewpoint) -> None:
        self.path_m += self._leg_m(vp)
        self.issued.append(vp)

    # ---- persistence ----------------------------------------------------------------------------------
    def state_bytes(self) -> bytes:
        """Everything needed to resume after a restart: JSON metadata + numpy arrays in one npz (no pickle)."""
        extra_meta, extra_arrays = self._extra_state()
        meta = {
            "name": self.name, "seed": self.seed, "ctx": self.ctx.to_dict(), "options": _jsonable(self.options),
            "initial": None if self._initial is None else [v.to_list() for v in self._initial],
            "issued": [v.to_list() for v in self.issued],
            "observed": [v.to_list() for v in self.observed],
            "path_m": self.path_m, "done": self.done,
            "rng": self.rng.bit_generator.state, "extra": extra_meta,
        }
        buf = io.BytesIO()
        arrays = {f"x_{k}": v for k, v in extra_arrays.items()}
        np.savez_compressed(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
        return buf.getvalue()

    def load_state(self, b: bytes) -> None:
        with np.load(io.BytesIO(b), allow_pickle=False) as z:
            meta = json.loads(bytes(z["__meta__"]).decode())
            arrays = {k[2:]: z[k] for k in z.files if k.startswith("x_")}
        if meta["name"] != self.name:
            raise ValueError(f"state belongs to planner {meta['name']!r}, not {self.name!r}")
        self.seed = int(meta["seed"])
        self.ctx = PlanContext.from_dict(meta["ctx"])
        self._initial = None if meta["initial"] is None else [Viewpoint.from_list(v) for v in meta["initial"]]
        self.issued = [Viewpoint.from_list(v) for v in meta["issued"]]
        self.observed = [Viewpoint.from_list(v) for v in meta["observed"]]
        self.path_m = float(meta["path_m"])
        self.done = bool(meta["done"])
        self.rng.bit_generator.state = meta["rng"]
        self._load_extra_state(meta["extra"], arrays)

    @classmethod
    def from_state(cls, b: bytes, **options: Any) -> Planner:
        """Rebuild a planner from ``state_bytes`` alone (the service after a restart)."""
        with np.load(io.BytesIO(b), allow_pickle=False) as z:
            meta = json.loads(bytes(z["__meta__"]).decode())
        opts = {**meta.get("options", {}), **options}
        p = make_planner(meta["name"], PlanContext.from_dict(meta["ctx"]), seed=meta["seed"], **opts)
        p.load_state(b)
        return p


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
            out[k] = v
        except TypeError:
            out[k] = str(v)
    return out


PLANNER_NAMES: tuple[str, ...] = ("nbv", "sac", "orbit", "structure_scan", "random", "ig", "full")

# name → "module:Class", imported on demand so the sac planner's torch import is paid only when used.
_REGISTRY: dict[str, str] = {
    "sac": "planner.planners.sac:SACPlanner",
    "orbit": "planner.planners.orbit:OrbitPlanner",
    "structure_scan": "planner.planners.structure_scan:StructureScanPlanner",
    "random": "planner.planners.random_shell:RandomShellPlanner",
    "ig": "planner.planners.ig:IGPlanner",
    "full": "planner.planners.full:FullPlanner",
    "nbv": "planner.planners.nbv:NBVPlanner",
    # the benchmark's ceiling: needs ground-truth visibility, so no mission can fly it (not in PLANNER_NAMES)
    "oracle": "planner.planners.oracle:OraclePlanner",
}


def planner_class(name: str) -> type[Planner]:
    if name not in _REGISTRY:
        raise ValueError(f"unknown planner {name!r}; known planners: {', '.join(PLANNER_NAMES)}")
    mod, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(mod), cls)


def make_planner(name: str, ctx: PlanContext, seed: int = 0, **options: Any) -> Planner:
    """The planner called ``name`` (one of PLANNER_NAMES) for this mission context."""
    return planner_class(name)(ctx, seed=seed, **options)
