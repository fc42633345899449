"""Velocity and angular-velocity estimates of the drone and the pad from motion-capture poses.

Mocap gives poses only; the observation, the controllers and the touchdown detector need
velocities.  `BodyEstimator` turns a stream of timestamped poses into a `BodyEstimate`:

* velocity: least-squares slope of position over the samples of the last `window_s` seconds,
  using the samples' own time stamps, so jitter and dropped frames do not bias it (a plain
  difference of consecutive frames divides noise by a jittery dt);
* angular velocity (world frame, rad/s): rotation between the oldest and newest orientation of the
  window, divided by their time difference;
* latency: `estimate(now)` extrapolates the position to `now` with the velocity (at most
  `max_extrapolation_s`), so a controller acts on where the body is, not where it was;
* duplicate and out-of-order stamps are ignored (counted), non-finite poses and zero-norm
  quaternions raise `PoseRejected`, and a position jump no body can fly (more than
  `max_speed_mps` from the previous sample) is flagged and held back until a few consecutive
  samples confirm the new position (a mislabelled marker set produces single-frame jumps).

`StateEstimator` routes samples by body name and says what it did with each one
(`on_mocap(sample) -> SampleOutcome`: accepted, duplicate, out of order, jump, held, rejected,
unknown body, with what a log line needs), and owns each body's rate of used samples
(`rate_hz(body)`, over `RATE_WINDOW_S`, a `RateWindow`).

Everything is plain Python floats: this runs twice per mocap frame and must stay cheap.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from math import atan2, isfinite, sqrt
from math import dist as _dist
from dataclasses import dataclass
from typing import Callable

from lander_hil.types import IDENTITY_QUAT, MocapSample, Pose, PoseRejected, Quat, Vec3, euler_from_quat

__all__ = ["BodyEstimate", "DroneEstimate", "PadEstimate", "BodyEstimator", "StateEstimator",
           "PoseRejected", "EstimatorStats", "SampleVerdict", "SampleOutcome", "RateWindow",
           "RATE_WINDOW_S"]

ZERO3 = Vec3(0.0, 0.0, 0.0)
#: Window (s) over which a body's mocap rate is measured (the Pilot's preflight check reads it).
RATE_WINDOW_S = 0.5


class RateWindow:
    """Arrival times of the last `window_s` seconds, and the rate (Hz) they show.

    `add(t)` keeps the times no older than `window_s` before the newest one; `rate_hz()` is the
    mean rate between the first and the last of them ((n - 1) / span; 0 below two), so it does
    not depend on when it is read.  `count_rate_hz(now)` is the count over the window ending at
    `now` divided by the window (it falls to 0 when the samples stop: a live status line)."""

    __slots__ = ("window_s", "_times")

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s}")
        self.window_s = window_s
        self._times: deque[float] = deque()

    def add(self, t: float) -> None:
        times = self._times
        times.append(t)
        oldest = t - self.window_s
        while times[0] < oldest:
            times.popleft()

    def rate_hz(self) -> float:
        times = self._times
        if len(times) < 2:
            return 0.0
        return (len(times) - 1) / max(times[-1] - times[0], 1e-9)

    def count_rate_hz(self, now: float) -> float:
        times = self._times
        oldest = now - self.window_s
        while times and times[0] < oldest:
            times.popleft()
        return len(times) / self.window_s


class SampleVerdict(str, enum.Enum):
    """What the estimator did with one mocap sample."""

    ACCEPTED = "accepted"            # used: the estimate rests on it (also a confirmed jump)
    DUPLICATE = "duplicate"          # the same stamp as the last used sample: ignored
    OUT_OF_ORDER = "out_of_order"    # older than the last used sample: ignored
    JUMP = "jump"                    # a new implausible jump: held back until samples confirm it
    HELD = "held"                    # a further sample of a held-back jump, not confirmed yet
    REJECTED = "rejected"            # non-finite pose or zero-norm quaternion: never used
    UNKNOWN_BODY = "unknown_body"    # neither the drone's nor the pad's body


_ACCEPTED, _DUPLICATE, _OUT_OF_ORDER = SampleVerdict.ACCEPTED, SampleVerdict.DUPLICATE, SampleVerdict.OUT_OF_ORDER
_JUMP, _HELD, _REJECTED = SampleVerdict.JUMP, SampleVerdict.HELD, SampleVerdict.REJECTED


@dataclass(frozen=True, slots=True)
class SampleOutcome:
    """`verdict` for a sample of `body`; `used`: the estimate now rests on it.  For JUMP: `jump_m`
    (m from the last used position) and `count` (jumps of this body so far); for REJECTED:
    `detail` (why) and `count` (rejections so far)."""

    verdict: SampleVerdict
    body: str
    used: bool = False
    detail: str = ""
    jump_m: float = 0.0
    count: int = 0


@dataclass(frozen=True, slots=True)
class BodyEstimate:
    """A body's estimated state at time `t` (s).

    position (m, world), orientation (x, y, z, w), velocity (m/s, world), angular_velocity
    (rad/s, world frame); `sample_t` is the time of the newest pose it rests on, so
    `t - sample_t` is how far it was extrapolated; `velocity_valid` is False until two poses
    close enough in time have been seen (the velocity is then zero); `measured_position` is that
    newest pose's position as measured (not extrapolated), for filters that want raw measurements.
    """

    t: float
    position: Vec3
    orientation: Quat
    velocity: Vec3
    angular_velocity: Vec3
    sample_t: float
    velocity_valid: bool = True
    measured_position: Vec3 | None = None

    @property
    def euler(self) -> Vec3:
        """Roll, pitch, yaw (rad), see lander_hil/types.py for the convention."""
        return euler_from_quat(self.orientation)

    def age(self, now: float) -> float:
        """Seconds since the newest pose this estimate rests on."""
        return now - self.sample_t


@dataclass(frozen=True, slots=True)
class DroneEstimate(BodyEstimate):
    """The drone's estimate (its mocap body origin).

    `firmware_thrust` is the drone's own latest report of its collective thrust command, (time
    received s, fraction of full scale): telemetry, not mocap, which the Pilot attaches for a
    controller that observes it (core/observation.py, format 6); None when none is attached.
    """

    firmware_thrust: tuple[float, float] | None = None


class PadEstimate(BodyEstimate):
    """The pad's estimate: the position is the centre of the pad's TOP FACE (its mocap origin)."""

    __slots__ = ()


@dataclass(slots=True)
class EstimatorStats:
    """Counters a person at the bench wants to see: what the estimator threw away and why."""

    accepted: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    rejected: int = 0
    jumps: int = 0
    gaps: int = 0


def _quat_mul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]
              ) -> tuple[float, float, float, float]:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def rotation_vector_between(q_from: Quat, q_to: Quat) -> Vec3:
    """World-frame rotation vector (rad) taking orientation `q_from` to `q_to`."""
    qx, qy, qz, qw = _quat_mul(q_to, (-q_from[0], -q_from[1], -q_from[2], q_from[3]))
    if qw < 0.0:  # q and -q are the same rotation: take the short way round
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    s = math.sqrt(qx * qx + qy * qy + qz * qz)
    if s < 1e-12:
        return ZERO3
    angle = 2.0 * math.atan2(s, qw)
    k = angle / s
    return Vec3(qx * k, qy * k, qz * k)


#: Vec3(x, y, z) as ``_new_tuple(Vec3, (x, y, z))``: without the NamedTuple's Python-level
#: __new__ (hot path; the same object).
_new_tuple = tuple.__new__


class BodyEstimator:
    """Sans-I/O estimator of one rigid body from its mocap poses (see the module docstring).

    Hot path (twice per mocap frame): the velocity and angular velocity are kept as plain floats;
    the `Vec3`s an estimate carries are built once per accepted sample and shared by every
    estimate until the next one.
    """

    def __init__(self, *, window_s: float = 0.05, max_samples: int = 8, max_gap_s: float = 0.3,
                 max_speed_mps: float = 8.0, jump_confirm_samples: int = 3,
                 max_extrapolation_s: float = 0.1, velocity_smoothing_s: float = 0.02) -> None:
        if window_s <= 0 or max_samples < 2 or max_gap_s <= 0 or max_speed_mps <= 0:
            raise ValueError("window_s, max_gap_s, max_speed_mps must be > 0 and max_samples >= 2")
        self.window_s = window_s
        self.max_gap_s = max_gap_s
        self.max_speed_mps = max_speed_mps
        self.jump_confirm_samples = jump_confirm_samples
        self.max_extrapolation_s = max_extrapolation_s
        self.velocity_smoothing_s = velocity_smoothing_s
        self._history: deque[Pose] = deque(maxlen=max_samples)
        self._pending_jump: list[Pose] = []
        self.stats = EstimatorStats()
        self.last_jump_m: float = 0.0
        self._clear_rates()

    def _clear_rates(self) -> None:
        self._vx = self._vy = self._vz = 0.0
        self._wx = self._wy = self._wz = 0.0
        self._velocity = ZERO3
        self._omega = ZERO3
        self._velocity_valid = False

    def reset(self) -> None:
        self._history.clear()
        self._pending_jump.clear()
        self._clear_rates()

    @property
    def last_pose(self) -> Pose | None:
        return self._history[-1] if self._history else None

    @property
    def pending_jump(self) -> bool:
        """A jump is being held back, waiting for samples that confirm it."""
        return bool(self._pending_jump)

    def add(self, pose: Pose) -> SampleVerdict:
        """Take one pose and say what became of it: ACCEPTED (used), DUPLICATE, OUT_OF_ORDER, JUMP
        (a new implausible jump, held back; used only if `jump_confirm_samples` is 1), HELD (a
        further sample of a held-back jump; ACCEPTED once enough of them confirm it).

        Raises PoseRejected for a non-finite pose or a zero-norm quaternion.
        """
        p, q, t = pose.position, pose.orientation, pose.t
        # a sum of finite numbers is finite unless it overflows: only then look value by value
        if not isfinite(p[0] + p[1] + p[2] + q[0] + q[1] + q[2] + q[3] + t) and (
                not pose.is_finite() or not isfinite(t)):
            self.stats.rejected += 1
            raise PoseRejected(f"non-finite pose at t={pose.t}: {pose.position} {pose.orientation}")
        qn = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if qn < 1e-6:
            self.stats.rejected += 1
            raise PoseRejected(f"zero-norm quaternion at t={pose.t}: {tuple(q)}")
        if abs(qn - 1.0) > 1e-9:
            pose = Pose(t, p, Quat(q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn))
        hist = self._history
        if hist:
            last = hist[-1]
            lt = last.t
            if t == lt:
                self.stats.duplicates += 1
                return _DUPLICATE
            if t < lt:
                self.stats.out_of_order += 1
                return _OUT_OF_ORDER
            dt = t - lt
            if dt > self.max_gap_s:
                # After a long gap the old samples say nothing about the velocity now.
                self.stats.gaps += 1
                hist.clear()
                self._pending_jump.clear()
                self._clear_rates()
            else:
                dist = _dist(p, last.position)
                if dist > self.max_speed_mps * dt + 0.02:
                    return self._held_jump(pose, dist)
        if self._pending_jump:
            self._pending_jump.clear()
        self._accept(pose)
        return _ACCEPTED

    def _held_jump(self, pose: Pose, dist: float) -> SampleVerdict:
        """A jump is flagged; it is believed once `jump_confirm_samples` samples agree with it."""
        pend = self._pending_jump
        verdict = _HELD
        if not pend:
            self.stats.jumps += 1
            self.last_jump_m = dist
            verdict = _JUMP
        if pend:
            prev = pend[-1]
            dt = max(pose.t - prev.t, 1e-6)
            if pose.t <= prev.t or math.dist(pose.position, prev.position) > self.max_speed_mps * dt + 0.02:
                pend.clear()
        pend.append(pose)
        if len(pend) >= self.jump_confirm_samples:
            confirmed = list(pend)
            self._history.clear()
            pend.clear()
            self._clear_rates()
            for p in confirmed:
                self._accept(p)
            return verdict if verdict is _JUMP else _ACCEPTED
        return verdict

    def _accept(self, pose: Pose) -> None:
        self.stats.accepted += 1
        hist = self._history
        hist.append(pose)
        t_new = pose.t
        # samples inside the window (always keep at least the previous one)
        n = len(hist)
        if n < 2:
            return
        window = self.window_s
        start = n - 2
        while start > 0 and t_new - hist[start - 1].t <= window:
            start -= 1
        pts = list(hist)[start:] if start else list(hist)
        m = len(pts)
        tm = sum([p.t for p in pts]) / m
        stt = 0.0
        sx = sy = sz = 0.0
        for p in pts:
            dtp = p.t - tm
            pp = p.position
            stt += dtp * dtp
            sx += dtp * pp[0]
            sy += dtp * pp[1]
            sz += dtp * pp[2]
        if stt <= 0.0:
            return
        vrx, vry, vrz = sx / stt, sy / stt, sz / stt
        # angular velocity: rotation from the window's first orientation to this one, over the span
        first = pts[0]
        span = t_new - first.t
        ax, ay, az, aw = pose.orientation
        bx, by, bz, bw = first.orientation          # q_to * conj(q_from), see _quat_mul
        bx, by, bz = -bx, -by, -bz
        qx = aw * bx + ax * bw + ay * bz - az * by
        qy = aw * by - ax * bz + ay * bw + az * bx
        qz = aw * bz + ax * by - ay * bx + az * bw
        qw = aw * bw - ax * bx - ay * by - az * bz
        if qw < 0.0:  # q and -q are the same rotation: take the short way round
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        sn = sqrt(qx * qx + qy * qy + qz * qz)
        if sn < 1e-12:
            wrx = wry = wrz = 0.0 / span
        else:
            k = 2.0 * atan2(sn, qw) / sn
            wrx, wry, wrz = qx * k / span, qy * k / span, qz * k / span
        if not self._velocity_valid:
            vx, vy, vz, wx, wy, wz = vrx, vry, vrz, wrx, wry, wrz
            self._velocity_valid = True
        else:
            dt = t_new - hist[-2].t
            a = dt / (dt + self.velocity_smoothing_s) if self.velocity_smoothing_s > 0 else 1.0
            vx, vy, vz = self._vx, self._vy, self._vz
            wx, wy, wz = self._wx, self._wy, self._wz
            vx, vy, vz = vx + a * (vrx - vx), vy + a * (vry - vy), vz + a * (vrz - vz)
            wx, wy, wz = wx + a * (wrx - wx), wy + a * (wry - wy), wz + a * (wrz - wz)
        self._vx, self._vy, self._vz = vx, vy, vz
        self._wx, self._wy, self._wz = wx, wy, wz
        self._velocity = _new_tuple(Vec3, (vx, vy, vz))
        self._omega = _new_tuple(Vec3, (wx, wy, wz))

    def estimate(self, now: float, kind: type[BodyEstimate] = BodyEstimate) -> BodyEstimate | None:
        """The state at `now` (position extrapolated by the velocity), or None before any pose."""
        if not self._history:
            return None
        last = self._history[-1]
        lt = last.t
        p = last.position
        lead = now - lt
        if lead > 0.0:
            if lead > self.max_extrapolation_s:
                lead = self.max_extrapolation_s
            pos = _new_tuple(Vec3, (p[0] + self._vx * lead, p[1] + self._vy * lead, p[2] + self._vz * lead))
        else:
            pos = p
        return kind(now, pos, last.orientation, self._velocity, self._omega, lt, self._velocity_valid, p)


class StateEstimator:
    """The drone's and the pad's estimators, fed by MocapSamples addressed by body name; each
    body's rate of used samples over `rate_window_s`."""

    def __init__(self, drone_body: str, pad_body: str, *, rate_window_s: float = RATE_WINDOW_S,
                 **options: float) -> None:
        self.drone_body, self.pad_body = drone_body, pad_body
        self.drone = BodyEstimator(**options)  # type: ignore[arg-type]
        self.pad = BodyEstimator(**options)  # type: ignore[arg-type]
        self._rates = {pad_body: RateWindow(rate_window_s), drone_body: RateWindow(rate_window_s)}
        # body -> (its estimator, its rate window's add, its ACCEPTED outcome, its outcomes without
        # details); the drone wins if both names are equal.  Hot path: twice per mocap frame.
        self._route: dict[str, tuple[BodyEstimator, Callable[[float], None], SampleOutcome,
                                     dict[SampleVerdict, SampleOutcome]]] = {}
        for body, est in ((pad_body, self.pad), (drone_body, self.drone)):
            plain = {v: SampleOutcome(v, body, used=v is SampleVerdict.ACCEPTED)
                     for v in (SampleVerdict.ACCEPTED, SampleVerdict.DUPLICATE, SampleVerdict.OUT_OF_ORDER,
                               SampleVerdict.HELD)}
            self._route[body] = (est, self._rates[body].add, plain[SampleVerdict.ACCEPTED], plain)
        self._unknown: dict[str, SampleOutcome] = {}

    def on_mocap(self, sample: MocapSample) -> SampleOutcome:
        """Route a sample to its body's estimator and say what became of it (never raises)."""
        route = self._route.get(sample.body)
        if route is None:
            out = self._unknown.get(sample.body)
            if out is None:
                out = SampleOutcome(SampleVerdict.UNKNOWN_BODY, sample.body)
                if len(self._unknown) < 64:       # names are few; a hostile stream gets no memory
                    self._unknown[sample.body] = out
            return out
        est, rate_add, accepted, plain = route
        pose = sample.pose
        try:
            verdict = est.add(pose)
        except PoseRejected as exc:
            return SampleOutcome(_REJECTED, sample.body, detail=str(exc), count=est.stats.rejected)
        if verdict is _ACCEPTED:
            rate_add(pose.t)
            return accepted
        if verdict is _JUMP:
            used = not est.pending_jump          # confirmed at once (jump_confirm_samples 1)
            if used:
                rate_add(pose.t)
            return SampleOutcome(_JUMP, sample.body, used=used, jump_m=est.last_jump_m, count=est.stats.jumps)
        return plain[verdict]

    def rate_hz(self, body: str) -> float:
        """Rate (Hz) of the used samples of `body` over the rate window; 0 for an unknown body."""
        window = self._rates.get(body)
        return window.rate_hz() if window is not None else 0.0

    def drone_estimate(self, now: float) -> DroneEstimate | None:
        return self.drone.estimate(now, DroneEstimate)  # type: ignore[return-value]

    def pad_estimate(self, now: float) -> PadEstimate | None:
        return self.pad.estimate(now, PadEstimate)  # type: ignore[return-value]


def hold_estimate(position: Vec3, t: float) -> DroneEstimate:
    """A still estimate at `position` (for tests and the onboard-estimate fallback)."""
    return DroneEstimate(t, position, IDENTITY_QUAT, ZERO3, ZERO3, t, True, position)
