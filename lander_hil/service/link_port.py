"""The cflib link as the control loop's `DronePort` (core/drone_port.py).

`core.control_step.control_tick` drives the Pilot against this adapter in a flight (and a dry run
over udp://), the same tick eval runs against the simulated drone in lockstep.  It owns nothing
but the translation: the Pilot's setpoints (yaw in rad) into cflib's commander calls (yaw in
degrees), the link's latest telemetry and its lost-link flag into one `Telemetry` a tick.

While the link is down nothing is sent (the link itself drops such sends and counts them:
`CrazyflieLink.dropped_sends`); the Pilot, told `link_ok=False`, ends the flight.

It lives with the service, not in `lander_hil/link`: the link stands on the vocabulary types
alone (the import contracts keep it off the control core, where the port's `Telemetry` is).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from lander_hil.core.drone_port import Telemetry
from lander_hil.core.observation import THRUST_FULL_SCALE
from lander_hil.types import PositionSetpoint

__all__ = ["CflibDronePort"]

log = logging.getLogger(__name__)


class CflibDronePort:
    """A `DronePort` over a connected `CrazyflieLink` (or anything with its send/telemetry calls).

    `sent_setpoint` says whether the last call put a position setpoint on the radio (the timing
    figures count only those)."""

    __slots__ = ("link", "sent_setpoint", "emergency_stops_sent", "_last_key", "_last")

    def __init__(self, link: Any) -> None:
        self.link = link
        self.sent_setpoint = False
        #: emergency-stop datagrams handed to the radio (each with a stop setpoint)
        self.emergency_stops_sent = 0
        # the last Telemetry and what it was made of: most ticks nothing changed (the status block
        # comes at 10 Hz, the state block at 50 Hz), and the same frozen value is handed on again
        self._last_key: tuple[Any, ...] | None = None
        self._last = Telemetry()

    @property
    def link_ok(self) -> bool:
        """The radio link is up (the link's watchdog has not declared it lost)."""
        return not getattr(self.link, "link_lost", False)

    def send_setpoint(self, now: float, setpoint: PositionSetpoint) -> None:
        self.sent_setpoint = False
        if self.link_ok:
            sp = setpoint
            self.link.send_position_setpoint(sp.x, sp.y, sp.z, math.degrees(sp.yaw))
            self.sent_setpoint = True

    def send_stop(self, now: float) -> None:
        self.sent_setpoint = False
        if self.link_ok:
            self.link.send_stop()

    def send_emergency_stop(self, now: float) -> None:
        """The supervisor's emergency stop, then a stop setpoint (either alone must stop the motors).

        A send that fails is logged and left to the next tick's resend: an emergency stop is never
        given up because one datagram could not go."""
        self.sent_setpoint = False
        if not self.link_ok:
            return
        try:
            self.link.emergency_stop()
            self.link.send_stop()
        except Exception as exc:  # noqa: BLE001 - the Pilot has it sent again every tick
            log.warning("sending the emergency stop failed (sent again next tick): %s", exc)
            return
        self.emergency_stops_sent += 1

    def telemetry(self, now: float) -> Telemetry:
        """The link's latest values, every tick (the Pilot ages them itself): battery (finite only),
        link up, supervisor bits, the onboard estimate when it has all three parts."""
        link = self.link
        tel = getattr(link, "telemetry", None)
        link_ok = not getattr(link, "link_lost", False)
        if tel is None:
            return Telemetry(link_ok=link_ok)
        battery, info, est_t, pos, vel = tel.battery_v, tel.supervisor_info, tel.estimate_t, tel.position, tel.velocity
        thrust, thrust_t = getattr(tel, "thrust", None), getattr(tel, "thrust_t", None)
        key = (link_ok, battery, info, est_t, pos, vel, thrust_t)
        if key == self._last_key:
            return self._last
        if battery is not None and not (isinstance(battery, (int, float)) and math.isfinite(battery)):
            battery = None
        onboard = (est_t, pos, vel) if est_t is not None and pos is not None and vel is not None else None
        self._last_key = key
        self._last = Telemetry(battery_v=battery, link_ok=link_ok,
                               supervisor_info=info if isinstance(info, int) else None, onboard=onboard,
                               thrust=(thrust_t, thrust / THRUST_FULL_SCALE)
                               if thrust is not None and thrust_t is not None else None)
        return self._last
