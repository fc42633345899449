"""The Crazyflie firmware's watchdogs (crazyflie-facts.md §1, supervisor.c): one source for the emulator and the config.

The commander levels the attitude when no setpoint has come for COMMANDER_WDT_STABILIZE_S and
stops the motors after COMMANDER_WDT_SHUTDOWN_S; the e-stop watchdog, once fed, must be
refreshed within ESTOP_WATCHDOG_S.
"""

from __future__ import annotations

COMMANDER_WDT_STABILIZE_S = 0.5
COMMANDER_WDT_SHUTDOWN_S = 2.0
ESTOP_WATCHDOG_S = 1.0

#: Setpoints a stream must carry per stabilise-watchdog window, so that this many minus one lost in
#: a row (a radio burst) still never lets the commander level the drone mid-flight.
SETPOINTS_PER_STABILIZE_WINDOW = 10
#: The lowest setpoint rate a flight may use (Hz): 10 per 0.5 s window = 20 Hz.
MIN_SETPOINT_RATE_HZ = SETPOINTS_PER_STABILIZE_WINDOW / COMMANDER_WDT_STABILIZE_S
