"""Return to launch: climb to a safe altitude, fly home at it, descend onto home (touch-down is the mode machine's)."""

from __future__ import annotations

import numpy as np

from flightsim.vehicle import F450, VehicleState


class ReturnToLaunch:
    """Phases "" (not started) → climb → return → land; ``step`` moves the vehicle's target between them."""

    def __init__(self, vehicle: F450, home_enu: np.ndarray, min_alt_m: float):
        self.vehicle = vehicle
        self.home_enu = np.asarray(home_enu, dtype=float)
        self.min_alt_m = float(min_alt_m)
        self.phase = ""
        self._alt = self.min_alt_m

    def reset(self) -> None:
        self.phase = ""

    def step(self, st: VehicleState, speed: float) -> None:
        home = np.array([self.home_enu[0], self.home_enu[1], 0.0])
        if self.phase == "":
            self.phase = "climb"
            self._alt = max(self.min_alt_m, st.position[2])
            self.vehicle.set_target((st.position[0], st.position[1], self._alt), st.yaw, speed)
        if self.phase == "climb" and st.position[2] > self._alt - 0.5:
            self.phase = "return"
            self.vehicle.set_target((home[0], home[1], self._alt), st.yaw, speed)
        if self.phase == "return" and np.hypot(*(st.position[:2] - home[:2])) < 1.0:
            self.phase = "land"
            self.vehicle.set_target(home, st.yaw, speed)
