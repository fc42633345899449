"""What the commands print, as a user at a terminal (or a log file) sees it: subprocesses."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "lander_hil", *args], capture_output=True, text=True,
                          env=env, timeout=timeout, cwd=REPO)


def test_version() -> None:
    from lander_hil import __version__

    done = _cli("--version")
    assert done.returncode == 0 and done.stdout.strip().startswith(f"lander-hil {__version__}")


def test_simulated_mocap_says_why_the_drone_falls_and_pybullet_stays_quiet() -> None:
    done = _cli("mocap", "sim://lmpl", "--duration", "0.6")
    assert done.returncode == 0, done.stderr
    out = done.stdout + done.stderr
    assert "no controller flies its drone" in out and "falls to the floor" in out
    assert "pybullet build time" not in out


def test_params_dump_against_a_silent_uri_is_one_line() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:   # a port nobody answers on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    done = _cli("params", "dump", "--uri", f"udp://127.0.0.1:{port}", "--timeout", "2")
    assert done.returncode == 1
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("lander-hil params: cannot connect to udp://127.0.0.1:")
    assert "Traceback" not in done.stderr and "INFO" not in done.stderr
