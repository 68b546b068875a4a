"""JSBSim's bundled F450 quadcopter flown by our cascaded position controller (flightsim/controller.py).

Positions are local ENU metres about the scene origin, yaw is ENU (rad, CCW from east). The F450 is
flown over flat terrain at elevation 0; JSBSim's own geodetic position is an internal detail (the
autopilot maps ENU to geodetic about its configurable home in conventions/geo.py).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from flightsim.controller import Command, Gains, PositionController

FT = 0.3048
GEAR_HEIGHT_M = 0.1524  # CG above the F450's contact points (Gear.xml): where the CG sits when landed
GROUND_DT = 0.0025  # s: physics step while within 0.5 m of the ground
_SIM_LAT, _SIM_LON = 47.397742, 8.545594  # where JSBSim flies internally; any point works over flat terrain


@dataclass
class VehicleState:
    time_s: float
    position: np.ndarray  # ENU m (centre of gravity)
    velocity: np.ndarray  # ENU m/s
    roll: float  # rad, + right wing down
    pitch: float  # rad, + nose up
    yaw: float  # rad, ENU: CCW from east
    on_ground: bool
    armed: bool
    throttle: float = 0.0
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """JSBSim prints its model report from C++ straight to fds 1 and 2: only an fd-level redirect silences it."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        with contextlib.suppress(Exception):  # C++ iostreams go through C stdio: flush it before restoring
            ctypes.CDLL(None).fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        os.close(devnull)


def _yaw_to_psi(yaw: float) -> float:
    return (math.pi / 2.0 - yaw) % (2.0 * math.pi)


class F450:
    """One simulated quadcopter. ``step`` advances sim time; the controller runs every ``dt``."""

    def __init__(
        self,
        dt: float = 0.01,
        start_position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        start_yaw: float = 0.0,
        wind_enu: tuple[float, float, float] = (0.0, 0.0, 0.0),
        turbulence: float = 0.0,
        seed: int = 0,
        gains: Gains | None = None,
    ):
        import jsbsim  # heavy C++ extension: imported here so importing this module stays cheap

        if not 0.0 < dt <= 0.02:
            raise ValueError(f"dt must be in (0, 0.02] s (the F450 degrades beyond), got {dt}")
        start = np.asarray(start_position, dtype=np.float64)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"start_position must be 3 finite numbers (ENU m), got {start_position!r}")
        self.dt = float(dt)
        airborne = start[2] > GEAR_HEIGHT_M + 0.3
        self._origin_offset = start.copy()
        self._origin_offset[2] = 0.0
        with _quiet_stdout():
            fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
            fdm.set_debug_level(0)
            if not fdm.load_model("F450"):
                raise RuntimeError("JSBSim could not load its bundled F450 model")
        self.fdm = fdm
        self._cur_dt = self.dt if airborne else min(self.dt, GROUND_DT)
        fdm.set_dt(self._cur_dt)
        fdm["simulation/randomseed"] = int(seed)
        fdm["ic/lat-geod-deg"] = _SIM_LAT
        fdm["ic/long-gc-deg"] = _SIM_LON
        fdm["ic/terrain-elevation-ft"] = 0.0
        fdm["ic/h-agl-ft"] = (start[2] if airborne else GEAR_HEIGHT_M + 0.002) / FT
        fdm["ic/psi-true-deg"] = math.degrees(_yaw_to_psi(start_yaw))
        for k in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec"):
            fdm[k] = 0.0
        with _quiet_stdout():
            if not fdm.run_ic():
                raise RuntimeError("JSBSim F450 initial conditions failed")
        fdm["propulsion/set-running"] = -1
        self.set_wind(wind_enu)
        self.set_turbulence(turbulence)
        self.controller = PositionController(gains)
        self._armed = airborne  # a vehicle placed in the air is flying; one on the ground waits for arm()
        self._pending = 0.0
        self._parked_s = 0.0  # sim time spent parked (disarmed on the ground), when JSBSim is not run
        self._grounded_s = 0.0  # how long it has been disarmed on the ground
        self._cmd = Command(0.0, 0.0, 0.0, 0.0)
        pos = self._position()
        self._target = pos.copy()
        self._target_yaw = float(start_yaw)
        self._max_speed = 5.0
        if airborne:  # spin the motors up at hover so the first second is not a free fall
            self._apply(Command(0.0, 0.0, 0.0, self.controller.g.hover_collective))
        else:
            self._apply_disarmed()

    # --- environment -----------------------------------------------------------------------------------
    def set_wind(self, wind_enu: tuple[float, float, float]) -> None:
        w = np.asarray(wind_enu, dtype=np.float64)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise ValueError(f"wind_enu must be 3 finite numbers (E, N, U m/s), got {wind_enu!r}")
        self.fdm["atmosphere/wind-east-fps"] = w[0] / FT
        self.fdm["atmosphere/wind-north-fps"] = w[1] / FT
        self.fdm["atmosphere/wind-down-fps"] = -w[2] / FT

    def set_turbulence(self, wind_at_20ft_mps: float) -> None:
        """MIL-F-8785C (Tustin) turbulence scaled by the wind speed at 20 ft; 0 turns it off."""
        if not math.isfinite(wind_at_20ft_mps) or wind_at_20ft_mps < 0:
            raise ValueError(f"turbulence must be a non-negative wind speed in m/s, got {wind_at_20ft_mps}")
        if wind_at_20ft_mps == 0:
            self.fdm["atmosphere/turb-type"] = 0
            return
        self.fdm["atmosphere/turb-type"] = 4
        self.fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = wind_at_20ft_mps / FT
        # light below 15 kt, moderate to 30 kt, severe beyond (the MIL spec's own bands)
        self.fdm["atmosphere/turbulence/milspec/severity"] = (
            1 if wind_at_20ft_mps < 7.7 else 3 if wind_at_20ft_mps < 15.4 else 5
        )

    # --- commands -----------------------------------------------------------------------------------------
    def arm(self) -> None:
        if not self._armed:
            self.controller.reset()
            self._target = self._position()
            self._target_yaw = self._yaw()
        self._armed = True

    def disarm(self) -> None:
        self._armed = False
        self.controller.reset()
        self._apply_disarmed()

    @property
    def armed(self) -> bool:
        return self._armed

    def set_target(self, position_enu, yaw: float, max_speed: float = 5.0) -> None:
        p = np.asarray(position_enu, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"target must be 3 finite numbers (ENU m), got {position_enu!r}")
        if not math.isfinite(yaw):
            raise ValueError(f"target yaw must be finite, got {yaw}")
        if not math.isfinite(max_speed) or max_speed <= 0:
            raise ValueError(f"max_speed must be positive, got {max_speed}")
        self._target = p
        self._target_yaw = float(yaw)
        self._max_speed = float(max_speed)

    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    # --- simulation --------------------------------------------------------------------------------------
    def step(self, seconds: float) -> VehicleState:
        """Advance sim time by ``seconds`` (accumulated, so many small steps add up exactly to whole dts)."""
        if seconds < 0 or not math.isfinite(seconds):
            raise ValueError(f"cannot step by {seconds} s")
        self._pending += seconds
        while True:
            # Ground contact is unstable at dt 0.01 (the F450 tips over): near the ground step finer.
            h = self.fdm["position/h-agl-ft"] * FT
            dt = self.dt if h > GEAR_HEIGHT_M + 0.5 else min(self.dt, GROUND_DT)
            if self._pending < dt - 1e-9:
                break
            if dt != self._cur_dt:
                self.fdm.set_dt(dt)
                self._cur_dt = dt
            self._tick(dt)
            self._pending -= dt
        return self.state

    def _tick(self, dt: float) -> None:
        f = self.fdm
        if not self._armed and self._parked():
            # JSBSim's F450 gear barely grips: disarmed on the ground it slid 1–3 m a minute in a 3 m/s wind,
            # where real static friction (~7 N against ~0.3 N of drag) holds it; parked, it stays put
            self._parked_s += dt
            return
        self._grounded_s = 0.0 if self._armed else self._grounded_s
        if self._armed:
            pos = self._position()
            vel = (f["velocities/v-east-fps"] * FT, f["velocities/v-north-fps"] * FT, -f["velocities/v-down-fps"] * FT)
            cmd = self.controller.update(
                dt, (pos[0], pos[1], pos[2]), vel, f["attitude/phi-rad"], f["attitude/theta-rad"],
                self._yaw(), (self._target[0], self._target[1], self._target[2]), self._target_yaw,
                self._max_speed, on_ground=self._on_ground(),
            )
            self._apply(cmd)
        if not f.run():
            raise RuntimeError("JSBSim F450 step failed")

    def _parked(self) -> bool:
        """Disarmed on the ground for over a second (settled on its gear)."""
        if self._parked_s > 0.0 and self._grounded_s > 1.0:
            return True
        self._grounded_s = self._grounded_s + self._cur_dt if self._on_ground() else 0.0
        return self._grounded_s > 1.0

    def _apply(self, cmd: Command) -> None:
        f = self.fdm
        f["fcs/ScasEngage"] = 1.0
        f["fcs/aileron-cmd-norm"] = cmd.aileron
        f["fcs/elevator-cmd-norm"] = cmd.elevator
        f["fcs/rudder-cmd-norm"] = cmd.rudder
        f["fcs/throttle-cmd-norm"] = cmd.throttle
        self._cmd = cmd

    def _apply_disarmed(self) -> None:
        f = self.fdm
        f["fcs/ScasEngage"] = 0.0  # the rate PIDs would otherwise spin motors against the ground
        for k in ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm", "fcs/throttle-cmd-norm"):
            f[k] = 0.0
        self._cmd = Command(0.0, 0.0, 0.0, 0.0)

    def _position(self) -> np.ndarray:
        f = self.fdm
        return np.array([
            f["position/from-start-neu-e-ft"] * FT + self._origin_offset[0],
            f["position/from-start-neu-n-ft"] * FT + self._origin_offset[1],
            f["position/h-agl-ft"] * FT,
        ])

    def _yaw(self) -> float:
        return math.atan2(math.cos(self.fdm["attitude/psi-rad"]), math.sin(self.fdm["attitude/psi-rad"]))

    def _on_ground(self) -> bool:
        f = self.fdm
        return bool(f["gear/unit[0]/WOW"] or f["gear/unit[1]/WOW"] or f["gear/unit[2]/WOW"])

    @property
    def state(self) -> VehicleState:
        f = self.fdm
        vel = np.array([f["velocities/v-east-fps"], f["velocities/v-north-fps"], -f["velocities/v-down-fps"]]) * FT
        return VehicleState(
            time_s=float(f["simulation/sim-time-sec"]) + self._parked_s,
            position=self._position(),
            velocity=vel,
            roll=float(f["attitude/phi-rad"]),
            pitch=float(f["attitude/theta-rad"]),
            yaw=self._yaw(),
            on_ground=self._on_ground(),
            armed=self._armed,
            throttle=float(self._cmd.throttle),
            target=self._target.copy(),
        )

    def fly_to(self, position_enu, yaw: float, acceptance_m: float = 1.0, timeout_s: float = 60.0,
               max_speed: float = 5.0) -> bool:
        """Sim-time helper: fly until within ``acceptance_m`` of the point (3D) or ``timeout_s`` of sim time."""
        if not self._armed:
            raise RuntimeError("vehicle is disarmed: arm() before fly_to()")
        self.set_target(position_enu, yaw, max_speed)
        t_end = self.state.time_s + timeout_s
        while True:
            st = self.step(0.1)
            if float(np.linalg.norm(st.position - self._target)) <= acceptance_m:
                return True
            if st.time_s >= t_end:
                return False
