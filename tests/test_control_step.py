"""control_tick: telemetry in, the Pilot's tick (inline or asked with a deadline), the decision out."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from lander_hil.config.flight import load_flight
from lander_hil.core.control_step import control_tick
from lander_hil.core.controllers import TrackerController
from lander_hil.core.drone_port import Telemetry
from lander_hil.firmware.supervisor import SUP_LOCKED
from lander_hil.core.events import Decision, MissionState
from lander_hil.core.pilot import Pilot
from lander_hil.types import PositionSetpoint

from pointmass_drone import PointMassRig

DT = 0.01


@dataclass
class RecordingPort:
    """A DronePort that keeps what was sent and hands out queued telemetry (one per tick)."""

    sent: list[tuple] = field(default_factory=list)
    queued: list[Telemetry | None] = field(default_factory=list)
    asked_telemetry: int = 0

    def send_setpoint(self, now, setpoint):
        self.sent.append(("setpoint", now, setpoint))

    def send_stop(self, now):
        self.sent.append(("stop", now))

    def send_emergency_stop(self, now):
        self.sent.append(("estop", now))

    def telemetry(self, now):
        self.asked_telemetry += 1
        return self.queued.pop(0) if self.queued else None


def _flying_pilot(ticks: int = 20):
    """A Pilot flying a point-mass drone (airborne start), driven through control_tick."""
    flight = load_flight("spl")
    pilot = Pilot(flight, TrackerController(flight.controller.tracker), airborne_start=True)
    rig, port = PointMassRig(), RecordingPort()
    for _ in range(ticks):
        _advance(pilot, rig)
        control_tick(pilot, port, rig.t)
    assert pilot.state in (MissionState.APPROACH, MissionState.DESCEND)
    port.sent.clear()
    return pilot, rig, port


def _advance(pilot, rig):
    for s in rig.advance(DT):
        pilot.on_mocap(s)


def test_inline_tick_sends_the_pilots_setpoint_and_nothing_else():
    pilot, rig, port = _flying_pilot()
    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t)
    assert decision.setpoint is not None and not decision.stop_motors
    assert port.sent == [("setpoint", rig.t, decision.setpoint)]
    assert pilot.last_setpoint == decision.setpoint


def test_telemetry_reaches_the_pilot_before_it_decides():
    # the battery reading that completes safety.battery_low_for_s lands the drone in the decision
    # of the very tick it came with
    pilot, rig, port = _flying_pilot()
    low = Telemetry(battery_v=pilot.safety.battery_land_v - 0.3)
    started = rig.t
    while pilot.state is not MissionState.LANDING_SAFE:
        assert rig.t < started + pilot.safety.battery_low_for_s + 1.0, "the low battery never landed the drone"
        port.queued = [low]
        _advance(pilot, rig)
        decision = control_tick(pilot, port, rig.t)
    assert decision.state is MissionState.LANDING_SAFE
    landing = [e for e in decision.events if e.kind == "battery_low"]
    assert landing and landing[0].t == rig.t


def test_a_locked_drone_in_the_air_gets_stop_at_once():
    pilot, rig, port = _flying_pilot()
    port.queued = [Telemetry(supervisor_info=1 << SUP_LOCKED)]
    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t)
    assert decision.stop_motors and decision.setpoint is None
    assert port.sent == [("stop", rig.t)]
    assert "drone_locked" in [e.kind for e in pilot.events]


def test_no_telemetry_this_tick_is_not_a_report_of_good_health():
    # None means nothing new: the link the drone last reported lost stays lost
    pilot, rig, port = _flying_pilot()
    port.queued = [Telemetry(link_ok=False), None, None]
    for _ in range(3):
        _advance(pilot, rig)
        control_tick(pilot, port, rig.t)
    assert pilot.link_lost and "link_restored" not in [e.kind for e in pilot.events]


def test_ask_path_flies_the_answer_shaped_by_the_safety_layer():
    pilot, rig, port = _flying_pilot()
    calls = []

    def ask(now, drone, pad):
        calls.append((now, drone, pad))
        return pilot.controller.command(now, drone, pad), None, None, False

    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t, ask)
    assert len(calls) == 1 and calls[0][0] == rig.t
    assert calls[0][1] is pilot.drone and calls[0][2] is pilot.pad
    assert port.sent == [("setpoint", rig.t, decision.setpoint)]


def test_ask_path_exception_holds_the_last_setpoint():
    pilot, rig, port = _flying_pilot()
    held = pilot.last_setpoint
    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t, lambda now, d, p: (None, RuntimeError("boom"), None, False))
    assert decision.state is MissionState.HOLD_FAULT and decision.setpoint == held
    assert port.sent == [("setpoint", rig.t, held)]
    fault = [e for e in decision.events if e.kind == "controller_fault"]
    assert fault and "boom" in fault[0].reason


@pytest.mark.parametrize("overran, kind", [(True, "controller_overrun"), (False, "controller_late")])
def test_ask_path_late_answer_holds_this_tick(overran, kind):
    pilot, rig, port = _flying_pilot()
    held = pilot.last_setpoint
    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t, lambda now, d, p: (None, None, now, overran))
    assert decision.setpoint == held and port.sent == [("setpoint", rig.t, held)]
    assert kind in [e.kind for e in decision.events]


def test_ask_path_answer_that_never_comes_lands_without_the_controller():
    pilot, rig, port = _flying_pilot()
    asked_at = rig.t
    hold_s = pilot.safety.controller_fault_hold_s
    while rig.t < asked_at + hold_s + 2 * DT:
        _advance(pilot, rig)
        control_tick(pilot, port, rig.t, lambda now, d, p: (None, None, asked_at, True))
    assert pilot.state is MissionState.LANDING_SAFE
    assert "controller_hung" in [e.kind for e in pilot.events]


def test_ask_is_not_called_once_the_motors_are_cut():
    pilot, rig, port = _flying_pilot()
    port.queued = [Telemetry(supervisor_info=1 << SUP_LOCKED)]
    _advance(pilot, rig)
    control_tick(pilot, port, rig.t)               # cut: TOUCHDOWN
    asked = []
    _advance(pilot, rig)
    decision = control_tick(pilot, port, rig.t, lambda *a: asked.append(a) or (None, None, None, False))
    assert not asked and decision.stop_motors and port.sent[-1] == ("stop", rig.t)


class _ScriptedPilot:
    """Stands in for the Pilot in the routing tests: returns the decision it is given."""

    def __init__(self, decision):
        self.decision = decision
        self.telemetry: list[tuple] = []

    def on_telemetry(self, now, **kw):
        self.telemetry.append((now, kw))

    def tick(self, now):
        return self.decision


@dataclass
class _EstopDecision:
    setpoint: PositionSetpoint | None
    stop_motors: bool
    events: list = field(default_factory=list)
    state: MissionState = MissionState.TOUCHDOWN
    emergency_stop: bool = True


@pytest.mark.parametrize("decision, expected", [
    (_EstopDecision(PositionSetpoint(0, 0, 1), True), "estop"),
    (Decision(PositionSetpoint(0.1, 0.2, 1.0), False, []), "setpoint"),
    (Decision(None, True, []), "stop"),
    (Decision(None, False, []), None),
])
def test_routing_emergency_stop_else_setpoint_else_stop(decision, expected):
    port = RecordingPort(queued=[Telemetry(battery_v=3.9, link_ok=False, supervisor_info=3)])
    pilot = _ScriptedPilot(decision)
    assert control_tick(pilot, port, 1.0) is decision
    assert [s[0] for s in port.sent] == ([expected] if expected else [])
    assert pilot.telemetry == [(1.0, {"battery_v": 3.9, "link_ok": False, "supervisor_info": 3, "onboard": None,
                                      "thrust": None})]
