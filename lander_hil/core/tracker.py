"""The EKF-PID target tracker: the paper's baseline, made into a good, honest one.

The paper (Baseline Comparison) tracks the pad with a constant-velocity Kalman filter,
``A = [[I, dt I], [0, I]]``, ``H = [I 0]``, and sends position setpoints to the Crazyflie's
onboard PID.  Its landing logic is not described and its results are weak (Table I: 80/20/40/10 %).
Here the same filter (filterpy's KalmanFilter, the real time step between mocap samples, Q from a
white-acceleration model of strength `TrackerConfig.process_noise`) drives a landing guidance
that does what a careful engineer would:

1. **Line up** above the predicted pad at `approach_height_m` above its top face.
2. **Velocity feed-forward.**  With position setpoints only, the onboard position loop commands
   ``v = Kp (setpoint - position)`` (``posCtlPid.xKp``, 2.0 by default), so a drone following a
   pad moving at ``v_pad`` lags it by ``v_pad / Kp`` (0.23 m at 0.46 m/s).  The setpoint therefore
   leads the pad by ``v_pad / Kp`` plus `lead_time_s` of prediction, which covers the mocap latency
   and the inner velocity loop's lag.
3. **Descend** at `descent_speed_mps` only while the horizontal error to the pad is small (it starts
   within `capture_radius_m`, keeps going within twice that, and climbs back to the approach
   height above four times that: a go-around rather than a landing on the edge).
4. **Ground-effect-aware final descent**: below `FINAL_HEIGHT_M` the drone is committed; the
   setpoint goes `FINAL_PUSH_M` *below* the pad top so that the onboard PID keeps pushing down
   through the ground-effect cushion (which otherwise makes the drone float just above the pad)
   until the touchdown detector cuts the motors.
5. **No touchdown on a pad that is leaving**: in the final phase the drone-to-pad relative velocity
   is extrapolated `TOUCHDOWN_HORIZON_S` ahead; when that predicted touchdown point is more than
   twice `capture_radius_m` off the pad centre (a sudden reversal right under the drone), the
   setpoint backs up to `FINAL_HOLD_HEIGHT_M`, well above the touchdown height, so the motors are
   not cut off-centre; the drone chases, re-centres (within `capture_radius_m`, predicted and now)
   and descends again.  (Holding only a few cm up is not enough: the hard braking tilt costs lift
   and the drone sinks onto the pad anyway.  Vetoing the Pilot's cut instead was worse: a drone
   dragged over the pad's surface with its motors on can flip.)

`PadTracker` and `LandingGuidance` are sans-I/O: they take measurements with their times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from lander_hil.config.flight import TrackerConfig
from lander_hil.core.estimator import DroneEstimate
from lander_hil.types import PositionSetpoint, Vec3
from lander_hil.firmware.params import PARAMS

__all__ = ["PadTracker", "LandingGuidance", "GuidancePhase", "FINAL_HEIGHT_M", "FINAL_PUSH_M",
           "FINAL_HOLD_HEIGHT_M", "TOUCHDOWN_HORIZON_S", "DEFAULT_POSITION_KP"]

#: The onboard position-loop gain the feed-forward compensates (firmware default, params table).
DEFAULT_POSITION_KP = float(PARAMS["posCtlPid.xKp"].default)
#: Height above the pad top (m) below which the descent is committed (no more go-around).
FINAL_HEIGHT_M = 0.10
#: How far below the pad top (m) the final setpoint goes, to push through the ground effect.
FINAL_PUSH_M = 0.06
#: Slower descent (m/s) in the final phase: the ground cushion and a soft touchdown.
FINAL_DESCENT_SPEED_MPS = 0.25
#: Final phase: the drone-to-pad relative velocity is extrapolated this far (s) to predict where it
#: would touch down (the last cm in the ground-effect cushion, the touchdown confirmation, and the
#: time the onboard loops take to turn the drone round: 0.3 s reacted too late in 1 % of LMPL).
TOUCHDOWN_HORIZON_S = 0.5
#: Height above the pad top (m) the final phase backs up to while that prediction is off-centre:
#: far enough above the touchdown height that the z loop climbs through the braking tilt of the
#: chase instead of sinking onto the pad (at 0.06 m it sank; 0.10 m still let 1 % of LMPL through).
FINAL_HOLD_HEIGHT_M = 0.15
#: Largest time step (s) the filter predicts over in one go; beyond it, it is re-initialised.
MAX_FILTER_GAP_S = 0.5


_new_tuple = tuple.__new__   # Vec3 without the NamedTuple's Python-level __new__ (hot path)

#: Distinct time steps whose F and Q are kept (mocap stamps repeat a handful of dt values).
_DT_CACHE_SIZE = 32


class PadTracker:
    """Constant-velocity Kalman filter on the pad's top-face centre (filterpy).

    The paper's filter is ``x = [p, v]`` (6 states), ``A = [[I, dt I], [0, I]]``, ``H = [I 0]``.
    Its three axes never couple: A, H, the white-acceleration Q, R = sigma^2 I and the initial P
    are all the same 2x2 (1x1 for H, R) block per axis, so the 6x6 covariance stays three identical
    2x2 blocks.  It is run as exactly that: one filterpy `KalmanFilter` with the per-axis
    ``A = [[1, dt], [0, 1]]``, ``H = [1 0]``, whose state holds the three axes as columns
    (``x[0] = (px, py, pz)``, ``x[1] = (vx, vy, vz)``) and whose covariance P is the one shared
    block.  Same numbers as the 6-state filter, at a third of the matrix work, and the innovation
    covariance is 1x1, so its inverse is a reciprocal (`KalmanFilter.inv`).  F and Q are built
    once per distinct time step and reused.
    """

    def __init__(self, cfg: TrackerConfig) -> None:
        self.cfg = cfg
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.H = self._H = np.array([[1.0, 0.0]])
        kf.R = np.array([[cfg.measurement_noise_m ** 2]])
        kf.inv = np.reciprocal          # S is 1x1: its inverse is 1 / S
        self._kf = kf
        self._z = np.zeros((1, 3))      # measurement row (px, py, pz); filterpy copies it
        self._fq: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._state: tuple[float, float, float, float, float, float] = (0.0,) * 6
        self._t: float | None = None
        self.updates = 0

    @property
    def initialised(self) -> bool:
        return self._t is not None

    def reset(self) -> None:
        self._t = None
        self.updates = 0

    def _start(self, t: float, position: Vec3, velocity: Vec3 | None) -> None:
        kf = self._kf
        kf.x = np.array([position, velocity or (0.0, 0.0, 0.0)], dtype=float)
        kf.P = np.diag([self.cfg.measurement_noise_m ** 2, 0.5 ** 2])
        self._t = t
        self._keep_state()

    def _f_q(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The paper's A with the real time step, and Q of a white-acceleration (piecewise) model."""
        fq = self._fq.get(dt)
        if fq is None:
            q = self.cfg.process_noise ** 2
            q11, q12, q22 = q * dt ** 4 / 4.0, q * dt ** 3 / 2.0, q * dt ** 2
            fq = (np.array([[1.0, dt], [0.0, 1.0]]), np.array([[q11, q12], [q12, q22]]))
            if len(self._fq) >= _DT_CACHE_SIZE:
                self._fq.clear()
            self._fq[dt] = fq
        return fq

    def _keep_state(self) -> None:
        (px, py, pz), (vx, vy, vz) = self._kf.x.tolist()
        self._state = (px, py, pz, vx, vy, vz)

    def update(self, t: float, position: Vec3, velocity_hint: Vec3 | None = None) -> None:
        """Fuse one measured pad position taken at time `t` (s); older-or-equal stamps are ignored."""
        if self._t is None or t - self._t > MAX_FILTER_GAP_S:
            self._start(t, position, velocity_hint)
            self.updates += 1
            return
        dt = t - self._t
        if dt <= 0.0:
            return
        F, Q = self._f_q(dt)
        kf = self._kf
        kf.predict(F=F, Q=Q)
        z = self._z
        z[0, 0], z[0, 1], z[0, 2] = position[0], position[1], position[2]
        kf.update(z, H=self._H)
        self._t = t
        self.updates += 1
        (px, py, pz), (vx, vy, vz) = kf.x.tolist()      # _keep_state, inlined (hot path)
        self._state = (px, py, pz, vx, vy, vz)

    def predict(self, t: float) -> tuple[Vec3, Vec3]:
        """Predicted pad position (m) and velocity (m/s) at time `t` (constant velocity)."""
        if self._t is None:
            raise RuntimeError("PadTracker.predict before the first pad measurement")
        px, py, pz, vx, vy, vz = self._state
        lead = t - self._t
        return (_new_tuple(Vec3, (px + vx * lead, py + vy * lead, pz + vz * lead)),
                _new_tuple(Vec3, (vx, vy, vz)))


class GuidancePhase:
    LINE_UP = "line_up"
    DESCEND = "descend"
    FINAL = "final"


@dataclass(slots=True)
class _GuidanceState:
    height_sp_m: float | None = None     # commanded height above the pad top (m)
    t_last: float | None = None
    phase: str = GuidancePhase.LINE_UP
    holding: bool = False                # final phase: held above the touchdown height (off-centre)


class LandingGuidance:
    """Position setpoints that line up above, follow and descend onto the predicted pad."""

    def __init__(self, cfg: TrackerConfig, *, position_kp: float = DEFAULT_POSITION_KP) -> None:
        if position_kp <= 0:
            raise ValueError(f"position_kp must be > 0, got {position_kp}")
        self.cfg = cfg
        self.position_kp = position_kp
        self._s = _GuidanceState()

    @property
    def phase(self) -> str:
        return self._s.phase

    def reset(self) -> None:
        self._s = _GuidanceState()

    def setpoint(self, now: float, drone: DroneEstimate, pad_position: Vec3, pad_velocity: Vec3,
                 yaw_rad: float) -> PositionSetpoint:
        cfg, s = self.cfg, self._s
        dt = 0.0 if s.t_last is None else max(0.0, min(now - s.t_last, 0.1))
        s.t_last = now
        lead = cfg.lead_time_s
        ff = 1.0 / self.position_kp
        # where the pad will be, plus the onboard loop's lag compensation
        (ppx, ppy, ppz), (pvx, pvy, pvz) = pad_position, pad_velocity
        px = ppx + pvx * lead
        py = ppy + pvy * lead
        pz = ppz + pvz * lead
        dx, dy, dz = drone.position
        err = math.hypot(px - dx, py - dy)
        height = dz - ppz
        if s.height_sp_m is None:
            s.height_sp_m = max(min(height, 2.0 * cfg.approach_height_m + 1.0), cfg.approach_height_m)
        r = cfg.capture_radius_m
        h = s.height_sp_m
        if s.phase != GuidancePhase.FINAL:
            if height < FINAL_HEIGHT_M and err < 2.0 * r:
                s.phase = GuidancePhase.FINAL
            elif s.phase == GuidancePhase.LINE_UP:
                # come down to the approach height while lining up; start descending when lined up
                h = max(cfg.approach_height_m, h - cfg.descent_speed_mps * dt)
                if err < r and abs(height - cfg.approach_height_m) < 0.1 + max(0.0, h - cfg.approach_height_m):
                    s.phase = GuidancePhase.DESCEND
            elif s.phase == GuidancePhase.DESCEND:
                if err > 4.0 * r:
                    s.phase = GuidancePhase.LINE_UP           # go around: climb back
                    h = min(h + cfg.descent_speed_mps * dt, cfg.approach_height_m)
                elif err < 2.0 * r:
                    h = h - cfg.descent_speed_mps * dt
                # between 2r and 4r: hold the height until lined up again
        if s.phase == GuidancePhase.LINE_UP and h < cfg.approach_height_m:
            h = min(cfg.approach_height_m, h + cfg.descent_speed_mps * dt)
        if s.phase == GuidancePhase.FINAL:
            # where the drone would touch down relative to the pad if it kept its relative velocity
            # for TOUCHDOWN_HORIZON_S: a pad that reverses (or turns) under a drone a few cm above it
            # shows up here well before the offset itself grows
            miss = err
            if drone.velocity_valid:
                (dvx, dvy, _), T = drone.velocity, TOUCHDOWN_HORIZON_S
                miss = math.hypot(dx + (dvx - pvx) * T - ppx, dy + (dvy - pvy) * T - ppy)
            if s.holding:
                if miss < r and err < r:
                    s.holding = False                      # re-centred: resume the final descent
            elif miss > 2.0 * r:
                s.holding = True
            if s.holding:
                # don't touch down off-centre on a pad moving away: back up above the touchdown
                # height at once (a cut needs the drone below it), chase and re-centre, then descend
                h = max(h, FINAL_HOLD_HEIGHT_M)
            elif err > 3.0 * r:
                # the pad got away (a reversal): lift off its surface (no friction holding the drone
                # back, no grinding on the edge), hover low and chase it before pushing down again
                h = min(FINAL_HEIGHT_M, max(h, 0.0) + FINAL_DESCENT_SPEED_MPS * dt)
            elif err < 2.0 * r:
                h = max(-FINAL_PUSH_M, h - FINAL_DESCENT_SPEED_MPS * dt)
        else:
            h = max(h, FINAL_HEIGHT_M * 0.5)
        s.height_sp_m = h
        return PositionSetpoint(px + pvx * ff, py + pvy * ff, pz + pvz * ff + h, yaw_rad)
