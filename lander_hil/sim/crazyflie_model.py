"""The simulated airframe: a drone model (`drones/*.yaml`, lander_hil/config/drone.py) as the
constants the world steps with, and the rotor model that turns motor commands into rotor speed.

Rotor layout (the CF2's, seen from above, x forward, y left, z up; firmware motor numbers):

    M4 (+x,+y) CW      M1 (+x,-y) CCW
             \\        /
               body
             /        \\
    M3 (-x,+y) CCW     M2 (-x,-y) CW

M1 and M3 spin counter-clockwise (seen from above) and so push the body clockwise (-z yaw
torque); M2 and M4 spin clockwise and push it +z.  This is what the firmware's legacy power
distribution assumes (m1,m3 get `+yaw` with `yaw = -yawOutput`, see firmware.py).

Command -> rotor speed (the drone file's thrust map):

* `pwm_rpm_quadratic` (CF2.0): rpm = a·pwm + b (0 for a zero command), times vbat / V_ref when the
  model has a reference voltage.  For the default `cf2` (a = 0.2685, b = 4070.3, kf = 3.16e-10,
  m = 0.027 kg, g = 9.8) the hover speed is sqrt(m g / (4 kf)) = 14468 rpm, i.e. pwm 38727, and
  pwm 65535 gives 21666 rpm, a total thrust of 2.24 × the weight.
* `force_linear` (CF2.1 battery-compensated build): the command asks one motor for
  command/65535 × max force; it gets that while the battery can deliver it (full duty gives
  max force × (vbat / V_full)²), and the rotor turns at the speed whose thrust is that force
  (thrust = k1·rpm + k2·rpm², inverted).

Rotor thrust = k1·rpm + k2·rpm² (k1 = 0 for cf2), yaw torque km·rpm².  Motor lag: first order on
rpm towards the commanded speed, with the spin-up time constant while speeding up and the
spin-down one while slowing down; discretised exactly per physics step.  `thrust_scale` (1 for a
model as filed) scales the force a command produces (domain randomisation, identification):
kf for the PWM map, the max force for the force map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from lander_hil.config.drone import DroneConfig, DroneConfigError, load_drone

#: Standard gravity used by the simulated world (m/s^2); gym-pybullet-drones uses 9.8 too.
GRAVITY_MPS2 = 9.8
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
#: Collision and visual geometry of the drone for pybullet (mass and inertia come from the model).
CF2X_URDF = ASSETS_DIR / "cf2x.urdf"
#: Largest motor command (16 bits).
MOTOR_COMMAND_MAX = 65535.0
#: rpm -> rad/s.
RPM_TO_RADPS = 2.0 * math.pi / 60.0

#: Motor positions in the body frame, as multiples of prop_offset_m: M1..M4 (firmware order).
MOTOR_LAYOUT: tuple[tuple[float, float], ...] = ((1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))
#: Yaw reaction torque sign per motor (+1: pushes the body +z): M1, M3 CCW -> -1; M2, M4 CW -> +1.
MOTOR_YAW_SIGN: tuple[float, ...] = (-1.0, 1.0, -1.0, 1.0)


class AirframeError(DroneConfigError):
    """A drone model the simulator cannot use (too weak to fly)."""


@dataclass(frozen=True, slots=True)
class CrazyflieModel:
    """Airframe and rotor constants (SI units; rpm = revolutions per minute)."""

    name: str
    mass_kg: float
    ixx: float
    iyy: float
    izz: float
    arm_m: float
    kf: float                      # N / rpm^2
    km: float                      # N m / rpm^2
    prop_radius_m: float
    drag_coeff_xy: float           # N / (m/s * rad/s)
    drag_coeff_z: float
    gnd_eff_coeff: float
    prop_offset_m: float
    motor_tau_up_s: float
    motor_tau_down_s: float
    thrust_map: str                # "pwm_rpm_quadratic" | "force_linear"
    pwm_to_rpm_a: float = 0.0
    pwm_to_rpm_b: float = 0.0
    voltage_reference_v: float | None = None
    max_force_per_motor_n: float = 0.0
    full_force_min_v: float | None = None
    kf_linear: float = 0.0         # N / rpm
    battery_capacity_mah: float = 250.0
    urdf_path: str = str(CF2X_URDF)

    # ------------------------------------------------------------------ derived
    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def motor_tau_s(self) -> float:
        """The spin-up time constant (s); equal to spin-down for a symmetric motor."""
        return self.motor_tau_up_s

    @property
    def uses_battery(self) -> bool:
        """True when the rotor speed depends on the battery voltage (the world must be told it)."""
        return (self.voltage_reference_v if self.thrust_map == "pwm_rpm_quadratic" else self.full_force_min_v) is not None

    def thrust_from_rpm(self, rpm: float) -> float:
        """One rotor's thrust (N) at `rpm`."""
        return self.kf_linear * rpm + self.kf * rpm * rpm

    def rpm_from_thrust(self, thrust_n: float) -> float:
        """The rotor speed (rpm) whose thrust is `thrust_n` (N); 0 for no thrust."""
        if thrust_n <= 0.0:
            return 0.0
        k1, k2 = self.kf_linear, self.kf
        if k1 == 0.0:
            return math.sqrt(thrust_n / k2)
        return (-k1 + math.sqrt(k1 * k1 + 4.0 * k2 * thrust_n)) / (2.0 * k2)

    @property
    def hover_rpm(self) -> float:
        """Per-motor rpm whose thrust carries the weight."""
        if self.kf_linear == 0.0:
            return math.sqrt(self.weight_n / (4.0 * self.kf))
        return self.rpm_from_thrust(self.weight_n / 4.0)

    @property
    def hover_command(self) -> float:
        """The motor command (0..65535) that hovers, all four motors alike, at nominal battery."""
        if self.thrust_map == "pwm_rpm_quadratic":
            return (self.hover_rpm - self.pwm_to_rpm_b) / self.pwm_to_rpm_a
        return self.weight_n / 4.0 / self.max_force_per_motor_n * MOTOR_COMMAND_MAX

    hover_pwm = hover_command  # the name the firmware emulation uses

    @property
    def max_rpm(self) -> float:
        """Per-motor rpm at full command (nominal battery)."""
        return self.target_rpm(MOTOR_COMMAND_MAX)

    @property
    def max_thrust_n(self) -> float:
        """Total thrust (N) of the four motors at full command, nominal battery."""
        return 4.0 * self.thrust_from_rpm(self.max_rpm)

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_n / self.weight_n

    @property
    def ground_effect_clip_m(self) -> float:
        """Heights below this are clipped in the ground-effect formula (gym-pybullet-drones:
        0.25 r sqrt(15 rpm_max^2 kf coeff / thrust_max), with thrust_max = 4 kf rpm_max^2)."""
        return 0.25 * self.prop_radius_m * math.sqrt(15.0 * self.gnd_eff_coeff / 4.0)

    def rpm_from_pwm(self, pwm: float) -> float:
        """Steady-state motor speed of the PWM map for a 16-bit command; 0 when the motor is off."""
        return self.pwm_to_rpm_a * pwm + self.pwm_to_rpm_b if pwm > 0 else 0.0

    def target_rpm(self, command: float, battery_v: float | None = None) -> float:
        """Steady-state rotor speed (rpm) for a motor command 0..65535 at battery voltage
        `battery_v` (V; None: nominal, no sag)."""
        if command <= 0:
            return 0.0
        if self.thrust_map == "pwm_rpm_quadratic":
            rpm = self.pwm_to_rpm_a * command + self.pwm_to_rpm_b
            if battery_v is not None and self.voltage_reference_v is not None:
                rpm *= battery_v / self.voltage_reference_v
            return rpm
        force = command / MOTOR_COMMAND_MAX * self.max_force_per_motor_n
        if battery_v is not None and self.full_force_min_v is not None and battery_v < self.full_force_min_v:
            ratio = battery_v / self.full_force_min_v
            force = min(force, self.max_force_per_motor_n * ratio * ratio)
        return self.rpm_from_thrust(force)

    def scaled(self, *, mass_factor: float = 1.0, thrust_factor: float = 1.0) -> "CrazyflieModel":
        """This airframe heavier/lighter and with a command producing `thrust_factor` × the force
        (the PWM map: kf and its linear term; the force map: the max force)."""
        if self.thrust_map == "pwm_rpm_quadratic":
            return replace(self, mass_kg=self.mass_kg * mass_factor, kf=self.kf * thrust_factor,
                           kf_linear=self.kf_linear * thrust_factor)
        return replace(self, mass_kg=self.mass_kg * mass_factor,
                       max_force_per_motor_n=self.max_force_per_motor_n * thrust_factor)


def model_from_config(drone: DroneConfig) -> CrazyflieModel:
    """The world's constants for a validated drone file."""
    tm = drone.thrust_map
    extra: dict[str, object] = {}
    if tm.kind == "pwm_rpm_quadratic":
        extra = {"pwm_to_rpm_a": tm.pwm_to_rpm[0], "pwm_to_rpm_b": tm.pwm_to_rpm[1],
                 "voltage_reference_v": tm.voltage_reference_v}
    else:
        extra = {"max_force_per_motor_n": tm.max_force_per_motor_n, "full_force_min_v": tm.full_force_min_v}
    ixx, iyy, izz = drone.inertia_kgm2
    model = CrazyflieModel(
        name=drone.name, mass_kg=drone.mass_kg, ixx=ixx, iyy=iyy, izz=izz, arm_m=drone.arm_m,
        kf=drone.thrust_n_per_rpm2, km=drone.torque_nm_per_rpm2, prop_radius_m=drone.prop_radius_m,
        drag_coeff_xy=drone.rotor_drag.xy, drag_coeff_z=drone.rotor_drag.z,
        gnd_eff_coeff=drone.ground_effect_coeff, prop_offset_m=drone.prop_offset_m,
        motor_tau_up_s=drone.motor_time_constant.spin_up_s,
        motor_tau_down_s=drone.motor_time_constant.spin_down_s, thrust_map=tm.kind,
        kf_linear=drone.thrust_n_per_rpm, battery_capacity_mah=drone.battery.capacity_mah, **extra)  # type: ignore[arg-type]
    if model.thrust_to_weight < 1.2:
        raise AirframeError(f"drone {drone.name!r}: full command gives only {model.thrust_to_weight:.2f} x its "
                            f"weight; it needs at least 1.2 to hover and manoeuvre")
    return model


def load_model(name_or_path: str | Path | None = None) -> CrazyflieModel:
    """The world's constants for a drone model by shipped name or file (None: the default `cf2`)."""
    return model_from_config(load_drone(name_or_path))
