"""supervisor.c (crtp.md §7): the states that decide whether the motors may run.

Updated at 25 Hz as the firmware's (so a lock shows up to 40 ms after its cause; the facade stops
the motors at once): auto-arm (CF2.1), Flying/Landed from motor activity (2 s hysteresis), the
tumble check (body z acceleration < 0.5 g for 1 s or < -0.2 g for 0.1 s; free fall resets it) →
Crashed; emergency stop (packet, the keep-alive watchdog 1 s after its first keep-alive,
`stabilizer.stop` ≠ 0) → Locked until reboot; the commander watchdog (no setpoint for 0.5 s while
flying: WarningLevelOut, 2 s: Locked); the `supervisor.info` bitfield.
"""

from __future__ import annotations

from enum import IntEnum

from lander_hil.firmware.watchdogs import COMMANDER_WDT_SHUTDOWN_S, COMMANDER_WDT_STABILIZE_S, ESTOP_WATCHDOG_S

TUMBLE_TILT_ACC_Z_G = 0.5
TUMBLE_TILT_S = 1.0
TUMBLE_UPSIDE_DOWN_ACC_Z_G = -0.2
TUMBLE_UPSIDE_DOWN_S = 0.1
IS_FLYING_HOLD_S = 2.0
LANDED_RESET_S = 3.0


class SupervisorState(IntEnum):
    """supervisor.c's states, in the firmware's order."""

    NOT_INITIALIZED = 0
    PREFL_NOT_PASSED = 1
    PREFL_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    WARNING_LEVEL_OUT = 6
    LANDED = 7
    RESET = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


(NOT_INITIALIZED, PREFL_NOT_PASSED, PREFL_PASSED, ARMING, READY_TO_FLY, FLYING, WARNING_LEVEL_OUT,
 LANDED, RESET, EXCEPT_FREE_FALL, LOCKED, CRASHED) = tuple(SupervisorState)
SUPERVISOR_STATE_NAMES = ("NotInitialized", "PreFlChecksNotPassed", "PreFlChecksPassed", "Arming",
                          "ReadyToFly", "Flying", "WarningLevelOut", "Landed", "Reset",
                          "ExceptFreeFall", "Locked", "Crashed")
MOTORS_ALLOWED = frozenset((ARMING, READY_TO_FLY, FLYING, WARNING_LEVEL_OUT, LANDED))
CAN_FLY = frozenset((READY_TO_FLY, FLYING, WARNING_LEVEL_OUT, LANDED))


class Supervisor:
    """The supervisor's state machine.  `state` starts at ReadyToFly: the auto-arm build passes
    PreFlChecksPassed → Arming → ReadyToFly at boot."""

    def __init__(self) -> None:
        self.state = READY_TO_FLY
        self.armed = True
        self.estop = False
        self.estop_watchdog_last: float | None = None  # s; None until the first keep-alive
        self.tumbled = False
        self.acc_body_z_g = 1.0  # the accelerometer's body z (g), set by the caller before update
        self.last_motor_active = float("-inf")
        self._tilt_since: float | None = None
        self._upside_since: float | None = None
        self._landed_since = 0.0

    def update(self, now: float, free_fall: bool, motors: tuple[int, int, int, int], stop_param: bool,
               crtp_setpoint_age_s: float | None) -> bool:
        """One 25 Hz step.  `crtp_setpoint_age_s`: age of the last low-level setpoint while a CRTP
        stream owns the commander (None otherwise).  True when the motors must stop now."""
        if stop_param:
            self.estop = True
        if self.estop_watchdog_last is not None and now - self.estop_watchdog_last > ESTOP_WATCHDOG_S:
            self.estop = True
        acc_z = self.acc_body_z_g
        if free_fall:
            self._tilt_since = self._upside_since = None
        else:
            if acc_z < TUMBLE_TILT_ACC_Z_G:
                self._tilt_since = now if self._tilt_since is None else self._tilt_since
            else:
                self._tilt_since = None
            if acc_z < TUMBLE_UPSIDE_DOWN_ACC_Z_G:
                self._upside_since = now if self._upside_since is None else self._upside_since
            else:
                self._upside_since = None
        self.tumbled = ((self._tilt_since is not None and now - self._tilt_since > TUMBLE_TILT_S)
                        or (self._upside_since is not None and now - self._upside_since > TUMBLE_UPSIDE_DOWN_S))
        if max(motors) > 0:
            self.last_motor_active = now
        is_flying = now - self.last_motor_active < IS_FLYING_HOLD_S
        st = self.state
        if self.estop:
            if st != LOCKED:
                self.state = LOCKED
                self.armed = False
            return False
        if st in (LOCKED, CRASHED):
            return False
        if self.tumbled and st in (FLYING, WARNING_LEVEL_OUT):
            self.state = CRASHED
            self.armed = False
            return True
        if st in (FLYING, WARNING_LEVEL_OUT) and crtp_setpoint_age_s is not None:
            if crtp_setpoint_age_s > COMMANDER_WDT_SHUTDOWN_S:
                self.state = LOCKED  # via ExceptFreeFall
                self.armed = False
                return True
            st = WARNING_LEVEL_OUT if crtp_setpoint_age_s > COMMANDER_WDT_STABILIZE_S else FLYING
            self.state = st
        if st == READY_TO_FLY and is_flying:
            self.state = FLYING
        elif st in (FLYING, WARNING_LEVEL_OUT) and not is_flying:
            self.state = LANDED
            self._landed_since = now
        elif st == LANDED:
            if is_flying:
                self.state = FLYING
            elif now - self._landed_since > LANDED_RESET_S:
                self.state = READY_TO_FLY  # Reset -> PreFlChecks -> auto-arm
        if self.tumbled and self.state == PREFL_PASSED:
            self.state = PREFL_NOT_PASSED
        return False

    def arm(self, armed: bool) -> tuple[bool, bool]:
        """Arming request; (success, is_armed).  Arming works only in PreFlChecksPassed."""
        if armed:
            if self.state == PREFL_PASSED:
                self.armed = True
                self.state = READY_TO_FLY
                return True, True
            return self.armed and self.state in CAN_FLY, self.armed
        if self.state in (LOCKED, CRASHED):
            return False, False
        self.armed = False
        self.state = PREFL_PASSED
        return True, False

    def crash_recovery(self) -> bool:
        """Clears Crashed when not tumbled; True when (now) not crashed."""
        if self.state == CRASHED and not self.tumbled:
            self.state = READY_TO_FLY
            self.armed = True
            return True
        return self.state != CRASHED

    def info(self, high_level_active: bool) -> int:
        """supervisor.info: can arm, armed, auto-arm, can fly, flying, tumbled, locked, crashed,
        high-level commander active (bit 8) or not (bit 9)."""
        st = self.state
        bits = 1 << 2  # auto-arm build (CF2.1)
        if st == PREFL_PASSED:
            bits |= 1 << 0
        if self.armed:
            bits |= 1 << 1
        if st in CAN_FLY:
            bits |= 1 << 3
        if st in (FLYING, WARNING_LEVEL_OUT):
            bits |= 1 << 4
        if self.tumbled:
            bits |= 1 << 5
        if st == LOCKED:
            bits |= 1 << 6
        if st == CRASHED:
            bits |= 1 << 7
        bits |= 1 << 8 if high_level_active else 1 << 9
        return bits
