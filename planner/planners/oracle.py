"""`oracle`: the benchmark's ceiling — greedy set cover over a dense candidate set with ground-truth visibility.

It is given what no real mission has: for every candidate viewpoint, the target surface samples it would
cover (``covers``: candidates × samples, computed by the benchmark by ray casting the scene). Each step it
flies the candidate that covers the most samples not yet covered (ties broken by the shorter leg); greedy set
cover is within 1 − 1/e of the best possible coverage for any budget. It is a benchmark reference, not a
mission planner: it is not in ``PLANNER_NAMES`` and refuses to start without ground truth.

Options: ``candidates`` (list of Viewpoint or (r, az, el)), ``covers`` (bool array, one row per candidate).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import PlanContext, Planner


class OraclePlanner(Planner):
    name = "oracle"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        cands, covers = options.get("candidates"), options.get("covers")
        if cands is None or covers is None:
            raise ValueError("the oracle needs ground truth: options 'candidates' and 'covers' (benchmark only)")
        self.candidates = [v if isinstance(v, Viewpoint) else Viewpoint(*map(float, v)) for v in cands]
        self.covers = np.asarray(covers, bool)
        if self.covers.ndim != 2 or len(self.covers) != len(self.candidates):
            raise ValueError(f"covers must be (len(candidates), n_samples), got {self.covers.shape} for "
                             f"{len(self.candidates)} candidates")
        self.seen = np.zeros(self.covers.shape[1], bool)
        # unit directions and radii of the candidates, for every leg at once (planner.base.travel_m's formula)
        az = np.array([v.azimuth for v in self.candidates])
        el = np.array([v.elevation for v in self.candidates])
        self._dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
        self._radii = np.array([v.r for v in self.candidates])
        self.options = {}  # the ground truth is large and not part of a mission's state

    def _propose(self) -> Viewpoint | None:
        gain = (self.covers & ~self.seen).sum(axis=1).astype(np.float64)
        if self.issued:
            legs = self._legs(self.issued[-1])
            gain -= 1e-6 * legs  # only breaks ties: never trades a sample for distance
        k = int(np.argmax(gain))
        self.seen |= self.covers[k]
        return self.candidates[k]

    def _legs(self, last: Viewpoint) -> np.ndarray:
        """``travel_m(center, last, c)`` for every candidate c, vectorised."""
        d = np.array([np.cos(last.elevation) * np.cos(last.azimuth), np.cos(last.elevation) * np.sin(last.azimuth),
                      np.sin(last.elevation)])
        ang = np.arccos(np.clip(self._dirs @ d, -1.0, 1.0))
        return np.hypot(0.5 * (last.r + self._radii) * ang, last.r - self._radii)
