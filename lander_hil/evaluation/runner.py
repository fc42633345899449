"""Lockstep evaluation: the Pilot flies a SimRig exactly as the flight service flies a drone.

Per control period (1 / flight.control_rate_hz): the rig advances the physics (500 Hz) and returns
the mocap samples that arrived; they go to `Pilot.on_mocap`; `Pilot.tick(rig.t)` decides; a
setpoint goes to `rig.firmware.command_position`, a stop to `rig.firmware.command_stop`.  No
sleeping, no sockets.  The trace for the judge is the simulation's truth at every tick.

Episodes are independent and seeded from (seed, scenario, trial) only, so the same seed gives the
same numbers whatever the number of workers, the backend (local processes or a Ray cluster:
`EpisodeBackend`, `lander_hil/cluster/`) or the order they finish in.  Each worker process builds
its own pybullet World (a pybullet client cannot cross a process boundary).
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol

import numpy as np

from lander_hil.config.flight import FlightConfig
from lander_hil.core.controllers import Controller, PolicyController, TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import SETTLE_AFTER_CUT_S, Pilot
from lander_hil.evaluation.judge import EpisodeTrace, LandingResult, WorldFacts, judge_episode
from lander_hil.sim.variation import AirframeVariation

__all__ = ["episode_seed", "make_controller", "run_episode_in_rig", "EpisodeRun", "EpisodeTask",
           "run_episode_task", "run_tasks", "run_episodes", "EpisodeBackend", "ProcessBackend",
           "MissingEpisode", "EpisodeResults", "CONTROLLERS", "TRAJECTORY_EVERY", "TraceRecorder"]

log = logging.getLogger("lander_hil.eval")

CONTROLLERS = ("tracker", "policy")
#: Keep every n-th tick of the trajectories returned for plots (100 Hz -> 20 Hz).
TRAJECTORY_EVERY = 5
#: Battery telemetry is fed to the Pilot this often (ticks), as a 10 Hz log block would.
TELEMETRY_EVERY = 10


def episode_seed(seed: int, scenario: str, trial: int) -> int:
    """A 32-bit episode seed from (seed, scenario, trial); stable across processes and runs."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(scenario.encode("utf-8")), int(trial)])
    return int(ss.generate_state(1)[0])


def make_controller(kind: str, flight: FlightConfig, policy_path: str | None,
                    policy: Any | None = None) -> Controller:
    """The controller named `kind` for this flight (a policy is loaded from `policy_path`)."""
    if kind == "tracker":
        return TrackerController(flight.controller.tracker)
    if kind == "policy":
        if policy is None:
            path = policy_path or flight.controller.policy.model_path
            if not path:
                raise ValueError("the policy controller needs a model file (--policy model.pt)")
            from lander_hil.policy.model_file import load_policy
            policy = load_policy(path)
        from lander_hil.core.assurance import assured
        return assured(PolicyController(policy), flight)
    raise ValueError(f"unknown controller {kind!r}; known: {', '.join(CONTROLLERS)}")


@dataclass
class EpisodeRun:
    """One flown episode: its trace, the pilot's events and outcome, and what it cost."""

    trace: EpisodeTrace
    events: list[dict[str, Any]]
    outcome: str
    sim_time_s: float
    ticks: int
    wall_s: float


#: Contact with the pad is only asked of pybullet when the drone's centre is within this distance (m)
#: of the pad's top face (vertically) or edges (horizontally): the airframe's collision cylinder has a
#: 0.06 m radius, so beyond it there cannot be a contact point and the flag is False without the call.
CONTACT_QUERY_MARGIN_M = 0.25


class TraceRecorder:
    """The simulation's truth at every control tick, for the judge (evaluation/judge.py).

    Per tick it keeps one row of what the world already holds (the drone's raw pose and velocity
    tuples, the pad's state, the motors-cut and contact flags) and builds the trace's arrays once
    at the end: no per-tick arrays or conversions.
    """

    __slots__ = ("world", "_rows", "_margin")

    def __init__(self, world: Any) -> None:
        self.world = world
        self._rows: list[tuple] = []
        self._margin = world.pad_half_size_m + CONTACT_QUERY_MARGIN_M

    def __len__(self) -> int:
        return len(self._rows)

    def record(self, now: float, motors_off: bool) -> None:
        world = self.world
        pos, orn, vel, _ = world.drone_raw()
        pp, pv = world.pad_raw()
        m = self._margin
        contact = (pos[2] - pp[2] < CONTACT_QUERY_MARGIN_M and abs(pos[0] - pp[0]) < m
                   and abs(pos[1] - pp[1]) < m and world.drone_on_pad())
        self._rows.append((now, pos, vel, orn, pp, pv, motors_off, contact))

    def trace(self, events: list[dict[str, Any]], mission_start: float | None) -> EpisodeTrace:
        rows = self._rows
        t, dpos, dvel, dq, ppos, pvel, cut, contact = zip(*rows) if rows else ((),) * 8

        def arr(col: tuple, width: int) -> np.ndarray:
            return np.array(col, dtype=float).reshape(-1, width)

        return EpisodeTrace(np.array(t, dtype=float), arr(dpos, 3), arr(dvel, 3), arr(dq, 4),
                            arr(ppos, 3), arr(pvel, 3), np.array(cut, dtype=bool),
                            np.array(contact, dtype=bool), events, mission_start)


def run_episode_in_rig(rig: Any, flight: FlightConfig, controller: Controller, *,
                       airborne_start: bool = True) -> EpisodeRun:
    """Fly one episode in lockstep in `rig` (a SimRig) and return its trace."""
    t_wall = time.perf_counter()
    pilot = Pilot(flight, controller, airborne_start=airborne_start)
    fw = rig.firmware
    period = 1.0 / flight.control_rate_hz
    t_end = flight.episode_s + SETTLE_AFTER_CUT_S + 2 * period
    recorder = TraceRecorder(rig.world)
    on_mocap, tick, record = pilot.on_mocap, pilot.tick, recorder.record
    motors_off = False
    ticks = 0
    finished = (MissionState.DONE, MissionState.ABORTED)   # MissionState.finished, by identity
    while pilot.state not in finished and rig.t < t_end:
        for sample in rig.advance(period):
            on_mocap(sample)
        now = rig.t
        if ticks % TELEMETRY_EVERY == 0:
            pilot.on_telemetry(now, battery_v=fw.log_value("pm.vbat"))
        decision = tick(now)
        ticks += 1
        if decision.stop_motors:
            fw.command_stop(now)
            motors_off = True
        elif decision.setpoint is not None:
            sp = decision.setpoint
            fw.command_position(now, sp.x, sp.y, sp.z, math.degrees(sp.yaw))
        record(now, motors_off)
    events = [e.as_dict() for e in pilot.events]
    trace = recorder.trace(events, pilot.mission_start)
    return EpisodeRun(trace, trace.events, pilot.outcome, rig.t, ticks, time.perf_counter() - t_wall)


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to fly one episode (picklable)."""

    scenario: str
    trial: int
    seed: int
    flight: FlightConfig
    controller: str
    policy_path: str | None
    keep_trajectory: bool
    #: The flight's firmware_params set as values, resolved where the flight file was read (None: the
    #: rig resolves `flight.firmware_params` itself); lets a remote worker fly without the checkout.
    firmware_params: dict[str, float | int] | None = None
    firmware: str = "emulator"  # FirmwareEmulator's controller: emulator | cffirmware
    #: How this episode's drone differs from its model file (a robustness-grid cell; None: not at all).
    airframe: AirframeVariation | None = None
    #: The robustness-grid cell's drone variant this episode belongs to ("" outside a grid).
    variant: str = ""


def run_episode_task(task: EpisodeTask) -> dict[str, Any]:
    """Worker entry: build the rig here, fly, judge; return plain data."""
    from lander_hil.sim.rig import SimRig  # pybullet lives in the worker

    seed = episode_seed(task.seed, task.scenario, task.trial)
    controller = make_controller(task.controller, task.flight, task.policy_path)
    rig = SimRig(task.flight, seed, airborne_start=True, firmware_params=task.firmware_params,
                 firmware=task.firmware)
    if task.airframe is not None:
        task.airframe.apply(rig.world)
    try:
        run = run_episode_in_rig(rig, task.flight, controller)
        facts = WorldFacts(pad_half_size_m=rig.world.pad_half_size_m, episode_s=task.flight.episode_s)
    finally:
        rig.close()
    result = judge_episode(run.trace, facts)
    out: dict[str, Any] = {"scenario": task.scenario, "trial": task.trial, "episode_seed": seed,
                           "result": result.as_dict(), "pilot_outcome": run.outcome,
                           "sim_time_s": run.sim_time_s, "wall_s": run.wall_s,
                           "events": [e for e in run.events if e["kind"] not in ("pose_rejected",)]}
    if task.variant:
        out["variant"] = task.variant
    if task.keep_trajectory:
        k = TRAJECTORY_EVERY
        tr = run.trace
        out["trajectory"] = {"t": tr.t[::k].tolist(), "drone": tr.drone_position[::k].tolist(),
                             "pad": tr.pad_position[::k].tolist(),
                             "drone_velocity": tr.drone_velocity[::k].tolist(),
                             "pad_velocity": tr.pad_velocity[::k].tolist(),
                             "success": result.success}
    return out


@dataclass(frozen=True)
class MissingEpisode:
    """An episode whose task never returned a result (its worker or node was lost past the retries)."""

    scenario: str
    trial: int
    reason: str


@dataclass
class EpisodeResults:
    """What a dispatch gave back: the results in task order, and the episodes that are missing."""

    results: list[dict[str, Any]]
    missing: list[MissingEpisode]


class EpisodeBackend(Protocol):
    """Where episode tasks run.  Both backends (local processes, a Ray cluster) run the same
    `run_episode_task` on the same `EpisodeTask`, so the spec, not the backend, decides the numbers."""

    #: How many episodes run at once (for the report line).
    slots: int
    #: e.g. "2 workers", "Ray cluster 127.0.0.1:6379 (2 CPUs)".
    description: str

    def run_unordered(self, tasks: list[EpisodeTask]) -> Iterator[tuple[int, dict[str, Any] | MissingEpisode]]:
        """Yield (index into `tasks`, its result or why it is missing) as each one finishes."""
        ...


#: A worker pool that lost a process (killed, out of memory) is replaced and the episodes it had
#: not finished run again, this many times; then they are reported missing.
POOL_RETRIES = 1


class ProcessBackend:
    """Episodes in this process (`workers` = 1) or in a pool of spawned worker processes.

    The pool is a `ProcessPoolExecutor`: when one of its processes dies, the unfinished episodes
    fail with BrokenProcessPool (a `multiprocessing.Pool` would wait for them forever), run again
    in a new pool, and are reported as `MissingEpisode`s after `POOL_RETRIES` new pools."""

    def __init__(self, workers: int, retries: int = POOL_RETRIES) -> None:
        self.slots = max(1, int(workers))
        self.retries = int(retries)
        self.description = f"{self.slots} worker{'s' if self.slots > 1 else ''}"

    def run_unordered(self, tasks: list[EpisodeTask]) -> Iterator[tuple[int, dict[str, Any] | MissingEpisode]]:
        if self.slots <= 1:
            for i, task in enumerate(tasks):
                yield i, run_episode_task(task)
            return
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        todo = list(range(len(tasks)))
        for attempt in range(self.retries + 1):
            lost: list[int] = []
            pool = ProcessPoolExecutor(max_workers=min(self.slots, len(todo)), mp_context=mp.get_context("spawn"))
            finished = False
            try:
                futures = {pool.submit(run_episode_task, tasks[i]): i for i in todo}
                for future in as_completed(futures):
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        lost.append(futures[future])
                        continue
                    yield futures[future], result
                finished = True
            finally:
                pool.shutdown(wait=finished, cancel_futures=True)
            if not lost:
                return
            todo = sorted(lost)
            if attempt < self.retries:
                log.warning("a worker process died: running its %d unfinished episodes again in a new pool",
                            len(todo))
        for i in todo:
            yield i, MissingEpisode(tasks[i].scenario, tasks[i].trial,
                                    f"its worker process died ({self.retries + 1} pools tried)")


def run_episodes(tasks: list[EpisodeTask], backend: EpisodeBackend,
                 on_done: Callable[[dict[str, Any]], None] | None = None) -> EpisodeResults:
    """Run the tasks on `backend`; results in task order whatever order they finish in."""
    by_index: dict[int, dict[str, Any]] = {}
    missing: dict[int, MissingEpisode] = {}
    for index, outcome in backend.run_unordered(tasks):
        if isinstance(outcome, MissingEpisode):
            missing[index] = outcome
            continue
        by_index[index] = outcome
        if on_done:
            on_done(outcome)
    for index, task in enumerate(tasks):     # a backend that silently dropped one still says so
        if index not in by_index and index not in missing:
            missing[index] = MissingEpisode(task.scenario, task.trial, "no result came back")
    return EpisodeResults([by_index[i] for i in sorted(by_index)], [missing[i] for i in sorted(missing)])


def run_tasks(tasks: list[EpisodeTask], workers: int,
              on_done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run the tasks over `workers` processes (1: in this process); results in task order."""
    return run_episodes(tasks, ProcessBackend(workers), on_done).results
