"""Plain value types shared by every layer: poses, mocap samples, setpoints.

Conventions used everywhere in lander-hil (one place to read them):

* World frame: right-handed, z up, metres; the mocap system's frame.  The floor is z = 0.
* Quaternions are (x, y, z, w), as VRPN, pybullet and the Crazyflie's extpose packet use them.
* Euler angles are roll, pitch, yaw in radians (ZYX intrinsic, i.e. pybullet's
  `getEulerFromQuaternion`).
* Times are seconds on one monotonic clock per process (`time.monotonic()` in real time, the
  simulation clock in lockstep).  Sans-I/O objects never read a clock: callers pass `now`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple


class Vec3(NamedTuple):
    x: float
    y: float
    z: float


class Quat(NamedTuple):
    """Unit quaternion (x, y, z, w)."""

    x: float
    y: float
    z: float
    w: float


IDENTITY_QUAT = Quat(0.0, 0.0, 0.0, 1.0)

#: A mocap body name never contains this: mocap servers cut tracker names at '@' (VRPN's name@host).
BODY_NAME_FORBIDDEN = "@"


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid body's pose at time `t` (s): position (m) and orientation."""

    t: float
    position: Vec3
    orientation: Quat = IDENTITY_QUAT

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (*self.position, *self.orientation))


@dataclass(frozen=True, slots=True)
class MocapSample:
    """One pose of one named body as delivered by a motion-capture source.

    `pose.t` is the time of the measurement on the local monotonic clock (the receive time
    minus any latency the source knows about); `received_at` is when this process got it, and
    `source_time` is the source's own time stamp (VRPN's, in its clock), when it has one.
    """

    body: str
    pose: Pose
    received_at: float
    source_time: float | None = None


def _slot_setters(cls: type, names: tuple[str, ...]) -> tuple:
    """The slot setters of a frozen slotted dataclass, in field order, checked against its fields
    (a field added above fails here, at import, rather than leaving `new_mocap_sample` short)."""
    fields = tuple(f.name for f in dataclasses.fields(cls))
    if fields != names:
        raise ImportError(f"{cls.__name__} fields are {fields}, new_mocap_sample sets {names}")
    return tuple(getattr(cls, n).__set__ for n in names)


_POSE_SET = _slot_setters(Pose, ("t", "position", "orientation"))
_SAMPLE_SET = _slot_setters(MocapSample, ("body", "pose", "received_at", "source_time"))
_new_object = object.__new__


def new_mocap_sample(body: str, t: float, position: Vec3, orientation: Quat, received_at: float,
                     source_time: float | None = None) -> MocapSample:
    """`MocapSample(body, Pose(t, position, orientation), received_at, source_time)`, equal to it in
    every way, for a producer whose values are already checked (the simulated mocap, per frame).

    Built through the slots: half of what the frozen `__init__` (one `object.__setattr__` per
    field) costs.  Nothing is validated here: a pose from outside goes through `validated_pose`.
    """
    set_t, set_position, set_orientation = _POSE_SET
    pose = _new_object(Pose)
    set_t(pose, t)
    set_position(pose, position)
    set_orientation(pose, orientation)
    set_body, set_pose, set_received, set_source_time = _SAMPLE_SET
    sample = _new_object(MocapSample)
    set_body(sample, body)
    set_pose(sample, pose)
    set_received(sample, received_at)
    set_source_time(sample, source_time)
    return sample


class PoseRejected(ValueError):
    """A pose that must not be used for control: non-finite, or a zero-norm quaternion."""


def validated_pose(t: float, position: tuple[float, float, float],
                   orientation: tuple[float, float, float, float]) -> Pose:
    """Build a Pose from raw numbers, normalising the quaternion; raise PoseRejected if unusable."""
    values = (*position, *orientation)
    if len(position) != 3 or len(orientation) != 4:
        raise PoseRejected("a pose needs 3 position and 4 quaternion components")
    if not all(math.isfinite(v) for v in values) or not math.isfinite(t):
        raise PoseRejected(f"non-finite pose value in position={position} orientation={orientation}")
    norm = math.sqrt(sum(q * q for q in orientation))
    if norm < 1e-6:
        raise PoseRejected(f"zero-norm quaternion {orientation}")
    q = Quat(*(c / norm for c in orientation))
    return Pose(t, Vec3(*(float(p) for p in position)), q)


def euler_from_quat(q: Quat | tuple[float, float, float, float]) -> Vec3:
    """Roll, pitch, yaw (rad) from a unit quaternion (x, y, z, w), ZYX convention."""
    x, y, z, w = q
    sinr = 2.0 * (w * x + y * z)
    cosr = 1.0 - 2.0 * (x * x + y * y)
    roll = math.atan2(sinr, cosr)
    sinp = 2.0 * (w * y - z * x)
    pitch = math.copysign(math.pi / 2, sinp) if abs(sinp) >= 1.0 else math.asin(sinp)
    siny = 2.0 * (w * z + x * y)
    cosy = 1.0 - 2.0 * (y * y + z * z)
    yaw = math.atan2(siny, cosy)
    return Vec3(roll, pitch, yaw)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """Unit quaternion (x, y, z, w) from roll, pitch, yaw (rad), ZYX convention."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quat(sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
                cr * cp * cy + sr * sp * sy)


def tilt_from_quat(q: Quat | tuple[float, float, float, float]) -> float:
    """Angle (rad) between the body z axis and world up: 0 level, pi upside down."""
    x, y, _, _ = q
    body_z_up = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, body_z_up)))


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """An absolute position setpoint (m, world frame) and yaw (rad) for the onboard PID."""

    x: float
    y: float
    z: float
    yaw: float = 0.0
