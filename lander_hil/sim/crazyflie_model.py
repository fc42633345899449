"""The Crazyflie 2.x airframe: constants parsed from the project's URDF, and the rotor model.

`lander_hil/assets/cf2x.urdf` is the one source of the numbers (crazyflie-facts.md §5, the
published gym-pybullet-drones cf2x constants); this module reads them and derives what the
world needs (hover rpm, max rpm, ground-effect clip height).

Rotor layout (the CF2's, seen from above, x forward, y left, z up; firmware motor numbers):

    M4 (+x,+y) CW      M1 (+x,-y) CCW
             \\        /
               body
             /        \\
    M3 (-x,+y) CCW     M2 (-x,-y) CW

M1 and M3 spin counter-clockwise (seen from above) and so push the body clockwise (-z yaw
torque); M2 and M4 spin clockwise and push it +z.  This is what the firmware's legacy power
distribution assumes (m1,m3 get `+yaw` with `yaw = -yawOutput`, see firmware.py).

Motor speed: rpm = pwm_to_rpm_a * pwm + pwm_to_rpm_b, the gym-pybullet-drones mapping for the
CF2 (0.2685, 4070.3).  Check: the hover rpm for m = 0.027 kg, g = 9.8 is
sqrt(m g / (4 kf)) = 14468 rpm, i.e. pwm = (14468 - 4070.3) / 0.2685 = 38727 (the brief's
"≈ 38700"); pwm 65535 gives 21666 rpm, total thrust 0.593 N = 2.24 × weight, matching the URDF's
thrust2weight 2.25 (MAX_RPM 21703).  The test suite checks both.

Motor lag: first order on rpm with tau = motor_tau_s = 72 ms, the time constant from system
identification cited in gym-pybullet-drones PR #219 (crazyflie-facts §3 item 11; the 150 ms
assumed earlier is the slower, older guess).  Discretised exactly per physics step.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

#: Standard gravity used by the simulated world (m/s^2); gym-pybullet-drones uses 9.8 too.
GRAVITY_MPS2 = 9.8
ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
CF2X_URDF = ASSETS_DIR / "cf2x.urdf"

#: Motor positions in the body frame, as multiples of prop_offset_m: M1..M4 (firmware order).
MOTOR_LAYOUT: tuple[tuple[float, float], ...] = ((1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))
#: Yaw reaction torque sign per motor (+1: pushes the body +z): M1, M3 CCW -> -1; M2, M4 CW -> +1.
MOTOR_YAW_SIGN: tuple[float, ...] = (-1.0, 1.0, -1.0, 1.0)


class AirframeError(ValueError):
    """The URDF lacks a constant the model needs, or has a bad value."""


@dataclass(frozen=True, slots=True)
class CrazyflieModel:
    """Airframe and rotor constants (SI units; rpm = revolutions per minute)."""

    mass_kg: float
    ixx: float
    iyy: float
    izz: float
    arm_m: float
    kf: float
    km: float
    thrust2weight: float
    prop_radius_m: float
    drag_coeff_xy: float
    drag_coeff_z: float
    gnd_eff_coeff: float
    prop_offset_m: float
    motor_tau_s: float
    pwm_to_rpm_a: float
    pwm_to_rpm_b: float
    urdf_path: str

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_MPS2

    @property
    def hover_rpm(self) -> float:
        """Per-motor rpm whose thrust carries the weight: sqrt(m g / (4 kf))."""
        return math.sqrt(self.weight_n / (4.0 * self.kf))

    @property
    def max_rpm(self) -> float:
        """Per-motor rpm at thrust2weight × weight (the URDF's MAX_RPM)."""
        return math.sqrt(self.thrust2weight * self.weight_n / (4.0 * self.kf))

    @property
    def hover_pwm(self) -> float:
        return (self.hover_rpm - self.pwm_to_rpm_b) / self.pwm_to_rpm_a

    @property
    def ground_effect_clip_m(self) -> float:
        """Heights below this are clipped in the ground-effect formula (gym-pybullet-drones)."""
        max_thrust = self.thrust2weight * self.weight_n
        return 0.25 * self.prop_radius_m * math.sqrt(
            15.0 * self.max_rpm ** 2 * self.kf * self.gnd_eff_coeff / max_thrust)

    def rpm_from_pwm(self, pwm: float) -> float:
        """Steady-state motor speed for a 16-bit motor command; 0 when the motor is off."""
        return self.pwm_to_rpm_a * pwm + self.pwm_to_rpm_b if pwm > 0 else 0.0


_TAG_FIELDS = ("arm_m", "kf", "km", "thrust2weight", "prop_radius_m", "drag_coeff_xy", "drag_coeff_z",
               "gnd_eff_coeff", "prop_offset_m", "motor_tau_s", "pwm_to_rpm_a", "pwm_to_rpm_b")


def load_model(urdf_path: str | Path = CF2X_URDF) -> CrazyflieModel:
    """Parse the airframe constants from a URDF with a `<crazyflie .../>` tag."""
    path = Path(urdf_path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise AirframeError(f"cannot read airframe URDF {path}: {exc}") from None
    tag = root.find("crazyflie")
    inertial = root.find("link/inertial")
    if tag is None or inertial is None:
        raise AirframeError(f"{path}: needs a <crazyflie .../> tag and a link with <inertial>")
    values: dict[str, float] = {}
    for name in _TAG_FIELDS:
        raw = tag.get(name)
        if raw is None:
            raise AirframeError(f"{path}: <crazyflie> lacks the attribute {name!r}")
        values[name] = float(raw)
    mass = inertial.find("mass")
    inertia = inertial.find("inertia")
    if mass is None or inertia is None:
        raise AirframeError(f"{path}: <inertial> needs <mass> and <inertia>")
    values["mass_kg"] = float(mass.get("value", "nan"))
    for axis in ("ixx", "iyy", "izz"):
        values[axis] = float(inertia.get(axis, "nan"))
    bad = [k for k, v in values.items() if not (math.isfinite(v) and v >= 0.0)]
    if bad:
        raise AirframeError(f"{path}: non-finite or negative value for {', '.join(bad)}")
    return CrazyflieModel(urdf_path=str(path), **values)
