"""Controllers: from the drone's and the pad's estimates to a position setpoint.

Both controllers are sans-I/O and are driven by the Pilot (core/pilot.py) at the control rate;
the Pilot owns the mission, the touchdown detector, the motor cut and the safety layer, so a
controller only says where the drone should be now.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from lander_hil.config.flight import TrackerConfig
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.feedforward import PadAccelerationEstimator, PadFeedforward
from lander_hil.core.observation import (OBSERVATION_LAYOUT, THRUST_FILTER_TAU_S, THRUST_LAYOUT, build_observation,
                                         policy_input_layout, policy_input_structure, with_setpoint_offset,
                                         with_thrust)
from lander_hil.core.tracker import DEFAULT_POSITION_KP, LandingGuidance, PadTracker
from lander_hil.types import PositionSetpoint, euler_from_quat

__all__ = ["Controller", "TrackerController", "PolicyController", "ControllerError", "ThrustFilter",
           "wants_firmware_thrust", "THRUST_STALE_S"]

#: A thrust report older than this (s) is not flown on: the drone's 100 Hz log block has stopped.
THRUST_STALE_S = 0.25


class ControllerError(RuntimeError):
    """A controller produced something that must not be flown (wrong shape, non-finite)."""


def wants_firmware_thrust(controller: Any) -> bool:
    """Whether `controller` (or the learned policy inside a runtime-assurance wrapper, which exposes
    its `input_layout`) observes the firmware's thrust: the drone must then report it."""
    layout = getattr(controller, "input_layout", None)
    return layout is not None and THRUST_LAYOUT[0] in tuple(layout)


class ThrustFilter:
    """First-order low-pass of the thrust reports (fraction of full), keyed on their receipt times:
    a report seen twice (the same tick asked twice, or no new report) changes nothing."""

    __slots__ = ("tau_s", "value", "last_t")

    def __init__(self, tau_s: float = THRUST_FILTER_TAU_S) -> None:
        self.tau_s = float(tau_s)
        self.value: float | None = None
        self.last_t: float | None = None

    def reset(self) -> None:
        self.value = self.last_t = None

    def observe(self, report: tuple[float, float]) -> float:
        t, x = float(report[0]), float(report[1])
        if not math.isfinite(x):
            raise ControllerError(f"the drone reported a non-finite thrust ({x!r})")
        if self.value is None or self.last_t is None:
            self.value, self.last_t = x, t
        elif t > self.last_t:
            self.value += (1.0 - math.exp(-(t - self.last_t) / self.tau_s)) * (x - self.value)
            self.last_t = t
        return self.value


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def command(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint: ...


class TrackerController:
    """The EKF-PID baseline: filterpy CV filter on the pad + landing guidance (core/tracker.py)."""

    name = "tracker"

    def __init__(self, cfg: TrackerConfig | None = None, *,
                 position_kp: float = DEFAULT_POSITION_KP) -> None:
        self.cfg = cfg or TrackerConfig()
        self.pad_filter = PadTracker(self.cfg)
        self.guidance = LandingGuidance(self.cfg, position_kp=position_kp)
        self._yaw: float | None = None
        self._last_pad_t: float | None = None

    def reset(self) -> None:
        self.pad_filter.reset()
        self.guidance.reset()
        self._yaw = None
        self._last_pad_t = None

    @property
    def phase(self) -> str:
        return self.guidance.phase

    def command(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint:
        if self._yaw is None:
            self._yaw = euler_from_quat(drone.orientation)[2]
        if self._last_pad_t is None or pad.sample_t > self._last_pad_t:
            measured = pad.measured_position if pad.measured_position is not None else pad.position
            self.pad_filter.update(pad.sample_t, measured,
                                   pad.velocity if pad.velocity_valid else None)
            self._last_pad_t = pad.sample_t
        position, velocity = self.pad_filter.predict(now)
        return self.guidance.setpoint(now, drone, position, velocity, self._yaw)


class PolicyController:
    """A learned policy: setpoint = drone position + action_scale_m * action (paper eq. 4).

    `policy` is duck-typed (anything with ``act(obs) -> (3,)`` and ``metadata`` carrying
    ``action_scale_m`` and ``control_rate_hz``, e.g. policy/model_file.py's LoadedPolicy).  It is
    evaluated at the model's control rate and its setpoint is held between evaluations, so a
    model trained at 30 Hz flies at 30 Hz even though the Pilot ticks at 100 Hz.

    With an action filter (``action_filter_tau_s`` > 0, the model file's, format 2) the offset
    ``action_scale_m * action`` is low-passed every tick (time constant tau, s) and added to the
    drone's latest position: the setpoint moves smoothly instead of in 25 Hz steps, which a heavy
    drone with slow motors answers with a growing attitude oscillation.  The policy was trained
    with the filter in its loop (policy/env.py uses this class), so it is part of the policy.

    A policy whose layout ends in the setpoint offset (format 3, core/observation.py) is given the
    offset this controller would fly at this tick without a new action (`policy_input`): the
    filter's state, which it cannot otherwise see.  A policy whose layout stacks earlier frames
    (format 4) is given the frames of its last decisions after the current one: the controller keeps
    them, one per decision, and `reset` forgets them.

    A policy whose frame ends in the thrust (format 6) is given the firmware's thrust command as the
    drone estimate carries it (`DroneEstimate.firmware_thrust`, telemetry the Pilot attaches),
    low-passed by a `ThrustFilter`; with no report, or one older than `THRUST_STALE_S`, the call
    raises ControllerError (the Pilot holds and lands without the controller).

    With a pad feedforward (``pad_feedforward``, the model file's, format 5; core/feedforward.py)
    ``gain_s2`` times the pad's fitted horizontal acceleration is added to the setpoint every tick,
    after the filter: the setpoint leads a turning pad, which nothing in the observation shows.  It
    is not part of the setpoint offset a format-3 policy observes (that is the policy's own).
    """

    name = "policy"

    def __init__(self, policy: Any, *, action_scale_m: float | None = None,
                 control_rate_hz: float | None = None, action_filter_tau_s: float | None = None,
                 pad_feedforward: PadFeedforward | None = None) -> None:
        meta = getattr(policy, "metadata", None)
        self.policy = policy
        self.action_scale_m = float(action_scale_m if action_scale_m is not None
                                    else getattr(meta, "action_scale_m", 0.1))
        self.control_rate_hz = float(control_rate_hz if control_rate_hz is not None
                                     else getattr(meta, "control_rate_hz", 100.0))
        if not (self.action_scale_m > 0 and math.isfinite(self.action_scale_m)):
            raise ValueError(f"action_scale_m must be a positive number, got {self.action_scale_m}")
        if not (self.control_rate_hz > 0 and math.isfinite(self.control_rate_hz)):
            raise ValueError(f"control_rate_hz must be a positive number, got {self.control_rate_hz}")
        self.action_filter_tau_s = float(action_filter_tau_s if action_filter_tau_s is not None
                                         else getattr(meta, "action_filter_tau_s", 0.0))
        if not (self.action_filter_tau_s >= 0 and math.isfinite(self.action_filter_tau_s)):
            raise ValueError(f"action_filter_tau_s must be a number of seconds >= 0, got {self.action_filter_tau_s}")
        #: the setpoint's lead on the pad's acceleration (None or gain 0: none)
        self.pad_feedforward = pad_feedforward if pad_feedforward is not None else getattr(meta, "pad_feedforward", None)
        if self.pad_feedforward is not None and not isinstance(self.pad_feedforward, PadFeedforward):
            raise ValueError(f"pad_feedforward must be a PadFeedforward, got {self.pad_feedforward!r}")
        if self.pad_feedforward is not None and self.pad_feedforward.gain_s2 == 0.0:
            self.pad_feedforward = None
        self._pad_accel = (PadAccelerationEstimator(self.pad_feedforward.window_s, self.pad_feedforward.max_accel_mps2)
                           if self.pad_feedforward is not None else None)
        #: what the feedforward added to the last setpoint (m, x y); zero without one
        self.last_feedforward_m = (0.0, 0.0)
        layout = getattr(meta, "observation_layout", None)
        try:
            offset, frames, thrust = (False, 1, False) if layout is None else policy_input_structure(tuple(layout))
        except ValueError as exc:
            raise ValueError(f"the policy expects an observation layout this build does not produce: {exc}") from None
        #: whether the policy input carries the setpoint offset (entries 15-17 of each frame)
        self.observes_setpoint_offset = offset
        #: frames in the policy input: the current one and history_frames - 1 earlier decisions'
        self.history_frames = frames
        #: whether each frame ends in the firmware's thrust (format 6)
        self.observes_thrust = thrust
        #: the file's thrust low-pass (s); the training default for a file that states none
        self.thrust_filter_tau_s = float(getattr(meta, "thrust_filter_tau_s", None) or THRUST_FILTER_TAU_S)
        self._thrust = ThrustFilter(self.thrust_filter_tau_s)
        #: names of the policy input's entries, in order (the flight log's policy_input columns)
        self.input_layout: tuple[str, ...] = policy_input_layout(offset, frames, thrust)
        self._history: list[np.ndarray] = []          # earlier decisions' frames, newest first
        self._period_s = 1.0 / self.control_rate_hz
        self._next_eval_t: float | None = None
        self._held: PositionSetpoint | None = None
        self._yaw: float | None = None
        self.last_observation: np.ndarray | None = None     # the paper's 15 entries (logs, viewer)
        self.last_policy_input: np.ndarray | None = None    # what the policy was given (15 or 18)
        self.last_action: np.ndarray | None = None
        self._offset_target = (0.0, 0.0, 0.0)        # action_scale_m * action (m), the filter's input
        self._offset: tuple[float, float, float] | None = None   # the filtered offset (m)
        self._offset_t = 0.0                          # when the filtered offset was last updated (s)

    def reset(self) -> None:
        self._next_eval_t = None
        self._held = None
        self._yaw = None
        self.last_observation = self.last_policy_input = self.last_action = None
        self._offset = None
        self._history = []
        self._thrust.reset()
        self.last_feedforward_m = (0.0, 0.0)
        if self._pad_accel is not None:
            self._pad_accel.reset()

    def due(self, now: float) -> bool:
        """Whether `command(now, ...)` evaluates the policy (else it holds the last setpoint); the
        training env hands its agent a decision exactly at these ticks."""
        # tolerance of 1 % of a period: a 100 Hz tick that is a hair early still evaluates
        return self._held is None or self._next_eval_t is None or now >= self._next_eval_t - 0.01 * self._period_s

    def command(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint:
        if self.observes_thrust:       # every tick: the filter runs at the reports' rate
            self._thrust_fraction(now, drone)
        setpoint = self._policy_setpoint(now, drone, pad)
        if self._pad_accel is None:
            return setpoint
        mp = pad.measured_position if pad.measured_position is not None else pad.position
        self._pad_accel.observe(pad.sample_t, mp[0], mp[1])
        ax, ay = self._pad_accel.acceleration(now)
        k = self.pad_feedforward.gain_s2      # type: ignore[union-attr]
        self.last_feedforward_m = (k * ax, k * ay)
        return PositionSetpoint(setpoint.x + k * ax, setpoint.y + k * ay, setpoint.z, setpoint.yaw)

    def _policy_setpoint(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint:
        """The policy's setpoint: its offset (filtered) from the drone's latest position."""
        if self._yaw is None:
            self._yaw = euler_from_quat(drone.orientation)[2]
        if not self.due(now):
            if self.action_filter_tau_s > 0.0:
                return self._filtered(now, drone)
            return self._held        # type: ignore[return-value]
        obs = self.policy_input(now, drone, pad)
        action = np.asarray(self.policy.act(obs), dtype=np.float64).reshape(-1)
        if action.shape != (3,):
            raise ControllerError(f"policy returned {action.shape[0]} action values, expected 3")
        if not np.all(np.isfinite(action)):
            raise ControllerError(f"policy returned a non-finite action {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        self.last_observation, self.last_policy_input, self.last_action = obs[:len(OBSERVATION_LAYOUT)], obs, action
        if self.history_frames > 1:       # this decision's frame is the newest earlier one at the next
            self._history = [obs[:len(obs) // self.history_frames], *self._history][:self.history_frames - 1]
        k = self.action_scale_m
        offset = (k * float(action[0]), k * float(action[1]), k * float(action[2]))
        self._next_eval_t = self._next_evaluation(now)
        if self.action_filter_tau_s > 0.0:
            self._offset_target = offset
            return self._filtered(now, drone)
        p = drone.position
        self._held = PositionSetpoint(p[0] + offset[0], p[1] + offset[1], p[2] + offset[2], self._yaw)
        return self._held

    def policy_input(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> np.ndarray:
        """What the policy is given at `now` (the training env hands its agent exactly this).
        Changes nothing but taking in a new thrust report: the frame joins the history when
        `command` decides on it."""
        frame = build_observation(drone, pad)
        if self.observes_setpoint_offset:
            frame = with_setpoint_offset(frame, self.setpoint_offset(now, drone), self.action_scale_m)
        if self.observes_thrust:
            frame = with_thrust(frame, self._thrust_fraction(now, drone))
        if self.history_frames == 1:
            return frame
        earlier = self._history + [self._history[-1] if self._history else frame] * (
            self.history_frames - 1 - len(self._history))     # before the first decisions: repeated
        return np.concatenate([frame, *earlier]).astype(np.float32)

    def _thrust_fraction(self, now: float, drone: DroneEstimate) -> float:
        """The low-passed thrust (fraction of full) with the drone estimate's report taken in."""
        report = getattr(drone, "firmware_thrust", None)
        if report is None:
            raise ControllerError("this policy observes the firmware's thrust, and the drone has reported "
                                  "none: does its firmware log stabilizer.thrust, and does the link log it "
                                  "(CrazyflieLink.require_thrust, in the motor block)?")
        age = now - float(report[0])
        if age > THRUST_STALE_S:
            raise ControllerError(f"the drone's last thrust report is {age:.2f} s old (more than "
                                  f"{THRUST_STALE_S:g} s): the link's motor log block has stopped")
        return self._thrust.observe(report)

    def setpoint_offset(self, now: float, drone: DroneEstimate) -> tuple[float, float, float]:
        """Setpoint - drone position (m) that this controller would fly at `now` without a new
        action: the filtered offset run on to `now`, or the held setpoint's offset from the drone
        (no filter); zero before the first action.  Changes nothing."""
        if self.action_filter_tau_s > 0.0:
            if self._offset is None:
                return (0.0, 0.0, 0.0)
            (ox, oy, oz), (tx, ty, tz) = self._offset, self._offset_target
            g = 1.0 - math.exp(-max(0.0, now - self._offset_t) / self.action_filter_tau_s)
            return (ox + g * (tx - ox), oy + g * (ty - oy), oz + g * (tz - oz))
        if self._held is None:
            return (0.0, 0.0, 0.0)
        p = drone.position
        return (self._held.x - p[0], self._held.y - p[1], self._held.z - p[2])

    def _next_evaluation(self, now: float) -> float:
        """When the policy is due next: one period after the last due time (a tick a little late
        keeps the cadence), or one period from now when a whole period was missed (after a hold:
        no second evaluation on the very next tick)."""
        if self._next_eval_t is None:
            return now + self._period_s
        nxt = self._next_eval_t + self._period_s
        return nxt if nxt > now else now + self._period_s

    def _filtered(self, now: float, drone: DroneEstimate) -> PositionSetpoint:
        """The drone's latest position + the offset low-passed up to `now` (the first action's
        offset is taken as it is: the filter starts where the policy starts)."""
        ox, oy, oz = self._offset_target if self._offset is None else self.setpoint_offset(now, drone)
        self._offset, self._offset_t = (ox, oy, oz), now
        p = drone.position
        self._held = PositionSetpoint(p[0] + ox, p[1] + oy, p[2] + oz, self._yaw)   # type: ignore[arg-type]
        return self._held
