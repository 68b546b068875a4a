"""Cascaded multirotor position controller for JSBSim's F450 (docs/vehicle.md §Controller).

position → velocity (P, speed-limited, braking-distance shaped) → acceleration (PI on velocity)
→ tilt (small-angle inversion of thrust direction) → body-rate reference (P on tilt) into the F450's own
rate-loop FCS; climb rate → collective through the thrust ∝ throttle² law.  Written by hand because no
library ships a controller for JSBSim's F450 FCS (it takes body-rate references only).

Pure arithmetic on floats (no numpy) because it runs at every 10 ms step and is the simulation's hot loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

G = 9.80665
RATE_PER_NORM = 0.75  # rad/s of body rate per unit of fcs/*-cmd-norm (F450 FlightControl.xml pure_gain)


@dataclass
class Gains:
    hover_collective: float = 0.41
    kp_pos_xy: float = 1.0  # 1/s
    kp_pos_z: float = 1.2  # 1/s
    kv_xy: float = 3.0  # 1/s (2.2 overshot a 10 m leg by 0.8 m, a climb-and-leg by 1.2 m: photos off their view)
    ki_v_xy: float = 0.4  # 1/s²
    kv_z: float = 3.0  # 1/s
    ki_v_z: float = 1.5  # 1/s²
    kp_tilt: float = 6.0  # 1/s: tilt error → body rate
    kp_yaw: float = 1.5  # 1/s
    max_tilt: float = math.radians(25.0)
    max_acc_xy: float = 4.0  # m/s²
    brake_acc: float = 1.5  # m/s²: deceleration the approach profile plans with (what the tilt loop can track)
    max_climb: float = 3.0  # m/s
    max_descent: float = 1.5  # m/s
    max_yaw_rate: float = 0.7  # rad/s (the FCS saturates at 0.75)
    max_int_acc: float = 2.0  # m/s²: anti-windup bound on each velocity integrator


@dataclass
class Command:
    """F450 FCS inputs: rate references as normalised stick deflections and the collective."""

    aileron: float  # + roll right
    elevator: float  # + nose up
    rudder: float  # + yaw right (heading increases)
    throttle: float  # collective, [0, 1]


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class PositionController:
    """One instance per vehicle; keeps the velocity integrators between calls."""

    def __init__(self, gains: Gains | None = None):
        self.g = gains or Gains()
        self.reset()

    def reset(self) -> None:
        self.int_e = self.int_n = self.int_u = 0.0

    def update(
        self,
        dt: float,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        roll: float,
        pitch: float,
        yaw: float,
        target: tuple[float, float, float],
        target_yaw: float,
        max_speed: float,
        on_ground: bool = False,
    ) -> Command:
        """Angles in the vehicle's convention: roll + right wing down, pitch + nose up, yaw ENU (CCW from east)."""
        g = self.g
        # Position → velocity: proportional, but never faster than what brakes to a stop at the target.
        de, dn, du = target[0] - pos[0], target[1] - pos[1], target[2] - pos[2]
        dxy = math.hypot(de, dn)
        if dxy > 1e-6:
            sp = min(g.kp_pos_xy * dxy, math.sqrt(2.0 * g.brake_acc * dxy), max_speed)
            ve_d, vn_d = sp * de / dxy, sp * dn / dxy
        else:
            ve_d = vn_d = 0.0
        vu_d = _clip(g.kp_pos_z * du, -g.max_descent, g.max_climb)

        # Velocity → acceleration (PI); integrators frozen on the ground, where they could only wind up.
        ee, en, eu = ve_d - vel[0], vn_d - vel[1], vu_d - vel[2]
        if not on_ground:
            lim = g.max_int_acc
            self.int_e = _clip(self.int_e + g.ki_v_xy * ee * dt, -lim, lim)
            self.int_n = _clip(self.int_n + g.ki_v_xy * en * dt, -lim, lim)
            self.int_u = _clip(self.int_u + g.ki_v_z * eu * dt, -lim, lim)
        ae = g.kv_xy * ee + self.int_e
        an = g.kv_xy * en + self.int_n
        a_xy = math.hypot(ae, an)
        if a_xy > g.max_acc_xy:
            ae, an = ae * g.max_acc_xy / a_xy, an * g.max_acc_xy / a_xy
        au = g.kv_z * eu + self.int_u

        # Acceleration → tilt, in the heading frame (forward, left).
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = ae * cy + an * sy
        a_left = -ae * sy + an * cy
        pitch_d = _clip(-math.atan2(a_fwd, G), -g.max_tilt, g.max_tilt)  # nose down to accelerate forward
        roll_d = _clip(math.atan2(-a_left * math.cos(pitch_d), G), -g.max_tilt, g.max_tilt)
        if on_ground:
            pitch_d = roll_d = 0.0

        # Tilt → body-rate reference; the FCS's rate PID does the rest.
        p_ref = g.kp_tilt * (roll_d - roll)
        q_ref = g.kp_tilt * (pitch_d - pitch)
        yaw_rate_d = _clip(g.kp_yaw * wrap_pi(target_yaw - yaw), -g.max_yaw_rate, g.max_yaw_rate)
        r_ref = -yaw_rate_d  # body r (z down) turns the heading clockwise, i.e. ENU yaw decreases

        # Climb → collective: thrust ∝ throttle², divided by the tilt so the vertical share stays.
        tilt = max(0.3, math.cos(roll) * math.cos(pitch))
        thrust_ratio = max(0.05, 1.0 + au / G) / tilt
        throttle = _clip(g.hover_collective * math.sqrt(thrust_ratio), 0.0, 1.0)
        return Command(
            aileron=_clip(p_ref / RATE_PER_NORM, -1.0, 1.0),
            elevator=_clip(q_ref / RATE_PER_NORM, -1.0, 1.0),
            rudder=_clip(r_ref / RATE_PER_NORM, -1.0, 1.0),
            throttle=throttle,
        )
