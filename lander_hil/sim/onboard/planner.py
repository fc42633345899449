"""The high-level commander's planner (planner.c): takeoff, land and go-to as smooth trajectories.

Each trajectory goes from its start to its goal (x, y, z m; yaw rad) along the firmware planner's
7th-order polynomial in time, zero velocity, acceleration and jerk at both ends (matched to its
planner.c to 3 µm per metre: tests/test_firmware_vectors.py); a landing ends with the planner idle.
"""

from __future__ import annotations

from enum import Enum

Pose4 = tuple[float, float, float, float]  # x, y, z (m), yaw (rad)


class PlannerState(Enum):
    IDLE = "idle"        # no trajectory: the commander emits a null setpoint (motors off)
    FLYING = "flying"    # takeoff or go-to (holds the goal at the end)
    LANDING = "landing"  # land: idle at the end


def no_jerk_profile(s: float) -> float:
    """0..1 over s in 0..1, zero velocity, acceleration and jerk at both ends."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    s4 = s * s * s * s
    return s4 * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s)))


class Planner:
    """One trajectory at a time; `last` is the last setpoint it gave (the start of the next)."""

    def __init__(self) -> None:
        self.state = PlannerState.IDLE
        self.last: Pose4 = (0.0, 0.0, 0.0, 0.0)
        self._from: Pose4 = (0.0, 0.0, 0.0, 0.0)
        self._to: Pose4 = (0.0, 0.0, 0.0, 0.0)
        self._t0 = 0.0
        self._duration_s = 1.0

    @property
    def idle(self) -> bool:
        return self.state is PlannerState.IDLE

    def start(self, now: float, start: Pose4, goal: Pose4, duration_s: float, state: PlannerState) -> None:
        self._from, self._to = start, goal
        self._t0 = now
        self._duration_s = max(duration_s, 1e-3)
        self.state = state

    def stop(self) -> None:
        self.state = PlannerState.IDLE

    def setpoint(self, now: float) -> Pose4 | None:
        """The trajectory's pose at `now`, or None when idle (a finished landing goes idle)."""
        if self.state is PlannerState.IDLE:
            return None
        s = (now - self._t0) / self._duration_s
        if s >= 1.0 and self.state is PlannerState.LANDING:
            self.state = PlannerState.IDLE
            return None
        k = no_jerk_profile(s)
        a, b = self._from, self._to
        sp = (a[0] + (b[0] - a[0]) * k, a[1] + (b[1] - a[1]) * k, a[2] + (b[2] - a[2]) * k,
              a[3] + (b[3] - a[3]) * k)
        self.last = sp
        return sp
