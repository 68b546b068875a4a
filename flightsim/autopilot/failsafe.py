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
        self.enabled = True  # NAV_DLL_ACT 3 (return); 0 disables

    def heartbeat(self, mav_type: int) -> None:
        if mav_type == MAV_TYPE_GCS:
            self.last_heartbeat = self._clock()
            self.tripped = False

    def silent_s(self) -> float | None:
        return None if self.last_heartbeat is None else self._clock() - self.last_heartbeat

    def check(self, armed: bool, airborne: bool, mode: str) -> bool:
        """True once, when the vehicle should return to launch now."""
        silent = self.silent_s()
        if not self.enabled or self.tripped or silent is None or silent < self.timeout_s:
            return False
        if not (armed and airborne and mode in ACTS_IN):
            return False
        self.tripped = True
        return True


class BatteryFailsafe:
    """PX4's COM_LOW_BAT_ACT: a warning at the low level; at the critical level return (3) or land (2); at the
    emergency level land where it is (2, 3); 0 only warns. Each level acts once per flight."""

    def __init__(self, action: int = 3):
        self.action = int(action)
        self.reached = 0  # the highest charge state acted on (battery.CHARGE_*)

    def check(self, charge_state: int, percent: float, armed: bool, airborne: bool,
              mode: str) -> tuple[str | None, str] | None:
        """(mode to enter or None, message) once when a new level is reached while armed; else None."""
        if not armed or charge_state <= self.reached or charge_state < 2:
            return None
        self.reached = charge_state
        what = {2: "low", 3: "critical", 4: "emergency"}.get(charge_state, "failed")
        text = f"Battery {what}: {percent:.0f}% left"
        if not airborne or self.action == 0 or charge_state == 2:
            return None, text
        if charge_state == 3 and self.action == 3:
            return (None if mode in ("RTL", "LAND") else "RTL"), text + ", returning to launch"
        return (None if mode == "LAND" else "LAND"), text + ", landing"


class Geofence:
    """PX4's GF_MAX_HOR_DIST (radius about home) and GF_MAX_VER_DIST (ceiling above home), 0 = off; GF_ACTION
    1 warns, 3 returns, 5 lands. A breach acts once; the fence re-arms when the vehicle is back inside."""

    def __init__(self, max_hor_m: float = 2000.0, max_ver_m: float = 300.0, action: int = 3):
        self.max_hor_m, self.max_ver_m, self.action = float(max_hor_m), float(max_ver_m), int(action)
        self.breached = False

    @property
    def enabled(self) -> bool:
        return self.action != 0 and (self.max_hor_m > 0 or self.max_ver_m > 0)

    def outside(self, dist_m: float, height_m: float) -> str | None:
        if self.max_hor_m > 0 and dist_m > self.max_hor_m:
            return f"{dist_m:.0f} m from home, fence radius {self.max_hor_m:.0f} m"
        if self.max_ver_m > 0 and height_m > self.max_ver_m:
            return f"{height_m:.0f} m above home, fence ceiling {self.max_ver_m:.0f} m"
        return None

    def check(self, dist_m: float, height_m: float, armed: bool, airborne: bool,
              mode: str) -> tuple[str | None, str] | None:
        why = self.outside(dist_m, height_m) if self.enabled else None
        if why is None:
            self.breached = False
            return None
        if self.breached or not (armed and airborne):
            return None
        self.breached = True
        if self.action == 3 and mode not in ("RTL", "LAND"):
            return "RTL", f"Geofence breached ({why}): returning to launch"
        if self.action == 5 and mode != "LAND":
            return "LAND", f"Geofence breached ({why}): landing"
        return None, f"Geofence breached ({why})"
