"""power_distribution_quadrotor.c (legacy quad-X mixer, cap) and the CF2.1 build's battery
compensation (stabilizer.c's batteryCompensation with motors.c's motorsCompensateBatteryVoltage).

The firmware's order per tick: mix → battery-compensate → cap → motors.  `mix_legacy` and
`cap_motors` give the four motor commands (0..65535) the golden vectors record.  On the CF2.1 build
(CONFIG_ENABLE_THRUST_BAT_COMPENSATED) a command means a per-motor FORCE, command/65535 ×
THRUST_MAX_N, which `BatteryCompensation` turns into the PWM duty that gives that force at the
battery's voltage: a world that models PWM and voltage calls it; a world with a force-linear map
(F = command/65535 × THRUST_MAX_N) is what it achieves and need not call it.
"""

from __future__ import annotations

import math

from lander_hil.sim.onboard.types import Control

UINT16_MAX = 65535
#: powerDist.idleThrust is forced to 0 on builds without CONFIG_MOTORS_REQUIRE_ARMING (the CF2.1)
IDLE_THRUST = 0
#: platform_defaults_cf2.h, CONFIG_CRAZYFLIE_21_PLUS propellers: per-motor force limits (N) and the
#: cubic fit of force (N) against motor voltage (V): F = c0 + c1·V + c2·V² + c3·V³
THRUST_MAX_N = 0.12
THRUST_MIN_N = 0.012817578393224994
VMOTOR2THRUST = (-0.02476537915958403, 0.06523793527519485, -0.026792504967750107,
                 0.006776789303971145)
#: the compensation's low-pass on the battery voltage (per 1 kHz tick) and its start value (V)
SUPPLY_VOLTAGE_LPF_GAIN = 0.01
SUPPLY_VOLTAGE_START_V = 4.2
SUPPLY_VOLTAGE_MIN_V = 2.0  # below: a broken battery reading, motors get 0 rather than full power


def mix_legacy(control: Control) -> tuple[int, int, int, int]:
    """powerDistributionLegacy: M1..M4 uncapped (int32), r/2 and p/2 truncated to int16."""
    t = control.thrust
    r = int(control.roll / 2.0)
    p = int(control.pitch / 2.0)
    y = control.yaw
    return (int(t - r + p + y), int(t - r - p - y), int(t + r - p + y), int(t + r + p - y))


def cap_motors(uncapped: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """powerDistributionCap: every motor lowered by the highest one's excess over 65535 (the
    roll/pitch/yaw differential survives saturation), then floored at the idle thrust."""
    m1, m2, m3, m4 = uncapped
    highest = max(m1, m2, m3, m4)
    idle = IDLE_THRUST
    if highest <= UINT16_MAX and min(m1, m2, m3, m4) >= idle:
        return uncapped  # nothing to cap (the common case)
    r = highest - UINT16_MAX if highest > UINT16_MAX else 0
    m1, m2, m3, m4 = m1 - r, m2 - r, m3 - r, m4 - r
    return (idle if m1 < idle else m1, idle if m2 < idle else m2, idle if m3 < idle else m3,
            idle if m4 < idle else m4)

def motor_voltage_for_force(force_n: float) -> float:
    """The motor voltage (V) at which the CF2.1 motor+propeller gives `force_n` (N): the real root of
    the cubic fit (Cardano; the fit is monotonic over the motors' range)."""
    c0, c1, c2, c3 = VMOTOR2THRUST
    # depressed cubic in V: c3·V³ + c2·V² + c1·V + (c0 - F) = 0
    a, b, c, d = c3, c2, c1, c0 - force_n
    shift = -b / (3.0 * a)
    p = (3.0 * a * c - b * b) / (3.0 * a * a)
    q = (2.0 * b ** 3 - 9.0 * a * b * c + 27.0 * a * a * d) / (27.0 * a ** 3)
    disc = (q / 2.0) ** 2 + (p / 3.0) ** 3
    root = math.sqrt(disc) if disc > 0.0 else 0.0
    return math.copysign(abs(-q / 2.0 + root) ** (1 / 3), -q / 2.0 + root) + \
        math.copysign(abs(-q / 2.0 - root) ** (1 / 3), -q / 2.0 - root) + shift


class BatteryCompensation:
    """The CF2.1 build's battery compensation: command (force) → PWM duty (0..65535 and above,
    uncapped) at the low-passed battery voltage.  Call `update(vbat_v)` once per 1 kHz tick."""

    def __init__(self) -> None:
        self.supply_voltage_v = SUPPLY_VOLTAGE_START_V

    def update(self, battery_voltage_v: float) -> float:
        self.supply_voltage_v += SUPPLY_VOLTAGE_LPF_GAIN * (battery_voltage_v - self.supply_voltage_v)
        return self.supply_voltage_v

    def pwm(self, command: float) -> float:
        """The PWM duty (0..65535 scale, may exceed it) for one motor's force command."""
        supply = self.supply_voltage_v
        if supply < SUPPLY_VOLTAGE_MIN_V:
            return 0.0
        force = command / UINT16_MAX * THRUST_MAX_N
        if force < THRUST_MIN_N:
            return 0.0
        return UINT16_MAX * motor_voltage_for_force(force) / supply
