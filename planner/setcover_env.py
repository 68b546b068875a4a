"""The set-cover training environment of the learned planner: a mission as bit operations over precomputed worlds.

Rendering a frame per step made the old environment (planner.env) cost ~50 ms a step; here every training world
is precomputed once and cached (``out/cache/setcover/``, keyed by everything that made it): the envelope's
candidate grid, the target's surface samples (those the dense candidate set has in line of sight at any range:
the benchmark's reference), and for each candidate two packed bit sets over the samples —

- ``cover``: covered under the mission's criterion (GSD range, incidence, line of sight: ``SceneCoverage``);
- ``seen``: in line of sight at any range (what its depth would put into the in-flight surface model);

and over the target box's face samples (``nbv``'s box prior: where surface may be before a frame has looked)
two more: ``prior_in`` (in the candidate's frame within range and incidence: what the prior term counts) and
``prior_look`` (in its frame, the scene's first return at the sample or behind it: what a flown view retires).

A step is bit operations: the chosen candidate's bits join the covered / known sets, the reward is the newly
covered share of the reference minus ``path_weight`` × the leg (``planner.base.travel_m``) per half orbit, and
the next observation is popcounts of every candidate's bits against them.

**The grid** is fixed: ``GRID_E`` elevations (``planner.inspection.candidate_views``' 5…80°) × ``GRID_A``
azimuths × ``GRID_R`` radii (the closest allowed + 3 m + 7 m, clamped to the shell; thesis mode: the shell's
span). Clamped cells repeat a candidate, so every world has the same shape and worlds stack.

**The observation** is what a flight can compute (``gain_maps`` builds it from numbers both the env and an
``NBVPlanner``'s ``scores()`` give): image channels over elevation × azimuth, the azimuth axis rolled so the
current view is column 0 —

- per radius, the *gain*: known surface not yet covered that the candidate would cover (training: samples some
  view so far has seen stand in for the model's surface; flight: the model's gain), over its maximum;
- per radius, the *prior*: the share of the box-face prior samples no view has looked at yet that the
  candidate would look at within range and incidence (flight: the planner's box-prior term, the same count), over
  its maximum;
- the views flown (1 − 2^−count per elevation × azimuth cell) and the current view's cell;

plus a state vector (budget left, path flown, the model's coverage estimate, the current radius and elevation,
the best gain relative to the known surface, the best prior share). The critic also gets ``truth`` maps (the
ground-truth new coverage per candidate, as a share of the reference) and the true coverage: privileged
(asymmetric actor-critic); the actor never reads them.

**The action** is the thesis's spherical waypoint in [−1, 1]³ — (r, azimuth relative to the current view,
elevation), as ``planner.policy.observation.ObservationBuilder.action_to_viewpoint`` maps it — taken to the
nearest candidate of the grid. With ``aim`` the view at that position takes the look that covers the most known
surface not yet covered (the level look or one of the world's looks at its largest surface patches); with
``nudge`` it may also move to one of the world's *aimed positions* within NUDGE_M of it — the views ``nbv``
generates facing a surface patch along its normal (``planner.planners.nbv.aimed_views_of``), here on the
reference surface's patches — by the same rule, and the gain maps show per grid cell the gain of the view a step
there would take: the flown ``sac``'s ``aim_from(vp, nudge_m)`` on the env's knowledge.

An episode starts, as ``nbv`` does, with one view from the shell's far radius at the lowest elevation (random
azimuth) and lasts the envelope's budget (that view included).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from conventions.camera import Viewpoint
from planner.setcover_kernels import candidate_counts, nudged_best, pooled_counts

GRID_ELEVATIONS_DEG = (5.0, 20.0, 35.0, 50.0, 65.0, 80.0)
GRID_OFFSETS_M = (0.0, 3.0, 7.0)
GRID_E, GRID_A, GRID_R = len(GRID_ELEVATIONS_DEG), 36, len(GRID_OFFSETS_M)
GRID = GRID_E * GRID_A * GRID_R
N_MAP_CHANNELS = 2 * GRID_R + 2
STATE_DIM = 7
N_TRUTH_CHANNELS = GRID_R
TRUTH_STATE_DIM = 2
TRAIN_SEED0 = 5000  # training worlds: seeds 5000+ (the benchmark's are 1000 + family + 100·k)
DEFAULT_SAMPLES = 1024
PRIOR_SAMPLES = 1024  # box-face prior samples per world at most (nbv's box prior, coarser on big boxes)
PRIOR_WORDS = PRIOR_SAMPLES // 64
CACHE_DIR = Path("out/cache/setcover")
AIM_LOOKS = 6  # per grid position, looks facing the largest surface patches in range (the flight's aim_from)
NUDGE_M = 8.0  # nudged views: the aimed positions this close to the chosen grid position (sac's nudge_m)
NUDGE_VIEWS = 384  # aimed positions per world at most (rows past a world's own are empty)
NUDGE_K = 24  # nudged views weighed per grid position at most, nearest first
STARTS = ("far", "prior")  # SetCoverBatch's first views
EVAL_START_COLUMNS = (0, 12, 24)  # initial azimuth columns of the env's evaluations: one mission per world and column
START_SHARE = 0.9  # a "prior" start: the cells within this share of the best prior term are its choices
SNAP_PRIOR = 0.3  # the box prior's weight in the snap's score (greedy_actions' frontier_weight)
POSITIVE = 0.02  # a gain at or under this share of its map's maximum counts as none (the model's voxels are coarse)


@dataclass(frozen=True)
class GainNoise:
    """How the in-flight model's gain map departs from the env's, as ``planner.benchmarks.gain_noise`` measures it
    (``uavscan bench gain-noise``): ``SetCoverBatch`` applies it to the actor's gain maps (and so to the rule's
    score, the snap and the demonstrations, which the flight also computes from its model); the critic's truth
    stays exact.

    - a positive gain is scaled by exp(``sigma`` · z), z a standard normal of which the share ``persist`` of the
      variance is drawn once per cell and episode (the model's bias about a patch lasts) and the rest per step;
    - a positive gain vanishes with probability ``p_miss`` (surface the model has not built);
    - a gain of none turns, with probability ``p_spurious``, into a share of the map's maximum drawn with the mean
      ``spurious_mean`` (surface the model has that the targets do not, or coverage it has not credited).

    The model drifts from the truth as a mission goes on (what is left to gain gets small beside its voxels'
    errors): the plain fields are the budget's first half's mean, the ``_late`` ones its second's (None: the
    same), and a step at any point of the budget takes the straight line through them at a quarter and three
    quarters of it (a line's mean over each half), held to each field's range."""

    sigma: float = 0.0
    persist: float = 0.0
    p_spurious: float = 0.0
    spurious_mean: float = 0.0
    p_miss: float = 0.0
    sigma_late: float | None = None
    p_spurious_late: float | None = None
    spurious_mean_late: float | None = None
    p_miss_late: float | None = None

    PHASED = ("sigma", "p_spurious", "spurious_mean", "p_miss")

    def __post_init__(self) -> None:
        for k in ("persist", "p_spurious", "p_miss", "p_spurious_late", "p_miss_late"):
            v = getattr(self, k)
            if v is not None and not 0.0 <= v <= 1.0:
                raise ValueError(f"gain noise {k} must lie in [0, 1], got {v}")
        for k in ("sigma", "spurious_mean", "sigma_late", "spurious_mean_late"):
            v = getattr(self, k)
            if v is not None and v < 0:
                raise ValueError(f"gain noise {k} must be >= 0, got {v}")

    @property
    def off(self) -> bool:
        return all(self.at(k, np.array([0.0, 1.0])).max() == 0 for k in ("sigma", "p_spurious", "p_miss"))

    def at(self, name: str, progress: np.ndarray) -> np.ndarray:
        """Field ``name`` at each mission's ``progress`` (views flown over the budget)."""
        early = getattr(self, name)
        late = getattr(self, name + "_late", None)
        if late is None:
            return np.full(np.shape(progress), early, np.float64)
        w = (np.asarray(progress, np.float64) - 0.25) / 0.5
        return np.clip(early + w * (late - early), 0.0, 1.0 if name.startswith("p_") else np.inf)

    @classmethod
    def load(cls, path: str | Path) -> GainNoise:
        """From a ``gain_noise.json``; ValueError saying what is wrong with it otherwise."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (ValueError, TypeError, AttributeError) as e:
            raise ValueError(f"{path}: not a gain noise file ({e}); `uavscan bench gain-noise` writes one") from e

    @classmethod
    def from_dict(cls, d: dict | None) -> GainNoise:
        """From ``to_dict`` or a ``gain_noise.json`` (its other keys ignored)."""
        return cls(**{k: None if v is None else float(v) for k, v in (d or {}).items()
                      if k in cls.__dataclass_fields__})

    def to_dict(self) -> dict[str, float | None]:
        return {k: None if getattr(self, k) is None else float(getattr(self, k)) for k in self.__dataclass_fields__}


# ---- the grid ------------------------------------------------------------------------------------------------
def grid_viewpoints(ctx: Any) -> list[Viewpoint]:
    """The GRID_E × GRID_A × GRID_R viewpoints (row-major: elevation, azimuth, radius), each clamped to the
    envelope as ``candidate_views`` makes them (the same viewpoints, repeated where radii clamp together)."""
    out = []
    for e in GRID_ELEVATIONS_DEG:
        el = math.radians(e)
        for a in np.arange(GRID_A) * 2 * math.pi / GRID_A:
            if ctx.envelope.mode == "thesis":
                radii = list(np.linspace(ctx.r_min, ctx.r_max, GRID_R))
            else:
                r0 = min(ctx.r_inner(float(a), el), ctx.r_max)
                radii = [min(r0 + o, ctx.r_max) for o in GRID_OFFSETS_M]
            for r in radii:
                out.append(ctx.clamp(Viewpoint(float(r), float(a), el)))
    return out


def grid_index_of(candidates: Sequence[Viewpoint], grid: Sequence[Viewpoint]) -> np.ndarray:
    """For each grid cell the index of the nearest of ``candidates`` (an NBVPlanner's ``candidate_views``):
    exact for the same context, nearest in (r, azimuth, elevation) otherwise."""
    c = np.array([[v.r, v.azimuth, v.elevation] for v in candidates])
    g = np.array([[v.r, v.azimuth, v.elevation] for v in grid])
    dpos = _unit(c[:, 1], c[:, 2])
    gpos = _unit(g[:, 1], g[:, 2])
    ang = np.arccos(np.clip(gpos @ dpos.T, -1, 1))  # (G, C)
    d = np.hypot(0.5 * (g[:, None, 0] + c[None, :, 0]) * ang, g[:, None, 0] - c[None, :, 0])
    return np.argmin(d, axis=1)


def _unit(az: np.ndarray, el: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def _pack(bits: np.ndarray, words: int) -> np.ndarray:
    """(..., n) bool → (..., words) uint64 (zero padded)."""
    n = bits.shape[-1]
    pad = np.zeros(bits.shape[:-1] + (words * 64,), bool)
    pad[..., :n] = bits
    return np.packbits(pad, axis=-1, bitorder="little").view(np.uint64)


def unpack(words: np.ndarray, n: int) -> np.ndarray:
    """(..., W) uint64 → (..., n) bool (the inverse of the packing)."""
    b = np.unpackbits(np.ascontiguousarray(words).view(np.uint8), axis=-1, bitorder="little")
    return b[..., :n].astype(bool)


def popcount(words: np.ndarray) -> np.ndarray:
    return np.bitwise_count(words).sum(axis=-1, dtype=np.int32)


NUDGE_KEYS = ("nudge_cover", "nudge_seen", "nudge_vp", "nudge_prior_look", "nudge_near")


# ---- worlds --------------------------------------------------------------------------------------------------
@dataclass
class World:
    """One precomputed training world (arrays per grid cell; bits over the reference samples)."""

    name: str
    seed: int
    cover: np.ndarray  # (GRID, W) uint64
    seen: np.ndarray
    init_cover: np.ndarray  # (GRID_A, W): the initial view from r_max at the lowest elevation, per azimuth
    init_seen: np.ndarray
    vp: np.ndarray  # (GRID, 3) r, azimuth, elevation
    init_vp: np.ndarray  # (GRID_A, 3)
    r_lo: np.ndarray  # (GRID_E * GRID_A,) the closest allowed radius per direction cell
    r_min: float
    r_max: float
    n_ref: int
    budget: int
    prior_in: np.ndarray  # (GRID, PRIOR_WORDS): box-face prior samples the candidate's prior term counts
    prior_look: np.ndarray  # (GRID, PRIOR_WORDS): those its frame looks at (retired once flown)
    init_prior_look: np.ndarray  # (GRID_A, PRIOR_WORDS)
    n_prior: int
    # (GRID, AIM_LOOKS, W): at each grid position, looks that face a patch of the surface instead of the
    # envelope's level look (zero rows where fewer patches are in range); None in worlds built without them
    aim_cover: np.ndarray | None = None
    aim_seen: np.ndarray | None = None
    # aimed positions (``planner.planners.nbv.aimed_views_of`` on the reference surface's patches), NUDGE_VIEWS
    # + 1 rows (the last one empty, what ``nudge_near``'s padding points at): their bits, viewpoints and box-face
    # prior looks, and per grid cell the rows within NUDGE_M of its position, nearest first; None: built without
    nudge_cover: np.ndarray | None = None  # (NUDGE_VIEWS + 1, W)
    nudge_seen: np.ndarray | None = None
    nudge_vp: np.ndarray | None = None  # (NUDGE_VIEWS + 1, 3)
    nudge_prior_look: np.ndarray | None = None  # (NUDGE_VIEWS + 1, PRIOR_WORDS)
    nudge_near: np.ndarray | None = None  # (GRID, NUDGE_K) int32

    @property
    def words(self) -> int:
        return int(self.cover.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("cover", "seen", "init_cover", "init_seen",
                                              "vp", "init_vp", "r_lo", "prior_in", "prior_look",
                                              "init_prior_look")} | {
            k: getattr(self, k) for k in ("aim_cover", "aim_seen", *NUDGE_KEYS) if getattr(self, k) is not None} | {
            "meta": np.array(json.dumps({"name": self.name, "seed": self.seed, "r_min": self.r_min,
                                         "r_max": self.r_max, "n_ref": self.n_ref, "budget": self.budget,
                                         "n_prior": self.n_prior}))}

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> World:
        meta = json.loads(str(a["meta"]))
        return cls(cover=a["cover"], seen=a["seen"], init_cover=a["init_cover"],
                   init_seen=a["init_seen"], vp=a["vp"], init_vp=a["init_vp"],
                   r_lo=a["r_lo"], prior_in=a["prior_in"], prior_look=a["prior_look"],
                   init_prior_look=a["init_prior_look"], aim_cover=a.get("aim_cover"),
                   aim_seen=a.get("aim_seen"), **{k: a.get(k) for k in NUDGE_KEYS}, **meta)


# ---- the observation (shared by training and flight) ---------------------------------------------------------
def gain_maps(gain: np.ndarray, frontier: np.ndarray, visits: np.ndarray, cur_cell: np.ndarray,
              cur_az_idx: np.ndarray) -> np.ndarray:
    """(B, N_MAP_CHANNELS, GRID_E, GRID_A) float32 from per-grid-cell ``gain`` and ``frontier`` (B, GRID),
    view ``visits`` (B, GRID_E*GRID_A counts), the current view's direction cell (B,) and its azimuth column
    (B,): each score map over its own maximum, the azimuth axis rolled so the current view is column 0."""
    b = gain.shape[0]
    g = roll_cells(gain.reshape(b, GRID_E, GRID_A, GRID_R), cur_az_idx).astype(np.float32)
    f = roll_cells(frontier.reshape(b, GRID_E, GRID_A, GRID_R), cur_az_idx).astype(np.float32)
    g /= np.maximum(g.reshape(b, -1).max(axis=1), 1e-6)[:, None, None, None]
    f /= np.maximum(f.reshape(b, -1).max(axis=1), 1e-6)[:, None, None, None]
    out = np.zeros((b, N_MAP_CHANNELS, GRID_E, GRID_A), np.float32)
    out[:, :GRID_R] = g.transpose(0, 3, 1, 2)
    out[:, GRID_R:2 * GRID_R] = f.transpose(0, 3, 1, 2)
    vis = roll_cells(visits.reshape(b, GRID_E, GRID_A, 1), cur_az_idx)[..., 0]
    out[:, 2 * GRID_R] = 1.0 - 0.5 ** vis.astype(np.float32)
    out[np.arange(b), 2 * GRID_R + 1, np.asarray(cur_cell) // GRID_A, 0] = 1.0  # the current view: column 0
    return out


_ROLL: dict[tuple[int, ...], np.ndarray] = {}


def roll_cells(x: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(B, E, A, ...) with azimuth column j of mission b = column (shift[b] + j) mod A of ``x``: one gather
    along the flattened cells with a precomputed permutation per shift."""
    b, e, a = x.shape[:3]
    rest = x.shape[3:]
    perm = _ROLL.get(x.shape[1:])
    if perm is None:
        cells = np.arange(e * a * int(np.prod(rest, dtype=np.int64))).reshape(x.shape[1:])
        perm = np.stack([np.roll(cells, -k, axis=1).ravel() for k in range(a)])
        _ROLL[x.shape[1:]] = perm
    return np.take_along_axis(x.reshape(b, -1), perm[np.asarray(shift)], axis=1).reshape(x.shape)


def roll_azimuth(x: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(B, C, E, A) with column j of mission b = column (shift[b] + j) mod A of ``x``."""
    return roll_cells(x.transpose(0, 2, 3, 1), shift).transpose(0, 3, 1, 2)


def state_vector(views_left: np.ndarray, budget: int, path_m: np.ndarray, half_orbit: np.ndarray,
                 estimate: np.ndarray, r_norm: np.ndarray, el_norm: np.ndarray, gain_scale: np.ndarray,
                 front_scale: np.ndarray) -> np.ndarray:
    """(B, STATE_DIM) float32 in [−1, 1]: budget left, path per (budget × half orbit), coverage estimate,
    current radius / elevation in the envelope, the best gain and frontier over the known surface."""
    s = np.stack([views_left / max(budget, 1), np.minimum(1.0, 2.0 * path_m / (budget * half_orbit)), estimate,
                  0.5 * (r_norm + 1.0), 0.5 * (el_norm + 1.0), np.minimum(1.0, 10.0 * gain_scale),
                  np.minimum(1.0, 10.0 * front_scale)], axis=1)
    return (2.0 * np.clip(s, 0.0, 1.0) - 1.0).astype(np.float32)


def direction_cell(az: np.ndarray, el: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(elevation × azimuth cell, azimuth column) of viewpoint directions: the nearest grid direction."""
    els = np.radians(GRID_ELEVATIONS_DEG)
    e = np.argmin(np.abs(np.asarray(el)[..., None] - els), axis=-1)
    a = np.rint(np.asarray(az) % (2 * math.pi) / (2 * math.pi / GRID_A)).astype(np.int64) % GRID_A
    return e * GRID_A + a, a


def action_cells(action: np.ndarray, cur_az_idx: np.ndarray, r_lo: np.ndarray, r_max: np.ndarray,
                 radii: np.ndarray) -> np.ndarray:
    """Grid cell (B,) of actions (B, 3) in [−1, 1]: (r, azimuth relative to the current view, elevation),
    as ``ObservationBuilder.action_to_viewpoint`` maps them, taken to the nearest candidate. ``r_lo`` (B,
    GRID_E*GRID_A) and ``radii`` (B, GRID): the worlds' closest radius per direction and grid radii."""
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    b = len(a)
    e = np.rint(0.5 * (a[:, 2] + 1.0) * (GRID_E - 1)).astype(np.int64)
    az = (cur_az_idx + np.rint(a[:, 1] * GRID_A / 2).astype(np.int64)) % GRID_A
    d = e * GRID_A + az
    lo = r_lo[np.arange(b), d]
    r = lo + 0.5 * (a[:, 0] + 1.0) * (r_max - lo)
    cand = radii.reshape(b, GRID_E * GRID_A, GRID_R)[np.arange(b), d]  # (B, GRID_R)
    k = np.argmin(np.abs(cand - r[:, None]), axis=1)
    return d * GRID_R + k


def snap_cells(cells: np.ndarray, score: np.ndarray, radius: int, banned: np.ndarray,
               legs: np.ndarray | None = None, tolerance: float = 0.0) -> np.ndarray:
    """The cell (B,) of best ``score`` (B, GRID) within ``radius`` elevation rows and azimuth columns of each
    of ``cells`` (B,), at any of the grid's radii, skipping ``banned`` (B, GRID) cells (those flown): the
    policy says where, the maps pick the view there. Ties, and nothing allowed: the chosen cell first, then
    the nearer directions. With ``legs`` (B, GRID), the flight to each cell, and ``tolerance`` > 0: the
    shortest leg among the cells scoring within that share of the best."""
    d = cells // GRID_R
    e, a = d // GRID_A, d % GRID_A
    offs = sorted(((de, da) for de in range(-radius, radius + 1) for da in range(-radius, radius + 1)),
                  key=lambda o: (abs(o[0]) + abs(o[1]), o))
    cand = [cells]
    for de, da in offs:
        dd = np.clip(e + de, 0, GRID_E - 1) * GRID_A + (a + da) % GRID_A
        cand += [dd * GRID_R + k for k in range(GRID_R)]
    c = np.stack(cand, axis=1)  # (B, M), the chosen cell first (and again among its radii)
    sc = np.take_along_axis(np.asarray(score, np.float64), c, 1)
    sc[np.take_along_axis(banned, c, 1)] = -np.inf
    if legs is None or tolerance <= 0:
        return c[np.arange(len(c)), np.argmax(sc, axis=1)]
    best = sc.max(axis=1, keepdims=True)
    near = np.isfinite(sc) & (sc >= best - tolerance * np.abs(best))
    lg = np.where(near, np.take_along_axis(np.asarray(legs, np.float64), c, 1), np.inf)
    pick = np.where(np.isfinite(best[:, 0]), np.argmin(lg, axis=1), np.argmax(sc, axis=1))
    return c[np.arange(len(c)), pick]


def travel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``planner.base.travel_m`` for arrays of (r, azimuth, elevation) rows."""
    ang = np.arccos(np.clip((_unit(a[:, 1], a[:, 2]) * _unit(b[:, 1], b[:, 2])).sum(1), -1.0, 1.0))
    return np.hypot(0.5 * (a[:, 0] + b[:, 0]) * ang, a[:, 0] - b[:, 0])


# ---- the batched core ----------------------------------------------------------------------------------------
class SetCoverBatch:
    """``n`` missions at once over a pool of worlds (numpy only). ``reset(i)`` starts mission i on a world drawn
    from the pool; ``step(actions)`` advances all; ``observe()`` gives the actor's and the critic's inputs."""

    def __init__(self, worlds: Sequence[World], n: int = 1, seed: int = 0, path_weight: float = 0.1,
                 budget: int | None = None, aim: bool = False, nudge: bool = False, snap: int = 0,
                 noise: GainNoise | None = None, start: str = "far", snap_travel: float = 0.0) -> None:
        if not worlds:
            raise ValueError("no worlds")
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        # the mission's first view: "far", from the envelope's far radius at the lowest elevation (it sees a
        # whole side, covers nothing in detail); "prior", the grid cell whose prior term counts the most box-face
        # samples, as the model-based planner's own first pick is (the flown sac's ``initial`` 0): it covers
        self.start = start
        if aim and any(w.aim_cover is None for w in worlds):
            raise ValueError("aim needs worlds built with their aimed looks (planner.benchmarks.setcover)")
        if nudge and any(w.nudge_cover is None for w in worlds):
            raise ValueError("nudge needs worlds built with their aimed positions (planner.benchmarks.setcover)")
        if any(w.words != worlds[0].words for w in worlds):
            raise ValueError("worlds of different sample counts cannot share a batch")
        self.worlds = list(worlds)
        # a world's bits run over its reference samples, fewer than the samples drawn: the words past the
        # largest reference of the pool are zero in every world, and every popcount skips them
        w0 = max(1, -(-max(w.n_ref for w in worlds) // 64))

        def bits(w: World, k: str) -> np.ndarray:
            return getattr(w, k)[..., :w0]

        stack = {k: np.stack([getattr(w, k) for w in worlds]) for k in
                 ("vp", "init_vp", "r_lo", "prior_in", "prior_look", "init_prior_look")}
        for k in ("init_cover", "init_seen"):
            stack[k] = np.stack([bits(w, k) for w in worlds])
        # the candidates' bits transposed, (world, word, cell): popcounts then sum over words with whole rows
        # of cells at a time (a reduction over a short last axis is numpy's slow case)
        for k in ("cover", "seen"):
            stack[k + "_t"] = np.ascontiguousarray(np.stack([bits(w, k).T for w in worlds]))
        stack["coverable"] = np.bitwise_or.reduce(np.stack([bits(w, "cover") for w in worlds]), axis=1)
        # aim: each step's view takes, at the chosen position, the look that covers the most known surface not
        # yet covered — the level look or one of the world's aimed looks — as the flown sac's aim_from does
        self.aim = bool(aim)
        if self.aim:
            for k in ("aim_cover", "aim_seen"):
                stack[k] = np.stack([bits(w, k) for w in worlds])
        # nudge: the step's view may also be one of the world's aimed positions within NUDGE_M of the chosen grid
        # position, the one that covers the most known surface not yet covered (the flown sac's nudge_m); the
        # gain maps then show, per grid cell, what its best such view would gain
        self.nudge = bool(nudge)
        if self.nudge:
            for k in ("nudge_vp", "nudge_prior_look", "nudge_near"):
                stack[k] = np.stack([getattr(w, k) for w in worlds])
            for k in ("nudge_cover", "nudge_seen"):
                stack[k] = np.stack([bits(w, k) for w in worlds])
            # the aimed positions' cover bits ride behind the grid's, so one popcount pass counts both
            stack["cover_t"] = np.ascontiguousarray(np.concatenate(
                [stack["cover_t"], stack["nudge_cover"].transpose(0, 2, 1)], axis=2))
        # snap: the step flies the best cell (gain + prior, as greedy_actions weighs them) within this many rows
        # and columns of the one the action selects (snap_cells), never one flown before
        self.snap = int(snap)
        # snap_travel > 0: of the snap's cells scoring within that share of its best, the one the shortest leg
        # away (the flown sac's snap_travel)
        self.snap_travel = float(snap_travel)
        self.noise = None if noise is None or noise.off else noise
        self.pool = stack
        stack["prior_in_t"] = np.ascontiguousarray(stack["prior_in"].transpose(0, 2, 1))
        self.pool_nref = np.array([max(w.n_ref, 1) for w in worlds], np.float64)
        self.pool_nprior = np.array([max(w.n_prior, 1) for w in worlds], np.float64)
        self.pool_rmax = np.array([w.r_max for w in worlds])
        self.pool_half = np.array([math.pi * 0.5 * (w.r_min + w.r_max) for w in worlds])
        self.budget = int(budget or worlds[0].budget)
        self.n, self.W = int(n), w0
        self.path_weight = float(path_weight)
        self.rng = np.random.default_rng(seed)
        self.wid = np.zeros(self.n, np.int64)
        cols = GRID + (NUDGE_VIEWS + 1 if self.nudge else 0)
        self.cover = np.zeros((self.n, w0, cols), np.uint64)  # (mission, word, cell [, aimed position])
        # per mission, its world's neighbour lists (rows of the aimed positions)
        self._near = np.zeros((self.n, GRID, NUDGE_K) if self.nudge else (0, GRID, NUDGE_K), np.int32)
        self.seen = np.zeros((self.n, w0, GRID), np.uint64)
        self.covered = np.zeros((self.n, w0), np.uint64)
        self.known = np.zeros((self.n, w0), np.uint64)
        self.prior_live = np.zeros((self.n, PRIOR_WORDS), np.uint64)  # box-face prior no view has looked at
        self.visits = np.zeros((self.n, GRID_E * GRID_A), np.int32)
        self.cur = np.zeros((self.n, 3))
        self.path = np.zeros(self.n)
        self.t = np.zeros(self.n, np.int64)  # views flown, the initial one included
        self.flown: list[list[int]] = [[] for _ in range(self.n)]
        self.flown_mask = np.zeros((self.n, GRID), bool)
        self._field = np.zeros((self.n, GRID))  # the gain noise's lasting part, per mission and cell
        self._obs: dict[str, np.ndarray] | None = None
        self._scores: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.clean_gain: np.ndarray | None = None  # the last scores()' gain before its noise

    def reset(self, i: int, world: int | None = None, init_az: int | None = None) -> None:
        w = int(self.rng.integers(len(self.worlds))) if world is None else int(world)
        a = int(self.rng.integers(GRID_A)) if init_az is None else int(init_az)
        p = self.pool
        self.wid[i] = w
        self.cover[i], self.seen[i] = p["cover_t"][w], p["seen_t"][w]
        if self.nudge:
            self._near[i] = p["nudge_near"][w]
        if self.noise is not None:
            self._field[i] = self.rng.standard_normal(GRID)
        self._obs = self._scores = None
        self.flown_mask[i] = False
        self.path[i] = 0.0
        self.visits[i] = 0
        if self.start == "prior":
            cell = self.prior_start_cell(w, a)
            self.covered[i], self.known[i] = self.cover[i][:, cell], self.seen[i][:, cell]
            self.prior_live[i] = ~p["prior_look"][w, cell]
            self.cur[i] = p["vp"][w, cell]
            self.flown[i] = [cell]
            self.flown_mask[i, cell] = True
        else:
            self.covered[i] = p["init_cover"][w, a]
            self.known[i] = p["init_seen"][w, a]
            self.prior_live[i] = ~p["init_prior_look"][w, a]
            self.cur[i] = p["init_vp"][w, a]
            self.flown[i] = []
        self.visits[i, direction_cell(self.cur[i, 1], self.cur[i, 2])[0]] += 1
        self.t[i] = 1

    def prior_start_cell(self, w: int, az_col: int) -> int:
        """World ``w``'s "prior" first view: of the grid cells whose prior term (box-face samples in range and
        within the incidence limit, as ``nbv`` counts them before it has seen anything) is ≥ 90 % of the best
        cell's, the one nearest azimuth column ``az_col`` (the mission's start side)."""
        counts = popcount(self.pool["prior_in"][w])
        ok = np.flatnonzero(counts >= START_SHARE * counts.max())
        col = (ok // GRID_R) % GRID_A
        d = np.abs(col - int(az_col) % GRID_A)
        return int(ok[np.argmin(np.minimum(d, GRID_A - d))])

    # every array with a row per mission: what take_rows copies and state / set_state keep
    _ROWS = ("wid", "cover", "_near", "seen", "covered", "known", "prior_live", "visits", "cur", "path", "t",
             "flown_mask", "_field")

    def take_rows(self, idx: np.ndarray) -> None:
        """Mission i becomes a copy of mission ``idx[i]`` (n,): a lookahead's branches start from one state."""
        idx = np.asarray(idx, np.int64)
        for k in self._ROWS:
            v = getattr(self, k)
            if len(v) == self.n:
                setattr(self, k, v[idx].copy())
        self.flown = [list(self.flown[i]) for i in idx]
        self._obs = self._scores = None

    def state(self) -> dict[str, Any]:
        """A copy of every mission's state (``set_state`` puts it back)."""
        return {**{k: getattr(self, k).copy() for k in self._ROWS}, "flown": [list(f) for f in self.flown]}

    def set_state(self, st: dict[str, Any]) -> None:
        for k in self._ROWS:
            setattr(self, k, st[k].copy())
        self.flown = [list(f) for f in st["flown"]]
        self._obs = self._scores = None

    def set_sets(self, i: int, covered: np.ndarray, known: np.ndarray) -> None:
        """Mission i's covered and known sets from bool arrays over its world's reference samples (a flight's
        state put into the env: ``planner.benchmarks.gain_noise``)."""
        words = self.worlds[int(self.wid[i])].words
        self.covered[i] = _pack(np.asarray(covered, bool), words)[: self.W]
        self.known[i] = _pack(np.asarray(known, bool), words)[: self.W]
        self._obs = self._scores = None

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(reward, newly covered share, leg in metres) per mission; ``done()`` says which ended."""
        ar = np.arange(self.n)
        _, caz = direction_cell(self.cur[:, 1], self.cur[:, 2])
        p = self.pool
        cells = action_cells(actions, caz, p["r_lo"][self.wid], self.pool_rmax[self.wid], p["vp"][self.wid, :, 0])
        if self.snap:
            legs = self.grid_legs() if self.snap_travel > 0 else None
            cells = snap_cells(cells, self.rule_score(SNAP_PRIOR), self.snap, self.flown_mask, legs,
                               self.snap_travel)
        vp = p["vp"][self.wid, cells]
        cv, sv = self.cover[ar, :, cells], self.seen[ar, :, cells]
        plook = p["prior_look"][self.wid, cells]
        if self.aim or self.nudge:
            looks, sees, where, plooks = [cv[:, None]], [sv[:, None]], [vp[:, None]], [plook[:, None]]
            if self.aim:  # other looks from the same position
                looks.append(p["aim_cover"][self.wid, cells])
                sees.append(p["aim_seen"][self.wid, cells])
                where.append(np.repeat(vp[:, None], AIM_LOOKS, axis=1))
                plooks.append(np.repeat(plook[:, None], AIM_LOOKS, axis=1))
            if self.nudge:  # the aimed positions near it
                rows = p["nudge_near"][self.wid, cells]  # (B, NUDGE_K)
                w = self.wid[:, None]
                looks.append(p["nudge_cover"][w, rows])
                sees.append(p["nudge_seen"][w, rows])
                where.append(p["nudge_vp"][w, rows])
                plooks.append(p["nudge_prior_look"][w, rows])
            looks, sees = np.concatenate(looks, axis=1), np.concatenate(sees, axis=1)  # (B, 1 + K, W)
            pick = np.argmax(popcount(looks & (self.known & ~self.covered)[:, None]), axis=1)  # ties: level
            cv, sv = looks[ar, pick], sees[ar, pick]
            vp = np.concatenate(where, axis=1)[ar, pick]
            plook = np.concatenate(plooks, axis=1)[ar, pick]
        leg = travel(self.cur, vp)
        gained = popcount(cv & ~self.covered) / self.pool_nref[self.wid]
        self.covered |= cv
        self.known |= sv
        self.prior_live &= ~plook
        self.visits[ar, direction_cell(vp[:, 1], vp[:, 2])[0]] += 1
        self.cur = vp
        self.path += leg
        self.t += 1
        for i, c in enumerate(cells):
            self.flown[i].append(int(c))
        self.flown_mask[ar, cells] = True
        self._obs = self._scores = None
        return gained - self.path_weight * leg / self.pool_half[self.wid], gained, leg

    def grid_legs(self) -> np.ndarray:
        """The flight (B, GRID) from each mission's current view to every grid cell (``travel``)."""
        vp = self.pool["vp"][self.wid]  # (B, GRID, 3)
        return travel(np.repeat(self.cur, GRID, axis=0), vp.reshape(-1, 3)).reshape(self.n, GRID)

    def done(self) -> np.ndarray:
        return self.t >= self.budget

    def coverage(self) -> np.ndarray:
        return popcount(self.covered) / self.pool_nref[self.wid]

    def scores(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gain, prior, true gain) per grid cell (B, GRID): what the in-flight model would score (known
        surface not covered; the box-face prior no view has looked at, in reference-sample units as the
        planner weighs it) and the ground truth (reference not covered); computed once a state."""
        if self._scores is not None:
            return self._scores
        gain = np.empty((self.n, self.cover.shape[2]), np.int32)
        true = np.empty_like(gain)
        front = np.empty((self.n, GRID), np.int32)
        candidate_counts(self.cover, ~self.covered, self.known, gain, true)
        pooled_counts(self.pool["prior_in_t"], self.wid, self.prior_live, front)
        if self.nudge:
            gain, true = self._nudged_scores(gain, true)
        self.clean_gain = gain  # what the noise (if any) started from: bench gain-noise fits one to the other
        if self.noise is not None:
            gain = self._noisy(gain)
        self._scores = (gain, front, true)
        return self._scores

    def _noisy(self, gain: np.ndarray) -> np.ndarray:
        """``gain`` (B, GRID) as the in-flight model would score it (``GainNoise``)."""
        nz = self.noise
        prog = (self.t / self.budget)[:, None]
        z = math.sqrt(nz.persist) * self._field + math.sqrt(1.0 - nz.persist) * self.rng.standard_normal(gain.shape)
        g = gain * np.exp(nz.at("sigma", prog) * z)
        pos = gain > POSITIVE * gain.max(axis=1, keepdims=True)
        u = self.rng.random(gain.shape)
        g[pos & (u < nz.at("p_miss", prog))] = 0.0
        spur = ~pos & (u < nz.at("p_spurious", prog))
        top = np.maximum(g.max(axis=1, keepdims=True), 1)  # the noisy map's maximum: the fit's unit
        # a false gain is a share of the map's top, never above it: u^k has the mean 1 / (k + 1)
        k = 1.0 / np.maximum(nz.at("spurious_mean", prog), 1e-3) - 1.0
        g = np.where(spur, top * self.rng.random(gain.shape) ** np.maximum(k, 0.0), g)
        return np.rint(g).astype(np.int32)

    def _nudged_scores(self, gain: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per grid cell the gain and true gain of the view a step there takes: the level look or the best of
        the aimed positions near it, by known surface not yet covered (as ``step`` picks; ties: the level
        look, then the nearer). ``gain`` / ``true``: (B, GRID + NUDGE_VIEWS + 1), the grid's then the aimed
        positions' counts (``scores``)."""
        g, t = np.empty((self.n, GRID), np.int32), np.empty((self.n, GRID), np.int32)
        nudged_best(gain, true, self._near, GRID, g, t)
        return g, t

    def rule_score(self, prior_weight: float) -> np.ndarray:
        """The model-based rule's score per grid cell (B, GRID), travel aside: gain + ``prior_weight`` × prior.
        nbv weighs a prior sample by prior_weight per voxel of box area; the reference samples cover the surface
        about as densely as the box's prior samples cover the box: one share each."""
        gain, front, _ = self.scores()
        return gain + prior_weight * self.prior_share(front) * self.pool_nref[self.wid][:, None]

    def prior_share(self, front: np.ndarray) -> np.ndarray:
        """The prior counts of ``scores`` as a share of the world's box-face samples (the flight's scale)."""
        return front / self.pool_nprior[self.wid][:, None]

    def observe(self) -> dict[str, np.ndarray]:
        if self._obs is not None:
            return self._obs
        gain, front, true = self.scores()
        p = self.pool
        cell, caz = direction_cell(self.cur[:, 1], self.cur[:, 2])
        maps = gain_maps(gain, front, self.visits, cell, caz)
        n_known = np.maximum(popcount(self.known), 1)
        covered_known = popcount(self.covered & self.known)
        reach = popcount(p["coverable"][self.wid] & self.known & ~self.covered)
        est = covered_known / np.maximum(covered_known + reach, 1)
        lo = p["r_lo"][self.wid, cell]
        rmax = self.pool_rmax[self.wid]
        r_norm = 2.0 * (self.cur[:, 0] - lo) / np.maximum(rmax - lo, 1e-9) - 1.0
        el_norm = 2.0 * (self.cur[:, 2] - math.radians(GRID_ELEVATIONS_DEG[0])) / math.radians(
            GRID_ELEVATIONS_DEG[-1] - GRID_ELEVATIONS_DEG[0]) - 1.0
        state = state_vector(self.budget - self.t, self.budget, self.path, self.pool_half[self.wid], est,
                             r_norm, el_norm, gain.max(1) / n_known, self.prior_share(front).max(1))
        nref = self.pool_nref[self.wid]
        tm = roll_cells((true / nref[:, None]).reshape(self.n, GRID_E, GRID_A, GRID_R), caz).transpose(0, 3, 1, 2)
        truth = np.minimum(1.0, 10.0 * tm).astype(np.float32)
        tstate = np.stack([popcount(self.covered) / nref, true.max(1) / nref * 10.0], axis=1).clip(0, 1)
        self._obs = {"maps": maps, "state": state, "truth": truth, "truth_state": tstate.astype(np.float32)}
        return self._obs


def observation_space() -> spaces.Dict:
    return spaces.Dict({
        "maps": spaces.Box(0.0, 1.0, (N_MAP_CHANNELS, GRID_E, GRID_A), np.float32),
        "state": spaces.Box(-1.0, 1.0, (STATE_DIM,), np.float32),
        "truth": spaces.Box(0.0, 1.0, (N_TRUTH_CHANNELS, GRID_E, GRID_A), np.float32),
        "truth_state": spaces.Box(0.0, 1.0, (TRUTH_STATE_DIM,), np.float32),
    })


ACTOR_KEYS = ("maps", "state")


class SetCoverEnv(gym.Env):
    """One mission at a time over a pool of worlds (gymnasium API); ``options={"world": i, "init_az": j}``
    picks the world and the initial azimuth column."""

    metadata = {"render_modes": []}

    def __init__(self, worlds: Sequence[World], path_weight: float = 0.1, budget: int | None = None,
                 aim: bool = False, nudge: bool = False, snap: int = 0, noise: GainNoise | None = None,
                 start: str = "far") -> None:
        self.batch = SetCoverBatch(worlds, 1, 0, path_weight, budget, aim, nudge, snap, noise, start)
        self.observation_space = observation_space()
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v[0].copy() for k, v in self.batch.observe().items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.batch.rng = np.random.default_rng(seed)
        o = options or {}
        self.batch.reset(0, o.get("world"), o.get("init_az"))
        return self._obs(), {"world": self.batch.worlds[int(self.batch.wid[0])].name}

    def step(self, action):
        r, gained, leg = self.batch.step(np.asarray(action, np.float32).reshape(1, 3))
        done = bool(self.batch.done()[0])
        info = {"gained": float(gained[0]), "leg_m": float(leg[0]), "coverage": float(self.batch.coverage()[0])}
        return self._obs(), float(r[0]), done, False, info


def greedy_actions(batch: SetCoverBatch, travel_weight: float = 0.2, frontier_weight: float = 0.3) -> np.ndarray:
    """The model-based planner's rule on the env's own maps (gain + prior − travel, no repeats): the
    reference the learned policy must beat inside the env. Returns actions that select the argmax cell."""
    return cell_actions(batch, greedy_cells(batch, travel_weight, frontier_weight))


def greedy_cells(batch: SetCoverBatch, travel_weight: float = 0.2, frontier_weight: float = 0.3,
                 score: np.ndarray | None = None) -> np.ndarray:
    """The cells ``greedy_actions`` selects (B,); ``score`` (B, GRID) replaces the rule's gain + prior."""
    score = batch.rule_score(frontier_weight) if score is None else np.asarray(score, np.float64)
    return np.argmax(travel_score(batch, score, travel_weight), axis=1)


def travel_score(batch: SetCoverBatch, score: np.ndarray, travel_weight: float = 0.2) -> np.ndarray:
    """``score`` (B, GRID) less the greedy rule's travel term, cells flown before at −inf."""
    legs = batch.grid_legs()
    out = np.asarray(score, np.float64) - travel_weight * np.max(score, axis=1, keepdims=True) * legs / \
        batch.pool_half[batch.wid][:, None]
    out[batch.flown_mask] = -np.inf
    return out


def lookahead_cells(batch: SetCoverBatch, k: int, discover: bool = True, travel_weight: float = 0.2,
                    frontier_weight: float = 0.3) -> np.ndarray:
    """A two-step greedy rule (B,): of the ``k`` best cells by the greedy score, the one whose score plus the
    best greedy score after it is largest. The batch holds each mission ``k`` times (rows i·k … i·k + k − 1
    in one state, as ``take_rows`` makes them); every row gets its group's choice. ``discover``: the second
    step is scored on what the first would make known (the truth's line of sight: knowledge a flight does
    not have); else on what is known now, so only the overlap of the two views counts."""
    if batch.n % k:
        raise ValueError(f"a lookahead batch holds each mission k = {k} times; {batch.n} rows")
    if batch.snap:
        raise ValueError("a lookahead steps its branches to the cells it weighs: the batch cannot snap")
    m = batch.n // k
    first = travel_score(batch, batch.rule_score(frontier_weight), travel_weight)
    top = np.argsort(-first[::k], axis=1, kind="stable")[:, :k]  # (M, k), each group's rows alike
    cand = top.reshape(-1)
    s1 = first[np.arange(batch.n), cand]
    s2 = np.zeros(batch.n)
    if int(batch.t.max()) + 1 < batch.budget:
        saved = batch.state()
        known = batch.known.copy()
        batch.step(cell_actions(batch, cand))
        if not discover:
            batch.known = known
            batch._obs = batch._scores = None
        s2 = travel_score(batch, batch.rule_score(frontier_weight), travel_weight).max(axis=1)
        s2[~np.isfinite(s2)] = 0.0
        batch.set_state(saved)
    best = top[np.arange(m), np.argmax((s1 + s2).reshape(m, k), axis=1)]
    return np.repeat(best, k)


def cell_actions(batch: SetCoverBatch, cells: np.ndarray) -> np.ndarray:
    """Actions that ``action_cells`` maps to ``cells`` (the inverse of the mapping)."""
    _, caz = direction_cell(batch.cur[:, 1], batch.cur[:, 2])
    d, k = cells // GRID_R, cells % GRID_R
    e, az = d // GRID_A, d % GRID_A
    rel = ((az - caz + GRID_A // 2) % GRID_A) - GRID_A // 2
    lo = batch.pool["r_lo"][batch.wid, d]
    rmax = batch.pool_rmax[batch.wid]
    r = batch.pool["vp"][batch.wid, cells, 0]
    a0 = 2.0 * (r - lo) / np.maximum(rmax - lo, 1e-9) - 1.0
    del k
    return np.stack([a0, rel / (GRID_A / 2), 2.0 * e / (GRID_E - 1) - 1.0], axis=1).clip(-1, 1).astype(np.float32)


# ---- flight: the same observation from a model-based planner's scores ----------------------------------------
class FlightGrid:
    """A mission context's grid (``grid_viewpoints``), its map onto an ``NBVPlanner``'s candidates, and the
    radii the action is scaled over: what the flown policy needs besides the planner's scores."""

    def __init__(self, ctx: Any, candidates: Sequence[Viewpoint]) -> None:
        self.ctx = ctx
        self.grid = grid_viewpoints(ctx)
        self.cand_index = grid_index_of(candidates, self.grid)
        self.radii = np.array([v.r for v in self.grid])
        self.rae = np.array([[v.r, v.azimuth, v.elevation] for v in self.grid])  # travel()'s rows
        if ctx.envelope.mode == "thesis":
            self.r_lo = np.full(GRID_E * GRID_A, float(ctx.r_min))
        else:
            self.r_lo = np.array([min(ctx.r_inner(float(a), math.radians(e)), ctx.r_max) for e in GRID_ELEVATIONS_DEG
                                  for a in np.arange(GRID_A) * 2 * math.pi / GRID_A])
        self.half_orbit = math.pi * 0.5 * (ctx.r_min + ctx.r_max)
        self.positions = np.array([ctx.position(v) for v in self.grid])

    def nudged_gain(self, gain: np.ndarray, where: np.ndarray, aimed_gain: np.ndarray, nudge_m: float) -> np.ndarray:
        """Per grid cell (``gain`` over the grid) the larger of its own gain and that of the aimed views at
        ``where`` (A, 3) within ``nudge_m`` of it, the NUDGE_K nearest: what the env's nudged step would take."""
        if not len(where):
            return gain
        d = np.linalg.norm(self.positions[:, None] - np.asarray(where)[None], axis=2)  # (GRID, A)
        ag = np.asarray(aimed_gain, np.float64)
        within = d <= nudge_m
        best = np.where(within, ag[None], 0.0).max(axis=1)
        # a cell with more than NUDGE_K in reach weighs its NUDGE_K nearest only; every other cell's K nearest
        # hold all those in reach, so it needs no sort
        crowded = np.flatnonzero(within.sum(axis=1) > NUDGE_K)
        if len(crowded):
            order = np.argsort(d[crowded], axis=1, kind="stable")[:, :NUDGE_K]
            near = np.take_along_axis(d[crowded], order, 1) <= nudge_m
            best[crowded] = np.where(near, ag[order], 0.0).max(axis=1)
        return np.maximum(gain, best)

    def observation(self, gain: np.ndarray, frontier: np.ndarray, n_surface: float, estimate: float,
                    issued: Sequence[Viewpoint], path_m: float, budget: int,
                    nudged: tuple[np.ndarray, np.ndarray, float] | None = None) -> dict[str, np.ndarray]:
        """The actor's observation (``SetCoverBatch.observe``'s ``maps`` and ``state``; the critic's keys
        zero) from per-candidate ``gain`` (model surface it would cover) and ``frontier`` (the share of the
        box-face prior it would look at: ``nbv_grid_scores``), the model's surface size and coverage estimate,
        the views issued so far and the path flown; ``nudged`` (aimed views' positions, their gains, the
        radius): each grid cell's gain is its best nudged view's where that is more (``nudged_gain``)."""
        return self.grid_observation(self.grid_scores(gain, frontier, n_surface, estimate, nudged), issued, path_m,
                                     budget)

    def grid_scores(self, gain: np.ndarray, frontier: np.ndarray, n_surface: float, estimate: float,
                    nudged: tuple[np.ndarray, np.ndarray, float] | None = None,
                    prior_scale: float | None = None) -> GridScores:
        """Per-candidate ``gain`` / ``frontier`` (``observation``) taken onto the grid; ``prior_scale`` (default
        ``n_surface``): what turns a prior share into surface units."""
        g = np.asarray(gain, np.float64)[self.cand_index]
        if nudged is not None:
            g = self.nudged_gain(g, *nudged)
        return GridScores(g, np.asarray(frontier, np.float64)[self.cand_index], float(n_surface), float(estimate),
                          float(n_surface if prior_scale is None else prior_scale))

    def grid_observation(self, scores: GridScores, issued: Sequence[Viewpoint], path_m: float,
                         budget: int) -> dict[str, np.ndarray]:
        """``observation`` from scores already on the grid."""
        g, f = scores.gain[None], scores.prior[None]
        n_surface, estimate = scores.surface, scores.estimate
        visits = np.zeros((1, GRID_E * GRID_A), np.int32)
        for v in issued:
            visits[0, direction_cell(v.azimuth, v.elevation)[0]] += 1
        cur = issued[-1]
        cell, caz = direction_cell(np.array([cur.azimuth]), np.array([cur.elevation]))
        maps = gain_maps(g, f, visits, cell, caz)
        lo = self.r_lo[cell]
        r_norm = 2.0 * (cur.r - lo) / np.maximum(self.ctx.r_max - lo, 1e-9) - 1.0
        el_norm = np.array([2.0 * (cur.elevation - math.radians(GRID_ELEVATIONS_DEG[0])) / math.radians(
            GRID_ELEVATIONS_DEG[-1] - GRID_ELEVATIONS_DEG[0]) - 1.0])
        n = max(float(n_surface), 1.0)
        state = state_vector(np.array([budget - len(issued)]), budget, np.array([path_m]),
                             np.array([self.half_orbit]), np.array([estimate]), r_norm, el_norm,
                             np.array([g.max() / n]), np.array([f.max()]))
        return {"maps": maps[0].astype(np.float16), "state": state[0],
                "truth": np.zeros((N_TRUTH_CHANNELS, GRID_E, GRID_A), np.float16),
                "truth_state": np.zeros(TRUTH_STATE_DIM, np.float32)}

    def viewpoint(self, action: np.ndarray, cur: Viewpoint) -> Viewpoint:
        """The grid viewpoint the action selects from the current view (``action_cells``)."""
        return self.grid[self.cell(action, cur)]

    def cell(self, action: np.ndarray, cur: Viewpoint) -> int:
        """The grid cell the action selects from the current view (``action_cells``)."""
        _, caz = direction_cell(np.array([cur.azimuth]), np.array([cur.elevation]))
        return int(action_cells(np.asarray(action, np.float64).reshape(1, 3), caz, self.r_lo[None],
                                np.array([self.ctx.r_max]), self.radii[None])[0])

    def snap(self, cell: int, scores: GridScores, radius: int, flown: Sequence[int],
             score: np.ndarray | None = None, cur: Viewpoint | None = None, tolerance: float = 0.0) -> int:
        """``snap_cells`` on the flight's maps: the best cell around ``cell`` no earlier decision chose, by
        ``score`` (GRID,) or else the rule's ``scores.snap_score()``; with ``cur`` and ``tolerance`` > 0 the
        nearest to ``cur`` of those within that share of the best."""
        banned = np.zeros((1, GRID), bool)
        banned[0, list(flown)] = True
        s = scores.snap_score() if score is None else np.asarray(score, np.float64)
        legs = None
        if cur is not None and tolerance > 0:
            legs = travel(np.array([[cur.r, cur.azimuth, cur.elevation]]), self.rae)[None]
        return int(snap_cells(np.array([cell]), s[None], radius, banned, legs, tolerance)[0])


@dataclass
class GridScores:
    """What the flown policy's maps are drawn from, per grid cell (GRID,): the model surface a step there would
    cover (its best nudged view's, for a nudge-trained policy) and the share of the box-face prior it would
    look at; the model's surface size, its coverage estimate, and the surface one share of the prior stands for
    (the env: its reference's samples; the flight: the box's face area in model voxels, as ``nbv`` counts it)."""

    gain: np.ndarray
    prior: np.ndarray
    surface: float
    estimate: float
    prior_scale: float

    def snap_score(self) -> np.ndarray:
        """``snap_cells``' score, as the env weighs it: ``gain + SNAP_PRIOR × prior share × prior_scale``."""
        return self.gain + SNAP_PRIOR * self.prior * self.prior_scale


def nbv_grid_scores(nbv: Any, fg: FlightGrid, nudge_m: float = 0.0) -> GridScores:
    """The grid scores of an ``NBVPlanner``'s current model: the new surface each candidate would
    cover and its box-face prior as a share of the box's samples (``score_terms()``: the env's ``scores``
    counts the same two), its target surface and the covered share of it (the training env's estimate
    counts only what some candidate can cover: this one runs a little lower). ``nudge_m`` > 0 (a policy
    trained with ``--nudge``): a grid cell's gain is the best of its own and the model's aimed views within
    that distance (``NBVPlanner.gain_terms``), as the env's maps show it."""
    nudged = None
    if nudge_m > 0:
        gain, prior, aimed, aimed_gain = nbv.gain_terms()
        where = np.array([nbv.ctx.position(v) for v in aimed]).reshape(-1, 3)
        nudged = (where, aimed_gain, float(nudge_m))
    else:
        terms = nbv.score_terms(terms=nbv._decision_terms())  # no frontier channel in the observation
        gain = np.asarray(terms[0], np.float64)
        prior = np.asarray(terms[2], np.float64) if len(terms) > 2 else np.zeros_like(gain)
    if nbv.prior_weight > 0:  # the prior term counts prior_weight × voxels per sample: back to samples
        prior = prior / (nbv.prior_weight * nbv._prior_area * max(len(nbv._prior_pts), 1))
    surface = float(getattr(nbv, "_target_surface", 0))
    covered = float(getattr(nbv, "_target_covered", 0))
    # nbv weighs a prior sample as the box area it stands for: the whole box, in its model's voxels
    box = float(nbv._prior_area) * len(nbv._prior_pts)
    return fg.grid_scores(gain, prior, surface, covered / surface if surface > 0 else 0.0, nudged, box)
