"""External forces on the drone: the paper's probabilistic wind (eqs. 1-2) and CTL's impeller.

Paper wind (Methodology, eqs. 1-2), exactly:
  * at reset, the episode is "windy" with probability `episode_probability` (p(e) < 0.2);
  * in a windy episode, at each *step* a force is applied with probability `step_probability`
    (p(s) < 0.2), its x, y, z components (world frame) drawn uniformly in ±`max_force_n`;
    otherwise the force of that step is zero.
  A "step" is one control step (1 / FlightConfig.control_rate_hz, 10 ms at 100 Hz), the step of the
  paper's gym environment; the force drawn for it is held for every physics step inside it.

Impeller (CTL; the paper mounts an air-disturbance impeller on the pad): an axisymmetric jet
blowing up out of the pad's top centre.  Force on the drone at height h above the pad top and
horizontal distance r from its centre::

    F_up = peak * exp(-r^2 / (2 rc^2)) * (1 - h/reach)^2 * (1 + 0.35 u_z(t))      for 0 < h < reach
    F_xy = peak * exp(-r^2 / (2 rc^2)) * (1 - h/reach)^2 * 0.35 * (u_x(t), u_y(t))  (turbulence)

with u_* unit-variance Ornstein-Uhlenbeck processes of correlation time 1 / (2 pi f_gust),
updated at each control step (`gust_frequency_hz` = 0 freezes them at 0: a steady jet).

Why the default magnitude (peak 0.02 N, core radius 0.15 m, reach 0.6 m) is plausible: a small
12 V ducted impeller (30-40 mm fan, ~10-15 W) blows ~10 m/s at its outlet; mounted under the pad
behind a grille/diffuser of ~0.1 m the air leaving the pad top is ~3-4 m/s, and a free round jet
keeps its centreline speed for a few diameters then decays roughly as 1/h.  The drag on a
Crazyflie in an up-flow of speed v is ~0.5 rho Cd A v^2 with A ≈ 0.006 m^2 (92 mm frame, props
and battery seen from below) and Cd ≈ 1: v = 2.6 m/s gives 0.5·1.2·1·0.006·2.6^2 ≈ 0.024 N,
i.e. ≈ 0.02 N at the core, 8 % of the drone's 0.26 N weight — enough to bounce a descent without
the baseline compensating, far from lifting the drone off.  At 0.6 m the jet has spread and slowed
to a fraction of that, which the (1 - h/reach)^2 decay represents.  The turbulent part (35 %
intensity at 1.5 Hz) is typical of a jet's shear layer.
"""

from __future__ import annotations

import math
import random

from lander_hil.config.flight import ImpellerConfig, WindConfig

#: Relative turbulence intensity of the impeller jet.
IMPELLER_TURBULENCE = 0.35


class PaperWind:
    """Eqs. 1-2 of the paper; `control_step()` draws the force for the next control step."""

    def __init__(self, cfg: WindConfig, seed: int) -> None:
        self.cfg = cfg
        self._rng = random.Random(seed)
        self.windy: bool = self._rng.random() < cfg.episode_probability
        self.force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def control_step(self) -> tuple[float, float, float]:
        """Draw (and hold) the world-frame force (N) of the next control step."""
        if self.windy and self._rng.random() < self.cfg.step_probability:
            m = self.cfg.max_force_n
            u = self._rng.uniform
            self.force_n = (u(-m, m), u(-m, m), u(-m, m))
        else:
            self.force_n = (0.0, 0.0, 0.0)
        return self.force_n


class Impeller:
    """The pad's jet; `control_step(dt)` advances its turbulence, `force(...)` is cheap per step."""

    def __init__(self, cfg: ImpellerConfig, seed: int) -> None:
        self.cfg = cfg
        self.enabled = cfg.enabled and cfg.peak_force_n > 0.0
        self._rng = random.Random(seed)
        self._u = [0.0, 0.0, 0.0]
        self._inv_2rc2 = 1.0 / (2.0 * cfg.core_radius_m ** 2)
        self._r_max2 = (4.0 * cfg.core_radius_m) ** 2
        self._reach_m = cfg.reach_m
        self._peak_n = cfg.peak_force_n

    def control_step(self, dt: float) -> None:
        """Advance the OU turbulence by `dt` (s), exactly discretised."""
        f = self.cfg.gust_frequency_hz
        if not self.enabled or f <= 0.0:
            return
        a = math.exp(-2.0 * math.pi * f * dt)
        s = math.sqrt(1.0 - a * a)
        g = self._rng.gauss
        u = self._u
        u[0] = a * u[0] + s * g(0.0, 1.0)
        u[1] = a * u[1] + s * g(0.0, 1.0)
        u[2] = a * u[2] + s * g(0.0, 1.0)

    def force(self, dx: float, dy: float, h: float) -> tuple[float, float, float] | None:
        """World force (N) on a drone at (dx, dy) from the pad centre, h above its top; None if none."""
        reach = self._reach_m
        if h <= 0.0 or h >= reach:
            return None
        r2 = dx * dx + dy * dy
        if r2 > self._r_max2:
            return None
        decay = 1.0 - h / reach
        mag = self._peak_n * math.exp(-r2 * self._inv_2rc2) * decay * decay
        u0, u1, u2 = self._u
        k = IMPELLER_TURBULENCE
        return (mag * k * u0, mag * k * u1, mag * (1.0 + k * u2))
