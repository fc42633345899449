"""Seeded trajectories of the landing pad (the paper's SPL / LMPL / CMPL / CTL motions).

All parameters come from `PadPathConfig` (flights/*.yaml, `pad.path`).  Every kind keeps each
velocity component within the paper's 0.46 m/s (`PAD_SPEED_LIMIT_MPS`) and the pad centre inside
±`area_half_width_m` in x and y:

* static     -- the pad does not move.
* linear     -- a straight line through the start point at a random heading and a speed drawn from
                `speed_mps`; it reverses after an interval drawn from `direction_change_interval_s`,
                and before leaving the area.  A "sudden" reversal is a velocity ramp at
                `REVERSAL_ACCEL_MPS2` (0.46 -> -0.46 m/s in 0.3 s): a real platform (robot arm,
                ground robot) cannot reverse in zero time, and a drone resting on it must be able to
                ride along (friction gives at most mu g ≈ 9.8 m/s^2).
* curved     -- constant speed, the heading turns at a rate drawn from `turn_rate_radps` with a
                random sign, redrawn after each interval; near the edge of the area it turns back
                towards the centre on a radius of `EDGE_TURN_RADIUS_M`.
* complex3d  -- curved, plus z = A sin(2 pi t / T + phase) with T drawn from `vertical_period_s`.

The path is advanced with `advance(dt)` once per physics step (cheap: plain floats), so it works
for open-ended simulations.  The cube does not rotate: its top face stays axis-aligned.
"""

from __future__ import annotations

import math
import random

from lander_hil.config.flight import PAD_SPEED_LIMIT_MPS, PadPathConfig

#: Acceleration of a linear-path reversal (m/s^2).
REVERSAL_ACCEL_MPS2 = 3.0
#: Radius (m) of the turn back towards the centre at the edge of the area.
EDGE_TURN_RADIUS_M = 0.24  # any turn of up to 180+ deg stays within 2 r < EDGE_MARGIN_M
#: Distance (m) from the edge of the area where the pad starts turning or braking back.
EDGE_MARGIN_M = 0.5


class PadPathError(ValueError):
    """A pad path whose parameters break the paper's speed bound or do not fit the area."""


def _uniform(rng: random.Random, r: tuple[float, float]) -> float:
    return r[0] + (r[1] - r[0]) * rng.random()


class PadPath:
    """The pad centre's position (m) and velocity (m/s) in the world, advanced in time steps."""

    def __init__(self, cfg: PadPathConfig, start_xyz: tuple[float, float, float], seed: int) -> None:
        self.cfg = cfg
        self.kind = cfg.kind
        rng = random.Random(seed)
        self._rng = rng
        self.x, self.y, self.z = (float(v) for v in start_xyz)
        self._z0 = self.z
        self.vx = self.vy = self.vz = 0.0
        self.t = 0.0
        half = cfg.area_half_width_m
        if self.kind != "static" and (abs(self.x) > half or abs(self.y) > half):
            raise PadPathError(f"pad.start_xy_m ({self.x:g}, {self.y:g}) lies outside the path area "
                               f"±{half:g} m (pad.path.area_half_width_m)")
        self.speed = _uniform(rng, cfg.speed_mps)
        self.heading = rng.uniform(-math.pi, math.pi)
        self._next_change = _uniform(rng, cfg.direction_change_interval_s)
        # linear: signed speed along the line; the target flips at each reversal
        self._line_dir = 1.0
        self._line_v = self.speed if self.kind == "linear" else 0.0
        # curved: signed turn rate
        self.turn_rate = _uniform(rng, cfg.turn_rate_radps) * rng.choice((-1.0, 1.0))
        self._steer_sign = 0.0
        self._amp = cfg.vertical_amplitude_m if self.kind == "complex3d" else 0.0
        self._period = _uniform(rng, cfg.vertical_period_s)
        self._phase = rng.uniform(0.0, 2.0 * math.pi)
        if self._amp * 2.0 * math.pi / self._period > PAD_SPEED_LIMIT_MPS + 1e-9:
            raise PadPathError(
                f"pad.path: vertical_amplitude_m {self._amp:g} m with a period of {self._period:g} s gives "
                f"{self._amp * 2 * math.pi / self._period:.2f} m/s vertically, above the paper's "
                f"{PAD_SPEED_LIMIT_MPS} m/s; lower the amplitude or lengthen vertical_period_s")
        #: how far out (m) the centre may head before it turns or brakes back
        self._limit = half - EDGE_MARGIN_M * (0.2 if self.kind == "linear" else 1.0)
        self._line_cos_sin: tuple[float, float, float] | None = None  # (heading, cos, sin) of a linear path
        self._w = 2.0 * math.pi / self._period  # vertical angular rate (rad/s), complex3d
        self._amp_w = self._amp * self._w
        self._set_velocity()
        if self._amp:
            self.z = self._z0 + self._amp * math.sin(self._phase)

    def _set_velocity(self) -> None:
        if self.kind == "linear":
            self.vx = self._line_v * math.cos(self.heading)
            self.vy = self._line_v * math.sin(self.heading)
        elif self.kind in ("curved", "complex3d"):
            self.vx = self.speed * math.cos(self.heading)
            self.vy = self.speed * math.sin(self.heading)
        if self._amp:
            w = 2.0 * math.pi / self._period
            self.vz = self._amp * w * math.cos(w * self.t + self._phase)

    def _heading_out(self, limit: float) -> bool:
        return ((self.x > limit and self.vx > 0) or (self.x < -limit and self.vx < 0)
                or (self.y > limit and self.vy > 0) or (self.y < -limit and self.vy < 0))

    def advance(self, dt: float) -> None:
        """Move the pad by one time step `dt` (s).  Hot path (once per physics step): the constant
        parts (area limit, the linear path's direction cosines, the vertical angular rate) are
        computed once, `_heading_out` and `_set_velocity` are inlined (the same arithmetic)."""
        kind = self.kind
        t = self.t + dt
        self.t = t
        if kind == "static":
            return
        limit = self._limit
        x, y, vx, vy = self.x, self.y, self.vx, self.vy
        heading_out = ((x > limit and vx > 0) or (x < -limit and vx < 0)
                       or (y > limit and vy > 0) or (y < -limit and vy < 0))
        if kind == "linear":
            if t >= self._next_change:
                self._line_dir = -self._line_dir
                self._next_change = t + _uniform(self._rng, self.cfg.direction_change_interval_s)
            elif heading_out and self._line_v * self._line_dir > 0:
                self._line_dir = -self._line_dir
            target = self._line_dir * self.speed
            dv = REVERSAL_ACCEL_MPS2 * dt
            v = self._line_v
            v = self._line_v = min(target, v + dv) if v < target else max(target, v - dv)
            cs = self._line_cos_sin
            if cs is None or cs[0] != self.heading:
                cs = self._line_cos_sin = (self.heading, math.cos(self.heading), math.sin(self.heading))
            self.vx = vx = v * cs[1]
            self.vy = vy = v * cs[2]
            self.x = x + vx * dt
            self.y = y + vy * dt
            return
        if t >= self._next_change:
            self.turn_rate = _uniform(self._rng, self.cfg.turn_rate_radps) * self._rng.choice((-1.0, 1.0))
            self._next_change = t + _uniform(self._rng, self.cfg.direction_change_interval_s)
        rate = self.turn_rate
        if heading_out:
            if self._steer_sign == 0.0:  # choose once per manoeuvre: no chattering
                to_centre = math.atan2(-y, -x)
                err = (to_centre - self.heading + math.pi) % (2.0 * math.pi) - math.pi
                self._steer_sign = 1.0 if err >= 0.0 else -1.0
            rate = self._steer_sign * max(abs(self.turn_rate), self.speed / EDGE_TURN_RADIUS_M)
        else:
            self._steer_sign = 0.0
        heading = self.heading = self.heading + rate * dt
        speed = self.speed
        self.vx = vx = speed * math.cos(heading)
        self.vy = vy = speed * math.sin(heading)
        self.x = x + vx * dt
        self.y = y + vy * dt
        if self._amp:
            w = self._w
            phase = w * t + self._phase
            self.vz = self._amp_w * math.cos(phase)
            self.z = self._z0 + self._amp * math.sin(phase)
