"""Evaluation episodes as Ray tasks: the `EpisodeBackend` for `lander-hil eval --ray ADDRESS`.

Each episode is one task of one CPU, so the cluster runs as many at once as it has CPUs.  The
task runs `evaluation.runner.run_episode_task` on the very `EpisodeTask` the local workers get
(the episode's seed comes from (seed, scenario, trial), never from the worker), so the numbers are
those of `--workers N`.  A task whose worker process or node dies is retried by Ray (`retries`
times); one still without a result after that is reported as a `MissingEpisode`, not dropped.

Only data crosses the network: each distinct flight config once, its firmware parameter values,
and the bytes of the files it names by path on the driver (the policy file; a drone model file
given as `--drone my.yaml`) once per job; a worker writes them into its own temporary folder.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tempfile
from pathlib import Path
from typing import Any, Iterator

from lander_hil.cluster import require_ray
from lander_hil.evaluation.runner import EpisodeTask, MissingEpisode, run_episode_task

#: Ray retries a task lost with its worker or node this many times (Ray's own default is 3).
DEFAULT_RETRIES = 3
#: How long (s) one wait for finished tasks blocks, so the progress bar moves and Ctrl-C is seen.
WAIT_S = 0.2

#: Files this worker process has already written (content hash -> local path).
_LOCAL_FILES: dict[str, str] = {}


def _local_copy(blob: bytes, suffix: str) -> str:
    """A file's bytes (policy, drone model) written once per worker process; its path there."""
    digest = hashlib.sha256(blob).hexdigest()
    path = _LOCAL_FILES.get(digest)
    if path is None or not Path(path).is_file():
        folder = Path(tempfile.mkdtemp(prefix="lander-hil-job-file-"))
        target = folder / f"{digest[:16]}{suffix}"
        target.write_bytes(blob)
        path = _LOCAL_FILES[digest] = str(target)
    return path


def fly_episode(task: EpisodeTask, flight: Any, policy_blob: bytes | None,
                drone_blob: bytes | None = None) -> dict[str, Any]:
    """Ray task body: the episode with its flight, policy and drone file put back, flown as a local
    worker would (files given by path on the driver are written here first)."""
    if drone_blob is not None:
        flight = flight.model_copy(update={"drone": flight.drone.model_copy(
            update={"model": _local_copy(drone_blob, ".yaml")})})
    controller = task.controller
    if policy_blob is not None:
        controller = dataclasses.replace(controller, policy_path=_local_copy(policy_blob, ".pt"))
    task = dataclasses.replace(task, flight=flight, controller=controller)
    return run_episode_task(task)


def _drone_file(flight: Any) -> Path | None:
    """The drone model file the flight names by path (None: a shipped model, read on the worker)."""
    from lander_hil.config.drone import shipped_drone_names

    model = flight.drone.model
    if not model or model in shipped_drone_names():
        return None
    return Path(model)


def _portable(task: EpisodeTask) -> EpisodeTask:
    """The task with the firmware parameter set resolved to values (the set's file is read here)."""
    if task.firmware_params is None and task.flight.firmware_params:
        from lander_hil.sim.rig import resolve_firmware_params

        task = dataclasses.replace(task, firmware_params=dict(resolve_firmware_params(task.flight.firmware_params)))
    return task


class RayBackend:
    """Episodes as Ray tasks on the cluster this process is connected to (`cluster.connect`)."""

    def __init__(self, cpus: int, description: str, retries: int = DEFAULT_RETRIES) -> None:
        self.slots = max(1, int(cpus))
        self.description = description
        self.retries = int(retries)

    def run_unordered(self, tasks: list[EpisodeTask]) -> Iterator[tuple[int, dict[str, Any] | MissingEpisode]]:
        ray = require_ray()
        remote = ray.remote(fly_episode).options(num_cpus=1, max_retries=self.retries, retry_exceptions=False)
        flights: dict[int, Any] = {}
        blobs: dict[str, Any] = {}
        pending: dict[Any, int] = {}
        try:
            for index, task in enumerate(tasks):
                task = _portable(task)
                if id(task.flight) not in flights:
                    flights[id(task.flight)] = ray.put(task.flight)
                flight_ref = flights[id(task.flight)]
                policy_ref = drone_ref = None
                policy_path = getattr(task.controller, "policy_path", None)
                if policy_path:
                    policy_ref = _file_ref(ray, blobs, Path(policy_path))
                drone = _drone_file(task.flight)
                if drone is not None:
                    drone_ref = _file_ref(ray, blobs, drone)
                light = dataclasses.replace(task, flight=None, controller=dataclasses.replace(
                    task.controller, policy_path=None) if policy_path else task.controller)
                pending[remote.remote(light, flight_ref, policy_ref, drone_ref)] = index
            while pending:
                done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=WAIT_S, fetch_local=True)
                for ref in done:
                    index = pending.pop(ref)
                    try:
                        yield index, ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        yield index, MissingEpisode(tasks[index].scenario, tasks[index].trial, _reason(exc))
        finally:
            for ref in pending:            # interrupted: nothing left running on the cluster
                ray.cancel(ref, force=True)


def _file_ref(ray: Any, refs: dict[str, Any], path: Path) -> Any:
    """The object-store reference of a file's bytes, put once per job."""
    key = str(path.resolve())
    if key not in refs:
        refs[key] = ray.put(path.read_bytes())
    return refs[key]


def _reason(exc: BaseException) -> str:
    """One line on why a task has no result (the exception's class and first line)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
