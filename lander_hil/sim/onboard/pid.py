"""pid.c and filter.c's lpf2p, as the firmware's controllers use them.

The derivative acts on the MEASUREMENT (no derivative kick on a setpoint step); a reset sets the
previous measurement to the actual value; the optional D filter is a 2-pole Butterworth low-pass.
Units are the caller's (m, m/s, deg, deg/s); `dt` in s.
"""

from __future__ import annotations

import math

#: pid.h's DEFAULT_PID_INTEGRATION_LIMIT (and output limit 0 = none)
DEFAULT_PID_INTEGRATION_LIMIT = 5000.0


class Lpf2p:
    """filter.c's lpf2p: a 2-pole Butterworth low-pass (direct form II), `cutoff_hz` at `sample_hz`."""

    __slots__ = ("b0", "b1", "b2", "a1", "a2", "d1", "d2")

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        fr = sample_hz / cutoff_hz
        ohm = math.tan(math.pi / fr)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self.b0 = ohm * ohm / c
        self.b1 = 2.0 * self.b0
        self.b2 = self.b0
        self.a1 = 2.0 * (ohm * ohm - 1.0) / c
        self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self.d1 = self.d2 = 0.0

    def reset(self) -> None:
        """Zero the delay line (what re-initialising the filter does)."""
        self.d1 = self.d2 = 0.0

    def apply(self, sample: float) -> float:
        d0 = sample - self.d1 * self.a1 - self.d2 * self.a2
        if not math.isfinite(d0):  # a bad sample must not poison the delay line
            d0 = sample
        out = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2
        self.d2 = self.d1
        self.d1 = d0
        return out


class Lpf2p3:
    """Three `Lpf2p` channels with one set of coefficients (a 3-axis sensor), in one call."""

    __slots__ = ("coefficients", "delay")

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        f = Lpf2p(sample_hz, cutoff_hz)
        #: (b0, b1, b2, a1, a2), shared by the three axes
        self.coefficients = (f.b0, f.b1, f.b2, f.a1, f.a2)
        #: the delay lines, (delay 1, delay 2) per axis: public for the emulator's fused hot path
        #: (lander_hil/sim/firmware.py), which steps this filter inline
        self.delay = [0.0] * 6

    def apply(self, sample: tuple[float, float, float], times: int = 1) -> tuple[float, float, float]:
        """Filter `sample` (held for `times` samples, e.g. a sensor read once for several ticks);
        the output after the last one."""
        b0, b1, b2, a1, a2 = self.coefficients
        d = self.delay
        x, y, z = sample
        for _ in range(times - 1):
            e = x - d[0] * a1 - d[1] * a2
            d[1] = d[0]; d[0] = e  # noqa: E702
            e = y - d[2] * a1 - d[3] * a2
            d[3] = d[2]; d[2] = e  # noqa: E702
            e = z - d[4] * a1 - d[5] * a2
            d[5] = d[4]; d[4] = e  # noqa: E702
        e = x - d[0] * a1 - d[1] * a2
        ox = e * b0 + d[0] * b1 + d[1] * b2
        d[1] = d[0]; d[0] = e  # noqa: E702
        e = y - d[2] * a1 - d[3] * a2
        oy = e * b0 + d[2] * b1 + d[3] * b2
        d[3] = d[2]; d[2] = e  # noqa: E702
        e = z - d[4] * a1 - d[5] * a2
        oz = e * b0 + d[4] * b1 + d[5] * b2
        d[5] = d[4]; d[4] = e  # noqa: E702
        return ox, oy, oz


class Pid:
    """One pid.c PidObject: P and I on the error, D on the measurement, feed-forward on the desired
    value, integral limit (0 = none), output limit (0 = none), optional low-pass on D."""

    __slots__ = ("kp", "ki", "kd", "kff", "dt", "i_limit", "output_limit", "desired", "integ",
                 "prev_measured", "d_filter", "is_yaw_angle")

    def __init__(self, kp: float, ki: float, kd: float, kff: float, dt: float, *,
                 i_limit: float = DEFAULT_PID_INTEGRATION_LIMIT, d_filter_hz: float = 0.0,
                 is_yaw_angle: bool = False) -> None:
        self.kp, self.ki, self.kd, self.kff, self.dt = kp, ki, kd, kff, dt
        self.i_limit = i_limit
        self.output_limit = 0.0
        self.desired = 0.0
        self.integ = 0.0
        self.prev_measured = 0.0
        self.d_filter = Lpf2p(1.0 / dt, d_filter_hz) if d_filter_hz > 0.0 else None
        self.is_yaw_angle = is_yaw_angle  # errors and measurement steps wrapped to ±180°

    def reset(self, actual: float) -> None:
        """pidReset: integral and error cleared, previous measurement = `actual` (no D spike)."""
        self.integ = 0.0
        self.prev_measured = actual

    def reset_filter(self) -> None:
        """filterReset: the D filter's delay line zeroed."""
        if self.d_filter is not None:
            self.d_filter.reset()

    def update(self, desired: float, measured: float) -> float:
        self.desired = desired
        error = desired - measured
        delta = self.prev_measured - measured
        if self.is_yaw_angle:
            if error > 180.0:
                error -= 360.0
            elif error < -180.0:
                error += 360.0
            if delta > 180.0:
                delta -= 360.0
            elif delta < -180.0:
                delta += 360.0
        deriv = delta / self.dt
        f = self.d_filter
        if f is not None:  # Lpf2p.apply, written out (six of these per 100 Hz position tick)
            d1, d2 = f.d1, f.d2
            d0 = deriv - d1 * f.a1 - d2 * f.a2
            if not math.isfinite(d0):
                d0 = deriv
            deriv = d0 * f.b0 + d1 * f.b1 + d2 * f.b2
            f.d2, f.d1 = d1, d0
        if deriv != deriv:  # NaN
            deriv = 0.0
        integ = self.integ + error * self.dt
        lim = self.i_limit
        if lim != 0.0:
            integ = lim if integ > lim else (-lim if integ < -lim else integ)
        self.integ = integ
        out = self.kp * error + self.kd * deriv + self.ki * integ + self.kff * desired
        lim = self.output_limit
        if lim != 0.0:
            out = lim if out > lim else (-lim if out < -lim else out)
        self.prev_measured = measured
        return out


def cap_angle(angle_deg: float) -> float:
    """controller_pid.c's capAngle: into [-180, 180] (±180 kept as they are)."""
    while angle_deg > 180.0:
        angle_deg -= 360.0
    while angle_deg < -180.0:
        angle_deg += 360.0
    return angle_deg
