"""The Pilot: mission, touchdown, motor cut and every safety decision, on plain sample sequences."""

import math

import pytest

from lander_hil.config.flight import load_flight, parse_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import Pilot
from lander_hil.types import MocapSample, Pose, Quat, Vec3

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
            from lander_hil.types import PositionSetpoint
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


def _fly_with_onboard_estimate(pilot, rig, lose_mocap_at_s, drift_mps=0.0, duration_s=30.0, dt=0.01):
    """Lockstep flight whose drone reports its own estimate (truth + a drift in z, as an IMU-only
    estimate drifts once extpose stops); the drone's mocap is gone from `lose_mocap_at_s` on.
    Returns the true height (m) at the motor cut."""
    cut_z = None
    while rig.t < duration_s and not pilot.state.finished:
        for s in rig.advance(dt):
            if not (s.body == "cf1" and rig.t >= lose_mocap_at_s):
                pilot.on_mocap(s)
        blind_s = max(rig.t - lose_mocap_at_s, 0.0)
        onboard = (rig.t, Vec3(rig.p[0], rig.p[1], rig.p[2] + drift_mps * blind_s), Vec3(*rig.v))
        pilot.on_telemetry(rig.t, battery_v=4.0, onboard=onboard)
        d = pilot.tick(rig.t)
        if d.stop_motors:
            if cut_z is None:
                cut_z = rig.p[2]
            rig.command_stop(rig.t)
        elif d.setpoint is not None:
            rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z)
    return cut_z


@pytest.mark.parametrize("height_m", [0.4, 1.0, 1.6, 2.3])
@pytest.mark.parametrize("drift_mps", [0.0, 0.03])
def test_mocap_lost_for_good_lands_on_the_onboard_estimate_and_cuts_on_the_ground(height_m, drift_mps):
    # over the floor, far from the pad: the mocap loses the drone 0.2 s into the flight at height_m
    pilot, rig = _pilot(), PointMassRig(drone=(2.0, 2.0, height_m))
    cut_z = _fly_with_onboard_estimate(pilot, rig, lose_mocap_at_s=0.2, drift_mps=drift_mps)
    kinds = _kinds(pilot)
    assert kinds.index("mocap_stale_hold") < kinds.index("mocap_stale_land") < kinds.index("mocap_lost")
    land = next(e for e in pilot.events if e.kind == "mocap_stale_land")
    cut = next(e for e in pilot.events if e.kind == "mocap_lost")
    assert cut_z is not None and cut_z < 0.03          # the motors stop on the ground, never in the air
    assert "onboard estimate says the drone is down" in cut.reason
    descent_s = land.data["from_position"][2] / pilot.safety.land_descent_speed_mps
    assert descent_s < cut.t - land.t < descent_s + pilot.safety.mocap_landing_margin_s
    assert pilot.state == MissionState.ABORTED and rig.stopped


def test_mocap_lost_without_an_onboard_estimate_cuts_when_the_descent_must_be_over():
    pilot, rig = _pilot(), PointMassRig(drone=(2.0, 2.0, 1.6))
    fly(pilot, rig, faults=_drop_drone(0.2, 100.0))
    land = next(e for e in pilot.events if e.kind == "mocap_stale_land")
    cut = next(e for e in pilot.events if e.kind == "mocap_lost")
    bound = land.data["from_position"][2] / pilot.safety.land_descent_speed_mps + pilot.safety.mocap_landing_margin_s
    assert cut.t - land.t == pytest.approx(bound, abs=0.02) and "is over by now" in cut.reason
    assert rig.p[2] < 0.03 and pilot.state == MissionState.ABORTED


def test_a_stuck_onboard_estimate_in_the_air_does_not_cut_the_motors():
    # the onboard estimate freezes in the air (a stale log block): only the time bound may cut
    pilot, rig = _pilot(), PointMassRig(drone=(2.0, 2.0, 1.2))
    frozen = (0.0, Vec3(2.0, 2.0, 1.2), Vec3(0.0, 0.0, 0.0))
    while rig.t < 30 and not pilot.state.finished:
        for s in rig.advance(0.01):
            if not (s.body == "cf1" and rig.t >= 0.2):
                pilot.on_mocap(s)
        pilot.on_telemetry(rig.t, battery_v=4.0, onboard=(rig.t,) + frozen[1:])
        d = pilot.tick(rig.t)
        if d.stop_motors:
            assert rig.p[2] < 0.03, f"motors cut at {rig.p[2]:.2f} m"
            rig.command_stop(rig.t)
        elif d.setpoint is not None:
            rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z)
    assert "is over by now" in next(e for e in pilot.events if e.kind == "mocap_lost").reason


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
    fly(pilot, rig)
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
            from lander_hil.types import PositionSetpoint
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


def test_battery_low_in_flight_lands():
    pilot, rig = _pilot(), PointMassRig()
    for _ in range(200):
        for s in rig.advance(0.01):
            pilot.on_mocap(s)
        pilot.on_telemetry(rig.t, battery_v=3.1)
        d = pilot.tick(rig.t)
        if d.setpoint:
            rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z)
    low = next(e for e in pilot.events if e.kind == "battery_low")
    assert low.t == pytest.approx(1.0, abs=0.02)          # safety.battery_low_for_s after the first reading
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


def test_a_safety_landing_that_is_never_confirmed_down_cuts_the_motors_at_its_time_bound():
    """A drone that stops following the descent while mocap still sees it (resting tilted on the
    pad's edge, caught on something) must not keep a safety landing going for ever (seen in a dry
    run: 114 s in landing_safe until the operator's Ctrl-C): motors off at landing_bound_s."""

    class StuckRig(PointMassRig):
        def command_position(self, t, x, y, z, yaw_deg=0.0):   # the drone no longer follows them
            pass

    pilot, rig = _pilot(), StuckRig(drone=(0.6, 0.0, 0.9))
    fly(pilot, rig, duration_s=1.0)
    pilot.request_land(rig.t, "operator test")
    started = rig.t
    fly(pilot, rig, duration_s=30.0)
    cut = next(e for e in pilot.events if e.kind == "motor_cut")
    assert "not confirmed down" in cut.reason
    assert cut.t - started == pytest.approx(pilot.landing_bound_s(), abs=0.05)
    assert pilot.state.finished and pilot.touchdown_where is None
