"""The drone as the control loop sees it: three commands out, one telemetry read in.

`control_step.control_tick` drives the Pilot against a `DronePort`, so the same tick runs over the
cflib radio link (the flight service) and over the simulated drone stepped in lockstep (eval, the
gymnasium env, the benchmark: `evaluation/lockstep.py`).  Adapters own their transport; the port
itself is sans-I/O in shape: every call takes the caller's `now` (s, the loop's clock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from lander_hil.types import PositionSetpoint, Vec3

__all__ = ["Telemetry", "DronePort"]


@dataclass(frozen=True, slots=True)
class Telemetry:
    """What the drone reported since the last control tick (None: not reported this time)."""

    battery_v: float | None = None       # V
    link_ok: bool = True                 # the radio link is up
    supervisor_info: int | None = None   # the firmware's supervisor.info bits
    #: The drone's own state estimate: (time received s, position m, velocity m/s), mocap frame.
    onboard: tuple[float, Vec3, Vec3] | None = None
    #: The firmware's collective thrust command (stabilizer.thrust): (time received s, fraction of
    #: full scale); reported only for a controller that observes it (core/observation.py, format 6).
    thrust: tuple[float, float] | None = None


class DronePort(Protocol):
    """"The drone", as the control loop sees it."""

    def send_setpoint(self, now: float, setpoint: PositionSetpoint) -> None:
        """Fly to this absolute position setpoint (yaw in rad)."""
        ...

    def send_stop(self, now: float) -> None:
        """Motors off (a stop setpoint)."""
        ...

    def send_emergency_stop(self, now: float) -> None:
        """The firmware's emergency stop: motors off and the drone locks itself."""
        ...

    def telemetry(self, now: float) -> Telemetry | None:
        """What came in since the last call; None: nothing new this tick."""
        ...
