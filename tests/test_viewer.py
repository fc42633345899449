"""rerun traces: what a flight logs to rerun is in the saved recording (never spawns a viewer)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lander_hil.core.observation import OBSERVATION_COLUMNS, OBSERVATION_GROUPS, OBSERVATION_LAYOUT
from lander_hil.recording.viewer import (EVENT_LEVELS, FlightViewer, _rerun_cli, event_level, read_recording,
                                       recording_view_names)


def test_recording_holds_scene_series_and_events(tmp_path: Path) -> None:
    rrd = tmp_path / "flight.rrd"
    v = FlightViewer(rrd_path=rrd, recording_name="test flight")
    v.scene(volume_min_m=(-2, -2, 0), volume_max_m=(2, 2, 2), pad_size_m=0.5)
    for i in range(100):
        t = i * 0.01
        v.pose(t, "pad", (0.0, 0.002 * i, 0.5), (0.0, 0.0, 0.0, 1.0))
        v.pose(t, "drone", (0.01 * i, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
        v.setpoint(t, 0.5, 0.0, 0.8, 0.0)
        v.observation(t, [0.1 * (k // 3) for k in range(15)])
        v.action(t, [0.0, -0.5, 1.0])
        v.velocities(t, (1.0, 0.0, 0.0), (0.0, 0.2, 0.0))
        v.timing(t, latency_s=0.0004, period_s=0.01)
        v.telemetry(t, "pm.vbat", 4.0 - i * 0.001)
        v.telemetry(t, "drone_time_ms", 1000.0 + 10 * i)
        v.telemetry(t, "attitude_deg.x", 2.0)
    v.event(0.5, "mocap_stale_hold", "no drone pose for 0.11 s: holding position")
    v.event(0.6, "state", "approach -> descend: above the pad")
    v.close()

    back = read_recording(rrd)
    texts = [r["TextLog:text"] for r in back["events"]]
    assert texts == ["mocap_stale_hold: no drone pose for 0.11 s: holding position",
                     "state: approach -> descend: above the pad"]
    assert [r["TextLog:level"] for r in back["events"]] == ["WARN", "INFO"]
    assert back["events"][0]["t"] == pytest.approx(0.5)
    # one unit per panel: battery in volts, attitude in degrees, the firmware clock not plotted
    battery = back["series/telemetry/battery/pm.vbat"]
    assert len(battery) == 100 and battery[-1]["Scalars:scalars"] == pytest.approx(3.901)
    assert back["series/telemetry/attitude/attitude_deg.x"]
    assert not [e for e in back if "drone_time_ms" in e]
    assert back["series/timing/latency_ms"][0]["Scalars:scalars"] == pytest.approx(0.4)
    # the observation: one entity per paper component, entries named after the layout
    for g, (key, _title) in enumerate(OBSERVATION_GROUPS):
        rows = back[f"series/observation/{key}"]
        data = [r for r in rows if r["t"] is not None]
        assert len(data) == 100 and data[0]["Scalars:scalars"] == pytest.approx([0.1 * g] * 3)
        names = [r for r in rows if r["t"] is None][0]["SeriesLines:names"]
        assert names == list(OBSERVATION_LAYOUT[3 * g:3 * g + 3])
    assert [r for r in back["series/observation/attitude"] if r["t"] is None][0]["SeriesLines:names"] \
        == ["roll", "pitch", "yaw"]
    assert back["series/action"][-1]["Scalars:scalars"] == [0.0, -0.5, 1.0]
    # whose velocity: the names say drone or pad
    pad_v = back["series/velocity/pad"]
    assert pad_v[-1]["Scalars:scalars"] == pytest.approx([0.0, 0.2, 0.0])
    assert [r for r in pad_v if r["t"] is None][0]["SeriesLines:names"] == ["pad vx", "pad vy", "pad vz"]
    # the landing: horizontal drone-to-pad distance, height above the pad, position against setpoint
    dist = [r for r in back["series/distance/horizontal"] if r["t"] is not None]
    assert dist[-1]["Scalars:scalars"] == pytest.approx(math.hypot(0.99, 0.198), abs=1e-6)
    height = [r for r in back["series/distance/height"] if r["t"] is not None]
    assert height[-1]["Scalars:scalars"] == pytest.approx(0.5)
    assert [r for r in back["series/position/x/setpoint"] if r["t"] is not None][-1]["Scalars:scalars"] == 0.5
    assert [r for r in back["series/position/x/drone"] if r["t"] is not None][-1]["Scalars:scalars"] \
        == pytest.approx(0.99)
    # the 3-D scene: the last drone pose is where the drone was, and a trajectory was drawn
    drone = back["world/drone"]
    assert drone[-1]["Transform3D:translation"] == pytest.approx([0.98, 0.0, 1.0], abs=0.03)
    assert back["world/trajectory/drone"]
    assert back["world/setpoint"][0]["Points3D:positions"] == pytest.approx([0.5, 0.0, 0.8])
    assert back["world/volume"][0]["t"] is None  # static
    # event markers say what happened (the state change, not just "state") and stay on screen
    labels = back["world/events"][-1]["Points3D:labels"]
    assert labels[0].startswith("mocap_stale_hold: no drone pose") and labels[1] == "approach -> descend"


def test_recording_is_finished_and_verifies_without_warnings(tmp_path: Path) -> None:
    """A flight's .rrd passes `rerun rrd verify`, and writing it prints nothing (no FileSink warning)."""
    rrd = tmp_path / "flight.rrd"
    script = (
        "import sys\n"
        "from lander_hil.recording.viewer import FlightViewer\n"
        "v = FlightViewer(rrd_path=sys.argv[1])\n"
        "v.scene(volume_min_m=(-2, -2, 0), volume_max_m=(2, 2, 2), pad_size_m=0.5)\n"
        "for i in range(300):\n"
        "    v.pose(i * 0.01, 'drone', (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))\n"
        "    v.observation(i * 0.01, [0.0] * 15)\n"
        "v.event(1.0, 'link_up', 'connected')\n"
        "v.close()\n")
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "NO_COLOR")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    done = subprocess.run([sys.executable, "-c", script, str(rrd)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == "" and done.stdout == ""
    verify = subprocess.run([*_rerun_cli(), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert [r["TextLog:text"] for r in read_recording(rrd)["events"]] == ["link_up: connected"]


def test_layout_has_a_panel_for_what_was_recorded_and_none_empty(tmp_path: Path) -> None:
    def record(path: Path, with_action: bool) -> set[str]:
        v = FlightViewer(rrd_path=path)
        v.scene(volume_min_m=(-2, -2, 0), volume_max_m=(2, 2, 2), pad_size_m=0.5)
        for i in range(10):
            v.pose(i * 0.01, "drone", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
            v.telemetry(i * 0.01, "battery_v", 4.0)
            if with_action:
                v.action(i * 0.01, [0.1, 0.2, 0.3])
        v.close()
        return recording_view_names(path)

    tracker = record(tmp_path / "tracker.rrd", with_action=False)
    policy = record(tmp_path / "policy.rrd", with_action=True)
    assert "policy action (normalised)" not in tracker and "policy action (normalised)" in policy
    for views in (tracker, policy):
        assert {"drone to pad (m)", "x (m): drone, pad, setpoint", "events", "battery (V)"} <= views
        assert {f"observation: {title} (normalised)" for _key, title in OBSERVATION_GROUPS} <= views
        assert "onboard attitude (deg)" not in views      # no attitude telemetry: no panel


def test_event_levels_are_decided_per_kind() -> None:
    assert event_level("link_up") == "INFO"          # connecting is good news
    assert event_level("link_restored") == "INFO"
    assert event_level("link_lost") == "ERROR"
    assert event_level("mocap_stale_hold") == "WARN"
    assert event_level("operator_land") == "WARN"
    assert event_level("preflight_failed") == "ERROR"
    assert event_level("emergency_stop") == "CRITICAL"
    assert event_level("state") == "INFO"
    assert event_level("motor_cut", "touchdown on the pad: motors off") == "INFO"
    assert event_level("motor_cut", "touchdown on the floor: motors off") == "WARN"
    assert event_level("something_new") == "WARN"     # an unclassified kind is worth a look
    assert event_level("illegal_transition") == "ERROR"          # a bug of ours, said loudly
    assert event_level("emergency_stop_unconfirmed") == "CRITICAL"
    assert event_level("assurance_handover") == "WARN"
    assert set(EVENT_LEVELS.values()) <= {"INFO", "WARN", "ERROR", "CRITICAL"}


def test_every_event_kind_the_pilot_and_the_shell_emit_has_a_level() -> None:
    """A kind emitted in the code but missing from EVENT_LEVELS would show at the catch-all level."""
    import re

    root = Path(__file__).resolve().parents[1] / "lander_hil"
    emitted: set[str] = set()
    for path in (root / "core" / "pilot.py", root / "core" / "assurance.py", root / "service" / "flight.py",
                 root / "service" / "flight_setup.py"):
        text = path.read_text(encoding="utf-8")
        emitted |= set(re.findall(r"(?:_emit|_event|_noisy)\(\s*[a-z_.()]+,\s*\"([a-z_]+)\"", text))
        emitted |= set(re.findall(r'^[A-Z_]+_EVENT = "([a-z_]+)"', text, flags=re.M))
    assert {"takeoff_failed", "illegal_transition", "assurance_handover", "drone_refused"} <= emitted
    assert sorted(k for k in emitted if k not in EVENT_LEVELS and k != "motor_cut") == []


def _synthetic_log(folder: Path, *, complete: bool = True) -> None:
    from lander_hil.recording.flight_log import FlightLogWriter

    with FlightLogWriter(folder, {"flight": "spl", "controller": "tracker", "bodies": {"drone": "cf1", "pad": "pad"},
                                  "flight_config": {"pad": {"size_m": 0.5}}}, t0=0.0) as log:
        for i in range(200):
            t = i * 0.01
            log.write("mocap", t, body="cf1", x=0.5 - 0.0025 * i, y=0.0, z=1.0 - 0.0025 * i,
                      qx=0, qy=0, qz=0, qw=1, received_at=t)
            log.write("mocap", t, body="pad", x=0.0, y=0.0, z=0.5, qx=0, qy=0, qz=0, qw=1, received_at=t)
            log.write("setpoint", t, x=0.0, y=0.0, z=0.5, yaw=0.0, stop=0)
            log.write("estimate", t, drone_vx=-0.25, drone_vy=0.0, drone_vz=-0.25, pad_vx=0.0, pad_vy=0.0, pad_vz=0.0)
            log.write_observation(t, [0.0] * 15)
            log.write("timing", t, period_s=0.01, latency_s=0.0004, compute_s=0.0001, drone_age_s=0.001)
            log.write("telemetry", t, name="battery_v", value=4.1)
        log.event(1.9, "motor_cut", "touchdown on the pad: motors off")
        if complete:
            log.write_summary({"outcome": "landed on the pad"})


def test_replay_writes_a_recording_and_every_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lander_hil.cli import main
    from lander_hil.recording.plots import OPTIONAL_PLOTS, PLOT_FILES

    _synthetic_log(tmp_path / "flights" / "one")
    before = sorted(p.name for p in (tmp_path / "flights" / "one").iterdir())
    rc = main(["replay", str(tmp_path / "flights"), "--plots", str(tmp_path / "plots")])
    assert rc == 0
    assert "landed on the pad" in capsys.readouterr().out
    # with --plots DIR the log folder is left as it was: the recording goes next to the plots
    assert sorted(p.name for p in (tmp_path / "flights" / "one").iterdir()) == before
    back = read_recording(tmp_path / "plots" / "replay.rrd")
    assert [r["TextLog:text"] for r in back["events"]] == ["motor_cut: touchdown on the pad: motors off"]
    assert back["events"][0]["TextLog:level"] == "INFO"
    assert back["world/drone"][-1]["Transform3D:translation"] == pytest.approx([0.0025, 0.0, 0.5025], abs=0.02)
    assert len(back["series/telemetry/battery/battery_v"]) == 200
    assert len([r for r in back["series/observation/relative_velocity"] if r["t"] is not None]) == 200
    for name in PLOT_FILES:
        png = tmp_path / "plots" / name
        if name in OPTIONAL_PLOTS:
            assert not png.exists(), f"{name}: the tracker has no actions, so no empty plot"
        else:
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    header = (tmp_path / "flights" / "one" / "observation.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", *OBSERVATION_COLUMNS]


def test_replay_overlays_several_flights_in_one_recording(tmp_path: Path) -> None:
    from lander_hil.cli import main

    _synthetic_log(tmp_path / "a")
    _synthetic_log(tmp_path / "b")
    assert main(["replay", str(tmp_path / "a"), str(tmp_path / "b"), "--rrd", str(tmp_path / "both.rrd"),
                 "--no-plots"]) == 0
    back = read_recording(tmp_path / "both.rrd")
    for name in ("a", "b"):
        assert back[f"world/flights/{name}/drone"] and back[f"world/flights/{name}/pad"]
        assert back[f"world/flights/{name}/touchdown"][0]["Points3D:labels"] == name
    assert not (tmp_path / "a" / "replay.rrd").exists()


def test_replay_of_a_crashed_log_says_so_and_of_nothing_is_an_error(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from lander_hil.cli import main

    _synthetic_log(tmp_path / "cut", complete=False)
    assert main(["replay", str(tmp_path / "cut"), "--no-plots"]) == 0
    assert "did not end normally" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "nowhere")]) == 2
    assert "no such flight log folder" in capsys.readouterr().err


def _free_port_pair() -> int:
    import socket

    for _ in range(50):
        with socket.socket() as a:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
        if port < 65000:
            with socket.socket() as b:
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
            return port
    raise RuntimeError("no free pair of ports")


def test_replay_serves_the_web_viewer_until_ctrl_c(tmp_path: Path) -> None:
    """`replay --serve-web PORT`: a headless machine shows the flight in a browser; Ctrl-C ends it."""
    import signal
    import time
    import urllib.request

    _synthetic_log(tmp_path / "one")
    port = _free_port_pair()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "lander_hil", "replay", str(tmp_path / "one"), "--no-plots",
                             "--rrd", str(tmp_path / "web.rrd"), "--serve-web", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = []
        deadline = time.monotonic() + 60
        assert proc.stdout is not None
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "serving rerun's web viewer at" in line or not line:
                break
        assert f"http://localhost:{port}/" in lines[-1], "".join(lines)
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
        assert "rerun" in page.lower()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "stopped serving" in out, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    verify = subprocess.run([*_rerun_cli(), "rrd", "verify", str(tmp_path / "web.rrd")], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr
