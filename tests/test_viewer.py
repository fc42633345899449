"""rerun traces: what a flight logs to rerun is in the saved recording (never spawns a viewer)."""

from __future__ import annotations

from pathlib import Path

import pytest

from lander_hil.service.viewer import FlightViewer, event_level, read_recording


def test_recording_holds_scene_series_and_events(tmp_path: Path) -> None:
    rrd = tmp_path / "flight.rrd"
    v = FlightViewer(rrd_path=rrd, recording_name="test flight")
    v.scene(volume_min_m=(-2, -2, 0), volume_max_m=(2, 2, 2), pad_size_m=0.5)
    for i in range(100):
        t = i * 0.01
        v.pose(t, "drone", (0.01 * i, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
        v.pose(t, "pad", (0.0, 0.002 * i, 0.5), (0.0, 0.0, 0.0, 1.0))
        v.setpoint(t, 0.5, 0.0, 0.8, 0.0)
        v.vector(t, "observation", [0.1] * 15, "o")
        v.vector(t, "action", [0.0, -0.5, 1.0], "a")
        v.velocities(t, (1.0, 0.0, 0.0), (0.0, 0.2, 0.0))
        v.timing(t, latency_s=0.0004, period_s=0.01)
        v.telemetry(t, "pm.vbat", 4.0 - i * 0.001)
    v.event(0.5, "safety.hold", "mocap stale for 0.11 s")
    v.close()

    back = read_recording(rrd)
    texts = [r["TextLog:text"] for r in back["events"]]
    assert texts == ["safety.hold: mocap stale for 0.11 s"]
    assert back["events"][0]["TextLog:level"] == "WARN" and back["events"][0]["t"] == pytest.approx(0.5)
    battery = back["series/telemetry/pm.vbat"]
    assert len(battery) == 100 and battery[-1]["Scalars:scalars"] == pytest.approx(3.901)
    assert back["series/timing/latency_ms"][0]["Scalars:scalars"] == pytest.approx(0.4)
    obs = [r for r in back["series/observation"] if r["t"] is not None]
    assert len(obs) == 100 and obs[0]["Scalars:scalars"] == pytest.approx([0.1] * 15)
    names = [r for r in back["series/observation"] if r["t"] is None][0]["SeriesLines:names"]
    assert names[0] == "o0" and names[14] == "o14"
    assert back["series/action"][-1]["Scalars:scalars"] == [0.0, -0.5, 1.0]
    assert back["series/velocity/pad"][-1]["Scalars:scalars"] == pytest.approx([0.0, 0.2, 0.0])
    # the 3-D scene: the last drone pose is where the drone was, and a trajectory was drawn
    drone = back["world/drone"]
    assert drone[-1]["Transform3D:translation"] == pytest.approx([0.98, 0.0, 1.0], abs=0.03)
    assert back["world/trajectory/drone"]
    assert back["world/setpoint"][0]["Points3D:positions"] == pytest.approx([0.5, 0.0, 0.8])
    assert back["world/volume"][0]["t"] is None  # static
    assert back["world/events"][0]["Points3D:labels"] == "safety.hold"


def test_event_levels_follow_severity() -> None:
    assert event_level("safety.land") == "WARN"
    assert event_level("emergency_stop") == "CRITICAL"
    assert event_level("mission.takeoff") == "INFO"


def _synthetic_log(folder: Path, *, complete: bool = True) -> None:
    from lander_hil.service.flight_log import FlightLogWriter

    with FlightLogWriter(folder, {"flight": "spl", "controller": "tracker", "bodies": {"drone": "cf1", "pad": "pad"},
                                  "flight_config": {"pad": {"size_m": 0.5}}}, t0=0.0) as log:
        for i in range(200):
            t = i * 0.01
            log.write("mocap", t, body="cf1", x=0.5 - 0.0025 * i, y=0.0, z=1.0 - 0.0025 * i,
                      qx=0, qy=0, qz=0, qw=1, received_at=t)
            log.write("mocap", t, body="pad", x=0.0, y=0.0, z=0.5, qx=0, qy=0, qz=0, qw=1, received_at=t)
            log.write("setpoint", t, x=0.0, y=0.0, z=0.5, yaw=0.0, stop=0)
            log.write("estimate", t, drone_vx=-0.25, drone_vy=0.0, drone_vz=-0.25, pad_vx=0.0, pad_vy=0.0, pad_vz=0.0)
            log.write_vector("observation", t, "o", [0.0] * 15)
            log.write("timing", t, period_s=0.01, latency_s=0.0004, compute_s=0.0001, drone_age_s=0.001)
            log.write("telemetry", t, name="battery_v", value=4.1)
        log.event(1.9, "motor_cut", "touchdown on the pad: motors off")
        if complete:
            log.write_summary({"outcome": "landed on the pad"})


def test_replay_writes_a_recording_and_every_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from lander_hil.cli import main
    from lander_hil.commands.replay import PLOT_FILES

    _synthetic_log(tmp_path / "flights" / "one")
    rc = main(["replay", str(tmp_path / "flights"), "--plots", str(tmp_path / "plots")])
    assert rc == 0
    assert "landed on the pad" in capsys.readouterr().out
    back = read_recording(tmp_path / "flights" / "one" / "replay.rrd")
    assert [r["TextLog:text"] for r in back["events"]] == ["motor_cut: touchdown on the pad: motors off"]
    assert back["world/drone"][-1]["Transform3D:translation"] == pytest.approx([0.0025, 0.0, 0.5025], abs=0.02)
    assert len(back["series/telemetry/battery_v"]) == 200
    for name in PLOT_FILES:
        png = tmp_path / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_replay_of_a_crashed_log_says_so_and_of_nothing_is_an_error(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from lander_hil.cli import main

    _synthetic_log(tmp_path / "cut", complete=False)
    assert main(["replay", str(tmp_path / "cut"), "--no-plots"]) == 0
    assert "did not end normally" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "nowhere")]) == 2
    assert "no such flight log folder" in capsys.readouterr().err
