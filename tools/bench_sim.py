"""Simulation speed: real-time factor of one tracker episode, next to the bare pybullet cost.

Prints, in one run on one core (500 Hz physics, 100 Hz control by default):

* bare pybullet: `World.step` with a constant hover command for the same number of steps
  (pybullet plus the world's own force model);
* sim rig only: `SimRig.advance` with the firmware emulator and mocap, no ground station;
* full loop: SimRig + Pilot (estimator, EKF-PID tracker, touchdown, safety) exactly as
  `lander-hil eval` runs it, and what that costs per control tick.

Usage::

    python tools/bench_sim.py [--scenario lmpl] [--seed 0] [--repeat 3] [--profile]

`--profile` runs the full loop under cProfile and prints where the time goes.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time

from lander_hil.config.flight import load_flight
from lander_hil.evaluation.runner import run_episode_in_rig, make_controller
from lander_hil.sim.rig import SimRig


def _one_core() -> None:
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="lmpl")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="episodes per measurement (best is kept)")
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    _one_core()
    flight = load_flight(args.scenario)

    # full loop first: it tells us how long an episode is in simulated time
    best_full, sim_s, ticks = float("inf"), 0.0, 0
    for r in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        t0 = time.perf_counter()
        ep = run_episode_in_rig(rig, flight, make_controller("tracker", flight, None))
        dt = time.perf_counter() - t0
        rig.close()
        if dt < best_full:
            best_full, sim_s, ticks = dt, ep.sim_time_s, ep.ticks
    steps = int(round(sim_s * args.physics_hz))

    best_rig = float("inf")
    for _ in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        t0 = time.perf_counter()
        for _ in range(ticks):
            rig.advance(1.0 / flight.control_rate_hz)
        best_rig = min(best_rig, time.perf_counter() - t0)
        rig.close()

    best_bare = float("inf")
    for _ in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        world = rig.world
        hover = rig.firmware.update(0.0, world.drone_state())
        t0 = time.perf_counter()
        for _ in range(steps):
            world.step(hover)
        best_bare = min(best_bare, time.perf_counter() - t0)
        rig.close()

    print(f"scenario {flight.name}, seed {args.seed}: one episode of {sim_s:.2f} s simulated, "
          f"{steps} physics steps at {args.physics_hz:g} Hz, {ticks} control ticks at "
          f"{flight.control_rate_hz:g} Hz, one core, best of {args.repeat}")
    print(f"  bare pybullet World.step : {best_bare:7.3f} s wall  {sim_s / best_bare:7.0f}x real time  "
          f"({best_bare / steps * 1e6:5.1f} us/step)")
    print(f"  SimRig (firmware + mocap): {best_rig:7.3f} s wall  {sim_s / best_rig:7.0f}x real time")
    print(f"  full loop (+ Pilot)      : {best_full:7.3f} s wall  {sim_s / best_full:7.0f}x real time  "
          f"(ground station {max(best_full - best_rig, 0.0) / ticks * 1e6:5.1f} us/tick)")
    if args.profile:
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        ctl = make_controller("tracker", flight, None)
        prof = cProfile.Profile()
        prof.enable()
        run_episode_in_rig(rig, flight, ctl)
        prof.disable()
        rig.close()
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)


if __name__ == "__main__":
    main()
