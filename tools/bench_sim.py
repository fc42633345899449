"""Simulation speed: real-time factor of one tracker episode, next to the bare pybullet cost.

Prints, in one run on one core (500 Hz physics, 100 Hz control by default):

* bare pybullet: `World.step` with a constant hover command for the same number of steps
  (pybullet plus the world's own force model);
* sim rig only: `SimRig.advance` with the firmware emulator and mocap, no ground station;
* full loop: SimRig + Pilot (estimator, EKF-PID tracker, touchdown, safety) exactly as
  `lander-hil eval` runs it, and what that costs per control tick; then the same loop with a timer
  around `SimRig.advance`, splitting each tick into the simulator's share (higher than the rig
  alone: the two share the CPU caches) and the ground station's, against the 60x budget;
* the control core's cost per tick, part by part (us per 100 Hz tick): the mocap samples of the
  full-loop episode are replayed through a fresh Pilot (sans-I/O, so it takes exactly the same
  decisions) with a timer around each part -- estimator (samples in, estimates out), the tracker's
  Kalman filter (filterpy), the landing guidance, the rest of the Pilot (mission, touchdown,
  safety, events, and `control_tick` around it) -- and the lockstep loop's trace recording and the
  firmware commands (through its DronePort, `evaluation/lockstep.py`) are timed on the rig.  Timers cost a little themselves; the un-instrumented replay total is printed beside them.
  A replay runs with warm caches, so its parts add up to less than the loop's ground station.

Real-time factors are given from wall time and from the thread's CPU time; on a shared machine
the CPU figures are the steadier ones (per-part figures are CPU time only).

Usage::

    python tools/bench_sim.py [--scenario lmpl] [--seed 0] [--repeat 5] [--profile]

`--profile` runs the full loop under cProfile and prints where the time goes.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import time

from lander_hil.config.flight import load_flight
from lander_hil.controller_spec import build_controller
from lander_hil.core.control_step import control_tick
from lander_hil.core.drone_port import Telemetry
from lander_hil.core.pilot import Pilot
from lander_hil.types import PositionSetpoint
from lander_hil.evaluation.lockstep import LockstepDrone
from lander_hil.evaluation.runner import run_episode_in_rig
from lander_hil.evaluation.trace import TraceRecorder, WorldTruth
from lander_hil.sim.rig import SimRig


def _one_core() -> None:
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass


def _record_inputs(flight, seed: int, physics_hz: float) -> list[tuple[list, float, float | None]]:
    """Fly one full-loop episode and keep what reached the Pilot: (samples, now, battery_v) per tick."""
    rig = SimRig(flight, seed, physics_hz=physics_hz, airborne_start=True)
    inputs: list[tuple[list, float, float | None]] = []
    advance, log_value = rig.advance, rig.firmware.log_value

    def recording_advance(duration_s: float):
        samples = advance(duration_s)
        inputs.append((samples, rig.t, None))
        return samples

    def recording_log_value(name: str) -> float:
        v = log_value(name)
        if name == "pm.vbat":
            s, now, _ = inputs[-1]
            inputs[-1] = (s, now, v)
        return v

    rig.advance, rig.firmware.log_value = recording_advance, recording_log_value  # type: ignore[method-assign]
    run_episode_in_rig(rig, flight, build_controller("tracker", flight))
    rig.close()
    return inputs


#: Per-part timers read the thread's CPU clock: preemption by other processes does not count.
_cpu = time.thread_time


class _Timer:
    """Wraps a bound method; adds the time spent in it to `total` (s)."""

    def __init__(self, fn) -> None:
        self.fn, self.total, self.calls = fn, 0.0, 0

    def __call__(self, *a, **k):
        t0 = _cpu()
        try:
            return self.fn(*a, **k)
        finally:
            self.total += _cpu() - t0
            self.calls += 1


class _ReplayDrone:
    """The DronePort of a replay: the recorded battery reading of the tick; commands go nowhere."""

    battery_v: float | None = None

    def send_setpoint(self, now, setpoint) -> None:
        pass

    def send_stop(self, now) -> None:
        pass

    def send_emergency_stop(self, now) -> None:
        pass

    def telemetry(self, now) -> Telemetry | None:
        return None if self.battery_v is None else Telemetry(battery_v=self.battery_v)


def _replay(flight, inputs, *, timed: bool) -> dict[str, float]:
    """Feed the recorded inputs to a fresh Pilot; seconds per part (or just the total)."""
    ctl = build_controller("tracker", flight)
    pilot = Pilot(flight, ctl, airborne_start=True)
    timers: dict[str, _Timer] = {}
    if timed:
        est = pilot.estimator
        timers["estimator"] = t_est = _Timer(est.drone.add)
        est.drone.add = t_est  # type: ignore[method-assign]
        timers["pad samples"] = t_pad = _Timer(est.pad.add)
        est.pad.add = t_pad  # type: ignore[method-assign]
        timers["estimates"] = t_de = _Timer(est.drone.estimate)
        est.drone.estimate = t_de  # type: ignore[method-assign]
        t_pe = _Timer(est.pad.estimate)
        est.pad.estimate = t_pe  # type: ignore[method-assign]
        timers["pad estimate"] = t_pe
        f = ctl.pad_filter
        timers["filter update"] = t_fu = _Timer(f.update)
        f.update = t_fu  # type: ignore[method-assign]
        timers["filter predict"] = t_fp = _Timer(f.predict)
        f.predict = t_fp  # type: ignore[method-assign]
        timers["guidance"] = t_g = _Timer(ctl.guidance.setpoint)
        ctl.guidance.setpoint = t_g  # type: ignore[method-assign]
        timers["controller"] = t_c = _Timer(ctl.command)
        ctl.command = t_c  # type: ignore[method-assign]
    on_mocap, port = pilot.on_mocap, _ReplayDrone()
    t_on = t_tick = 0.0
    pc = _cpu
    t_start = pc()
    for samples, now, battery_v in inputs:
        t0 = pc()
        for s in samples:
            on_mocap(s)
        t1 = pc()
        port.battery_v = battery_v
        control_tick(pilot, port, now)
        t2 = pc()
        t_on += t1 - t0
        t_tick += t2 - t1
        if pilot.state.finished:
            break
    total = pc() - t_start
    if not timed:
        return {"total": total}
    est_in = timers["estimator"].total + timers["pad samples"].total
    estimates = timers["estimates"].total + timers["pad estimate"].total
    ctl_total = timers["controller"].total
    filt = timers["filter update"].total + timers["filter predict"].total
    return {"estimator": est_in + estimates, "estimator: samples in": est_in,
            "estimator: estimates out": estimates, "tracker filter (filterpy)": filt,
            "guidance + controller": ctl_total - filt,
            "pilot (mission, touchdown, safety, events)": t_on - est_in + t_tick - estimates - ctl_total,
            "total": t_on + t_tick}


def _time_rig_side(flight, seed: int, physics_hz: float, ticks: int) -> dict[str, float]:
    """Seconds for `ticks` trace records and firmware commands on a hovering rig (per-tick costs)."""
    rig = SimRig(flight, seed, physics_hz=physics_hz, airborne_start=True)
    rig.advance(0.1)
    pc = _cpu
    best_rec = best_cmd = float("inf")
    for _ in range(5):
        rec = TraceRecorder(WorldTruth(rig.world))
        t0 = pc()
        for _ in range(ticks):
            rec.record(rig.t, False)
        best_rec = min(best_rec, pc() - t0)
        port, hover = LockstepDrone(rig), PositionSetpoint(0.0, 0.0, 1.0, 0.0)
        t0 = pc()
        for _ in range(ticks):
            port.telemetry(rig.t)
            port.send_setpoint(rig.t, hover)
        best_cmd = min(best_cmd, pc() - t0)
    # the trace's arrays once at the end of the episode (one episode's rows)
    t0 = pc()
    rec.trace([], None)
    t_arrays = pc() - t0
    rig.close()
    return {"trace recording (+ arrays at the end)": best_rec + t_arrays,
            "firmware commands (sim side)": best_cmd}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="lmpl")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=5, help="episodes per measurement (best is kept)")
    ap.add_argument("--physics-hz", type=float, default=500.0)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    _one_core()
    flight = load_flight(args.scenario)

    # full loop first: it tells us how long an episode is in simulated time
    wall, cpu = time.perf_counter, time.thread_time
    best_full, cpu_full, sim_s, ticks = float("inf"), float("inf"), 0.0, 0
    for r in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        t0, c0 = wall(), cpu()
        ep = run_episode_in_rig(rig, flight, build_controller("tracker", flight))
        dt, dc = wall() - t0, cpu() - c0
        rig.close()
        cpu_full = min(cpu_full, dc)
        if dt < best_full:
            best_full, sim_s, ticks = dt, ep.sim_time_s, ep.ticks
    steps = int(round(sim_s * args.physics_hz))

    # the same loop again with a CPU timer around rig.advance: what the simulator costs inside the
    # loop (more than alone: the two share the caches) and what the rest (ground station) costs
    split_sim = split_rest = float("inf")
    for _ in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        timed_advance = _Timer(rig.advance)
        rig.advance = timed_advance  # type: ignore[method-assign]
        c0 = cpu()
        ep = run_episode_in_rig(rig, flight, build_controller("tracker", flight))
        dc = cpu() - c0
        rig.close()
        if dc / ep.ticks < split_sim + split_rest:   # the least-disturbed run, both parts from it
            split_sim, split_rest = timed_advance.total / ep.ticks, (dc - timed_advance.total) / ep.ticks

    best_rig = cpu_rig = float("inf")
    for _ in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        t0, c0 = wall(), cpu()
        for _ in range(ticks):
            rig.advance(1.0 / flight.control_rate_hz)
        best_rig, cpu_rig = min(best_rig, wall() - t0), min(cpu_rig, cpu() - c0)
        rig.close()

    best_bare = cpu_bare = float("inf")
    for _ in range(args.repeat):
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        world = rig.world
        hover = rig.firmware.update(0.0, world.drone_state())
        t0, c0 = wall(), cpu()
        for _ in range(steps):
            world.step(hover)
        best_bare, cpu_bare = min(best_bare, wall() - t0), min(cpu_bare, cpu() - c0)
        rig.close()

    print(f"scenario {flight.name}, seed {args.seed}: one episode of {sim_s:.2f} s simulated, "
          f"{steps} physics steps at {args.physics_hz:g} Hz, {ticks} control ticks at "
          f"{flight.control_rate_hz:g} Hz, one core, best of {args.repeat}; real-time factors from "
          "wall time and from CPU time (the latter is steadier on a shared machine)")
    print(f"  bare pybullet World.step : {best_bare:7.3f} s wall  {sim_s / best_bare:5.0f}x real time "
          f"({sim_s / cpu_bare:4.0f}x CPU)  ({cpu_bare / steps * 1e6:5.1f} us CPU/step)")
    print(f"  SimRig (firmware + mocap): {best_rig:7.3f} s wall  {sim_s / best_rig:5.0f}x real time "
          f"({sim_s / cpu_rig:4.0f}x CPU)  ({cpu_rig / ticks * 1e6:5.1f} us CPU/tick)")
    print(f"  full loop (+ Pilot)      : {best_full:7.3f} s wall  {sim_s / best_full:5.0f}x real time "
          f"({sim_s / cpu_full:4.0f}x CPU)  ({cpu_full / ticks * 1e6:5.1f} us CPU/tick)")
    period_us = 1e6 / flight.control_rate_hz
    print(f"    in the loop: simulator {split_sim * 1e6:5.1f} us CPU/tick, ground station (Pilot, "
          f"trace, commands) {split_rest * 1e6:5.1f} us CPU/tick; 60x real time needs <= "
          f"{period_us / 60:5.1f} us/tick in all, so <= {period_us / 60 - split_sim * 1e6:5.1f} us "
          "for the ground station with this simulator")

    # the control core, part by part (replayed: same decisions, no simulator in the way)
    inputs = _record_inputs(flight, args.seed, args.physics_hz)
    n = len(inputs)
    best_plain = min(_replay(flight, inputs, timed=False)["total"] for _ in range(max(args.repeat, 3)))
    parts = min((_replay(flight, inputs, timed=True) for _ in range(max(args.repeat, 3))),
                key=lambda d: d["total"])
    rig_side = _time_rig_side(flight, args.seed, args.physics_hz, n)
    print(f"  control core per tick (us CPU, {n} ticks replayed, best of {max(args.repeat, 3)}):")
    for name, sec in parts.items():
        if name != "total":
            print(f"    {name:44s} {sec / n * 1e6:6.1f}")
    print(f"    {'core total (timed / un-instrumented)':44s} {parts['total'] / n * 1e6:6.1f} / "
          f"{best_plain / n * 1e6:.1f}")
    for name, sec in rig_side.items():
        print(f"    {name:44s} {sec / n * 1e6:6.1f}")
    print(f"    {'ground station (core + trace + commands)':44s} "
          f"{(best_plain + sum(rig_side.values())) / n * 1e6:6.1f}")
    if args.profile:
        rig = SimRig(flight, args.seed, physics_hz=args.physics_hz, airborne_start=True)
        ctl = build_controller("tracker", flight)
        prof = cProfile.Profile()
        prof.enable()
        run_episode_in_rig(rig, flight, ctl)
        prof.disable()
        rig.close()
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)


if __name__ == "__main__":
    main()
