"""Power management (pm.c) of the simulated drone: its 1S LiPo and the low-battery state.

A 250 mAh LiPo (the drone model may give another capacity): open-circuit voltage from the state of
charge, sag through 0.12 Ω internal resistance under a current that grows with the motor commands
(≈ 2.1 A at hover, ≈ 7 min of hover from full); pm.state 3 (low power) after 5 s below 3.2 V
(DEFAULT_BAT_LOW_VOLTAGE, DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC).  Updated at 10 Hz by the facade.
"""

from __future__ import annotations

UINT16_MAX = 65535
BATTERY_CAPACITY_AH = 0.250
BATTERY_R_OHM = 0.12
BATTERY_IDLE_A = 0.08
BATTERY_MOTOR_FULL_A = 4.4  # all four motors at 65535 together: I = idle + full * mean(duty^1.5)
BATTERY_START_SOC = 0.93
BATTERY_LOW_V = 3.2
BATTERY_LOW_S = 5.0
#: (state of charge, open-circuit volts) of a 1S LiPo, linearly interpolated.
LIPO_OCV = ((0.0, 3.0), (0.05, 3.45), (0.15, 3.62), (0.3, 3.72), (0.5, 3.82), (0.7, 3.93),
            (0.85, 4.04), (0.93, 4.12), (1.0, 4.2))
PM_STATE_BATTERY = 0
PM_STATE_LOW_POWER = 3


def open_circuit_voltage(soc: float) -> float:
    """The LiPo's resting voltage (V) at state of charge `soc` (0..1), linearly interpolated."""
    table = LIPO_OCV
    if soc <= table[0][0]:
        return table[0][1]
    for (s0, v0), (s1, v1) in zip(table, table[1:]):
        if soc <= s1:
            return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)
    return table[-1][1]


class PowerManagement:
    """Battery state (soc 0..1, vbat_v in V) and pm.state, from the motor commands over time."""

    def __init__(self, capacity_ah: float = BATTERY_CAPACITY_AH) -> None:
        self.capacity_ah = float(capacity_ah)
        self.soc = BATTERY_START_SOC
        self.vbat_v = open_circuit_voltage(self.soc) - BATTERY_R_OHM * BATTERY_IDLE_A
        self.pm_state = PM_STATE_BATTERY
        self._low_since: float | None = None

    def update(self, motors: tuple[int, int, int, int], dt: float, now: float) -> None:
        """Draw the current of `motors` (0..65535 each) for `dt` s; `now` (s) times the low state."""
        duty = sum((m / UINT16_MAX) ** 1.5 for m in motors) / 4.0
        current = BATTERY_IDLE_A + BATTERY_MOTOR_FULL_A * duty
        self.soc = max(0.0, self.soc - current * dt / 3600.0 / self.capacity_ah)
        self.vbat_v = open_circuit_voltage(self.soc) - BATTERY_R_OHM * current
        if self.vbat_v < BATTERY_LOW_V:
            self._low_since = now if self._low_since is None else self._low_since
        else:
            self._low_since = None
        low = self._low_since is not None and now - self._low_since > BATTERY_LOW_S
        self.pm_state = PM_STATE_LOW_POWER if low else PM_STATE_BATTERY
