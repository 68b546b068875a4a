"""The vehicle's identity as ground stations read it: a quadrotor on the PX4 autopilot convention.

PX4 puts its flight mode in HEARTBEAT.custom_mode as bytes: main mode in bits 16-23, sub mode (of AUTO) in bits
24-31 (px4_custom_mode.h); ground stations decode it only when the heartbeat says ``MAV_AUTOPILOT_PX4``
(pymavlink's ``interpret_px4_mode``, MAVProxy, QGroundControl's PX4 plugin). Our modes are all AUTO sub modes;
READY (disarmed on the ground) is shown as Hold, which is what a landed PX4 shows after a mission.
"""

from __future__ import annotations

MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = 2, 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
FLAG_CUSTOM, FLAG_AUTO, FLAG_GUIDED, FLAG_STABILIZE, FLAG_ARMED = 1, 4, 8, 16, 128

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

# our mode -> (main, sub)
PX4_MODE = {"READY": (MAIN_AUTO, SUB_LOITER), "HOLD": (MAIN_AUTO, SUB_LOITER), "TAKEOFF": (MAIN_AUTO, SUB_TAKEOFF),
            "MISSION": (MAIN_AUTO, SUB_MISSION), "RTL": (MAIN_AUTO, SUB_RTL), "LAND": (MAIN_AUTO, SUB_LAND)}
_FROM_PX4 = {(MAIN_AUTO, SUB_LOITER): "HOLD", (MAIN_AUTO, SUB_TAKEOFF): "TAKEOFF",
             (MAIN_AUTO, SUB_MISSION): "MISSION", (MAIN_AUTO, SUB_RTL): "RTL", (MAIN_AUTO, SUB_LAND): "LAND"}
_MAIN_NAMES = {MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_AUTO: "AUTO",
               MAIN_ACRO: "ACRO", MAIN_OFFBOARD: "OFFBOARD", MAIN_STABILIZED: "STABILIZED"}


def custom_mode(mode: str) -> int:
    main, sub = PX4_MODE[mode]
    return (sub << 24) | (main << 16)


def base_mode(mode: str, armed: bool) -> int:
    """PX4's flags for an AUTO mode: custom mode + auto + guided + stabilised, and armed."""
    return FLAG_CUSTOM | FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE | (FLAG_ARMED if armed else 0)


def heartbeat(mode: str, armed: bool, critical: bool = False) -> dict:
    """The HEARTBEAT fields for this vehicle now."""
    status = MAV_STATE_CRITICAL if critical else (MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY)
    return {"type": MAV_TYPE_QUADROTOR, "autopilot": MAV_AUTOPILOT_PX4, "base_mode": base_mode(mode, armed),
            "custom_mode": custom_mode(mode), "system_status": status, "mavlink_version": 3}


def describe(main: int, sub: int) -> str:
    name = _MAIN_NAMES.get(main, f"main mode {main}")
    return f"{name}.{sub}" if main == MAIN_AUTO else name


def mode_from_px4(main: int, sub: int) -> str | None:
    """Our mode for a PX4 (main, sub) pair a ground station asks for; None if this vehicle does not fly it."""
    return _FROM_PX4.get((int(main), int(sub)))


def mode_from_set_mode(base: int, custom: int) -> tuple[str | None, str]:
    """SET_MODE's (base_mode, custom_mode) → (our mode or None, what was asked, for the refusal)."""
    main, sub = (int(custom) >> 16) & 0xFF, (int(custom) >> 24) & 0xFF
    if not int(base) & FLAG_CUSTOM:
        return None, f"base mode {int(base)} without a custom mode"
    return mode_from_px4(main, sub), describe(main, sub)
