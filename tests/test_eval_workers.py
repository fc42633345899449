"""`lander-hil eval --workers N` survives a worker process killed mid-run (the --ray path has its own test)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

from lander_hil.cli import main

ARGS = ("--no-progress", "--scenarios", "spl,lmpl", "--trials", "2", "--seed", "9", "--plots", "0")
SAME = ("scenario", "trial", "episode_seed", "result", "pilot_outcome", "sim_time_s", "events")


def _pool_workers() -> list[int]:
    """This process's spawned multiprocessing workers."""
    me = os.getpid()
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == me and b"spawn_main" in cmd:
            pids.append(int(entry.name))
    return pids


def test_a_worker_killed_mid_run_is_replaced_and_the_results_are_complete(tmp_path, caplog):
    assert main(["eval", *ARGS, "--out", str(tmp_path / "ref")]) == 0          # in this process
    reference = json.loads((tmp_path / "ref" / "results.json").read_text())
    rc: list[int] = []
    runner = threading.Thread(target=lambda: rc.append(
        main(["eval", *ARGS, "--workers", "2", "--out", str(tmp_path / "pool")])))
    runner.start()
    killed = None
    deadline = time.monotonic() + 120
    while runner.is_alive() and killed is None and time.monotonic() < deadline:
        workers = _pool_workers()
        if len(workers) == 2:
            time.sleep(0.5)                    # both started: let them get into their episodes
            os.kill(workers[0], signal.SIGKILL)
            killed = workers[0]
        time.sleep(0.01)
    runner.join(timeout=240)
    assert not runner.is_alive(), "eval --workers 2 hung after a worker was killed"
    assert killed is not None and rc == [0]
    assert "a worker process died: running its" in caplog.text      # the lost episodes ran again
    doc = json.loads((tmp_path / "pool" / "results.json").read_text())
    assert doc["meta"]["missing"] == []
    assert [{k: e[k] for k in SAME} for e in doc["episodes"]] == [{k: e[k] for k in SAME}
                                                                  for e in reference["episodes"]]
