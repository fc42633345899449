"""The drone's own view of whether it may fly: sans-I/O checks on its supervisor bits.

The Crazyflie's supervisor reports its state as the `supervisor.info` bitfield (crtp.md §7).  A
ground station must not take off, configure or reset the estimator of a drone that

* is locked (an emergency stop, `stabilizer.stop` = 1 or the commander watchdog after a lost link
  latched it: only a reboot unlocks it),
* has crashed (tumbled in flight: the firmware cut the motors) or is tumbled (on its side or upside
  down: the firmware's own preflight blocks it),
* is already flying (another ground station or script owns it: configuring it or resetting its
  Kalman filter in the air would drop it),
* or says it cannot fly for another reason (not armed, its preflight checks not passed).

`refusal_reasons` turns the bits into the sentences a person at the bench reads; the service
shell (service/flight.py) and the Pilot (core/pilot.py) act on them.  Nothing here reads a clock.
"""

from __future__ import annotations

#: `supervisor.info` bit numbers (crtp.md §7); the one table the link and the checks read.
SUP_CAN_BE_ARMED, SUP_ARMED, SUP_AUTO_ARM, SUP_CAN_FLY, SUP_FLYING, SUP_TUMBLED, SUP_LOCKED, \
    SUP_CRASHED = range(8)

#: What each refusal tells the person at the bench to do.
LOCKED_REASON = ("the drone is locked (an emergency stop, stabilizer.stop = 1 or the commander "
                 "watchdog latched it): it stays locked until it is rebooted; power-cycle it "
                 "(or restart `lander-hil sim`)")
CRASHED_REASON = ("the drone reports a crash (it tumbled in flight and the firmware cut the "
                  "motors): set it upright, check it, then send crash recovery or reboot it")
TUMBLED_REASON = "the drone is tumbled (on its side or upside down): set it upright on the floor"
FLYING_REASON = ("the drone is already flying: another ground station or script controls it; "
                 "nothing was configured or sent (land it from there first)")
STOPPED_REASON = "stabilizer.stop is {value} on the drone (its motors are stopped): reboot it"


def bit(info: int, number: int) -> bool:
    """Whether bit `number` of a `supervisor.info` value is set."""
    return bool(info >> number & 1)


def refusal_reasons(supervisor_info: int | None, *, stabilizer_stop: int | None = None,
                    allow_flying: bool = False, include_cannot_fly: bool = True) -> list[str]:
    """Why a drone in this state must not be taken over: [] when it may be.

    `supervisor_info` None: firmware that logs no supervisor.info (only `stabilizer_stop`, the
    drone's `stabilizer.stop` param if read, is checked then; the caller says so in the log);
    `allow_flying` is for a check made while this ground station itself flies the drone.
    `include_cannot_fly=False` leaves out the plain "cannot fly" (no lock, crash, tumble): that one
    can pass by itself (the firmware re-runs its preflight and re-arms after a landing or 30 s idle),
    so the Pilot's preflight waits for it instead of refusing at once.
    """
    reasons: list[str] = []
    if stabilizer_stop:
        reasons.append(STOPPED_REASON.format(value=stabilizer_stop))
    if supervisor_info is None:
        return reasons
    info = int(supervisor_info)
    if bit(info, SUP_LOCKED):
        reasons.append(LOCKED_REASON)
    if bit(info, SUP_CRASHED):
        reasons.append(CRASHED_REASON)
    if bit(info, SUP_TUMBLED):
        reasons.append(TUMBLED_REASON)
    if bit(info, SUP_FLYING) and not allow_flying:
        reasons.append(FLYING_REASON)
    if include_cannot_fly and not reasons and not bit(info, SUP_CAN_FLY):
        armed = "armed" if bit(info, SUP_ARMED) else "not armed"
        reasons.append(f"the drone's supervisor says it cannot fly ({armed}, its own preflight checks "
                       f"not passed; supervisor.info 0x{info:04x}): check it, arm it if its build needs "
                       "arming (2.1 Brushless), or reboot it")
    return reasons


def is_flying(supervisor_info: int | None) -> bool:
    """Whether the supervisor says the drone is in the air (Flying or WarningLevelOut)."""
    return supervisor_info is not None and bit(int(supervisor_info), SUP_FLYING)
