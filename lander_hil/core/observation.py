"""The Lander.AI observation: one builder shared by eval, training and the flight service.

The paper (Methodology, "Lander.AI Agent Architecture") observes
``o_t = [theta, v, omega, d, dv]``: attitude (roll, pitch, yaw), the drone's linear velocity, its
angular velocity, the relative pad position and the relative pad velocity, "clipped and
normalized to a range of -1 to 1".  Here, exactly:

====  =================  ==========================================  ===========
idx   name               quantity (world frame)                      bound
====  =================  ==========================================  ===========
0-2   roll, pitch, yaw   drone attitude (rad), ZYX, lander_hil/types.py    pi
3-5   vx, vy, vz         drone velocity (m/s)                        3, 3, 2
6-8   wx, wy, wz         drone angular velocity (rad/s)              2 pi
9-11  dx, dy, dz         pad top-face centre - drone position (m)    3, 3, 2
12-14 dvx, dvy, dvz      pad velocity - drone velocity (m/s)         3.5, 3.5, 2.5
====  =================  ==========================================  ===========

Each entry is clipped to +-bound and divided by it.  Where the bounds come from:

* angles +-pi and velocity 3 m/s (xy), 2 m/s (z): the paper's stated drone ranges (Methodology §A).
* angular velocity 2 pi rad/s (one turn per second): a Crazyflie landing under the stock PID,
  whose attitude is limited to 20 deg, corrects at well under that; a larger rate only happens in a
  tumble, where saturation loses nothing a landing policy can use.
* relative position 3 m (xy), 2 m (z): the drone starts up to ~1.5 m from a pad that itself
  stays within +-1.5 m (flights/*.yaml), so 3 m spans the worst case; vertically it starts
  0.8-1.2 m above the pad and the flight volume is 2.5 m high.
* relative velocity: drone bound plus the pad's 0.46 m/s bound (config.flight.PAD_SPEED_LIMIT_MPS),
  rounded up: 3.5 m/s (xy), 2.5 m/s (z).

Policy files of format 3 may also observe the **setpoint offset** they are flying (entries 15-17,
`OFFSET_OBSERVATION_LAYOUT`): the offset from the drone's position to the setpoint the controller
would send at this tick without a new action (the action filter's state,
core/controllers.py `PolicyController`), divided by the policy's action scale (so +-1 is a whole
action) and clipped to +-1.  With an action filter the setpoint lags the policy's action by about
the filter's time constant; a memoryless policy that does not see the filter's state can only
guess how much of its last answer is still to come.

Policy files of format 4 may also observe their **history**: the policy input is then the current
frame (the 15 entries, or 18 with the offset) followed by the frames of the k-1 policy decisions
before it, newest first, named ``<entry>@t-<j>`` (``vx@t-1`` is vx one decision ago; same bounds as
the entry).  Until k-1 decisions have been made the oldest frame known is repeated (before the
first, the current one).  A
memoryless policy cannot tell a heavy drone with slow motors from a nominal one by one look at
its state; how the drone answered its last few setpoints says which it is.

Policy files of format 6 may also observe the firmware's **thrust** (the frame's last entry,
`THRUST_LAYOUT`): the collective thrust command the drone's own controller is sending
(`stabilizer.thrust`, 0-65535, reported as telemetry) as a fraction f of full scale, low-passed with
time constant `THRUST_FILTER_TAU_S` by the controller (core/controllers.py `ThrustFilter`), entered
as 2 f - 1 (so [-1, 1] spans no thrust to full thrust, like every other entry), clipped.  A drone
with little thrust to spare (heavy, weak propellers, a sagging battery) hovers at a larger fraction
and saturates when it brakes; by its state alone a memoryless policy cannot tell it from a nominal
one, and it lands such a drone too hard (docs/robustness/failure-mechanisms.md).
"""

from __future__ import annotations

import math

import numpy as np

from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.types import euler_from_quat

__all__ = ["OBSERVATION_LAYOUT", "OBSERVATION_BOUNDS", "OBSERVATION_SIZE", "OBSERVATION_GROUPS",
           "OBSERVATION_COLUMNS", "SETPOINT_OFFSET_LAYOUT", "OFFSET_OBSERVATION_LAYOUT", "POLICY_INPUT_LAYOUTS",
           "THRUST_LAYOUT", "THRUST_FULL_SCALE", "THRUST_FILTER_TAU_S", "THRUST_FILTER_TAU_MAX_S", "with_thrust",
           "HISTORY_FRAMES_MAX", "policy_input_layout", "policy_input_bounds", "known_policy_inputs",
           "policy_input_structure", "with_setpoint_offset",
           "build_observation",
           "observation_from_arrays", "denormalise"]

#: Names of the 15 entries, in order (the policy file's metadata stores and checks this).
OBSERVATION_LAYOUT: tuple[str, ...] = (
    "roll", "pitch", "yaw",
    "vx", "vy", "vz",
    "wx", "wy", "wz",
    "dx", "dy", "dz",
    "dvx", "dvy", "dvz",
)
OBSERVATION_SIZE = len(OBSERVATION_LAYOUT)

#: The paper's five components of the observation, three entries each, in layout order:
#: (key, what it is).  The flight log's observation.csv columns, the rerun series and the replay
#: plots are named and grouped from this and OBSERVATION_LAYOUT.
OBSERVATION_GROUPS: tuple[tuple[str, str], ...] = (
    ("attitude", "drone attitude"),
    ("velocity", "drone velocity"),
    ("angular_rate", "drone angular rate"),
    ("relative_position", "pad - drone position"),
    ("relative_velocity", "pad - drone velocity"),
)
OBSERVATION_GROUP_SIZE = 3
#: Column names of observation.csv, in layout order: "attitude.roll" ... "relative_velocity.dvz".
OBSERVATION_COLUMNS: tuple[str, ...] = tuple(
    f"{OBSERVATION_GROUPS[i // OBSERVATION_GROUP_SIZE][0]}.{name}" for i, name in enumerate(OBSERVATION_LAYOUT))

_ANGLE = math.pi
_OMEGA = 2.0 * math.pi
#: Clip bound of each entry in its unit (rad, m/s, rad/s, m); see the module docstring.
OBSERVATION_BOUNDS: np.ndarray = np.array(
    [_ANGLE, _ANGLE, _ANGLE,
     3.0, 3.0, 2.0,
     _OMEGA, _OMEGA, _OMEGA,
     3.0, 3.0, 2.0,
     3.5, 3.5, 2.5], dtype=np.float64)
OBSERVATION_BOUNDS.setflags(write=False)
_INV_BOUNDS = 1.0 / OBSERVATION_BOUNDS


#: The setpoint offset a format-3 policy may observe (see the module docstring), in action units.
SETPOINT_OFFSET_LAYOUT: tuple[str, ...] = ("offset_x", "offset_y", "offset_z")
#: Its clip bound: one whole action (offset / action_scale_m).
SETPOINT_OFFSET_BOUND = 1.0
#: The paper's observation followed by the setpoint offset (18 entries).
OFFSET_OBSERVATION_LAYOUT: tuple[str, ...] = OBSERVATION_LAYOUT + SETPOINT_OFFSET_LAYOUT
#: The firmware's thrust a format-6 policy may observe, last in its frame (see the module docstring).
THRUST_LAYOUT: tuple[str, ...] = ("thrust",)
#: Its clip bound: the entry is 2 f - 1, f the fraction of full thrust.
THRUST_BOUND = 1.0
#: stabilizer.thrust at full scale (the firmware's motor command range, UINT16).
THRUST_FULL_SCALE = 65535.0
#: Time constant (s) of the low-pass the controller runs the reported thrust through.  The 100 Hz
#: command follows the height loop's every correction, and a policy that weighs the entry strongly
#: flies that jitter (session 21: at 0.2 s and a training gain of 30 a fine-tune lost 10 mm of nominal
#: SPL, the jitter a likely cause); over 0.6 s it says how hard the drone has been working (its hover
#: share, or braking at its ceiling).  The training default; a format-6 file states the value it was
#: trained with (`thrust_filter_tau_s`), which the controller then uses.
THRUST_FILTER_TAU_S = 0.6
#: Longest thrust filter a recipe or a policy file may state (s).
THRUST_FILTER_TAU_MAX_S = 10.0
#: Every single-frame policy input this build can produce: the paper's 15, with or without the
#: setpoint offset, each with or without the thrust.
POLICY_INPUT_LAYOUTS: tuple[tuple[str, ...], ...] = (
    OBSERVATION_LAYOUT, OFFSET_OBSERVATION_LAYOUT,
    OBSERVATION_LAYOUT + THRUST_LAYOUT, OFFSET_OBSERVATION_LAYOUT + THRUST_LAYOUT)
#: Most frames a policy input may stack (the current one included): 16 decisions, 0.64 s at 25 Hz.
HISTORY_FRAMES_MAX = 16


def _frame_layout(observe_setpoint_offset: bool, observe_thrust: bool) -> tuple[str, ...]:
    frame = OFFSET_OBSERVATION_LAYOUT if observe_setpoint_offset else OBSERVATION_LAYOUT
    return frame + THRUST_LAYOUT if observe_thrust else frame


def policy_input_layout(observe_setpoint_offset: bool, history_frames: int = 1,
                        observe_thrust: bool = False) -> tuple[str, ...]:
    """The policy input's layout: the paper's observation, with the setpoint offset or not, with the
    firmware's thrust or not, followed by `history_frames` - 1 earlier frames (``<entry>@t-<j>``,
    newest first)."""
    if isinstance(history_frames, bool) or not isinstance(history_frames, int) \
            or not 1 <= history_frames <= HISTORY_FRAMES_MAX:
        raise ValueError(f"history_frames must be an integer from 1 to {HISTORY_FRAMES_MAX}, got {history_frames!r}")
    frame = _frame_layout(observe_setpoint_offset, observe_thrust)
    return frame + tuple(f"{name}@t-{j}" for j in range(1, history_frames) for name in frame)


def policy_input_structure(layout: tuple[str, ...]) -> tuple[bool, int, bool]:
    """(observes the setpoint offset, history frames, observes the thrust) of a layout this build
    produces; ValueError naming what it produces for any other layout."""
    layout = tuple(layout)
    for offset in (False, True):
        for thrust in (False, True):
            frames, rest = divmod(len(layout), len(_frame_layout(offset, thrust)))
            if not rest and 1 <= frames <= HISTORY_FRAMES_MAX and layout == policy_input_layout(offset, frames, thrust):
                return offset, frames, thrust
    raise ValueError(f"unknown policy input layout {list(layout)[:20]}{' ...' if len(layout) > 20 else ''} "
                     f"({len(layout)} entries); this build produces {known_policy_inputs()}")


def known_policy_inputs() -> str:
    """The layouts this build produces, for error messages."""
    return (f"{list(OBSERVATION_LAYOUT)}, optionally followed by {list(SETPOINT_OFFSET_LAYOUT)}, then "
            f"optionally by {list(THRUST_LAYOUT)}; that frame optionally followed by up to "
            f"{HISTORY_FRAMES_MAX - 1} earlier frames of the same entries named '<entry>@t-<j>' (j = 1, 2, ...)")


def policy_input_bounds(layout: tuple[str, ...]) -> np.ndarray:
    """Clip bound of each entry of a known policy-input layout (ValueError for another layout)."""
    offset, frames, thrust = policy_input_structure(layout)
    parts = [OBSERVATION_BOUNDS]
    if offset:
        parts.append(np.full(len(SETPOINT_OFFSET_LAYOUT), SETPOINT_OFFSET_BOUND))
    if thrust:
        parts.append(np.full(len(THRUST_LAYOUT), THRUST_BOUND))
    frame = np.concatenate(parts) if len(parts) > 1 else OBSERVATION_BOUNDS
    return frame if frames == 1 else np.tile(frame, frames)


def with_setpoint_offset(observation: np.ndarray, offset_m: tuple[float, float, float],
                         action_scale_m: float) -> np.ndarray:
    """The (18,) float32 policy input: the paper's observation + offset_m / action_scale_m, clipped."""
    off = np.asarray(offset_m, dtype=np.float64).reshape(-1)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise ValueError(f"setpoint offset must be 3 finite numbers (m), got {off.tolist()}")
    scaled = np.clip(off / action_scale_m, -SETPOINT_OFFSET_BOUND, SETPOINT_OFFSET_BOUND)
    return np.concatenate([np.asarray(observation, dtype=np.float32), scaled.astype(np.float32)])


def with_thrust(frame: np.ndarray, thrust_fraction: float) -> np.ndarray:
    """The frame followed by the firmware's thrust, fraction f of full scale entered as 2 f - 1, clipped."""
    f = float(thrust_fraction)
    if not math.isfinite(f):
        raise ValueError(f"non-finite observation entries: thrust ({f!r})")
    entry = min(THRUST_BOUND, max(-THRUST_BOUND, 2.0 * f - 1.0))
    return np.concatenate([np.asarray(frame, dtype=np.float32), np.array([entry], dtype=np.float32)])


def observation_from_arrays(euler_rad: np.ndarray, velocity: np.ndarray, omega: np.ndarray,
                            rel_position: np.ndarray, rel_velocity: np.ndarray) -> np.ndarray:
    """Normalise raw quantities (see the layout) into the (15,) float32 observation in [-1, 1].

    For callers that already hold arrays (vectorised training).  Non-finite input raises
    ValueError: a NaN must never reach a policy as a silent number.
    """
    raw = np.concatenate([np.asarray(euler_rad, float).ravel(), np.asarray(velocity, float).ravel(),
                          np.asarray(omega, float).ravel(), np.asarray(rel_position, float).ravel(),
                          np.asarray(rel_velocity, float).ravel()])
    if raw.shape != (OBSERVATION_SIZE,):
        raise ValueError(f"observation needs 5 groups of 3 values, got {raw.shape[0]} values")
    if not np.all(np.isfinite(raw)):
        bad = [OBSERVATION_LAYOUT[i] for i in np.flatnonzero(~np.isfinite(raw))]
        raise ValueError(f"non-finite observation entries: {', '.join(bad)}")
    return np.clip(raw * _INV_BOUNDS, -1.0, 1.0).astype(np.float32)


def build_observation(drone: DroneEstimate, pad: PadEstimate) -> np.ndarray:
    """The paper's normalised observation (15 float32 in [-1, 1]) from the two estimates."""
    dp, pp = drone.position, pad.position
    dv, pv = drone.velocity, pad.velocity
    w = drone.angular_velocity
    roll, pitch, yaw = euler_from_quat(drone.orientation)
    raw = (roll, pitch, yaw, dv[0], dv[1], dv[2], w[0], w[1], w[2],
           pp[0] - dp[0], pp[1] - dp[1], pp[2] - dp[2],
           pv[0] - dv[0], pv[1] - dv[1], pv[2] - dv[2])
    arr = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        bad = [OBSERVATION_LAYOUT[i] for i in np.flatnonzero(~np.isfinite(arr))]
        raise ValueError(f"non-finite observation entries: {', '.join(bad)}")
    arr *= _INV_BOUNDS
    np.clip(arr, -1.0, 1.0, out=arr)
    return arr.astype(np.float32)


def denormalise(observation: np.ndarray) -> np.ndarray:
    """Back to physical units (saturated entries stay at their bound): for logs and plots."""
    return np.asarray(observation, dtype=np.float64) * OBSERVATION_BOUNDS
