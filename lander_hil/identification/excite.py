"""An identification manoeuvre flown in lockstep simulation and written as a flight log.

The simulated drone (any drone model) hovers and flies position steps (`STEP_PLAN`) through the
firmware emulation; the log gets what a dry run's log gets from the same flight: the drone's and
the pad's mocap poses (`mocap.csv`, the simulated mocap's noise and latency), the motor block
(`motors.csv`: the drone's millisecond timestamp, the four motor commands and pm.vbat at 100 Hz,
received `RADIO_LATENCY_S` later) and the setpoints.  Tests and `tools/identify_check.py` use it
to check that `lander-hil identify` recovers known parameters; it runs ~100× faster than real time.

    python -m lander_hil.identification.excite --drone drones/cf21_mocap.yaml --out /tmp/id-log

The same manoeuvre on a dry run or a real drone: `StepsThenLand` flies `STEP_PLAN` from where the
controller takes over, then hands over to the tracker, which lands:

    lander-hil fly --dry-run --flight identify --controller lander_hil.identification.excite:StepsThenLand
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from lander_hil.config.drone import drone_reference, with_drone
from lander_hil.config.flight import FlightConfig, load_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.types import PositionSetpoint, euler_from_quat
from lander_hil.recording.flight_log import FlightLogWriter
from lander_hil.sim.rig import SimRig

#: (hold time s, setpoint offset from the start position m): hover, then steps in z, x, y.
STEP_PLAN: tuple[tuple[float, tuple[float, float, float]], ...] = (
    (1.5, (0.0, 0.0, 0.0)), (1.5, (0.0, 0.0, 0.4)), (1.5, (0.0, 0.0, -0.3)), (1.5, (0.6, 0.0, 0.0)),
    (1.5, (-0.6, 0.0, 0.0)), (1.5, (0.0, 0.6, 0.0)), (1.5, (0.0, -0.6, 0.0)), (1.5, (0.5, 0.5, 0.3)),
    (1.5, (0.0, 0.0, 0.0)))
#: Delay of a motor-block packet from the drone to the ground station (s).
RADIO_LATENCY_S = 0.003
CONTROL_DT_S = 0.01


class StepsThenLand:
    """Controller (`--controller lander_hil.identification.excite:StepsThenLand`): `STEP_PLAN`
    around the position where it takes over, at that yaw, then the EKF-PID tracker lands."""

    name = "identification steps, then tracker"

    def __init__(self, flight: FlightConfig) -> None:
        self.tracker = TrackerController(flight.controller.tracker)
        self.reset()

    def reset(self) -> None:
        self.tracker.reset()
        self._origin: tuple[float, float, float, float, float] | None = None   # t, x, y, z, yaw

    def command(self, now: float, drone: DroneEstimate, pad: PadEstimate) -> PositionSetpoint:
        if self._origin is None:
            x, y, z = drone.position
            self._origin = (now, x, y, z, euler_from_quat(drone.orientation)[2])
        t0, x0, y0, z0, yaw = self._origin
        elapsed = now - t0
        for hold_s, (dx, dy, dz) in STEP_PLAN:
            if elapsed < hold_s:
                return PositionSetpoint(x0 + dx, y0 + dy, z0 + dz, yaw)
            elapsed -= hold_s
        return self.tracker.command(now, drone, pad)


def fly_identification_log(out: str | Path, *, drone: str, flight: str = "identify", seed: int = 0) -> Path:
    """Fly `STEP_PLAN` with `drone` (name or file) and write the flight log folder `out`."""
    cfg = with_drone(load_flight(flight), drone)
    out = Path(out)
    with SimRig(cfg, seed, airborne_start=True) as rig:
        meta = {"flight": cfg.name, "scenario": cfg.scenario, "controller": "identification steps (lockstep)",
                "bodies": {"drone": cfg.mocap.drone_body, "pad": cfg.mocap.pad_body},
                "control_rate_hz": 1.0 / CONTROL_DT_S, "flight_config": cfg.model_dump(mode="json"),
                "drone": drone_reference(drone), "dry_run": True, "lockstep": True, "seed": seed}
        log = FlightLogWriter(out, meta, t0=0.0)
        x0, y0, z0 = rig.start_position
        yaw_deg = math.degrees(rig.start_yaw_rad)
        fw = rig.firmware
        t, plan_t = 0.0, 0.0
        for hold_s, (dx, dy, dz) in STEP_PLAN:
            plan_t += hold_s
            while t < plan_t - 1e-9:
                sp = (x0 + dx, y0 + dy, z0 + dz)
                fw.command_position(t, *sp, yaw_deg)
                log.write("setpoint", t, x=sp[0], y=sp[1], z=sp[2], yaw=math.radians(yaw_deg), stop=0)
                for s in rig.advance(CONTROL_DT_S):
                    p, q = s.pose.position, s.pose.orientation
                    log.write("mocap", s.pose.t, body=s.body, x=p[0], y=p[1], z=p[2], qx=q[0], qy=q[1],
                              qz=q[2], qw=q[3], received_at=round(s.received_at, 6), source_time=None)
                t = rig.t
                m = [int(fw.log_value(f"motor.m{i}")) for i in range(1, 5)]
                log.write("motors", t + RADIO_LATENCY_S, drone_time_ms=int(round(t * 1000.0)), m1=m[0], m2=m[1],
                          m3=m[2], m4=m[3], vbat=round(fw.log_value("pm.vbat"), 4))
        log.write_summary({"outcome": "identification manoeuvre flown", "duration_s": t})
        log.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--drone", required=True, help="drone model name or file")
    p.add_argument("--out", required=True, help="flight log folder to write")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print(fly_identification_log(args.out, drone=args.drone, seed=args.seed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
