"""Print the simulation's speed: bare pybullet stepping vs the full SimRig, and the real-time factor.

    python tools/bench_world.py [--scenario cmpl] [--seconds 10] [--physics-hz 500]

Three figures, same scene, one core, same run (CPU time of this process, so that other load on a
shared machine does not inflate them; the wall-clock figures are printed beside them):
  * bare pybullet: `stepSimulation` alone on the rig's own scene (drone + cube + floor);
  * SimRig.advance: physics + motor/aero model + firmware emulation + mocap + estimator feed,
    with a position setpoint streamed at 100 Hz (what a controller would send, at no cost);
  * the real-time factor of the rig = simulated seconds per wall second.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pybullet as pb  # noqa: E402

from lander_hil.config.flight import load_flight  # noqa: E402
from lander_hil.sim.rig import SimRig  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="cmpl", help="flight file or shipped scenario (default cmpl)")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3, help="measurements; the best (least loaded) is shown")
    args = ap.parse_args()
    flight = load_flight(args.scenario)
    runs = [measure(flight, args) for _ in range(max(1, args.repeat))]
    bare_s, bare_wall = min(r[0] for r in runs), min(r[1] for r in runs)
    rig_s, rig_wall = min(r[2] for r in runs), min(r[3] for r in runs)
    drift = runs[-1][4]
    n = int(round(args.seconds * args.physics_hz))
    print(f"scenario {flight.name}, {args.physics_hz:g} Hz physics, {args.seconds:g} s simulated, one core, "
          f"best of {len(runs)}")
    print("  (CPU time of this process; wall-clock figures in brackets, higher when the machine is shared)")
    print(f"  bare pybullet stepSimulation : {n / bare_s:10.0f} steps/s  {bare_s / n * 1e6:6.1f} us/step")
    print(f"  SimRig.advance (full rig)    : {n / rig_s:10.0f} steps/s  {rig_s / n * 1e6:6.1f} us/step")
    print(f"  our overhead per step        : {(rig_s - bare_s) / n * 1e6:6.1f} us")
    print(f"  rig real-time factor         : {args.seconds / rig_s:6.1f}x  [wall {args.seconds / rig_wall:.1f}x, "
          f"bare wall {bare_wall / n * 1e6:.1f} us/step]")
    print(f"  (hover check: {drift * 100:.1f} cm from the setpoint at the end)")
    return 0


def measure(flight, args) -> tuple[float, float, float, float, float]:
    """One measurement: (bare CPU s, bare wall s, rig CPU s, rig wall s, hover error m)."""
    rig = SimRig(flight, args.seed, physics_hz=args.physics_hz)
    n = int(round(args.seconds * args.physics_hz))
    client = rig.world.physics_client
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        pb.stepSimulation(physicsClientId=client)
    bare_wall, bare_s = time.perf_counter() - t0, time.process_time() - c0
    rig.close()

    rig = SimRig(flight, args.seed, physics_hz=args.physics_hz)
    x, y, z = rig.start_position
    yaw_deg = math.degrees(rig.start_yaw_rad)
    control_dt = 1.0 / flight.control_rate_hz
    steps = int(round(args.seconds / control_dt))
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        rig.firmware.command_position(rig.t, x, y, z, yaw_deg)
        rig.advance(control_dt)
    rig_wall, rig_s = time.perf_counter() - t0, time.process_time() - c0
    drift = math.dist(rig.world.drone_state().position, (x, y, z))
    rig.close()
    return bare_s, bare_wall, rig_s, rig_wall, drift


if __name__ == "__main__":
    raise SystemExit(main())
