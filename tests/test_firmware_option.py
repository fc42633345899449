"""`--firmware cffirmware` where the firmware's bindings are not built: a clear one-line error,
exit 2, before anything starts (the user is told how to build them)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(importlib.util.find_spec("cffirmware") is not None,
                                reason="cffirmware is importable here: the error path cannot be shown")


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "lander_hil", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("command", [
    ("eval", "--firmware", "cffirmware", "--trials", "1", "--scenarios", "spl"),
    ("fly", "--dry-run", "--controller", "tracker", "--flight", "spl", "--firmware", "cffirmware"),
])
def test_cffirmware_without_the_bindings_says_how_to_build_them(command, tmp_path):
    r = _run(*command, *(("--out", str(tmp_path / "eval")) if command[0] == "eval" else ()))
    assert r.returncode == 2, r.stderr
    assert "cffirmware" in r.stderr and "tools/build_cffirmware.sh" in r.stderr
    assert not (tmp_path / "eval").exists()  # nothing was started


def test_firmware_choice_needs_a_dry_run():
    r = _run("fly", "--controller", "tracker", "--flight", "spl", "--firmware", "cffirmware",
             "--mocap", "vrpn://127.0.0.1")
    assert r.returncode == 2
    assert "--dry-run" in r.stderr
