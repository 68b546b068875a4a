"""The flight pack: drained by the F450's motor current as JSBSim computes it (its DJI E305 brushless motors,
about 7 A each in a hover), reported as BATTERY_STATUS and in SYS_STATUS."""

from __future__ import annotations

AVIONICS_A = 0.3  # flight controller, GPS, radio: drawn whenever the vehicle is powered
CELL_FULL_V, CELL_EMPTY_V, PACK_OHM = 4.2, 3.5, 0.015
CHARGE_OK, CHARGE_LOW, CHARGE_CRITICAL, CHARGE_EMERGENCY = 1, 2, 3, 4  # MAV_BATTERY_CHARGE_STATE


def motor_current_a(vehicle) -> float:
    """Sum of the four motors' current (A) from JSBSim's brushless-motor model; 0 while disarmed (JSBSim reports a
    meaningless negative current for stopped motors)."""
    if not vehicle.armed:
        return 0.0
    f = vehicle.fdm
    return float(sum(max(0.0, f[f"propulsion/engine[{i}]/current-amperes"]) for i in range(4)))


class Battery:
    """A LiPo pack of ``capacity_mah`` and ``cells`` in series. ``drain(current_a, sim_dt)`` integrates the draw;
    the voltage follows the remaining charge (4.2 → 3.5 V per cell) minus the sag of the draw."""

    def __init__(self, capacity_mah: float = 30000.0, cells: int = 4):
        self.capacity_mah = float(capacity_mah)
        self.cells = int(cells)
        self.consumed_mah = 0.0
        self.current_a = AVIONICS_A
        self._avg_a = AVIONICS_A
        self.thresholds = (0.15, 0.07, 0.05)  # low, critical, emergency (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR)

    def drain(self, current_a: float, sim_dt: float) -> None:
        self.current_a = max(0.0, float(current_a)) + AVIONICS_A
        self.consumed_mah = min(self.capacity_mah, self.consumed_mah + self.current_a * sim_dt / 3.6)
        a = min(1.0, sim_dt / 10.0)  # a 10 s average for the time-remaining estimate
        self._avg_a += a * (self.current_a - self._avg_a)

    @property
    def remaining(self) -> float:
        """Charge left, 0..1."""
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah) if self.capacity_mah > 0 else 0.0

    @property
    def percent(self) -> float:
        return 100.0 * self.remaining

    @property
    def voltage_v(self) -> float:
        cell = CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * self.remaining
        return max(0.0, self.cells * cell - PACK_OHM * self.current_a)

    @property
    def charge_state(self) -> int:
        low, crit, emerg = self.thresholds
        r = self.remaining
        return CHARGE_EMERGENCY if r <= emerg else CHARGE_CRITICAL if r <= crit else CHARGE_LOW if r <= low \
            else CHARGE_OK

    def time_remaining_s(self) -> int:
        left_mah = self.capacity_mah - self.consumed_mah
        return int(left_mah * 3.6 / self._avg_a) if self._avg_a > 0 else 0

    def battery_status(self) -> dict:
        """BATTERY_STATUS fields (cell voltages in mV, 65535 = no such cell)."""
        cell_mv = int(round(1000.0 * self.voltage_v / self.cells))
        cells = [min(cell_mv, 65534)] * min(self.cells, 10) + [65535] * (10 - min(self.cells, 10))
        return {"id": 0, "battery_function": 1, "type": 1, "temperature": 32767, "voltages": cells,
                "current_battery": int(round(self.current_a * 100)), "current_consumed": int(self.consumed_mah),
                "energy_consumed": int(self.consumed_mah * 3.6 * self.cells * 3.7 / 100.0),
                "battery_remaining": int(round(self.percent)), "time_remaining": self.time_remaining_s(),
                "charge_state": self.charge_state, "voltages_ext": [0, 0, 0, 0], "mode": 0, "fault_bitmask": 0}
