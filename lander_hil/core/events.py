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
    HOLD = "hold"                  # safety: holding position (stale mocap, controller fault)
    LANDING_SAFE = "landing_safe"  # safety: slow vertical landing (mocap lost, battery, operator)
    TOUCHDOWN = "touchdown"        # touchdown detected, motors cut, settling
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
    """What the shell must do now: send `setpoint` (if any), send stop if `stop_motors`."""

    setpoint: PositionSetpoint | None
    stop_motors: bool
    events: list[Event]
    state: MissionState = MissionState.PREFLIGHT
