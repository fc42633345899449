"""Running evaluation grids and training sweeps on a Ray cluster (optional: `pip install lander-hil[cluster]`).

What crosses the network to the cluster, and nothing else:

* the job's code: the `lander_hil` package with the shipped `flights/`, `firmware_params/` and
  `drones/` folders inside it (as in a wheel), staged into a small folder and sent as the job's
  Ray `runtime_env` `working_dir` (about 3 MB, cached by the cluster by content), so every worker
  runs exactly the driver's code,
  never a checkout (no .git, runs/, out/).  The heavy dependencies (torch, pybullet, filterpy,
  stable-baselines3, ray itself) must already be installed on every node, at the driver's versions
  (`pip install lander-hil[cluster,train]` on the cluster image).
* eval: each flight file's validated content (as data, once per scenario), its firmware
  parameter set as values, a drone file given by path (`--drone my.yaml`) and the policy file as
  bytes (once per job, through the object store);
* sweep: each trial's settings; the trials write their run folders straight into the sweep
  folder, which must be on storage that every node mounts (checked by each trial).

`address`: ``auto`` (a running cluster: RAY_ADDRESS or the one started on this machine with
``ray start``), ``local`` (start a one-machine cluster for this command), or a cluster's address
(``HOST:6379``, or ``ray://HOST:10001`` for Ray Client).
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

#: The exact Ray release the `cluster` extra pins (pyproject.toml); the hint names it.
RAY_VERSION = "2.60.0"
INSTALL_HINT = f"pip install 'lander-hil[cluster]' (Ray {RAY_VERSION})"
#: The package folder; the shipped data folders go inside it, as in a wheel (lander_hil/shipped.py).
PACKAGE_DIR = Path(__file__).resolve().parents[1]
#: Never shipped: byte-code caches.
SHIP_EXCLUDES = ["**/__pycache__", "**/*.pyc"]


class ClusterError(Exception):
    """Ray missing, or no cluster at the address: the message says what to do (exit 2)."""


def check_ray() -> None:
    """ClusterError saying how to install Ray when it is not installed; Ray is not imported (it reads
    its authentication settings from the environment when first imported, so that waits for
    `connect`, and a refused command stays fast)."""
    import importlib.util

    try:
        found = importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise ClusterError(f"Ray is not installed; install it with {INSTALL_HINT}")


def require_ray() -> Any:
    """The `ray` module, or ClusterError saying how to install it."""
    check_ray()
    try:
        import ray
    except ImportError:
        raise ClusterError(f"Ray is not installed; install it with {INSTALL_HINT}") from None
    return ray


@dataclass(frozen=True)
class ClusterInfo:
    """The cluster this command is connected to."""

    address: str          # as given (auto, local, HOST:PORT)
    cpus: int             # CPUs in the cluster when connected
    nodes: int

    @property
    def description(self) -> str:
        return f"Ray cluster {self.address} ({self.cpus} CPUs on {self.nodes} node{'s' if self.nodes != 1 else ''})"


def stage_job_code(into: Path) -> Path:
    """Copy the package into `into` (the job's working_dir) laid out as an installed wheel: the
    shipped data folders (flights, firmware_params, drones) as its subpackages, so the workers
    find them by name through lander_hil/shipped.py as an installed lander-hil does."""
    from lander_hil.shipped import SHIPPED_FOLDERS, shipped_folder

    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    package = into / PACKAGE_DIR.name
    shutil.copytree(PACKAGE_DIR, package, ignore=ignore)
    for name in SHIPPED_FOLDERS:
        source = Path(str(shipped_folder(name)))
        if source.is_dir() and not (package / name).exists():  # a checkout: its top-level folder
            shutil.copytree(source, package / name, ignore=ignore)
    return into


@contextmanager
def connect(address: str) -> Iterator[ClusterInfo]:
    """Connect this process to the cluster at `address` for the duration of the block.

    A `local` cluster is started for the block and stopped after it; a running cluster is only
    disconnected from (its other jobs go on).  Raises ClusterError with the reason."""
    ray = require_ray()
    if not address:
        raise ClusterError("--ray needs an address: auto, local, or HOST:PORT")
    with tempfile.TemporaryDirectory(prefix="lander-hil-job-") as tmp:
        runtime_env = {"working_dir": str(stage_job_code(Path(tmp))), "excludes": SHIP_EXCLUDES}
        kwargs: dict[str, Any] = {"runtime_env": runtime_env, "logging_level": logging.WARNING,
                                  "log_to_driver": True}
        if address == "local":
            kwargs.update(address="local", include_dashboard=False)
        else:
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            hint = (" (start one with `ray start --head`, or use --ray local)" if address == "auto" else "")
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ClusterError(f"cannot connect to the Ray cluster at {address!r}: {first}{hint}") from None
        try:
            resources = ray.cluster_resources()
            nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
            yield ClusterInfo(address, int(resources.get("CPU", 0)), nodes)
        finally:
            ray.shutdown()
