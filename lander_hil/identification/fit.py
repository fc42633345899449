"""Fit a drone model to flight data: the sans-I/O core of `lander-hil identify`.

Input: the drone's mocap poses and its four motor commands (with the battery voltage) on one
time base (`FlightData`, built from a flight log by `flight_data.py`), and a base drone model
that says how a command becomes rotor speed.  Output: the thrust scale (or the mass), the motor
time constant and the horizontal rotor drag, with their fit quality.

The equations are the simulator's own (sim/world.py, sim/crazyflie_model.py), in the body frame
(z_b the thrust axis, x_b and y_b across it), with a = the mocap acceleration and g = 9.8 m/s²:

    along z_b:   a·z_b + g (z_b)_z = (s/m) Σ T(rpm_i)  -  (cd_z/m) Ω v·z_b
    along x_b:   a·x_b + g (x_b)_z = -(cd_xy/m) Ω v·x_b           (and the same along y_b)

where rpm_i follows the base model's steady-state speed for command i through a first-order lag
with time constant tau, T(rpm) is the base model's thrust curve, s the thrust scale (actual force
over the base model's at the same command) and Ω the summed rotor speed (rad/s).  For each tau
on a grid (then refined by golden-section search) the z_b equation is a linear least-squares
problem in s/m and cd_z/m; the tau with the smallest residual wins.  The x_b/y_b equations then
give cd_xy/m.  With the mass known (the base model's, or weighed: `mass_kg`) s follows; with
the thrust curve trusted (`solve_for="mass"`) the mass follows instead.

Noise: positions are smoothed by a zero-phase Gaussian (σ `SMOOTHING_S`) before differentiating,
and every regressor gets the same smoothing, so the filter adds no lag that tau would absorb.
Samples near the floor or the pad (ground effect), on the ground, or with the motors off are
left out.  A delay between the motor log and the mocap (mocap latency the log does not know)
shows up as extra tau: a few ms of a ~100 ms constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np

from lander_hil.sim.crazyflie_model import GRAVITY_MPS2, RPM_TO_RADPS, CrazyflieModel

#: Uniform time step the data are resampled to (s).
GRID_DT_S = 0.01
#: Standard deviation of the zero-phase Gaussian smoothing (s).
SMOOTHING_S = 0.04
#: Samples closer than this to the floor or the pad top are left out (m): ground effect < 0.5 %.
MIN_HEIGHT_ABOVE_SURFACE_M = 0.3
#: Motor time constants searched (s).
TAU_RANGE_S = (0.01, 0.5)
#: Least data the fit accepts (s of usable flight).
MIN_USABLE_S = 3.0


class IdentificationError(ValueError):
    """The data cannot identify the model (too short, no motors, no excitation)."""


@dataclass
class FlightData:
    """Drone poses and motor commands on one clock (s)."""

    t_pose: np.ndarray            # (N,) s
    position: np.ndarray          # (N, 3) m, world
    quaternion: np.ndarray        # (N, 4) x, y, z, w
    t_motor: np.ndarray           # (M,) s
    commands: np.ndarray          # (M, 4) 0..65535
    battery_v: np.ndarray         # (M,) V (NaN: unknown)
    #: Seconds of the pad's top face (x, y, z) and half size, to leave out samples over it.
    pad_top: tuple[float, float, float] | None = None
    pad_half_size_m: float = 0.25


@dataclass
class FitResult:
    """What the fit found; `*_se` are standard errors from the least-squares fit."""

    thrust_scale: float
    thrust_scale_se: float
    mass_kg: float
    motor_tau_s: float
    drag_xy: float                # N / (m/s * rad/s)
    drag_xy_se: float
    drag_xy_at_hover_n_per_mps: float
    vertical_r2: float
    vertical_rms_mps2: float
    horizontal_r2: float
    horizontal_rms_mps2: float
    usable_s: float
    samples: int
    tau_curve: list[tuple[float, float]] = field(default_factory=list)   # (tau, vertical rms)
    solve_for: str = "thrust"

    def summary_lines(self, base: CrazyflieModel) -> list[str]:
        """Human-readable fit report (what `lander-hil identify` prints)."""
        lines = [f"usable flight: {self.usable_s:.1f} s ({self.samples} samples at {1 / GRID_DT_S:.0f} Hz)"]
        if self.solve_for == "thrust":
            lines.append(f"thrust scale     {self.thrust_scale:.4f} ± {self.thrust_scale_se:.4f}  "
                         f"(force per command / {base.name}'s; mass {self.mass_kg * 1000:.2f} g given)")
        else:
            lines.append(f"mass             {self.mass_kg * 1000:.2f} g ± {self.mass_kg * self.thrust_scale_se / max(self.thrust_scale, 1e-9) * 1000:.2f} g"
                         f"  (with {base.name}'s thrust curve)")
        lines.append(f"motor time const {self.motor_tau_s * 1000:.1f} ms  (one constant, spin-up = spin-down)")
        lines.append(f"horizontal drag  {self.drag_xy:.4g} ± {self.drag_xy_se:.2g} N/(m/s·rad/s) = "
                     f"{self.drag_xy_at_hover_n_per_mps:.4f} N/(m/s) at hover")
        lines.append(f"fit along thrust: R² {self.vertical_r2:.3f}, residual RMS {self.vertical_rms_mps2:.3f} m/s²")
        lines.append(f"fit across it:    R² {self.horizontal_r2:.3f}, residual RMS {self.horizontal_rms_mps2:.3f} m/s²")
        return lines


def gaussian_smooth(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing along axis 0 (edges: the kernel renormalised)."""
    half = max(1, int(math.ceil(4 * sigma_samples)))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    k /= k.sum()
    x2 = x.reshape(len(x), -1)
    norm = np.convolve(np.ones(len(x)), k, mode="same")
    out = np.column_stack([np.convolve(x2[:, j], k, mode="same") / norm for j in range(x2.shape[1])])
    return out.reshape(x.shape)


def _rotation_columns(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body x, y, z axes in the world (N, 3 each) from quaternions (x, y, z, w)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    xb = np.column_stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)])
    yb = np.column_stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)])
    zb = np.column_stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])
    return xb, yb, zb


def _lag(target: np.ndarray, tau_s: float, dt: float) -> np.ndarray:
    """First-order lag of each column of `target` (exact discretisation, start at the target)."""
    a = 1.0 - math.exp(-dt / tau_s)
    out = np.empty_like(target)
    w = target[0].copy()
    for i in range(len(target)):
        w += (target[i] - w) * a
        out[i] = w
    return out


def _lstsq(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Coefficients, their standard errors and the residual RMS of y ≈ X c."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    dof = max(1, len(y) - X.shape[1])
    s2 = float(resid @ resid) / dof
    try:
        cov = s2 * np.linalg.inv(X.T @ X)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.full(X.shape[1], math.inf)
    return coef, se, math.sqrt(float(resid @ resid) / len(y))


def _r2(y: np.ndarray, rms: float) -> float:
    var = float(np.var(y))
    return 1.0 - rms * rms / var if var > 0 else 0.0


def fit_drone(data: FlightData, base: CrazyflieModel, *, mass_kg: float | None = None,
              solve_for: Literal["thrust", "mass"] = "thrust",
              progress: Callable[[str], None] | None = None) -> FitResult:
    """Identify the thrust scale (or mass), the motor time constant and the horizontal drag."""
    say = progress or (lambda _line: None)
    if len(data.t_pose) < 50 or len(data.t_motor) < 50:
        raise IdentificationError(f"too little data: {len(data.t_pose)} drone poses and {len(data.t_motor)} "
                                  "motor samples (the log needs motors.csv: a flight with the motor log block)")
    t0 = max(data.t_pose[0], data.t_motor[0])
    t1 = min(data.t_pose[-1], data.t_motor[-1])
    if t1 - t0 < MIN_USABLE_S:
        raise IdentificationError(f"poses and motor samples overlap for only {max(0.0, t1 - t0):.1f} s")
    dt = GRID_DT_S
    t = np.arange(t0, t1, dt)
    pos = np.column_stack([np.interp(t, data.t_pose, data.position[:, j]) for j in range(3)])
    q = np.column_stack([np.interp(t, data.t_pose, data.quaternion[:, j]) for j in range(4)])
    # commands interpolated between motor samples: each sample is a snapshot of commands the
    # firmware updates at 500 Hz, so holding it would delay them by half a log period
    idx = np.clip(np.searchsorted(data.t_motor, t, side="right") - 1, 0, len(data.t_motor) - 1)
    cmd = np.column_stack([np.interp(t, data.t_motor, data.commands[:, j]) for j in range(4)])
    vbat = np.interp(t, data.t_motor, data.battery_v)
    # gaps: no pose or motor sample within 50 ms -> those grid points are unusable
    gap_pose = np.abs(data.t_pose[np.clip(np.searchsorted(data.t_pose, t), 0, len(data.t_pose) - 1)] - t) > 0.05
    gap_motor = (t - data.t_motor[idx]) > 0.05

    sig = SMOOTHING_S / dt
    pos_f = gaussian_smooth(pos, sig)
    q_f = gaussian_smooth(q, sig)
    q_f /= np.linalg.norm(q_f, axis=1, keepdims=True)
    vel = np.gradient(pos_f, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    xb, yb, zb = _rotation_columns(q_f)

    # usable samples: airborne, away from surfaces, motors running, no gaps, not at the edges
    height = pos[:, 2].copy()
    if data.pad_top is not None:
        px, py, pz = data.pad_top
        over = (np.abs(pos[:, 0] - px) <= data.pad_half_size_m + 0.1) & (np.abs(pos[:, 1] - py) <= data.pad_half_size_m + 0.1)
        height = np.where(over, pos[:, 2] - pz, height)
    running = cmd.min(axis=1) > 0.2 * base.hover_command
    edge = int(4 * sig) + 2
    usable = (height > MIN_HEIGHT_ABOVE_SURFACE_M) & running & ~gap_pose & ~gap_motor & (zb[:, 2] > 0.5)
    usable[:edge] = False
    usable[-edge:] = False
    # leave out a margin around unusable stretches (the smoothing reaches across them)
    bad = gaussian_smooth((~usable).astype(float), sig) > 1e-3
    usable &= ~bad
    n_use = int(usable.sum())
    if n_use * dt < MIN_USABLE_S:
        raise IdentificationError(f"only {n_use * dt:.1f} s of the flight are usable (airborne, more than "
                                  f"{MIN_HEIGHT_ABOVE_SURFACE_M} m above the floor and the pad, motors running); "
                                  f"at least {MIN_USABLE_S:.0f} s are needed")

    battery = None if np.all(np.isnan(vbat)) else np.where(np.isnan(vbat), np.nanmedian(vbat), vbat)
    say(f"{n_use * dt:.1f} s usable of {t1 - t0:.1f} s; fitting the motor time constant ...")
    target_rpm = np.vectorize(base.target_rpm)
    rpm_target = target_rpm(cmd, None) if battery is None else target_rpm(cmd, battery[:, None])

    y_z = np.einsum("ij,ij->i", acc, zb) + GRAVITY_MPS2 * zb[:, 2]
    v_bz = np.einsum("ij,ij->i", vel, zb)
    thrust_curve = np.vectorize(base.thrust_from_rpm)

    def regressors(tau: float) -> tuple[np.ndarray, np.ndarray]:
        rpm = _lag(rpm_target, tau, dt)
        thrust = thrust_curve(rpm).sum(axis=1)
        omega = rpm.sum(axis=1) * RPM_TO_RADPS
        return gaussian_smooth(thrust, sig), gaussian_smooth(omega, sig)

    def vertical(tau: float) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        thrust_f, omega_f = regressors(tau)
        X = np.column_stack([thrust_f, -omega_f * v_bz])[usable]
        coef, se, rms = _lstsq(X, y_z[usable])
        return coef, se, rms, omega_f

    lo, hi = TAU_RANGE_S
    grid = np.geomspace(lo, hi, 14)
    curve = []
    for i, tau in enumerate(grid):
        curve.append((float(tau), vertical(float(tau))[2]))
        say(f"  tau {tau * 1000:6.1f} ms: residual {curve[-1][1]:.4f} m/s²  ({i + 1}/{len(grid)})")
    k = int(np.argmin([c[1] for c in curve]))
    a, b = grid[max(0, k - 1)], grid[min(len(grid) - 1, k + 1)]
    gr = (math.sqrt(5) - 1) / 2
    c, d = b - gr * (b - a), a + gr * (b - a)
    fc, fd = vertical(c)[2], vertical(d)[2]
    for _ in range(14):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - gr * (b - a)
            fc = vertical(c)[2]
        else:
            a, c, fc = c, d, fd
            d = a + gr * (b - a)
            fd = vertical(d)[2]
    tau = float((a + b) / 2)
    coef, se, rms_z, omega_f = vertical(tau)
    say(f"motor time constant {tau * 1000:.1f} ms; fitting thrust and drag ...")
    k_thrust, k_thrust_se = float(coef[0]), float(se[0])   # s / m (1/kg)
    if not k_thrust > 0:
        raise IdentificationError("the fit found no positive thrust: are the motor commands and poses of the same flight?")

    # across the thrust axis: drag only
    y_h = np.concatenate([(np.einsum("ij,ij->i", acc, xb) + GRAVITY_MPS2 * xb[:, 2])[usable],
                          (np.einsum("ij,ij->i", acc, yb) + GRAVITY_MPS2 * yb[:, 2])[usable]])
    x_h = np.concatenate([(-omega_f * np.einsum("ij,ij->i", vel, xb))[usable],
                          (-omega_f * np.einsum("ij,ij->i", vel, yb))[usable]])
    c_h, se_h, rms_h = _lstsq(x_h[:, None], y_h)
    d_over_m, d_over_m_se = float(c_h[0]), float(se_h[0])

    if solve_for == "thrust":
        m = float(mass_kg if mass_kg is not None else base.mass_kg)
        s, s_se = k_thrust * m, k_thrust_se * m
    else:
        s = 1.0
        m = 1.0 / k_thrust
        s_se = k_thrust_se / k_thrust
    drag = d_over_m * m
    # the identified drone's hover speed: s T(rpm) carries m g / 4 on each rotor
    hover_omega = 4.0 * base.rpm_from_thrust(m * GRAVITY_MPS2 / 4.0 / s) * RPM_TO_RADPS
    return FitResult(thrust_scale=s, thrust_scale_se=s_se, mass_kg=m, motor_tau_s=tau, drag_xy=drag,
                     drag_xy_se=d_over_m_se * m, drag_xy_at_hover_n_per_mps=drag * hover_omega,
                     vertical_r2=_r2(y_z[usable], rms_z), vertical_rms_mps2=rms_z,
                     horizontal_r2=_r2(y_h, rms_h), horizontal_rms_mps2=rms_h, usable_s=n_use * dt,
                     samples=n_use, tau_curve=curve, solve_for=solve_for)
