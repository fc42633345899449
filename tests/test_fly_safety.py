"""Every safety case of `lander-hil fly`, with the fault injected into a real dry run.

Faults come in the way they would at the bench: the mocap loses the drone (flight file
`mocap.dropouts`), a flight volume the drone leaves, a controller that raises or returns NaN,
the radio link dying (the simulator process is killed), Ctrl-C once and twice, a low battery.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from fly_harness import fly, write_flight

pytestmark = pytest.mark.slow
TESTS = Path(__file__).resolve().parent


def _after_state(state: str, action):  # noqa: ANN001, ANN202
    """An on_event hook that runs `action(proc, meta)` once the mission enters `state`."""
    done = []

    def hook(ev, proc, meta):  # noqa: ANN001, ANN202
        if not done and ev["kind"] == "state" and ev["data"]["new"] == state:
            done.append(ev)
            action(proc, meta)
    return hook


def test_mocap_lost_holds_then_lands_on_the_onboard_estimate_then_cuts_the_motors(tmp_path: Path) -> None:
    # the drone's pose vanishes 4.5 s into the simulation for 6 s: longer than every threshold
    flight = write_flight(tmp_path, "dropout", mocap={"dropouts": [[4.5, 6.0]]})
    run = fly(tmp_path, "--flight", str(flight), "--controller", "tracker")
    kinds = run.kinds()
    assert run.rc == 1, run.output[-3000:]
    hold, land, cut = (kinds.index(k) for k in ("mocap_stale_hold", "mocap_stale_land", "mocap_lost"))
    assert hold < land < cut
    events = run.log.events
    assert events[hold]["t"] < events[land]["t"] < events[cut]["t"]
    # the cut follows the descent, not a fixed 3 s: it comes once the onboard estimate says the drone
    # is down, or (the simulated IMU-only estimate drifts, as a real one does) when the descent from
    # the height at the loss must be over; never before that descent could have ended
    cut_ev, from_z = events[cut], events[land]["data"]["from_position"][2]
    assert ("the onboard estimate says the drone is down" in cut_ev["reason"]
            or f"the descent from {from_z:.2f} m is over by now" in cut_ev["reason"]), cut_ev
    assert from_z / 0.4 - 0.2 < cut_ev["data"]["landing_s"] <= cut_ev["data"]["bound_s"] + 0.02
    assert run.log.rows("setpoint")[-1]["stop"] == 1
    assert run.log.summary["final_state"] == "aborted"


def test_drone_outside_the_flight_volume_lands(tmp_path: Path) -> None:
    # the ceiling at 0.9 m is below the takeoff height: the drone pushes through it
    flight = write_flight(tmp_path, "low_ceiling", volume={"min_m": [-2.5, -2.5, 0.0], "max_m": [2.5, 2.5, 0.9]})
    run = fly(tmp_path, "--flight", str(flight), "--controller", "tracker")
    first = run.first("outside_volume")
    assert "outside the flight volume" in first["reason"]
    assert "landing_safe" in run.states()
    assert all(r["z"] <= 0.9 + 1e-9 for r in run.log.rows("setpoint") if not r["stop"])  # setpoints clamped
    assert "motor_cut" in run.kinds()


@pytest.mark.parametrize("factory", ["raising", "non_finite"])
def test_controller_failure_holds_then_lands(tmp_path: Path, factory: str) -> None:
    run = fly(tmp_path, "--flight", "spl", "--controller", f"fault_controllers:{factory}", extra_path=TESTS)
    fault = run.first("controller_fault")
    assert ("injected controller failure" if factory == "raising" else "non-finite") in fault["reason"]
    states = run.states()
    assert states.index("hold_fault") < states.index("landing_safe")
    land = run.first("fault_land")
    assert land["t"] - fault["t"] == pytest.approx(0.5, abs=0.1)  # safety.controller_fault_hold_s
    assert all(r["stop"] or r["x"] == r["x"] for r in run.log.rows("setpoint"))  # never sent a NaN
    assert "motor_cut" in run.kinds()


def test_radio_link_lost_is_recorded_and_exits_non_zero(tmp_path: Path) -> None:
    killed = []

    def kill_sim(proc, meta):  # noqa: ANN001, ANN202
        killed.append(time.monotonic())
        os.kill(meta["sim_pid"], signal.SIGKILL)

    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker", on_event=_after_state("approach", kill_sim))
    assert killed
    assert run.rc == 1
    assert "link_lost" in run.kinds()
    assert run.log.summary["link_lost"] is True and run.log.summary["outcome"] == "radio link lost"
    assert "radio link lost" in run.output


def test_ctrl_c_lands_under_control_then_exits(tmp_path: Path) -> None:
    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker",
              on_event=_after_state("approach", lambda proc, meta: proc.send_signal(signal.SIGINT)))
    kinds = run.kinds()
    assert kinds.index("operator_land") < kinds.index("land_requested") < kinds.index("motor_cut")
    assert "landing_safe" in run.states() and "emergency_stop" not in kinds
    assert run.log.summary["emergency_stop"] is False
    assert run.log.complete  # the process ended normally, with its summary


def test_second_ctrl_c_is_an_emergency_stop(tmp_path: Path) -> None:
    def twice(proc, meta):  # noqa: ANN001, ANN202
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)

    run = fly(tmp_path, "--flight", "spl", "--controller", "tracker", on_event=_after_state("approach", twice))
    assert run.rc == 1
    stop = run.first("emergency_stop")
    assert run.log.summary["emergency_stop"] is True and run.log.summary["outcome"] == "emergency stop"
    assert not [r for r in run.log.rows("setpoint") if r["t"] > stop["t"] + 0.02 and not r["stop"]]
    # sent again and again, and the drone's own telemetry confirms it: the supervisor locked
    confirmed = run.first("emergency_stop_confirmed")
    assert confirmed["t"] > stop["t"] and confirmed["data"]["sent"] >= 2
    # the log goes on after it: the drone's fall is in the mocap, telemetry and setpoint streams
    for stream in ("mocap", "telemetry", "setpoint"):
        assert run.log.rows(stream)[-1]["t"] > stop["t"] + 1.0, stream
    assert run.log.complete


def test_low_battery_lands(tmp_path: Path) -> None:
    # the simulated battery starts near 4.1 V: a 4.2 V landing threshold is crossed as soon as it flies
    flight = write_flight(tmp_path, "battery", safety={"battery_land_v": 4.2, "battery_low_for_s": 0.5})
    run = fly(tmp_path, "--flight", str(flight), "--controller", "tracker")
    low = run.first("battery_low")
    assert "battery low" in low["reason"]
    assert "landing_safe" in run.states() and "motor_cut" in run.kinds()
    assert run.kinds().index("battery_low") < run.kinds().index("motor_cut")
