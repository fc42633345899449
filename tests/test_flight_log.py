"""The flight log: rows read back as written, and a SIGKILLed flight leaves a log up to the kill."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lander_hil.recording.flight_log import (FlightLogError, FlightLogWriter,
                                           read_flight_log)


def test_rows_events_and_summary_read_back(tmp_path: Path) -> None:
    t0 = 1000.0
    with FlightLogWriter(tmp_path / "log", {"flight": "spl"}, t0=t0) as log:
        log.write("mocap", t0 + 0.01, body="cf1", x=0.1, y=0.2, z=0.3, qx=0, qy=0, qz=0, qw=1,
                  received_at=0.011, source_time=None)
        log.write("setpoint", t0 + 0.02, x=1.0, y=2.0, z=0.5, yaw=0.0, stop=0)
        log.write_vector("observation", t0 + 0.02, "o", [0.5, -0.25, float("nan")])
        log.event(t0 + 0.03, "safety.hold", "mocap stale for 0.12 s", {"age_s": 0.12, "bad": float("inf")})
        log.write_summary({"landed": True, "precision_m": 0.02})
    back = read_flight_log(tmp_path / "log")
    assert back.complete
    assert back.meta["flight"] == "spl" and back.t0_monotonic_s == t0
    m = back.rows("mocap")[0]
    assert (m["body"], m["x"], m["qw"], m["t"], m["source_time"]) == ("cf1", 0.1, 1.0, 0.01, None)
    assert back.rows("setpoint")[0]["z"] == 0.5
    obs = back.rows("observation")[0]
    assert obs["o1"] == -0.25 and math.isnan(obs["o2"])
    assert back.events == [{"t": 0.03, "kind": "safety.hold", "reason": "mocap stale for 0.12 s",
                            "data": {"age_s": 0.12, "bad": None}}]
    assert back.summary == {"landed": True, "precision_m": 0.02}


def test_unknown_stream_or_column_is_refused(tmp_path: Path) -> None:
    with FlightLogWriter(tmp_path, {}, t0=0.0) as log:
        with pytest.raises(ValueError, match="unknown flight-log stream 'bogus'"):
            log.write("bogus", 1.0, a=1)
        log.write("setpoint", 1.0, x=1, y=2, z=3, yaw=0, stop=0)
        with pytest.raises(ValueError, match="unknown"):
            log.write("setpoint", 1.1, x=1, y=2, z=3, yaw=0, stop=0, speed=5)


def test_not_a_log_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FlightLogError, match="no meta.json"):
        read_flight_log(tmp_path)


_CHILD = """
import sys, time
from lander_hil.recording.flight_log import FlightLogWriter
log = FlightLogWriter(sys.argv[1], {"flight": "killed"})
print("ready", flush=True)
i = 0
while True:
    now = time.monotonic()
    log.write("setpoint", now, x=i * 0.001, y=0.0, z=1.0, yaw=0.0, stop=0)
    log.write("mocap", now, body="cf1", x=0, y=0, z=1, qx=0, qy=0, qz=0, qw=1, received_at=now - log.t0)
    if i % 50 == 0:
        log.event(now, "tick", f"row {i}")
    i += 1
    time.sleep(0.01)
"""


def test_sigkill_leaves_a_log_within_half_a_second_of_the_kill(tmp_path: Path) -> None:
    folder = tmp_path / "killed"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        time.sleep(1.5)
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=5)
    finally:
        if child.poll() is None:
            child.kill()
    back = read_flight_log(folder)
    assert not back.complete
    reach = back.t0_monotonic_s + back.last_t()
    assert killed_at - reach <= 0.5, f"log ends {killed_at - reach:.3f} s before the kill"
    assert len(back.rows("setpoint")) > 50
    assert back.event_kinds().count("tick") >= 2
    # every stream is readable to the end: no garbage row survives
    assert all(isinstance(r["t"], float) for r in back.rows("mocap"))
    json.loads((folder / "meta.json").read_text())
