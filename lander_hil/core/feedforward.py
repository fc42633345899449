"""Pad-acceleration feedforward: the setpoint leads a pad that is turning or speeding up.

Why: nothing in the paper's observation says where the pad is accelerating, and the firmware's
position and velocity PIDs answer an acceleration only with an error: to tilt the drone towards the
centre of a pad's curve, the velocity setpoint has to lead the drone's velocity, so the drone trails
outside the curve.  On the curved-path scenarios (CMPL, CTL) every controller lands 0.016-0.028 m
outside the pad's curve on average (docs/robustness/feedforward.md).  A policy that sees one frame
cannot tell a left turn from a right one; the mocap can.

`PadAccelerationEstimator` fits x(t) and y(t) of the pad's measured mocap positions over the last
`window_s` seconds with a quadratic (least squares, on the samples' own time stamps) and returns
twice its curvature, shrunk where the fit cannot tell it from noise and clamped to `max_accel_mps2`.
A quadratic over 0.3 s of 100 Hz poses has an acceleration noise of ~0.15 m/s^2 (1 sigma) with 3 mm
of mocap noise (a frame-to-frame difference a hundred times that), ~0.01 m/s^2 with 0.2 mm: fed
forward with a gain of 0.45 s^2, 3 mm of noise alone would shake the setpoint by 0.07-0.2 m (it
crashed a drone in the robustness grid).  So the fit's own standard error, from its residuals,
gates it: an acceleration within two standard errors of zero is not fed forward.  The clamp is the largest acceleration worth leading: a curved path at 0.46 m/s and
0.9 rad/s needs 0.41 m/s^2, while a linear path's reversal (3 m/s^2 for 0.3 s) is over before a
drone could follow a lead, and feeding it forward throws the drone at where the pad will not be.

`PolicyController` adds ``gain_s2 * a`` (m) to the policy's setpoint every control tick, horizontally
only, after its action filter.  The gain is the policy file's (format 5), chosen as documented in
docs/robustness/feedforward.md; with a gain of 0 (every older file) nothing changes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

__all__ = ["PadFeedforward", "PadAccelerationEstimator", "DEFAULT_WINDOW_S", "DEFAULT_MAX_ACCEL_MPS2"]

#: Seconds of pad poses the acceleration is fitted over (lag ~ half of it; noise ~ window^-2.5).
DEFAULT_WINDOW_S = 0.3
#: Largest pad acceleration fed forward (m/s^2): the curved pad paths' 0.46 m/s x 0.9 rad/s, rounded up.
DEFAULT_MAX_ACCEL_MPS2 = 0.5
#: Fewest poses a fit needs, and the least span (fraction of the window) they must cover.
MIN_SAMPLES = 6
MIN_SPAN_FRACTION = 0.5
#: Standard errors below which a fitted acceleration is taken for noise: it is scaled by
#: max(0, 1 - (SIGNIFICANCE * sigma_a / |a|)^2), nothing at 2 sigma, 96 % of it at 10 sigma.
SIGNIFICANCE = 2.0


@dataclass(frozen=True, slots=True)
class PadFeedforward:
    """How a policy's setpoint leads the pad: + gain_s2 * (the pad's fitted acceleration) (m)."""

    gain_s2: float
    window_s: float = DEFAULT_WINDOW_S
    max_accel_mps2: float = DEFAULT_MAX_ACCEL_MPS2

    def __post_init__(self) -> None:
        if isinstance(self.gain_s2, bool) or not (math.isfinite(self.gain_s2) and 0.0 <= self.gain_s2 <= 2.0):
            raise ValueError(f"pad feedforward gain_s2 must be in [0, 2] s^2, got {self.gain_s2!r}")
        if not (math.isfinite(self.window_s) and 0.05 <= self.window_s <= 2.0):
            raise ValueError(f"pad feedforward window_s must be in [0.05, 2] s, got {self.window_s!r}")
        if not (math.isfinite(self.max_accel_mps2) and 0.0 < self.max_accel_mps2 <= 20.0):
            raise ValueError(f"pad feedforward max_accel_mps2 must be in (0, 20] m/s^2, got {self.max_accel_mps2!r}")

    def as_dict(self) -> dict[str, float]:
        return {"gain_s2": self.gain_s2, "window_s": self.window_s, "max_accel_mps2": self.max_accel_mps2}

    @classmethod
    def from_settings(cls, gain_s2: float, window_s: float | None = None,
                      max_accel_mps2: float | None = None) -> "PadFeedforward | None":
        """The feedforward a set of settings asks for (None for a gain of 0: none), unset ones at
        their defaults; the one reading of env settings, run files and command-line flags.
        Raises ValueError naming the setting out of range."""
        ff = cls(float(gain_s2), DEFAULT_WINDOW_S if window_s is None else float(window_s),
                 DEFAULT_MAX_ACCEL_MPS2 if max_accel_mps2 is None else float(max_accel_mps2))
        return ff if ff.gain_s2 > 0.0 else None


class PadAccelerationEstimator:
    """The pad's horizontal acceleration (m/s^2) from its mocap poses (module docstring).

    Sans-I/O: `observe(sample_t, x, y)` with each new pose (a repeated or older stamp is ignored:
    the controller sees the same pose on several ticks), `acceleration(now)` at any time; zero until
    enough poses span half the window, and again once the newest is a window old (the pad is lost:
    lead nothing rather than an old turn)."""

    __slots__ = ("window_s", "max_accel_mps2", "_samples", "_cache_t", "_cache")

    def __init__(self, window_s: float = DEFAULT_WINDOW_S, max_accel_mps2: float = DEFAULT_MAX_ACCEL_MPS2) -> None:
        self.window_s = float(window_s)
        self.max_accel_mps2 = float(max_accel_mps2)
        self._samples: deque[tuple[float, float, float]] = deque()
        self._cache_t: float | None = None
        self._cache = (0.0, 0.0)

    def reset(self) -> None:
        self._samples.clear()
        self._cache_t, self._cache = None, (0.0, 0.0)

    def observe(self, sample_t: float, x: float, y: float) -> None:
        if not (math.isfinite(sample_t) and math.isfinite(x) and math.isfinite(y)):
            return
        if self._samples and sample_t <= self._samples[-1][0]:
            return
        self._samples.append((sample_t, x, y))
        oldest = sample_t - self.window_s
        while self._samples[0][0] < oldest:
            self._samples.popleft()

    def acceleration(self, now: float) -> tuple[float, float]:
        s = self._samples
        if len(s) < MIN_SAMPLES or now - s[-1][0] > self.window_s \
                or s[-1][0] - s[0][0] < MIN_SPAN_FRACTION * self.window_s:
            return (0.0, 0.0)
        t_new, x_new, y_new = s[-1]
        if self._cache_t == t_new:
            return self._cache
        # least squares x = c0 + c1 u + c2 u^2 (u: time relative to the newest pose; positions too,
        # so the sums stay small), both axes at once from the same normal matrix; plain floats, as
        # this runs every 100 Hz tick (np.polyfit with its covariance: ~50 us for 40 poses, this ~11)
        s1 = s2 = s3 = s4 = 0.0
        bx0 = bx1 = bx2 = by0 = by1 = by2 = xx = yy = 0.0
        for t, x, y in s:
            u, x, y = t - t_new, x - x_new, y - y_new
            u2 = u * u
            s1 += u
            s2 += u2
            s3 += u2 * u
            s4 += u2 * u2
            bx0 += x
            bx1 += x * u
            bx2 += x * u2
            by0 += y
            by1 += y * u
            by2 += y * u2
            xx += x * x
            yy += y * y
        n = len(s)
        s0 = float(n)
        # the inverse of the symmetric normal matrix [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] by cofactors
        a11, a12, a13 = s2 * s4 - s3 * s3, s2 * s3 - s1 * s4, s1 * s3 - s2 * s2
        a22, a23, a33 = s0 * s4 - s2 * s2, s1 * s2 - s0 * s3, s0 * s2 - s1 * s1
        det = s0 * a11 + s1 * a12 + s2 * a13
        if not det > 0.0:
            return (0.0, 0.0)

        def fit(b0: float, b1: float, b2: float, bb: float) -> tuple[float, float]:
            """(c2, residual sum of squares) of one axis."""
            c0 = (a11 * b0 + a12 * b1 + a13 * b2) / det
            c1 = (a12 * b0 + a22 * b1 + a23 * b2) / det
            c2 = (a13 * b0 + a23 * b1 + a33 * b2) / det
            return c2, max(0.0, bb - (c0 * b0 + c1 * b1 + c2 * b2))

        cx, rx = fit(bx0, bx1, bx2, xx)
        cy, ry = fit(by0, by1, by2, yy)
        ax, ay = 2.0 * cx, 2.0 * cy
        # the acceleration's standard error (per axis, residuals of both axes pooled): what the fit
        # cannot tell from noise is not fed forward
        var_a = 4.0 * (rx + ry) / (2.0 * (n - 3)) * a33 / det
        norm2 = ax * ax + ay * ay
        shrink = max(0.0, 1.0 - SIGNIFICANCE ** 2 * var_a / norm2) if norm2 > 0.0 else 0.0
        ax, ay = ax * shrink, ay * shrink
        norm = math.hypot(ax, ay)
        if norm > self.max_accel_mps2:
            ax, ay = ax * self.max_accel_mps2 / norm, ay * self.max_accel_mps2 / norm
        self._cache_t, self._cache = t_new, (ax, ay)
        return self._cache
