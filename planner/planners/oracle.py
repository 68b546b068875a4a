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
from planner.base import PlanContext, Planner, travel_m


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
        self.options = {}  # the ground truth is large and not part of a mission's state

    def _propose(self) -> Viewpoint | None:
        gain = (self.covers & ~self.seen).sum(axis=1).astype(np.float64)
        if self.issued:
            last = self.issued[-1]
            legs = np.array([travel_m(self.ctx.center, last, v) for v in self.candidates])
            gain -= 1e-6 * legs  # only breaks ties: never trades a sample for distance
        k = int(np.argmax(gain))
        self.seen |= self.covers[k]
        return self.candidates[k]
