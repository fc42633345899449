"""Can a policy's setpoints move the drone fast enough?  Top speed per action scale, measured.

    python tools/policy_keepup.py [--scales 0.1,0.2,0.3,0.4,0.5] [--rate-hz 25]

The policy's setpoint is `drone position + scale * action`, held between decisions, and the
firmware turns the offset into a velocity command through its position gain (posCtlPid.xKp = 2 by
default, capped at xVelMax = 1 m/s * 1.1).  This flies the simulated drone (SimRig, default firmware
parameters, no wind) with the action held at +1 on x (and on x and y) at the policy rate and prints
the steady velocity reached, next to the pad's per-axis bound of 0.46 m/s.  The env's default
scale (policy/env.py) is chosen from this table.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def top_speed(scale: float, ax: float, ay: float, rate_hz: float, duration_s: float = 3.0) -> tuple[float, float]:
    from lander_hil.config.flight import load_flight
    from lander_hil.sim.rig import SimRig

    flight = load_flight("spl")
    flight = flight.model_copy(update={"wind": flight.wind.model_copy(update={"episode_probability": 0.0})})
    rig = SimRig(flight, 0, airborne_start=True)
    try:
        ticks_per_decision = max(1, round(flight.control_rate_hz / rate_hz))
        z0 = rig.world.drone_state().position[2]
        setpoint = None
        samples = []
        tick = 0
        while rig.t < duration_s:
            p = rig.world.drone_state().position
            if tick % ticks_per_decision == 0:
                setpoint = (p[0] + scale * ax, p[1] + scale * ay, z0)
            rig.firmware.command_position(rig.t, *setpoint, 0.0)
            rig.advance(1.0 / flight.control_rate_hz)
            tick += 1
            if rig.t > duration_s - 1.0:
                v = rig.world.drone_state().velocity
                samples.append((v[0], v[1]))
        vx, vy = np.mean(samples, axis=0)
        return float(vx), float(vy)
    finally:
        rig.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.1,0.2,0.3,0.4,0.5")
    ap.add_argument("--rate-hz", type=float, default=25.0)
    args = ap.parse_args()
    from lander_hil.config.flight import PAD_SPEED_LIMIT_MPS

    print(f"policy rate {args.rate_hz:g} Hz, default firmware gains; pad bound {PAD_SPEED_LIMIT_MPS} m/s per axis")
    print(f"{'scale m':>8s} {'vx (a=+x) m/s':>14s} {'vx, vy (a=+x+y) m/s':>22s}  keeps up with the pad?")
    for scale in (float(s) for s in args.scales.split(",")):
        vx, _ = top_speed(scale, 1.0, 0.0, args.rate_hz)
        dx, dy = top_speed(scale, 1.0, 1.0, args.rate_hz)
        ok = min(vx, dx, dy) > PAD_SPEED_LIMIT_MPS
        print(f"{scale:8.2f} {vx:14.2f} {dx:11.2f} {dy:9.2f}   {'yes' if ok else 'no'}"
              + (f" (margin {min(vx, dx, dy) - PAD_SPEED_LIMIT_MPS:.2f} m/s)" if ok else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
