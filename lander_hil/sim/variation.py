"""How one simulated drone differs from its model file: the airframe variation that domain
randomisation draws (policy/env.py) and that a robustness grid fixes per cell
(evaluation/grid.py).  One `apply` for both, so training and evaluation vary the drone the same way.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

NO_ASYMMETRY = (1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class AirframeVariation:
    """Factors on the drone model's values (1 = as the file says) and absolute motor lags (s)."""

    mass_factor: float = 1.0
    kf_factor: float = 1.0                       # rotor thrust (kf, or a force map's max force)
    motor_tau_up_s: float | None = None          # None: the model's spin-up time constant
    motor_tau_down_s: float | None = None        # None: the model's spin-down time constant
    rotor_drag_factor: float = 1.0
    motor_thrust_factors: tuple[float, float, float, float] = NO_ASYMMETRY   # M1..M4

    @property
    def is_nominal(self) -> bool:
        return self == AirframeVariation()

    def apply(self, world: Any) -> None:
        """Make `world`'s drone this variation of its model (the firmware is not told: a real
        drone's controller is not either)."""
        if self.mass_factor != 1.0 or self.kf_factor != 1.0:
            world.scale_airframe(mass_factor=self.mass_factor, kf_factor=self.kf_factor)
        if self.motor_tau_up_s is not None or self.motor_tau_down_s is not None or self.rotor_drag_factor != 1.0:
            world.vary_dynamics(motor_tau_up_s=self.motor_tau_up_s, motor_tau_down_s=self.motor_tau_down_s,
                                rotor_drag_factor=self.rotor_drag_factor)
        if tuple(self.motor_thrust_factors) != NO_ASYMMETRY:
            world.set_motor_thrust_factors(tuple(self.motor_thrust_factors))

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["motor_thrust_factors"] = list(self.motor_thrust_factors)
        return d
