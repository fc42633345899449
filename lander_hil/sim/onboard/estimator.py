"""The estimator's position/velocity part, as the controllers see it (kalman_core.c reduced).

Per world axis a (position, velocity) Kalman filter: predicted from the world-frame acceleration
(m/s²) with the firmware's process noise (procNoiseAcc_xy 0.5, procNoiseAcc_z 1.0 m/s²), corrected by
external positions (extpos/extpose) with their variance (locSrv.extPosStdDev²); x and y share one
covariance.  |position| ≥ 100 m or |velocity| ≥ 10 m/s resets it (kalman_supervisor.c): origin,
σ 100 m in x/y and 1 m in z, σ 0.01 m/s in velocity (kalmanCoreDefaultParams), every covariance
entry then bounded to 100 (m², m²/s, m²/s²) and the diagonal to at least 1e-6, as kalman_core.c
does.  The full Kalman core (attitude error states, body-frame velocity, the quaternion update) is
not modelled here: see tools/compare_estimator.py for how far this is from the firmware's core on the same inputs.
"""

from __future__ import annotations

PROC_NOISE_ACC_XY = 0.5
PROC_NOISE_ACC_Z = 1.0
INITIAL_POS_STD_XY_M = 100.0
INITIAL_POS_STD_Z_M = 1.0
INITIAL_VEL_STD_MPS = 0.01
KALMAN_MAX_POS_M = 100.0
KALMAN_MAX_VEL_MPS = 10.0
#: kalman_core.c bounds every covariance entry after each update: at most 100, diagonal at least 1e-6
#: (so kalman.varPX reads 100, not 10⁴, right after a reset)
MAX_COVARIANCE = 100.0
MIN_COVARIANCE = 1e-6
_PROC_NOISE_ACC_XY_SQ = PROC_NOISE_ACC_XY * PROC_NOISE_ACC_XY
_PROC_NOISE_ACC_Z_SQ = PROC_NOISE_ACC_Z * PROC_NOISE_ACC_Z


class PositionEstimator:
    """Position (m) and velocity (m/s) estimate with its covariance ([pp, pv, vv] for x/y and z)."""

    def __init__(self) -> None:
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.cov_xy = [0.0, 0.0, 0.0]
        self.cov_z = [0.0, 0.0, 0.0]
        self.reset()

    def reset(self) -> None:
        """Origin, initial covariance (the lists are replaced: callers read them through self)."""
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        vv = INITIAL_VEL_STD_MPS ** 2
        self.cov_xy = [INITIAL_POS_STD_XY_M ** 2, 0.0, vv]
        self.cov_z = [INITIAL_POS_STD_Z_M ** 2, 0.0, vv]

    def predict(self, ax: float, ay: float, az: float, dt: float) -> bool:
        """Advance by `dt` (s) under world acceleration (m/s², gravity removed); True when the
        estimate left its bounds and was reset."""
        p, v = self.p, self.v
        h = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * h
        p[1] += v[1] * dt + ay * h
        p[2] += v[2] * dt + az * h
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        # F P F' + Q per axis group, F = [[1, dt], [0, 1]], Q from the acceleration process noise
        dt2 = dt * dt
        cov = self.cov_xy  # (unrolled over the two axis groups: hot path)
        pp, pv, vv = cov
        qv = _PROC_NOISE_ACC_XY_SQ * dt2
        cov[0] = pp + 2.0 * dt * pv + dt2 * vv + qv * dt2 * 0.25
        cov[1] = pv + dt * vv + qv * dt * 0.5
        cov[2] = vv + qv
        cov = self.cov_z
        pp, pv, vv = cov
        qv = _PROC_NOISE_ACC_Z_SQ * dt2
        cov[0] = pp + 2.0 * dt * pv + dt2 * vv + qv * dt2 * 0.25
        cov[1] = pv + dt * vv + qv * dt * 0.5
        cov[2] = vv + qv
        _bound(self.cov_xy)
        _bound(self.cov_z)
        lim_p, lim_v = KALMAN_MAX_POS_M, KALMAN_MAX_VEL_MPS
        if not (-lim_p < p[0] < lim_p and -lim_p < p[1] < lim_p and -lim_p < p[2] < lim_p
                and -lim_v < v[0] < lim_v and -lim_v < v[1] < lim_v and -lim_v < v[2] < lim_v):
            self.reset()
            return True
        return False

    def correct(self, x: float, y: float, z: float, r: float) -> None:
        """One external position (m) with variance `r` (m²)."""
        p, v = self.p, self.v
        pp, pv, vv = self.cov_xy
        s = pp + r
        kp, kv = pp / s, pv / s
        innov = x - p[0]
        p[0] += kp * innov
        v[0] += kv * innov
        innov = y - p[1]
        p[1] += kp * innov
        v[1] += kv * innov
        self.cov_xy = _bound([(1.0 - kp) * pp, (1.0 - kp) * pv, vv - kv * pv])
        pp, pv, vv = self.cov_z
        s = pp + r
        kp, kv = pp / s, pv / s
        innov = z - p[2]
        p[2] += kp * innov
        v[2] += kv * innov
        self.cov_z = _bound([(1.0 - kp) * pp, (1.0 - kp) * pv, vv - kv * pv])


def _bound(cov: list[float]) -> list[float]:
    """kalman_core.c's covariance bounds on one [pp, pv, vv] group (in place)."""
    pp, pv, vv = cov
    cov[0] = MAX_COVARIANCE if pp > MAX_COVARIANCE else (MIN_COVARIANCE if pp < MIN_COVARIANCE else pp)
    cov[1] = MAX_COVARIANCE if pv > MAX_COVARIANCE else pv
    cov[2] = MAX_COVARIANCE if vv > MAX_COVARIANCE else (MIN_COVARIANCE if vv < MIN_COVARIANCE else vv)
    return cov
