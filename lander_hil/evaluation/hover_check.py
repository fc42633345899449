"""Can the firmware's own PID fly this airframe at all?  A controller-free hover check for grid cells.

A robustness grid asks how a controller copes with a drone unlike its model file.  Past some point
the question stops being about the ground-station controller: a drone heavy and weak enough, with
motors slow enough, is not stabilised by the firmware's attitude loop at its default gains even
when the setpoint never moves (worst-beyond in grids/robustness.yaml starts a growing 4-5 Hz
oscillation after ~3 s of plain hover and flips).  No position-setpoint controller, learned or
EKF-PID, can save such a drone; the lab has to retune the firmware's gains (firmware_params/).

`hover_check` flies the variant with the gentlest controller there is: it holds the start position
for `hover_s`, then asks for one small sideways step (`step_m`) and holds that for `step_hold_s`,
all through the same SimRig and firmware emulator the episodes use.  The drone "hovers" when its
tilt stays under `tilt_limit_deg` and it ends within `arrive_m` of the last setpoint.  The grid
reports the result next to each variant, so a cell that fails for the firmware is not read as a
controller's failure.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from lander_hil.config.flight import FlightConfig
from lander_hil.evaluation.lockstep import LockstepDrone
from lander_hil.sim.variation import AirframeVariation
from lander_hil.types import PositionSetpoint, tilt_from_quat

__all__ = ["HoverCheck", "hover_check", "HOVER_TILT_LIMIT_DEG"]

#: Tilt (deg) a drone holding a fixed setpoint must stay under (a hovering Crazyflie: a few degrees).
HOVER_TILT_LIMIT_DEG = 30.0
#: Below this height (m) the drone has fallen to the floor.
FLOOR_HEIGHT_M = 0.05


@dataclass(frozen=True)
class HoverCheck:
    """What the firmware's PID did with a fixed setpoint and one small step."""

    hovers: bool
    peak_tilt_deg: float
    #: When the tilt first passed the limit or the drone fell to the floor (s from the start; None: never).
    diverged_at_s: float | None
    #: Distance (m) from the last setpoint at the end.
    final_error_m: float
    hover_s: float
    step_m: float
    tilt_limit_deg: float = HOVER_TILT_LIMIT_DEG

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def describe(self) -> str:
        """One line for a table: 'yes (peak 4 deg)' or why not."""
        if self.hovers:
            return f"yes (peak {self.peak_tilt_deg:.0f}°)"
        if self.diverged_at_s is not None and self.peak_tilt_deg > self.tilt_limit_deg:
            return f"no: past {self.tilt_limit_deg:.0f}° after {self.diverged_at_s:.1f} s"
        if self.diverged_at_s is not None:
            return f"no: fell to the floor after {self.diverged_at_s:.1f} s"
        return f"no: {self.final_error_m:.2f} m off the setpoint"


def hover_check(flight: FlightConfig, airframe: AirframeVariation | None, *, seed: int = 0,
                hover_s: float = 6.0, step_m: float = 0.2, step_hold_s: float = 3.0,
                tilt_limit_deg: float = HOVER_TILT_LIMIT_DEG, arrive_m: float = 0.1,
                firmware: str = "emulator") -> HoverCheck:
    """Fly `airframe` (None: the model file's drone) in `flight`'s rig (its drone model, firmware
    parameters and mocap) holding its start position, then `step_m` sideways; see the module doc."""
    from lander_hil.sim.rig import SimRig  # pybullet: only where a check is flown

    rig = SimRig(flight, seed, airborne_start=True, firmware=firmware)
    try:
        if airframe is not None and not airframe.is_nominal:
            airframe.apply(rig.world)
        drone = LockstepDrone(rig)
        period = 1.0 / flight.control_rate_hz
        x0, y0, z0 = rig.world.drone_raw()[0]
        yaw = rig.start_yaw_rad
        limit = math.radians(tilt_limit_deg)
        peak, diverged_at = 0.0, None
        total = hover_s + step_hold_s
        target = PositionSetpoint(x0, y0, z0, yaw)
        while rig.t < total - 1e-9:
            if rig.t >= hover_s:
                target = PositionSetpoint(x0 + step_m, y0, z0, yaw)
            drone.send_setpoint(rig.t, target)
            rig.advance(period)
            pos, orn, _, _ = rig.world.drone_raw()
            tilt = tilt_from_quat(orn)
            peak = max(peak, tilt)
            if tilt > limit or pos[2] < FLOOR_HEIGHT_M:
                diverged_at = rig.t
                break
        pos = rig.world.drone_raw()[0]
        error = math.dist(pos, (target.x, target.y, target.z))
    finally:
        rig.close()
    return HoverCheck(hovers=diverged_at is None and error <= arrive_m, peak_tilt_deg=math.degrees(peak),
                      diverged_at_s=diverged_at, final_error_m=error, hover_s=hover_s, step_m=step_m,
                      tilt_limit_deg=tilt_limit_deg)
