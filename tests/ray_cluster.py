"""A throw-away Ray cluster on loopback for the tests: `ray start --head --block` in a subprocess.

`--block` keeps the `ray start` process in the foreground; terminating it stops every process it
started (GCS, raylet, workers), so stopping the cluster never needs `ray stop` (which would stop
every Ray cluster on the machine).  Every port is picked free, so two test runs do not collide.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Longest wait (s) for the head to accept drivers; Ray's start-up is slow on a loaded 2-core machine.
START_TIMEOUT_S = 90.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _terminate_with_parent() -> None:
    """In the child before exec: SIGTERM it when the test process dies (a crashed or killed pytest
    leaves no cluster behind: `ray start --block` stops what it started on SIGTERM)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _descendants(pid: int) -> list[int]:
    """Every live process whose chain of parents reaches `pid`."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out = []
    for child in parents:
        p = child
        while p in parents and p > 1:
            p = parents[p]
            if p == pid:
                out.append(child)
                break
    return out


def process_title(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


class LocalRayCluster:
    """Head node with `num_cpus` CPUs on 127.0.0.1; `address` for `--ray`, `stop()` to end it."""

    def __init__(self, num_cpus: int = 2) -> None:
        self.stopped = False
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.temp_dir = tempfile.mkdtemp(prefix="lhray", dir="/tmp")   # short: Ray's unix sockets live here
        ray_bin = str(Path(sys.executable).with_name("ray"))
        cmd = [ray_bin, "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(self.port),
               "--num-cpus", str(num_cpus), "--include-dashboard", "false", "--disable-usage-stats",
               "--temp-dir", self.temp_dir,
               "--dashboard-agent-listen-port", str(_free_port()), "--metrics-export-port", str(_free_port()),
               "--runtime-env-agent-port", str(_free_port())]
        #: Token authentication as Ray does by default, with this cluster's own token: a driver needs
        #: these in its environment (`client_env`), and ~/.ray/auth_token is neither read nor written.
        self.client_env = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32),
                           "RAY_USAGE_STATS_ENABLED": "0"}
        env = dict(os.environ, **self.client_env)
        self.log = open(Path(self.temp_dir) / "ray-start.log", "w")
        self.proc = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, env=env,
                                     start_new_session=True, preexec_fn=_terminate_with_parent)
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        log = Path(self.temp_dir) / "ray-start.log"
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                tail = log.read_text(errors="replace")[-2000:]
                self.stop()
                raise RuntimeError(f"ray start exited with {self.proc.returncode}: {tail}")
            if "Ray runtime started" in log.read_text(errors="replace"):
                return
            time.sleep(0.2)
        tail = log.read_text(errors="replace")[-2000:]
        self.stop()
        raise RuntimeError(f"the Ray head did not start within {START_TIMEOUT_S:.0f} s: {tail}")

    def workers_running(self, task_name: str) -> list[int]:
        """PIDs of this cluster's worker processes running a task named `task_name` now."""
        return [p for p in _descendants(self.proc.pid) if process_title(p).startswith(f"ray::{task_name}")]

    def processes(self) -> list[int]:
        return _descendants(self.proc.pid) + ([self.proc.pid] if self.proc.poll() is None else [])

    def stop(self) -> None:
        """Terminate `ray start --block` (it stops what it started); kill what is left of ours."""
        if self.stopped:
            return
        self.stopped = True
        family = _descendants(self.proc.pid)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() for p in family):
            time.sleep(0.2)
        for p in family:                          # only processes this cluster started
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.log.close()
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def leftovers(self) -> list[str]:
        """Processes of this cluster still alive (after stop: there must be none)."""
        alive = []
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit() and self.temp_dir in process_title(int(entry.name)):
                alive.append(f"{entry.name} {process_title(int(entry.name))[:120]}")
        return alive
