"""The Pilot: mission, touchdown, motor cut and every safety decision, on plain sample sequences."""

import math

import pytest

from lander_hil.config.flight import load_flight, parse_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import Pilot
from lander_hil.core.types import MocapSample, Pose, Quat, Vec3

from pointmass_drone import PointMassRig, fly


def _pilot(flight=None, controller=None, airborne=True):
    flight = flight or load_flight("spl")
    return Pilot(flight, controller or TrackerController(flight.controller.tracker), airborne_start=airborne)


def _kinds(pilot):
    return [e.kind for e in pilot.events]


def test_airborne_start_lands_on_a_static_pad_and_cuts_the_motors():
    pilot, rig = _pilot(), PointMassRig()
    decisions = fly(pilot, rig)
    assert pilot.state == MissionState.DONE and pilot.touchdown_where == "pad"
    assert decisions[-1].stop_motors and rig.stopped
    assert abs(rig.p[0] - rig.pad[0]) < 0.05 and abs(rig.p[1] - rig.pad[1]) < 0.05
    states = [e.data["new"] for e in pilot.events if e.kind == "state"]
    assert states == ["approach", "descend", "touchdown", "done"]


@pytest.mark.parametrize("pad_v", [(0.46, 0.0, 0.0), (-0.3, 0.3, 0.0)])
def test_lands_on_a_moving_pad(pad_v):
    pilot, rig = _pilot(), PointMassRig(pad_velocity=pad_v)
    fly(pilot, rig)
    assert pilot.touchdown_where == "pad", pilot.outcome
    cut = next(e for e in pilot.events if e.kind == "motor_cut")
    assert math.hypot(*cut.data["offset_m"]) < 0.1


def test_missing_the_pad_ends_on_the_floor_with_motors_cut():
    class Down:
        name = "tracker"

        def reset(self):
            pass

        def command(self, now, drone, pad):
            from lander_hil.core.types import PositionSetpoint
            return PositionSetpoint(drone.position.x, drone.position.y, -1.0)

    pilot, rig = _pilot(controller=Down()), PointMassRig(drone=(1.5, 1.5, 1.0))
    fly(pilot, rig)
    assert pilot.touchdown_where == "floor" and "missed" in pilot.outcome
    assert rig.stopped


def test_ground_start_waits_for_battery_and_mocap_rate_then_takes_off():
    pilot, rig = _pilot(airborne=False), PointMassRig(drone=(1.0, 0.0, 0.01))
    for _ in range(100):
        for s in rig.advance(0.01):
            pilot.on_mocap(s)
        assert pilot.tick(rig.t).setpoint is None          # no battery reading: no takeoff
    assert pilot.state == MissionState.PREFLIGHT
    pilot.on_telemetry(rig.t, battery_v=4.1)
    fly(pilot, rig)
    assert "takeoff" in [e.data.get("new") for e in pilot.events if e.kind == "state"]
    assert pilot.touchdown_where == "pad"


def test_never_takes_off_without_mocap():
    flight = load_flight("spl")
    pilot = _pilot(flight, airborne=False)
    pilot.on_telemetry(0.0, battery_v=4.1)
    t = 0.0
    while not pilot.state.finished and t < 30:
        t += 0.01
        d = pilot.tick(t)
        assert d.setpoint is None
    assert pilot.state == MissionState.ABORTED
    assert "cf1" in pilot.outcome or any("cf1" in e.reason for e in pilot.events)


def test_low_battery_blocks_takeoff():
    pilot, rig = _pilot(airborne=False), PointMassRig(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=3.5)
    fly(pilot, rig, duration_s=16.0)
    assert pilot.state == MissionState.ABORTED
    assert any("battery 3.50 V" in e.reason for e in pilot.events)


def _drop_drone(start, duration):
    def faults(t, samples):
        return [s for s in samples if not (s.body == "cf1" and start <= t < start + duration)]
    return faults


def test_short_mocap_dropout_holds_then_resumes():
    pilot, rig = _pilot(), PointMassRig()
    fly(pilot, rig, faults=_drop_drone(1.0, 0.3))
    kinds = _kinds(pilot)
    assert "mocap_stale_hold" in kinds and "mocap_stale_land" not in kinds
    assert pilot.touchdown_where == "pad"


def test_longer_dropout_lands_on_the_onboard_estimate():
    pilot, rig = _pilot(), PointMassRig(drone=(1.0, 1.0, 1.2))
    decisions = fly(pilot, rig, faults=_drop_drone(1.0, 1.5))
    assert "mocap_stale_land" in _kinds(pilot)
    land_sps = [d.setpoint for d in decisions if d.state == MissionState.LANDING_SAFE and d.setpoint]
    assert land_sps[-1].z < land_sps[0].z                       # descending
    assert pilot.touchdown_where in ("floor", "pad")


def test_mocap_lost_for_good_cuts_the_motors():
    pilot, rig = _pilot(), PointMassRig()
    fly(pilot, rig, faults=_drop_drone(1.0, 100.0))
    assert pilot.state == MissionState.ABORTED and rig.stopped
    cut_event = next(e for e in pilot.events if e.kind == "mocap_lost")
    assert cut_event.t == pytest.approx(1.0 + 3.0, abs=0.1)


def test_rejected_poses_are_logged_and_do_not_reach_the_controller():
    pilot, rig = _pilot(), PointMassRig()

    def nan_poses(t, samples):
        if 1.0 <= t < 1.05:
            return [MocapSample("cf1", Pose(t, Vec3(math.nan, 0, 1), Quat(0, 0, 0, 1)), t)]
        return samples
    fly(pilot, rig, faults=nan_poses)
    assert "pose_rejected" in _kinds(pilot) and pilot.touchdown_where == "pad"


class Exploding(TrackerController):
    def __init__(self, cfg, fail_after_s):
        super().__init__(cfg)
        self.fail_after_s = fail_after_s

    def command(self, now, drone, pad):
        if now > self.fail_after_s:
            raise ZeroDivisionError("boom")
        return super().command(now, drone, pad)


def test_controller_exception_holds_then_lands():
    flight = load_flight("spl")
    pilot = _pilot(flight, controller=Exploding(flight.controller.tracker, 1.0))
    rig = PointMassRig()
    decisions = fly(pilot, rig)
    ev = next(e for e in pilot.events if e.kind == "controller_fault")
    assert "ZeroDivisionError" in ev.reason
    land = next(e for e in pilot.events if e.kind == "fault_land")
    assert land.t - ev.t == pytest.approx(flight.safety.controller_fault_hold_s, abs=0.02)
    assert pilot.touchdown_at is not None and rig.stopped


def test_setpoints_are_clamped_to_the_volume_and_rate_limited():
    flight = parse_flight({"volume": {"min_m": [-1, -1, 0], "max_m": [1, 1, 1.6]},
                           "safety": {"max_setpoint_speed_mps": 1.0}})

    class FarAway:
        name = "tracker"

        def reset(self):
            pass

        def command(self, now, drone, pad):
            from lander_hil.core.types import PositionSetpoint
            return PositionSetpoint(50.0, 0.0, 9.0)
    pilot, rig = _pilot(flight, controller=FarAway()), PointMassRig(drone=(0.0, 0.5, 1.5))
    decisions = fly(pilot, rig, duration_s=3.0)
    sps = [d.setpoint for d in decisions if d.setpoint]
    assert max(s.x for s in sps) <= 1.0 and max(s.z for s in sps) <= 1.6
    steps = [math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) for a, b in zip(sps, sps[1:])]
    assert max(steps) <= 1.0 * 0.01 + 1e-9


def test_drone_outside_the_volume_lands():
    flight = parse_flight({"volume": {"min_m": [-1, -1, 0], "max_m": [1, 1, 2]}})
    pilot, rig = _pilot(flight), PointMassRig(drone=(1.2, 0.0, 1.2))
    fly(pilot, rig, duration_s=10.0)
    assert "outside_volume" in _kinds(pilot) and pilot.touchdown_at is not None


def test_battery_low_in_flight_lands_and_link_loss_is_recorded():
    pilot, rig = _pilot(), PointMassRig()
    for k in range(200):
        for s in rig.advance(0.01):
            pilot.on_mocap(s)
        pilot.on_telemetry(rig.t, battery_v=3.1, link_ok=k < 50)
        d = pilot.tick(rig.t)
        if d.setpoint:
            rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z)
    kinds = _kinds(pilot)
    assert "link_lost" in kinds and "battery_low" in kinds
    assert pilot.state == MissionState.LANDING_SAFE


def test_operator_landing_request_and_time_cap():
    pilot, rig = _pilot(), PointMassRig()
    fly(pilot, rig, duration_s=0.5)
    pilot.request_land(rig.t, "Ctrl-C")
    assert pilot.state == MissionState.LANDING_SAFE
    flight = parse_flight({"episode_s": 1.0})
    pilot2 = _pilot(flight)
    fly(pilot2, PointMassRig(pad_velocity=(0.4, 0.4, 0)), duration_s=3.0)
    assert "timeout" in _kinds(pilot2)
