"""How a flight ends, decided by the Pilot: a lost radio link, the operator's emergency stop, an
operator's landing request; `Pilot.outcome` is the one final outcome the shell reports."""

import pytest

from lander_hil.config.flight import load_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.firmware.supervisor import SUP_CAN_FLY, SUP_LOCKED
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import ESTOP_RECORD_S, ESTOP_RESEND_S, Pilot

from pointmass_drone import PointMassRig, fly

DT_S = 0.01


def _flying_pilot(seconds: float = 1.0) -> tuple[Pilot, PointMassRig]:
    flight = load_flight("spl")
    pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=True)
    rig = PointMassRig()
    fly(pilot, rig, duration_s=seconds)
    assert pilot.state in (MissionState.APPROACH, MissionState.DESCEND)
    return pilot, rig


def _step(pilot: Pilot, rig: PointMassRig, **telemetry: object):
    for s in rig.advance(DT_S):
        pilot.on_mocap(s)
    if telemetry:
        pilot.on_telemetry(rig.t, **telemetry)
    d = pilot.tick(rig.t)
    if d.stop_motors:
        rig.command_stop(rig.t)
    elif d.setpoint is not None:
        rig.command_position(rig.t, d.setpoint.x, d.setpoint.y, d.setpoint.z)
    return d


def test_a_lost_link_in_the_air_ends_the_flight_in_the_pilot():
    pilot, rig = _flying_pilot()
    d = _step(pilot, rig, link_ok=False)
    assert pilot.state is MissionState.ABORTED and pilot.state.finished
    assert pilot.outcome == "radio link lost"
    kinds = [e.kind for e in d.events]
    assert kinds.index("link_lost") < kinds.index("flight_ended")
    ended = next(e for e in d.events if e.kind == "flight_ended")
    assert "firmware watchdog" in ended.reason
    assert d.setpoint is None and not d.emergency_stop
    # the link coming back does not restart a finished flight
    _step(pilot, rig, link_ok=True)
    assert pilot.state is MissionState.ABORTED and pilot.outcome == "radio link lost"


def test_emergency_stop_is_sent_every_tick_for_its_resend_time_then_recorded_unconfirmed():
    pilot, rig = _flying_pilot()
    at = rig.t
    pilot.emergency_stop(at, "second SIGINT: emergency stop")
    assert pilot.state is MissionState.EMERGENCY_STOP and not pilot.state.finished
    decisions = []
    while not pilot.state.finished and rig.t < at + 5.0:
        decisions.append(_step(pilot, rig))
    sent = [d for d in decisions if d.emergency_stop]
    assert all(d.setpoint is None and d.stop_motors for d in decisions)
    assert abs(len(sent) - ESTOP_RESEND_S / DT_S) <= 1      # every tick of the resend time
    assert decisions[0].emergency_stop and not decisions[-1].emergency_stop
    events = [e for e in pilot.events if e.kind.startswith("emergency_stop")]
    assert [e.kind for e in events] == ["emergency_stop", "emergency_stop_unconfirmed"]
    assert "sent again every tick" in events[0].reason
    assert events[1].data["sent"] == len(sent) and "check that its motors are off" in events[1].reason
    assert events[1].t - at == pytest.approx(ESTOP_RECORD_S, abs=DT_S * 1.5)
    assert pilot.outcome == "emergency stop" and pilot.state is MissionState.ABORTED
    assert pilot.emergency_stopped and not pilot.operator_abort


def test_the_drones_locked_bit_confirms_the_emergency_stop():
    pilot, rig = _flying_pilot()
    at = rig.t
    pilot.emergency_stop(at, "second SIGINT: emergency stop")
    flying = 1 << SUP_CAN_FLY
    for _ in range(10):
        _step(pilot, rig, supervisor_info=flying)       # not locked yet: nothing confirmed
    assert not [e for e in pilot.events if e.kind == "emergency_stop_confirmed"]
    while not pilot.state.finished and rig.t < at + 5.0:
        _step(pilot, rig, supervisor_info=flying | 1 << SUP_LOCKED)
    confirmed = [e for e in pilot.events if e.kind == "emergency_stop_confirmed"]
    assert len(confirmed) == 1 and confirmed[0].data["sent"] == 10
    assert "supervisor locked" in confirmed[0].reason
    assert "emergency_stop_unconfirmed" not in [e.kind for e in pilot.events]
    assert pilot.outcome == "emergency stop"


def test_a_third_ctrl_c_ends_the_emergency_stop_recording_at_once():
    pilot, rig = _flying_pilot()
    pilot.emergency_stop(rig.t, "second SIGINT: emergency stop")
    _step(pilot, rig)
    pilot.emergency_stop(rig.t, "third SIGINT")
    _step(pilot, rig)
    assert pilot.state.finished and pilot.outcome == "emergency stop"


def test_the_emergency_stop_goes_through_a_split_tick_too():
    pilot, rig = _flying_pilot()
    for s in rig.advance(DT_S):
        pilot.on_mocap(s)
    assert pilot.begin_tick(rig.t)                      # the controller is being asked ...
    pilot.emergency_stop(rig.t, "second SIGINT: emergency stop")   # ... when the operator stops it
    d = pilot.finish_tick(rig.t, None)
    assert d.emergency_stop and d.setpoint is None
    assert not pilot.begin_tick(rig.t + DT_S)
    assert pilot.finish_tick(rig.t + DT_S).emergency_stop


def test_an_operator_landing_is_an_operator_abort_wherever_it_comes_down():
    pilot, rig = _flying_pilot()
    pilot.request_land(rig.t, "operator SIGINT")
    fly(pilot, rig, duration_s=rig.t + 10.0)
    assert pilot.state.finished and pilot.operator_abort
    assert pilot.outcome.startswith("operator abort (") and "safety landing" in pilot.outcome


def test_an_emergency_stop_after_a_landing_request_is_the_outcome():
    pilot, rig = _flying_pilot()
    pilot.request_land(rig.t, "operator SIGINT")
    _step(pilot, rig)
    pilot.emergency_stop(rig.t, "second SIGINT: emergency stop")
    while not pilot.state.finished:
        _step(pilot, rig)
    assert pilot.outcome == "emergency stop" and not pilot.operator_abort


def test_landing_request_before_takeoff_aborts_the_flight():
    flight = load_flight("spl")
    pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=False)
    pilot.request_land(0.0, "operator SIGINT")
    assert pilot.state is MissionState.ABORTED and pilot.outcome == "operator abort (aborted)"


def test_a_link_lost_before_takeoff_ends_the_flight_with_nothing_sent():
    flight = load_flight("spl")
    pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=False)
    pilot.on_telemetry(0.0, battery_v=4.1, link_ok=False)
    d = pilot.tick(0.01)
    assert pilot.state is MissionState.ABORTED and pilot.outcome == "radio link lost"
    assert d.setpoint is None and not d.stop_motors and not d.emergency_stop


def test_a_link_lost_during_the_emergency_stop_stops_the_resends_not_the_record():
    pilot, rig = _flying_pilot()
    at = rig.t
    pilot.emergency_stop(at, "second SIGINT: emergency stop")
    assert _step(pilot, rig).emergency_stop
    d = _step(pilot, rig, link_ok=False)
    assert not d.emergency_stop and pilot.state is MissionState.EMERGENCY_STOP   # still recording
    while not pilot.state.finished:
        assert not _step(pilot, rig).emergency_stop
    assert rig.t - at == pytest.approx(ESTOP_RECORD_S, abs=DT_S * 1.5)
    assert pilot.outcome == "emergency stop"
    assert "flight_ended" not in [e.kind for e in pilot.events]
