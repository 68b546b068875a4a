"""The vehicle's own data-link failsafe: a ground station that falls silent gets its vehicle back home.

Like PX4's COM_DL_LOSS_T: once a ground station's HEARTBEAT has been seen, an airborne vehicle that hears none
for ``timeout_s`` (wall-clock seconds: the link is real even when the simulation runs faster) returns to
launch. A vehicle already returning or landing is left alone; a heartbeat re-arms the failsafe, and a ground
station that comes back may take the vehicle over (new mission + start) without arming it again.
"""

from __future__ import annotations

import time
from collections.abc import Callable

MAV_TYPE_GCS = 6
ACTS_IN = ("MISSION", "HOLD", "TAKEOFF")


class LinkLossFailsafe:
    def __init__(self, timeout_s: float = 20.0, clock: Callable[[], float] = time.monotonic):
        if not timeout_s > 0:
            raise ValueError(f"link-loss timeout must be positive, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self.last_heartbeat: float | None = None
        self.tripped = False

    def heartbeat(self, mav_type: int) -> None:
        if mav_type == MAV_TYPE_GCS:
            self.last_heartbeat = self._clock()
            self.tripped = False

    def silent_s(self) -> float | None:
        return None if self.last_heartbeat is None else self._clock() - self.last_heartbeat

    def check(self, armed: bool, airborne: bool, mode: str) -> bool:
        """True once, when the vehicle should return to launch now."""
        silent = self.silent_s()
        if self.tripped or silent is None or silent < self.timeout_s:
            return False
        if not (armed and airborne and mode in ACTS_IN):
            return False
        self.tripped = True
        return True
