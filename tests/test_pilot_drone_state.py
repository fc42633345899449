"""The Pilot acts on the drone's own state: supervisor bits at preflight and in the air, and a
takeoff that never leaves the ground (point-mass drone, lockstep, fast)."""

from __future__ import annotations

import pytest

from lander_hil.config.flight import load_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import Pilot
from pointmass_drone import PointMassRig, fly

IDLE_ON_GROUND, FLYING_OK, LOCKED_AFTER_ESTOP = 0x020E, 0x021E, 0x024C


def _ground_pilot() -> Pilot:
    flight = load_flight("spl")
    return Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=False)


class MotorsDoNotLift(PointMassRig):
    """A drone whose motors cannot lift it (a broken propeller, a height controller without gain)."""

    def command_position(self, now, x, y, z, yaw_deg=0.0):  # noqa: ANN001, ANN201
        super().command_position(now, x, y, min(z, 0.01), yaw_deg)


def test_a_takeoff_that_never_leaves_the_ground_stops_the_motors():
    pilot, rig = _ground_pilot(), MotorsDoNotLift(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=4.1, supervisor_info=IDLE_ON_GROUND)
    decisions = fly(pilot, rig, duration_s=10.0)
    failed = next(e for e in pilot.events if e.kind == "takeoff_failed")
    assert failed.t - pilot.mission_start == pytest.approx(pilot.safety.liftoff_timeout_s, abs=0.02)
    assert failed.data["risen_m"] < pilot.safety.liftoff_height_m and "motors off" in failed.reason
    after = [d for d in decisions if d.events and failed in d.events][0]
    assert after.stop_motors and rig.stopped
    assert pilot.state is MissionState.ABORTED and pilot.outcome == "takeoff failed: never left the ground"


def test_a_normal_takeoff_is_not_aborted():
    pilot, rig = _ground_pilot(), PointMassRig(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=4.1, supervisor_info=IDLE_ON_GROUND)
    fly(pilot, rig)
    assert pilot.touchdown_where == "pad" and "takeoff_failed" not in [e.kind for e in pilot.events]


@pytest.mark.parametrize(("info", "says"), [(LOCKED_AFTER_ESTOP, "locked"), (0x0226, "tumbled"),
                                            (0x0284, "crash"), (FLYING_OK, "already flying")])
def test_preflight_refuses_a_drone_whose_supervisor_forbids_it_at_once(info: int, says: str):
    pilot, rig = _ground_pilot(), PointMassRig(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=4.1, supervisor_info=info)
    decisions = fly(pilot, rig, duration_s=5.0)
    assert all(d.setpoint is None for d in decisions)
    failed = next(e for e in pilot.events if e.kind == "preflight_failed")
    assert says in failed.reason and failed.data["stage"] == "drone_state"
    assert pilot.state is MissionState.ABORTED and rig.t < 1.0     # no waiting for a lock to clear


def test_a_drone_that_locks_itself_in_the_air_ends_the_flight_with_a_stop():
    pilot, rig = _ground_pilot(), PointMassRig(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=4.1, supervisor_info=IDLE_ON_GROUND)

    def lock_in_approach(t, samples):  # noqa: ANN001, ANN202
        if pilot.state is MissionState.APPROACH:
            pilot.on_telemetry(t, battery_v=4.1, supervisor_info=LOCKED_AFTER_ESTOP)
        return samples
    fly(pilot, rig, faults=lock_in_approach)
    locked = next(e for e in pilot.events if e.kind == "drone_locked")
    assert "locked" in locked.reason and rig.stopped
    assert [e.kind for e in pilot.events].count("drone_locked") == 1
    assert pilot.state is MissionState.ABORTED and pilot.touchdown_where is None


def test_a_drone_that_cannot_fly_yet_is_waited_for_then_flown():
    # after a landing or 30 s idle the firmware re-runs its own preflight: "cannot fly" for a moment
    pilot, rig = _ground_pilot(), PointMassRig(drone=(1.0, 0.0, 0.01))
    pilot.on_telemetry(0.0, battery_v=4.1, supervisor_info=0x0200)      # not armed, cannot fly

    def arms_after_a_second(t, samples):  # noqa: ANN001, ANN202
        if t >= 1.0:
            pilot.on_telemetry(t, battery_v=4.1, supervisor_info=IDLE_ON_GROUND)
        return samples
    fly(pilot, rig, faults=arms_after_a_second)
    assert pilot.mission_start is not None and pilot.mission_start >= 1.0
    assert pilot.touchdown_where == "pad"
