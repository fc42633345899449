"""Runtime assurance for a learned policy: a simplex arrangement of two controllers.

`AssuredController` is what the Pilot calls when a policy flies with assurance on.  Every control
tick it checks the envelope of the flight file's `controller.assurance` on the Pilot's own
estimates and on the policy's setpoint:

* tilt (deg from level) and tilt rate (roll/pitch angular velocity, deg/s) of the drone (the
  rate not while it touches down on the pad: contact shakes the estimate);
* the drone's speed (m/s);
* the jump of the policy's setpoint between two ticks (m), while the drone is higher than
  `setpoint_jump_min_height_m` above the pad: a policy that throws its setpoint around is out of
  what it was trained for, whatever the drone does yet (over the pad, its last corrections do
  that with a laggy mocap, and it lands);
* height versus horizontal offset over the pad: beyond the pad edge + `cone_margin_m`, the drone
  must be at least `cone_slope` x (that extra offset) above the pad top, so it never flies low
  towards a pad it could hit from the side.  A drone already below that cone when the policy takes
  over (a takeoff to 1 m beside a pad 1.5 m away) is not the policy's doing: the deficit it starts
  with is its allowance, which shrinks to whatever the drone reaches (+ `CONE_SLACK_M` for the
  estimate's noise) and is gone once it is inside the cone; below the cone it may only climb or
  close in, never sink deeper.

The first tick outside the envelope hands the flight to the EKF-PID tracker (the verified
controller) for the rest of the flight, with an `assurance_handover` event that names the check,
the value and the limit.  The tracker is run every tick from the start (its pad filter and
landing guidance stay current), so it takes over a moving pad without a transient; only its
setpoint is discarded while the policy flies.  Sans-I/O: estimates and `now` in, setpoint out.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from lander_hil.config.flight import AssuranceConfig
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.events import Event
from lander_hil.types import PositionSetpoint, tilt_from_quat

#: Event kind of a hand-over from the learned policy to the tracker.
HANDOVER_EVENT = "assurance_handover"
#: Noise (m) the cone allowance of a drone that starts below the cone tolerates on top of the
#: smallest deficit it has reached (mocap noise and estimator jitter are a few millimetres).
CONE_SLACK_M = 0.02

__all__ = ["AssuredController", "HANDOVER_EVENT"]


class AssuredController:
    """The learned `primary` inside the envelope, the verified `fallback` once it is left."""

    def __init__(self, primary: Any, fallback: Any, cfg: AssuranceConfig, *, pad_half_size_m: float,
                 touchdown_height_m: float = 0.0) -> None:
        self.primary, self.fallback, self.cfg = primary, fallback, cfg
        self.name = getattr(primary, "name", "policy")
        self.pad_half_size_m = float(pad_half_size_m)
        #: Over the pad and this close above its top (the mission's landing.touchdown_height_m) the
        #: drone is touching down: contact shakes its rate estimate, so the tilt rate is not checked.
        self.touchdown_height_m = float(touchdown_height_m)
        self._max_tilt = math.radians(cfg.max_tilt_deg)
        self._max_rate = math.radians(cfg.max_tilt_rate_dps)
        self.reset()

    def reset(self) -> None:
        self.primary.reset()
        self.fallback.reset()
        self.handed_over = False
        self.handover: Event | None = None
        self._last_sp: PositionSetpoint | None = None
        self._cone_allowance_m: float | None = None   # None until the first check (see the module doc)
        self._events: deque[Event] = deque()   # appended by command(), drained by the Pilot: thread-safe
        #: The largest value each check has seen while the policy flew (for choosing limits).
        self.peaks = {"tilt_deg": 0.0, "tilt_rate_dps": 0.0, "speed_mps": 0.0, "setpoint_jump_m": 0.0,
                      "cone_deficit_m": -math.inf}

    @property
    def active(self) -> str:
        """Who flies now: the primary's name, or 'tracker' after a hand-over."""
        return getattr(self.fallback, "name", "tracker") if self.handed_over else self.name

    @property
    def last_observation(self) -> Any:
        """The policy's last observation while it flies (the flight log's observation stream)."""
        return None if self.handed_over else getattr(self.primary, "last_observation", None)

    @property
    def last_action(self) -> Any:
        """The policy's last action while it flies (None after the hand-over)."""
        return None if self.handed_over else getattr(self.primary, "last_action", None)

    @property
    def last_policy_input(self) -> Any:
        """The policy's whole input at its last decision while it flies (the policy_input stream)."""
        return None if self.handed_over else getattr(self.primary, "last_policy_input", None)

    @property
    def pad_feedforward(self) -> Any:
        """The primary policy's pad feedforward (None: none; the flight log's feedforward columns)."""
        return getattr(self.primary, "pad_feedforward", None)

    @property
    def last_feedforward_m(self) -> tuple[float, float]:
        """What the feedforward added to the last setpoint (m); zero once the tracker flies."""
        return (0.0, 0.0) if self.handed_over else getattr(self.primary, "last_feedforward_m", (0.0, 0.0))

    @property
    def input_layout(self) -> Any:
        """The names of the policy input's entries (None for a primary that is not a learned policy)."""
        return getattr(self.primary, "input_layout", None)

    def drain_events(self) -> list[Event]:
        """Events since the last call (the Pilot logs them as its own)."""
        out = []
        while self._events:
            out.append(self._events.popleft())
        return out

    def command(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint:
        backup = self.fallback.command(now, drone, pad)
        if self.handed_over:
            return backup
        sp = self.primary.command(now, drone, pad)
        why = self._outside(drone, pad, sp)
        if why is None:
            self._last_sp = sp
            return sp
        check, value, limit, unit = why
        self.handed_over = True
        self.handover = Event(now, HANDOVER_EVENT,
                              f"{self.name} left the envelope: {check} {value:.2f} {unit} > {limit:g} {unit}; "
                              f"the {getattr(self.fallback, 'name', 'tracker')} flies from here",
                              {"check": check, "value": round(value, 4), "limit": limit, "unit": unit})
        self._events.append(self.handover)
        return backup

    def _outside(self, drone: DroneEstimate, pad: PadEstimate, sp: PositionSetpoint
                 ) -> tuple[str, float, float, str] | None:
        cfg, peaks = self.cfg, self.peaks
        tilt = tilt_from_quat(drone.orientation)
        wx, wy, _ = drone.angular_velocity
        rate = math.hypot(wx, wy)
        vx, vy, vz = drone.velocity
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        jump = 0.0
        (dx, dy, dz), (px, py, pz) = drone.position, pad.position
        if self._last_sp is not None and dz - pz > cfg.setpoint_jump_min_height_m:
            last = self._last_sp
            jump = math.sqrt((sp.x - last.x) ** 2 + (sp.y - last.y) ** 2 + (sp.z - last.z) ** 2)
        beyond = math.hypot(dx - px, dy - py) - self.pad_half_size_m - cfg.cone_margin_m
        deficit = cfg.cone_slope * beyond - (dz - pz) if beyond > 0 else -math.inf
        peaks["tilt_deg"] = max(peaks["tilt_deg"], math.degrees(tilt))
        if (abs(dx - px) <= self.pad_half_size_m and abs(dy - py) <= self.pad_half_size_m
                and dz - pz < self.touchdown_height_m):
            rate = 0.0                                   # touching down: not the policy's doing
        peaks["tilt_rate_dps"] = max(peaks["tilt_rate_dps"], math.degrees(rate))
        peaks["speed_mps"] = max(peaks["speed_mps"], speed)
        peaks["setpoint_jump_m"] = max(peaks["setpoint_jump_m"], jump)
        peaks["cone_deficit_m"] = max(peaks["cone_deficit_m"], deficit)
        if tilt > self._max_tilt:
            return "tilt", math.degrees(tilt), cfg.max_tilt_deg, "deg"
        if rate > self._max_rate:
            return "tilt rate", math.degrees(rate), cfg.max_tilt_rate_dps, "deg/s"
        if speed > cfg.max_speed_mps:
            return "speed", speed, cfg.max_speed_mps, "m/s"
        if jump > cfg.max_setpoint_jump_m:
            return "setpoint jump", jump, cfg.max_setpoint_jump_m, "m"
        allowance = self._cone_allowance_m
        if allowance is None:                            # the policy's first tick: where it was handed the drone
            allowance = deficit + CONE_SLACK_M if deficit > 0 else 0.0
        if deficit > allowance:
            return "height below the approach cone", deficit, round(allowance, 4), "m"
        self._cone_allowance_m = min(allowance, max(0.0, deficit + CONE_SLACK_M))   # only ever shrinks
        return None


def assured(policy_controller: Any, flight: Any) -> Any:
    """`policy_controller` inside the flight's envelope with the flight's tracker as the backup,
    or as it is when the flight turns assurance off."""
    cfg = flight.controller.assurance
    if not cfg.enabled:
        return policy_controller
    from lander_hil.core.controllers import TrackerController

    return AssuredController(policy_controller, TrackerController(flight.controller.tracker), cfg,
                             pad_half_size_m=flight.pad.size_m / 2.0,
                             touchdown_height_m=flight.landing.touchdown_height_m)


def with_assurance(flight: Any, choice: str | None) -> Any:
    """The flight with runtime assurance turned "on"/"off" (`--assurance`; None: as the file says)."""
    if choice is None:
        return flight
    ctl = flight.controller
    ra = ctl.assurance.model_copy(update={"enabled": choice == "on"})
    return flight.model_copy(update={"controller": ctl.model_copy(update={"assurance": ra})})
