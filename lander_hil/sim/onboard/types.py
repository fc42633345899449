"""The firmware's stabilizer types (stabilizer_types.h), reduced to what the PID controller reads.

Conventions are the firmware's: world frame x/y/z (m, m/s), angles in degrees, roll right-handed,
**pitch with the legacy sign (+ = nose up)** in `State.attitude_deg` and in the attitude setpoints,
yaw counter-clockwise; gyro in deg/s, body frame (x forward, y left, z up).
"""

from __future__ import annotations

from enum import IntEnum


class StabMode(IntEnum):
    """stab_mode_t: how the controller treats one axis of a setpoint."""

    DISABLE = 0   # not controlled by this setpoint (e.g. thrust/attitude given directly)
    ABS = 1       # absolute value (position, angle)
    VELOCITY = 2  # rate (velocity, angular rate)


class Setpoint:
    """setpoint_t: per-axis modes plus the values those modes read."""

    __slots__ = ("mode_x", "mode_y", "mode_z", "mode_roll", "mode_pitch", "mode_yaw", "mode_quat",
                 "position", "velocity", "velocity_body", "attitude_deg", "attitude_rate_dps",
                 "thrust")

    def __init__(self) -> None:
        d = StabMode.DISABLE
        self.mode_x = self.mode_y = self.mode_z = d
        self.mode_roll = self.mode_pitch = self.mode_yaw = self.mode_quat = d
        self.position = (0.0, 0.0, 0.0)           # m
        self.velocity = (0.0, 0.0, 0.0)           # m/s (body frame when velocity_body)
        self.velocity_body = False
        self.attitude_deg = (0.0, 0.0, 0.0)       # roll, pitch (legacy sign), yaw
        self.attitude_rate_dps = (0.0, 0.0, 0.0)  # roll, pitch, yaw rates
        self.thrust = 0.0                         # raw thrust command (0..65535) for mode_z DISABLE

    def modes(self) -> tuple[int, int, int, int, int, int, int]:
        """The mode tuple whose change makes the controller reset (setpoint_mode_t)."""
        return (self.mode_x, self.mode_y, self.mode_z, self.mode_roll, self.mode_pitch,
                self.mode_yaw, self.mode_quat)

    def copy(self) -> "Setpoint":
        s = Setpoint.__new__(Setpoint)
        for name in Setpoint.__slots__:
            setattr(s, name, getattr(self, name))
        return s


class State:
    """state_t: the estimator's output the controller reads."""

    __slots__ = ("position", "velocity", "attitude_deg")

    def __init__(self, position: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 attitude_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.position = position          # m
        self.velocity = velocity          # m/s
        self.attitude_deg = attitude_deg  # roll, pitch (legacy sign: + nose up), yaw


class Control:
    """control_t in the legacy mode: thrust (0..65535, float) and int16 roll/pitch/yaw outputs."""

    __slots__ = ("thrust", "roll", "pitch", "yaw")

    def __init__(self) -> None:
        self.thrust = 0.0
        self.roll = 0
        self.pitch = 0
        self.yaw = 0
