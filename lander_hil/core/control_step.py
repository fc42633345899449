"""One control period of the Pilot against a drone: telemetry in, tick, decision out.

The order, decided once for every loop (the flight service, eval, the gymnasium env, the
benchmark): each control period, that period's mocap samples reach the Pilot first
(`Pilot.on_mocap`), then `control_tick` runs, then the tick is recorded.  In lockstep
(`evaluation/lockstep.py`): rig.advance(period) -> pilot.on_mocap(each) -> control_tick(pilot,
port, rig.t) -> recorder.record(rig.t, ...).
"""

from __future__ import annotations

from typing import Any, Callable

from lander_hil.core.drone_port import DronePort
from lander_hil.core.estimator import DroneEstimate, PadEstimate
from lander_hil.core.events import Decision
from lander_hil.core.pilot import Pilot

__all__ = ["AskController", "control_tick", "begin_control_tick", "finish_control_tick"]

#: The shell's way of asking the controller (its worker with a deadline):
#: (now, drone, pad) -> (setpoint or None, the exception it raised or None, the time of the call
#: still unanswered or None, whether that call overran its budget itself); see Pilot.finish_tick.
AskController = Callable[[float, DroneEstimate | None, PadEstimate | None],
                         tuple[Any, BaseException | None, float | None, bool]]


def control_tick(pilot: Pilot, drone: DronePort, now: float, ask: AskController | None = None) -> Decision:
    """One control period, after that period's mocap samples reached the Pilot: the drone's
    telemetry in (pilot.on_telemetry), the Pilot ticks (inline: pilot.tick; with `ask`: begin_tick /
    ask / finish_tick, the service's worker with its deadline), the decision out to the drone
    (emergency stop, else setpoint, else stop)."""
    if ask is None:
        _telemetry_in(pilot, drone, now)
        return _decision_out(drone, now, pilot.tick(now))
    if begin_control_tick(pilot, drone, now):
        answer, error, late_since, overran = ask(now, pilot.drone, pilot.pad)
        return finish_control_tick(pilot, drone, now, answer, error=error, late_since=late_since, overran=overran)
    return finish_control_tick(pilot, drone, now)


def begin_control_tick(pilot: Pilot, drone: DronePort, now: float) -> bool:
    """`control_tick` cut in two, for a caller that answers for the controller itself between the
    halves (the training env's agent): the telemetry in and `pilot.begin_tick`; True when the
    controller must answer for this tick (`pilot.drone`, `pilot.pad` are what it is asked about)."""
    _telemetry_in(pilot, drone, now)
    return pilot.begin_tick(now)


def finish_control_tick(pilot: Pilot, drone: DronePort, now: float, answer: Any = None, *,
                        error: BaseException | None = None, late_since: float | None = None,
                        overran: bool = True) -> Decision:
    """The second half: the controller's answer to `pilot.finish_tick` (as there), the decision out."""
    return _decision_out(drone, now, pilot.finish_tick(now, answer, error=error, late_since=late_since,
                                                       overran=overran))


def _telemetry_in(pilot: Pilot, drone: DronePort, now: float) -> None:
    tel = drone.telemetry(now)
    if tel is not None:
        pilot.on_telemetry(now, battery_v=tel.battery_v, link_ok=tel.link_ok,
                           supervisor_info=tel.supervisor_info, onboard=tel.onboard, thrust=tel.thrust)


def _decision_out(drone: DronePort, now: float, decision: Decision) -> Decision:
    if decision.emergency_stop:
        drone.send_emergency_stop(now)
    elif decision.setpoint is not None:
        drone.send_setpoint(now, decision.setpoint)
    elif decision.stop_motors:
        drone.send_stop(now)
    return decision
