"""The Pilot's explicit mission state machine: its transition table, the two holds, and the
mission configuration it takes (MissionConfig, not the whole flight file)."""

import pytest

from lander_hil.config.flight import MissionConfig, load_flight, parse_flight
from lander_hil.core.controllers import TrackerController
from lander_hil.core.events import MissionState
from lander_hil.core.pilot import TRANSITIONS, IllegalTransition, Pilot
from lander_hil.types import PositionSetpoint

from pointmass_drone import PointMassRig, fly


def _pilot(flight=None, controller=None) -> Pilot:
    flight = flight or load_flight("spl")
    return Pilot(flight, controller or TrackerController(flight.controller.tracker), airborne_start=True)


def _states(pilot: Pilot) -> list[str]:
    return [e.data["new"] for e in pilot.events if e.kind == "state"]


def test_the_table_covers_every_state_and_finished_states_go_nowhere():
    assert set(TRANSITIONS) == set(MissionState)
    for state, allowed in TRANSITIONS.items():
        assert state not in allowed
        assert not allowed if state.finished else allowed
    # every unfinished state can be stopped by the operator, and the stop only ends the flight
    assert all(MissionState.EMERGENCY_STOP in TRANSITIONS[s] for s in MissionState
               if not s.finished and s is not MissionState.EMERGENCY_STOP)
    assert TRANSITIONS[MissionState.EMERGENCY_STOP] == {MissionState.ABORTED}


def test_an_illegal_transition_raises_in_tests_and_is_logged_but_made_in_flight(monkeypatch):
    pilot = _pilot()
    with pytest.raises(IllegalTransition, match="preflight -> done"):
        pilot._set_state(0.0, MissionState.DONE, "a bug")
    assert pilot.state is MissionState.PREFLIGHT
    monkeypatch.setattr(Pilot, "strict_transitions", False)      # as in flight
    pilot._set_state(0.0, MissionState.DONE, "a bug")
    bug = next(e for e in pilot.events if e.kind == "illegal_transition")
    assert "BUG" in bug.reason and bug.data == {"old": "preflight", "new": "done"}
    assert pilot.state is MissionState.DONE


def _drop_drone(start, duration):
    def faults(t, samples):
        return [s for s in samples if not (s.body == "cf1" and start <= t < start + duration)]
    return faults


def test_stale_mocap_holds_in_hold_mocap_and_goes_back_to_the_state_it_interrupted():
    pilot, rig = _pilot(), PointMassRig()
    fly(pilot, rig, faults=_drop_drone(1.0, 0.3))
    states = _states(pilot)
    held = states.index("hold_mocap")
    assert states[held - 1] == states[held + 1] == "approach"      # back where it was
    assert "hold_fault" not in states and pilot.touchdown_where == "pad"


class _FailsOnce:
    """A controller that raises once, at `at_s`, and flies well otherwise."""

    name = "tracker"

    def __init__(self, flight, at_s: float) -> None:
        self.inner, self.at_s, self.failed = TrackerController(flight.controller.tracker), at_s, False

    def reset(self):
        self.inner.reset()

    def command(self, now, drone, pad) -> PositionSetpoint:
        if now >= self.at_s and not self.failed:
            self.failed = True
            raise RuntimeError("injected failure")
        return self.inner.command(now, drone, pad)


def test_a_controller_fault_holds_in_hold_fault_then_lands_without_it():
    flight = load_flight("spl")
    pilot, rig = _pilot(flight, _FailsOnce(flight, 1.0)), PointMassRig()
    fly(pilot, rig)
    states = _states(pilot)
    assert states[states.index("hold_fault") + 1] == "landing_safe"   # never back to the controller
    fault = next(e for e in pilot.events if e.kind == "controller_fault")
    land = next(e for e in pilot.events if e.kind == "fault_land")
    assert land.t - fault.t == pytest.approx(flight.safety.controller_fault_hold_s, abs=0.015)
    assert "hold_mocap" not in states and pilot.touchdown_at is not None


def test_stale_mocap_during_a_fault_hold_keeps_holding_for_the_fault():
    flight = load_flight("spl")
    pilot, rig = _pilot(flight, _FailsOnce(flight, 1.0)), PointMassRig()
    fly(pilot, rig, faults=_drop_drone(1.1, 0.2))
    states = _states(pilot)
    assert "hold_mocap" not in states
    assert states[states.index("hold_fault") + 1] == "landing_safe"


def test_the_pilot_takes_its_mission_config_directly_and_from_a_flight():
    flight = parse_flight({"scenario": "spl", "landing": {"touchdown_height_m": 0.05, "approach_height_m": 0.5},
                           "mocap": {"drone_body": "cf7", "pad_body": "deck"}})
    mission = MissionConfig.from_flight(flight)
    assert (mission.drone_body, mission.pad_body) == ("cf7", "deck")
    assert mission.landing.touchdown_height_m == 0.05 and mission.pad_size_m == flight.pad.size_m
    assert mission.controller_budget_s == flight.controller_budget_s
    for given in (flight, mission):
        pilot = Pilot(given, TrackerController(flight.controller.tracker), airborne_start=True)
        assert pilot.mission == mission
        assert (pilot.touchdown_height_m, pilot.approach_height_m) == (0.05, 0.5)


def test_the_touchdown_height_does_not_depend_on_which_controller_flies():
    flight = parse_flight({"scenario": "spl", "landing": {"touchdown_height_m": 0.07}})

    class Named(TrackerController):
        name = "policy"          # what the Pilot once chose a touchdown height by

    heights = {_pilot(flight, c).touchdown_height_m for c in (TrackerController(), Named())}
    assert heights == {0.07}
