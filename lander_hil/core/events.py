"""Mission states, events and decisions: what the control core says, every time it decides.

Every decision the Pilot takes (a state change, a safety action, a motor cut, a rejected pose) is
an `Event` with the time, a short machine-readable `kind`, a sentence for the person at the bench
(`reason`) and the numbers behind it (`data`), so the flight log explains itself.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from lander_hil.types import PositionSetpoint


class MissionState(str, enum.Enum):
    """Where the mission is.  The value is what the flight log and the events print."""

    PREFLIGHT = "preflight"        # waiting for mocap, battery, link
    TAKEOFF = "takeoff"            # climbing from the floor to the approach height
    APPROACH = "approach"          # controller flying towards / lining up above the pad
    DESCEND = "descend"            # controller above the pad and below the approach height
    HOLD_MOCAP = "hold_mocap"      # safety: holding position while the drone's mocap is stale; resumes
    HOLD_FAULT = "hold_fault"      # safety: holding position after a controller fault; then lands
    LANDING_SAFE = "landing_safe"  # safety: slow vertical landing (mocap lost, battery, operator)
    TOUCHDOWN = "touchdown"        # touchdown detected, motors cut, settling
    EMERGENCY_STOP = "emergency_stop"  # operator's emergency stop: sent, confirmed, recorded
    DONE = "done"                  # finished with the motors off
    ABORTED = "aborted"            # finished without a landing (preflight failed, motors cut in air)

    @property
    def finished(self) -> bool:
        return self in (MissionState.DONE, MissionState.ABORTED)


@dataclass(frozen=True, slots=True)
class Event:
    """One logged decision at time `t` (s)."""

    t: float
    kind: str
    reason: str
    data: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"t": self.t, "kind": self.kind, "reason": self.reason, "data": dict(self.data)}


@dataclass(slots=True)
class Decision:
    """What the shell must do now: send the emergency stop if `emergency_stop` (it locks the drone
    until it is rebooted), else `setpoint` (if any), else stop if `stop_motors`."""

    setpoint: PositionSetpoint | None
    stop_motors: bool
    events: list[Event]
    state: MissionState = MissionState.PREFLIGHT
    emergency_stop: bool = False
