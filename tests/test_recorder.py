"""The Recorder: one record call reaches the flight log and the rerun recording, and `lander-hil
replay` rebuilds the same rerun series from the log through the same calls."""

from __future__ import annotations

from pathlib import Path

import pytest

from lander_hil.core.estimator import BodyEstimate
from lander_hil.core.events import Decision, Event, MissionState
from lander_hil.types import PositionSetpoint, Vec3
from lander_hil.recording.flight_log import FlightLogWriter, read_flight_log
from lander_hil.recording.recorder import FlightLogSink, Recorder, RerunSink
from lander_hil.recording.replay import replay_log
from lander_hil.recording.viewer import FlightViewer, read_recording


class _Timing:
    """The TimingMonitor's per-tick figures (service/timing.py TickTiming's fields the recorder reads)."""

    def __init__(self, i: int) -> None:
        self.period_s = 0.01
        self.latency_s = 0.0004 + 1e-6 * i
        self.compute_s = 0.0001
        self.ages_s = {"cf1": 0.002, "pad": 0.003}


def _estimate(t: float, x: float, z: float, vx: float) -> BodyEstimate:
    return BodyEstimate(t=t, position=Vec3(x, 0.0, z), velocity=Vec3(vx, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0),
                        angular_velocity=Vec3(0.0, 0.0, 0.0), sample_t=t)


def _fly_recorded(folder: Path, t0: float) -> Recorder:
    """200 ticks of a descent recorded as the service does: mocap, events, the tick, telemetry."""
    writer = FlightLogWriter(folder, {"flight": "spl", "controller": "tracker",
                                      "bodies": {"drone": "cf1", "pad": "pad"},
                                      "flight_config": {"pad": {"size_m": 0.5}}}, t0=t0)
    rec = Recorder(t0=t0)
    rec.add(FlightLogSink(writer))
    rec.add(RerunSink(FlightViewer(rrd_path=folder / "flight.rrd", recording_name="live"), t0=t0,
                      drone_body="cf1", watch=False))
    rec.scene((-2, -2, 0), (2, 2, 2), 0.5)
    for i in range(200):
        now = t0 + i * 0.01
        x, z = 0.5 - 0.0025 * i, 1.0 - 0.0025 * i
        rec.mocap(now, "cf1", (x, 0.0, z), (0.0, 0.0, 0.0, 1.0), now - 0.001, None)
        rec.mocap(now, "pad", (0.0, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0), now - 0.001, None)
        events = [Event(now, "state", "approach -> descend: above the pad")] if i == 50 else []
        for ev in events:
            rec.event(ev.t, ev.kind, ev.reason, ev.data)
        decision = Decision(PositionSetpoint(0.0, 0.0, 0.5, 0.1), False, events, MissionState.DESCEND)
        rec.tick(now, decision, _estimate(now, x, z, -0.25), _estimate(now, 0.0, 0.5, 0.0), None, _Timing(i),
                 "cf1", "pad")
        rec.telemetry_values(now, {"battery_v": 4.1 - 0.001 * i})
    return rec


def _series(rows: list[dict]) -> list[float]:
    """A series' time-stamped values, flattened: t, value(s), t, value(s) ..."""
    flat: list[float] = []
    for r in rows:
        if r["t"] is not None and r.get("Scalars:scalars") is not None:
            v = r["Scalars:scalars"]
            flat += [r["t"], *(v if isinstance(v, list) else [v])]
    return flat


def test_one_record_reaches_the_log_and_rerun_and_replay_rebuilds_the_same_series(tmp_path: Path) -> None:
    rec = _fly_recorded(tmp_path / "log", t0=1000.0)
    rec.close()
    assert rec.switched_off == {} and rec.errors == 0

    log = read_flight_log(tmp_path / "log")
    assert len(log.rows("mocap")) == 400 and len(log.rows("setpoint")) == 200
    assert log.rows("setpoint")[0]["yaw"] == pytest.approx(0.1)
    assert log.rows("estimate")[0]["state"] == "descend" and log.rows("estimate")[0]["drone_vx"] == -0.25
    assert [e["kind"] for e in log.events] == ["state"] and log.events[0]["t"] == pytest.approx(0.5)
    # telemetry: when it changes, at most every 0.1 s
    assert len(log.rows("telemetry")) == 20

    replayed = Recorder([RerunSink(FlightViewer(rrd_path=tmp_path / "replay.rrd", recording_name="replay"),
                                   t0=0.0, drone_body="cf1", watch=False)])
    replay_log(log, replayed)
    replayed.close()
    live, back = read_recording(tmp_path / "log" / "flight.rrd"), read_recording(tmp_path / "replay.rrd")
    compared = [e for e in live if e.startswith(("series/position", "series/velocity", "series/observation",
                                                  "series/telemetry", "series/distance"))]
    assert len(compared) >= 12
    for entity in compared:
        assert _series(back[entity]) == pytest.approx(_series(live[entity])), entity
    assert _series(back["series/timing/latency_ms"]) == pytest.approx(_series(live["series/timing/latency_ms"]))
    assert [r["TextLog:text"] for r in back["events"]] == [r["TextLog:text"] for r in live["events"]]
    def poses(rows: list[dict]) -> list[float]:
        return [c for r in rows if r.get("Transform3D:translation") for c in [r["t"], *r["Transform3D:translation"]]]

    assert len(poses(live["world/drone"])) > 100
    assert poses(back["world/drone"]) == pytest.approx(poses(live["world/drone"]))


class _DiskFullViewer(FlightViewer):
    """A rerun recording whose disk fills up after the first pose (what rerun raises then)."""

    def pose(self, t, which, position, orientation):  # noqa: ANN001, ANN201
        if t > 0.5:
            raise RuntimeError("Failed to encode LogMsg: Failed to write: No space left on device (os error 28)")
        super().pose(t, which, position, orientation)


def test_a_failing_rerun_sink_is_switched_off_and_said_in_the_log_which_goes_on(tmp_path: Path) -> None:
    said: list[str] = []
    writer = FlightLogWriter(tmp_path / "log", {"flight": "spl"}, t0=0.0)
    rec = Recorder([FlightLogSink(writer)], t0=0.0, clock=lambda: 1.0, warn=said.append)
    sink = rec.add(RerunSink(_DiskFullViewer(rrd_path=tmp_path / "flight.rrd", recording_name="live"), t0=0.0,
                             drone_body="cf1", watch=False))
    for t in (0.5, 0.6, 0.7):
        rec.mocap(t, "cf1", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    rec.close()
    assert sink not in rec.sinks and rec.failed_parts() == ["flight.rrd"]
    assert len(said) == 1 and "rerun recording" in said[0] and "No space left on device" in said[0]
    log = read_flight_log(tmp_path / "log")
    assert len(log.rows("mocap")) == 3          # the flight log went on
    assert [e["kind"] for e in log.events] == ["viewer_failed"] and log.events[0]["t"] == pytest.approx(1.0)
    assert "No space left on device" in log.events[0]["data"]["reason"]


class _RecordingPolicy:
    """A learned policy stand-in with an 8-frame, offset-observing input (format 4): it remembers
    what it was given and answers a smooth function of it."""

    def __init__(self) -> None:
        from types import SimpleNamespace

        from lander_hil.core.observation import policy_input_layout

        self.metadata = SimpleNamespace(action_scale_m=0.5, control_rate_hz=25.0, action_filter_tau_s=0.15,
                                        observation_layout=list(policy_input_layout(True, 8)))
        self.calls: list = []

    def act(self, obs):  # noqa: ANN001, ANN201
        import numpy as np

        self.calls.append(np.array(obs))
        return np.tanh(np.array([obs[15] - obs[9], obs[16] + 0.3 * obs[22], -0.2 + obs[17]]))


def test_a_history_policys_whole_input_is_logged_once_a_decision_under_its_layout_names(tmp_path: Path) -> None:
    """policy_input.csv: the 144 entries the policy was given, a row per decision (25 Hz, not the
    100 Hz tick), columns named by the policy's layout, so its actions can be recomputed offline."""
    import numpy as np

    from lander_hil.core.controllers import PolicyController
    from lander_hil.core.estimator import DroneEstimate, PadEstimate

    policy = _RecordingPolicy()
    controller = PolicyController(policy)
    writer = FlightLogWriter(tmp_path / "log", {"flight": "spl", "controller": "policy"}, t0=0.0)
    rec = Recorder(t0=0.0)
    rec.add(FlightLogSink(writer))
    still, q = Vec3(0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    for i in range(100):                                   # 1 s of 100 Hz ticks
        now = i * 0.01
        drone_at = Vec3(0.4 - 0.002 * i, 0.1, 1.0 - 0.004 * i)
        drone = DroneEstimate(now, drone_at, q, Vec3(-0.2, 0.0, -0.4), still, now, True, drone_at)
        pad = PadEstimate(now, Vec3(0.0, 0.0, 0.5), q, Vec3(0.1, 0.0, 0.0), still, now, True, Vec3(0.0, 0.0, 0.5))
        sp = controller.command(now, drone, pad)
        rec.tick(now, Decision(sp, False, [], MissionState.DESCEND), drone, pad, controller, _Timing(i), "cf1", "pad")
    rec.close()
    rows = read_flight_log(tmp_path / "log").rows("policy_input")
    assert len(policy.calls) == 25 and len(rows) == 25
    assert list(rows[0])[1:] == list(controller.input_layout) and len(controller.input_layout) == 144
    assert "offset_x" in rows[0] and "vx@t-7" in rows[0]
    for row, given in zip(rows, policy.calls):
        logged = np.array([row[name] for name in controller.input_layout])
        assert logged == pytest.approx(given, abs=1e-6)
        assert np.allclose(policy.act(logged), policy.act(given), atol=1e-6)   # recomputable offline
    assert [r["t"] for r in rows] == pytest.approx([0.04 * k for k in range(25)])
