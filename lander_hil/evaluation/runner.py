"""Lockstep evaluation: the Pilot flies a SimRig exactly as the flight service flies a drone.

Per control period (1 / flight.control_rate_hz), the lockstep loop (evaluation/lockstep.py, the one
the gymnasium env and the benchmark run too): the rig advances the physics (500 Hz) and the mocap
samples that arrived go to `Pilot.on_mocap`; `control_tick` at the rig's time feeds the drone's
telemetry, ticks the Pilot and sends its decision to the emulated firmware; the tick is recorded
(evaluation/trace.py: the simulation's truth) for the judge.  No sleeping, no sockets.

Episodes are independent and seeded from (seed, scenario, trial) only, so the same seed gives the
same numbers whatever the number of workers, the backend (local processes or a Ray cluster:
`EpisodeBackend`, `lander_hil/cluster/`) or the order they finish in.  Each worker process builds
its own pybullet World (a pybullet client cannot cross a process boundary).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time
import zlib
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Protocol

import numpy as np

from lander_hil.config.flight import FlightConfig
from lander_hil.core.controllers import Controller
from lander_hil.core.pilot import SETTLE_AFTER_CUT_S, Pilot
from lander_hil.evaluation.judge import EpisodeTrace, WorldFacts, judge_episode
from lander_hil.evaluation.lockstep import LockstepLoop
from lander_hil.evaluation.trace import TraceRecorder
from lander_hil.sim.variation import AirframeVariation

__all__ = ["episode_seed", "ControllerFactory", "run_episode_in_rig", "EpisodeRun", "EpisodeTask",
           "run_episode_task", "run_tasks", "run_episodes", "EpisodeBackend", "ProcessBackend",
           "MissingEpisode", "EpisodeResults", "TRAJECTORY_EVERY"]

log = logging.getLogger("lander_hil.eval")

#: Keep every n-th tick of the trajectories returned for plots (100 Hz -> 20 Hz).
TRAJECTORY_EVERY = 5


def episode_seed(seed: int, scenario: str, trial: int) -> int:
    """A 32-bit episode seed from (seed, scenario, trial); stable across processes and runs."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(scenario.encode("utf-8")), int(trial)])
    return int(ss.generate_state(1)[0])


class ControllerFactory(Protocol):
    """What an episode's controller is made from (picklable: it crosses to the worker); e.g.
    lander_hil.controller_spec.ControllerSpec.  Evaluation only calls it: it loads no policy files."""

    kind: str

    def build(self, flight: FlightConfig) -> Controller:
        """A fresh controller for one episode of `flight`."""
        ...


@dataclass
class EpisodeRun:
    """One flown episode: its trace, the pilot's events and outcome, and what it cost."""

    trace: EpisodeTrace
    events: list[dict[str, Any]]
    outcome: str
    sim_time_s: float
    ticks: int
    wall_s: float


#: Builds the trace recorder of one episode from its rig and Pilot (default: the world's truth alone).
RecorderFactory = Callable[[Any, Pilot], TraceRecorder]


def run_episode_in_rig(rig: Any, flight: FlightConfig, controller: Controller, *,
                       airborne_start: bool = True, recorder: RecorderFactory | None = None) -> EpisodeRun:
    """Fly one episode in lockstep in `rig` (a SimRig) and return its trace (`recorder`: a recorder
    that keeps more than the judge's rows, tools/episode_trace.py's)."""
    t_wall = time.perf_counter()
    pilot = Pilot(flight, controller, airborne_start=airborne_start)
    loop = LockstepLoop(rig, pilot, recorder(rig, pilot) if recorder is not None else None)
    loop.run(flight.episode_s + SETTLE_AFTER_CUT_S + 2 * loop.period_s)
    trace = loop.trace()
    return EpisodeRun(trace, trace.events, pilot.outcome, rig.t, loop.ticks, time.perf_counter() - t_wall)


@dataclass(frozen=True)
class EpisodeTask:
    """Everything a worker needs to fly one episode (picklable)."""

    scenario: str
    trial: int
    seed: int
    flight: FlightConfig
    #: Builds the episode's controller in the worker (lander_hil.controller_spec.ControllerSpec).
    controller: ControllerFactory
    keep_trajectory: bool
    #: The flight's firmware_params set as values, resolved where the flight file was read (None: the
    #: rig resolves `flight.firmware_params` itself); lets a remote worker fly without the checkout.
    firmware_params: dict[str, float | int] | None = None
    firmware: str = "emulator"  # FirmwareEmulator's controller: emulator | cffirmware
    #: How this episode's drone differs from its model file (a robustness-grid cell; None: not at all).
    airframe: AirframeVariation | None = None
    #: The robustness-grid cell's drone variant this episode belongs to ("" outside a grid).
    variant: str = ""


def run_episode_task(task: EpisodeTask, recorder: RecorderFactory | None = None) -> dict[str, Any]:
    """Worker entry: build the rig here, fly, judge; return plain data."""
    from lander_hil.sim.rig import SimRig  # pybullet lives in the worker

    seed = episode_seed(task.seed, task.scenario, task.trial)
    controller = task.controller.build(task.flight)
    rig = SimRig(task.flight, seed, airborne_start=True, firmware_params=task.firmware_params,
                 firmware=task.firmware)
    if task.airframe is not None:
        task.airframe.apply(rig.world)
    try:
        run = run_episode_in_rig(rig, task.flight, controller, recorder=recorder)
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
