"""The sans-I/O safety layer: what the ground station does when something goes wrong.

The firmware has its own last line of defence (commander watchdog, tumble detection); these are
the decisions only the ground station can take, because only it knows the mocap, the flight
volume and the controller's health.  Thresholds come from `SafetyConfig` (the flight file):

* mocap of the drone older than `mocap_hold_after_s` -> hold; older than `mocap_land_after_s` ->
  land on the onboard estimate (slow descent setpoints from the last known position); older than
  `mocap_cut_after_s` -> motors off;
* every setpoint clamped to the flight volume and rate-limited to `max_setpoint_speed_mps`
  (a controller that jumps its setpoint cannot make the onboard PID jump the drone);
* the drone seen outside the volume -> land; battery below `battery_land_v` for
  `battery_low_for_s` -> land; non-finite setpoints are refused here (the Pilot holds then lands).

The Pilot (core/pilot.py) owns the state changes and logs every decision as an event.
"""

from __future__ import annotations

import enum
import math
from math import isfinite, sqrt

from lander_hil.config.flight import SafetyConfig, VolumeConfig
from lander_hil.types import PositionSetpoint, Vec3

__all__ = ["MocapVerdict", "mocap_verdict", "SetpointShaper", "inside_volume", "BatteryMonitor",
           "landing_setpoint"]


class MocapVerdict(str, enum.Enum):
    OK = "ok"
    HOLD = "hold"
    LAND = "land"
    CUT = "cut"


_OK, _HOLD, _LAND, _CUT = MocapVerdict.OK, MocapVerdict.HOLD, MocapVerdict.LAND, MocapVerdict.CUT


def mocap_verdict(age_s: float | None, cfg: SafetyConfig) -> MocapVerdict:
    """What the age (s) of the drone's newest mocap pose calls for; None = never seen (CUT)."""
    if age_s is None or not isfinite(age_s) or age_s > cfg.mocap_cut_after_s:
        return _CUT
    if age_s > cfg.mocap_land_after_s:
        return _LAND
    if age_s > cfg.mocap_hold_after_s:
        return _HOLD
    return _OK


def inside_volume(position: Vec3 | tuple[float, float, float], volume: VolumeConfig,
                  margin_m: float = 0.0) -> bool:
    """True if `position` lies within the flight volume grown by `margin_m` on every side."""
    (x0, y0, z0), (x1, y1, z1) = volume.min_m, volume.max_m
    x, y, z = position
    return (x0 - margin_m <= x <= x1 + margin_m and y0 - margin_m <= y <= y1 + margin_m
            and z0 - margin_m <= z <= z1 + margin_m)


class SetpointShaper:
    """Clamp setpoints to the flight volume and limit how fast they move (m/s).

    The first setpoint moves from `reference` (the drone's position), so the drone never sees a
    step however far the controller asks it to go.
    """

    def __init__(self, volume: VolumeConfig, max_speed_mps: float) -> None:
        self.volume = volume
        self.max_speed_mps = max_speed_mps
        self._last: PositionSetpoint | None = None
        self._last_t: float | None = None
        self.clamped = 0
        self.rate_limited = 0

    @property
    def last(self) -> PositionSetpoint | None:
        return self._last

    def reset(self) -> None:
        self._last = self._last_t = None

    def shape(self, now: float, sp: PositionSetpoint, reference: Vec3) -> PositionSetpoint:
        """The setpoint to send; raises ValueError for a non-finite setpoint (nothing is sent)."""
        x, y, z, yaw = sp.x, sp.y, sp.z, sp.yaw
        if not (isfinite(x) and isfinite(y) and isfinite(z) and isfinite(yaw)):
            raise ValueError(f"non-finite setpoint ({sp.x}, {sp.y}, {sp.z}, yaw {sp.yaw})")
        (lx, ly, lz), (hx, hy, hz) = self.volume.min_m, self.volume.max_m
        # clamp (the same as min(max(v, lo), hi))
        tx = lx if lx > x else x
        tx = hx if hx < tx else tx
        ty = ly if ly > y else y
        ty = hy if hy < ty else ty
        tz = lz if lz > z else z
        tz = hz if hz < tz else tz
        if tx != x or ty != y or tz != z:
            self.clamped += 1
        prev = self._last
        if prev is not None:
            sx, sy, sz = prev.x, prev.y, prev.z
        else:
            rx, ry, rz = reference
            sx, sy, sz = min(max(rx, lx), hx), min(max(ry, ly), hy), min(max(rz, lz), hz)
        dt = 0.01 if self._last_t is None else max(now - self._last_t, 0.0)
        step = self.max_speed_mps * dt
        dx, dy, dz = tx - sx, ty - sy, tz - sz
        dist = sqrt(dx * dx + dy * dy + dz * dz)
        if dist > step:
            k = step / dist
            tx, ty, tz = sx + k * dx, sy + k * dy, sz + k * dz
            self.rate_limited += 1
        out = PositionSetpoint(tx, ty, tz, yaw)
        self._last, self._last_t = out, now
        return out


def landing_setpoint(start: Vec3, started_at: float, now: float, speed_mps: float,
                     floor_z: float, yaw: float) -> PositionSetpoint:
    """Vertical landing from `start`: the setpoint sinks at `speed_mps` to just below the floor."""
    z = max(start[2] - speed_mps * max(now - started_at, 0.0), floor_z - 0.1)
    return PositionSetpoint(start[0], start[1], z, yaw)


class BatteryMonitor:
    """Battery low for long enough -> land (a single sag under a thrust burst is not a reason)."""

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self._low_since: float | None = None
        self.last_v: float | None = None

    def update(self, now: float, battery_v: float) -> bool:
        """Feed a reading (V); True once it has been below `battery_land_v` for `battery_low_for_s`."""
        self.last_v = battery_v
        if not math.isfinite(battery_v) or battery_v >= self.cfg.battery_land_v:
            self._low_since = None
            return False
        if self._low_since is None:
            self._low_since = now
        return now - self._low_since >= self.cfg.battery_low_for_s
