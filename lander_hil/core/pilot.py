"""The Pilot: the sans-I/O mission core that the flight service and the eval runner both drive.

Mocap samples go in (`on_mocap`), telemetry goes in (`on_telemetry`), and once per control period
`tick(now)` returns a `Decision`: the emergency stop to send, or the position setpoint to send,
or whether to stop the motors, and the events that explain it.  The Pilot never reads a clock and
never touches a socket, so the asyncio service (real time, cflib) and the lockstep eval runner
(SimRig) run it unchanged.  It also decides how the flight ends and says so in `outcome`.

The mission is an explicit state machine (in the manner of h11's `_state.py`): `TRANSITIONS` lists,
for every state, the states it may go to; every change is checked against it, and each state has
one handler (`_HANDLERS`).  Mission::

    PREFLIGHT -> TAKEOFF -> APPROACH <-> DESCEND -> TOUCHDOWN (motors cut) -> DONE
         |  (airborne_start skips TAKEOFF)     |  \\-> HOLD_MOCAP (stale drone mocap) -> back
         |                                      \\-> HOLD_FAULT (controller fault) -> LANDING_SAFE
         |                        any of these -> LANDING_SAFE (safety landing) -> TOUCHDOWN
         \\-> ABORTED (preflight failed, motors cut in the air because the mocap was lost, radio
              link lost, an emergency stop recorded)
    any unfinished state -> EMERGENCY_STOP (the operator's) -> ABORTED

HOLD_MOCAP holds position while the drone's mocap is stale and goes back to the state it
interrupted when the mocap is fresh again; HOLD_FAULT holds after a controller fault and lands
without the controller after `safety.controller_fault_hold_s`.  A transition the table does not
allow is a bug: with `Pilot.strict_transitions` (the test suite sets it) it raises
`IllegalTransition`; in flight the transition is made anyway (the handler that asked for it has
already decided what to send, and a drone is never left without a decision) and an
`illegal_transition` event says so.

The controller is asked from inside a tick.  `tick(now)` asks it inline (eval, training: lockstep,
deterministic).  The flight service instead splits the tick: `begin_tick(now)` says whether the
controller is needed, the shell asks it in a worker with a deadline, and `finish_tick(now, ...)`
takes what came back: a setpoint, an exception, or nothing yet (`late_since`).  What to do about a
late or missing answer is decided here: that tick holds the last setpoint.  It is an overrun
(`controller_overrun`) when the lateness is the controller's own (`overran`: the shell saw it use
more CPU than its budget); an answer late only because the machine was busy (other processes had
the cores) holds the tick without counting (`controller_late`, rate-limited).
`safety.controller_overruns_to_land` overruns within `OVERRUN_WINDOW_S`, or one call unanswered for
`safety.controller_fault_hold_s`, land the drone without the controller (`controller_overruns`,
`controller_hung`: the safety layer's own vertical landing).

How a flight ends is decided here too: a radio link lost (`on_telemetry(link_ok=False)`) ends it at
once (`flight_ended`, outcome "radio link lost": nothing the ground station sends reaches the
drone, whose firmware watchdog brings it down); the operator's emergency stop
(`emergency_stop(now, reason)`) is sent every tick for ESTOP_RESEND_S, confirmed by the drone's
locked bit, and recorded until ESTOP_RECORD_S; an operator's landing request (`request_land`) makes
the outcome an "operator abort (...)".

The touchdown detector decides the motor cut for every controller: the drone over the pad (its
centre inside the top face by `TOUCHDOWN_EDGE_MARGIN_M`), within `landing.touchdown_height_m` of
the top face and not moving vertically relative to it (`TOUCHDOWN_MAX_REL_VZ_MPS`) for
`TOUCHDOWN_CONFIRM_TICKS` ticks; or anywhere near the floor if it missed the pad.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable

from lander_hil.config.flight import FlightConfig, MissionConfig
from lander_hil.core.controllers import Controller
from lander_hil.firmware.supervisor import SUP_CRASHED, SUP_LOCKED, bit, refusal_reasons
from lander_hil.core.estimator import (DroneEstimate, PadEstimate, SampleVerdict, StateEstimator)
from lander_hil.core.events import Decision, Event, MissionState
from lander_hil.core.safety import (BatteryMonitor, MocapVerdict, SetpointShaper, inside_volume,
                                    landing_setpoint, mocap_verdict)
from lander_hil.types import MocapSample, PositionSetpoint, Vec3, euler_from_quat

__all__ = ["Pilot", "Decision", "Event", "MissionState", "TOUCHDOWN_EDGE_MARGIN_M", "ESTOP_RESEND_S",
           "ESTOP_RECORD_S", "TRANSITIONS", "IllegalTransition", "EMERGENCY_STOP_OUTCOME", "LINK_LOST_OUTCOME"]

#: The drone's centre must be this far inside the pad's edge for a touchdown on the pad (m).
TOUCHDOWN_EDGE_MARGIN_M = 0.02
#: Largest drone-minus-pad vertical speed (m/s) at which the drone counts as sitting on a surface.
TOUCHDOWN_MAX_REL_VZ_MPS = 0.15
#: Below this height (m) and not over the pad, the drone is down on the floor (possibly tilted or
#: wedged against the pad's side, which puts its centre higher than when it rests flat).
FLOOR_DETECT_HEIGHT_M = 0.1
#: Consecutive ticks the touchdown condition must hold (debounces mocap noise).
TOUCHDOWN_CONFIRM_TICKS = 3
#: Time (s) from the motor cut to DONE: let it settle, keep sending stop.
SETTLE_AFTER_CUT_S = 0.5
#: Takeoff: climb speed (m/s) and clearance (m) above the approach height over the pad top.
TAKEOFF_SPEED_MPS = 0.5
TAKEOFF_CLEARANCE_M = 0.2
#: Least time (s) between two events of the same noisy kind (rejected poses, jumps).
NOISY_EVENT_PERIOD_S = 1.0
#: Landing without mocap, on the onboard estimate: the drone is down once it has stopped following
#: the descent, |onboard vz| below ONBOARD_STILL_MPS for ONBOARD_DOWN_CONFIRM_S, while either the
#: landing setpoint is ONBOARD_DOWN_GAP_M below the onboard height (it sits on something: the pad),
#: or the setpoint has reached the floor of the volume and the onboard height is within
#: FLOOR_DETECT_HEIGHT_M of it; and only after the estimate has shown the descent itself (vz below
#: -ONBOARD_DESCENT_SEEN_MPS), so a frozen or stale estimate never reads as "down" in the air.  An
#: onboard estimate older than ONBOARD_FRESH_S is not used.  The time bound
#: (safety.mocap_landing_margin_s after the descent must have ended) cuts in every case.
ONBOARD_DOWN_GAP_M = 0.1
ONBOARD_STILL_MPS = 0.1
ONBOARD_DOWN_CONFIRM_S = 0.3
ONBOARD_DESCENT_SEEN_MPS = 0.2
ONBOARD_FRESH_S = 0.25
#: Window (s) over which controller overruns are counted against safety.controller_overruns_to_land.
OVERRUN_WINDOW_S = 1.0
#: Emergency stop: every tick tells the shell to send it again for ESTOP_RESEND_S (a lost packet
#: must not leave the motors running), and the flight goes on being recorded (the drone's fall in
#: mocap and telemetry, the supervisor's locked bit that confirms it) until ESTOP_RECORD_S (s).
ESTOP_RESEND_S = 0.5
ESTOP_RECORD_S = 1.5
#: `Pilot.outcome` of a flight ended by the operator's emergency stop, and by a lost radio link.
EMERGENCY_STOP_OUTCOME = "emergency stop"
LINK_LOST_OUTCOME = "radio link lost"


class _AskController:
    """The tick needs the controller's answer (begin_tick -> True)."""


_ASK = _AskController()

# Enum members are singletons: the hot path compares them by identity (`is`), module aliases
# save the class attribute look-ups.
_S = MissionState
_PREFLIGHT, _TAKEOFF, _APPROACH, _DESCEND = _S.PREFLIGHT, _S.TAKEOFF, _S.APPROACH, _S.DESCEND
_HOLD_MOCAP, _HOLD_FAULT, _LANDING_SAFE = _S.HOLD_MOCAP, _S.HOLD_FAULT, _S.LANDING_SAFE
_TOUCHDOWN, _DONE, _ABORTED, _ESTOP = _S.TOUCHDOWN, _S.DONE, _S.ABORTED, _S.EMERGENCY_STOP
_V_OK, _V_HOLD, _V_LAND, _V_CUT = MocapVerdict.OK, MocapVerdict.HOLD, MocapVerdict.LAND, MocapVerdict.CUT
_ACCEPTED, _JUMP, _REJECTED = SampleVerdict.ACCEPTED, SampleVerdict.JUMP, SampleVerdict.REJECTED

#: The mission's transition table: from each state, the states it may go to.  Every state change
#: is checked against it (`Pilot._set_state`); a finished state goes nowhere.
TRANSITIONS: dict[MissionState, frozenset[MissionState]] = {
    _PREFLIGHT: frozenset({_TAKEOFF, _APPROACH, _ABORTED, _ESTOP}),
    _TAKEOFF: frozenset({_APPROACH, _HOLD_MOCAP, _LANDING_SAFE, _TOUCHDOWN, _ABORTED, _ESTOP}),
    _APPROACH: frozenset({_DESCEND, _HOLD_MOCAP, _HOLD_FAULT, _LANDING_SAFE, _TOUCHDOWN, _ABORTED, _ESTOP}),
    _DESCEND: frozenset({_APPROACH, _HOLD_MOCAP, _HOLD_FAULT, _LANDING_SAFE, _TOUCHDOWN, _ABORTED, _ESTOP}),
    # back to the state the stale mocap interrupted
    _HOLD_MOCAP: frozenset({_TAKEOFF, _APPROACH, _DESCEND, _LANDING_SAFE, _TOUCHDOWN, _ABORTED, _ESTOP}),
    _HOLD_FAULT: frozenset({_LANDING_SAFE, _TOUCHDOWN, _ABORTED, _ESTOP}),
    _LANDING_SAFE: frozenset({_TOUCHDOWN, _ABORTED, _ESTOP}),
    _TOUCHDOWN: frozenset({_DONE, _ABORTED, _ESTOP}),
    _ESTOP: frozenset({_ABORTED}),
    _DONE: frozenset(),
    _ABORTED: frozenset(),
}

#: In the air under the ground station's control: battery, supervisor and landing requests act here.
_ACTIVE = frozenset({_TAKEOFF, _APPROACH, _DESCEND, _HOLD_MOCAP, _HOLD_FAULT, _LANDING_SAFE})


class IllegalTransition(RuntimeError):
    """The Pilot tried a state change its transition table does not allow: a bug in the Pilot."""


class Pilot:
    """Mission state machine + touchdown detector + safety around one Controller.

    `mission` is the Pilot's own configuration (`MissionConfig`), or a whole `FlightConfig` it takes
    that from (`MissionConfig.from_flight`)."""

    #: Raise IllegalTransition on a transition TRANSITIONS does not allow (tests) instead of
    #: logging it and going on (flight).
    strict_transitions = False

    def __init__(self, mission: MissionConfig | FlightConfig, controller: Controller, *,
                 airborne_start: bool) -> None:
        if isinstance(mission, FlightConfig):
            mission = MissionConfig.from_flight(mission)
        self.mission = mission
        self.controller = controller
        self.airborne_start = airborne_start
        self.safety = mission.safety
        self.volume = mission.volume
        self.drone_body, self.pad_body = mission.drone_body, mission.pad_body
        self.estimator = StateEstimator(mission.drone_body, mission.pad_body)
        self._estimator_on_mocap = self.estimator.on_mocap      # hot path: twice per mocap frame
        self.shaper = SetpointShaper(mission.volume, mission.safety.max_setpoint_speed_mps)
        self.battery = BatteryMonitor(mission.safety)
        self.touchdown_height_m = mission.landing.touchdown_height_m
        self.approach_height_m = mission.landing.approach_height_m
        self.pad_half_size_m = mission.pad_size_m / 2.0
        self.controller_budget_s = mission.controller_budget_s
        self.state = MissionState.PREFLIGHT
        self.events: list[Event] = []          # every event of the flight
        self._pending: list[Event] = []        # not yet returned by tick()
        self._first_tick: float | None = None
        self.mission_start: float | None = None   # left PREFLIGHT
        self.touchdown_at: float | None = None     # motor cut time (set by _motors_cut only)
        self.touchdown_where: str | None = None    # "pad" / "floor" / None
        self._result = ""                          # what ended the flight (see `outcome`)
        self._operator_abort = False               # the operator asked for the landing
        self._estop_at: float | None = None        # emergency stop: when it was asked for
        self._estop_record_until = 0.0
        self._estop_sent = 0                       # ticks that told the shell to send it
        self._estop_confirmed = False
        self._touch_count = 0
        self._takeoff_from: Vec3 | None = None
        self._lifted_off = False
        self._takeoff_target_z = 0.0
        self._hold_since: float | None = None      # HOLD_FAULT: when the fault hold began
        self._held_from = _APPROACH                # HOLD_MOCAP: the state it interrupted, to go back to
        self._landing_from: Vec3 | None = None
        self._landing_started = 0.0
        self._yaw = 0.0
        self._noisy_last: dict[str, float] = {}
        self._tick_setpoint: object = None       # begin_tick's decision, for finish_tick
        self._overruns: deque[float] = deque()   # tick times of recent controller overruns
        self._late_call: float | None = None     # the call last counted as an overrun (its start)
        self.controller_overruns = 0
        self.controller_waits = 0                # late only because the machine was busy
        self._onboard: tuple[float, Vec3, Vec3] | None = None   # (receipt time, position, velocity)
        self._firmware_thrust: tuple[float, float] | None = None  # (receipt time, fraction of full)
        self._onboard_down_since: float | None = None
        self._onboard_descended = False
        self._battery_known = False
        self.supervisor_info: int | None = None   # the drone's supervisor bits, when reported
        self.link_lost = False
        self.last_setpoint: PositionSetpoint | None = None
        self.drone: DroneEstimate | None = None
        self.pad: PadEstimate | None = None
        #: One handler per state but EMERGENCY_STOP (whose tick is `_estop_tick`).
        self._handlers: dict[MissionState, Callable[[float], PositionSetpoint | None]] = {
            _PREFLIGHT: self._on_preflight, _TAKEOFF: self._in_air, _APPROACH: self._in_air,
            _DESCEND: self._in_air, _HOLD_MOCAP: self._in_air, _HOLD_FAULT: self._in_air,
            _LANDING_SAFE: self._in_air, _TOUCHDOWN: self._on_touchdown,
            _DONE: self._on_finished, _ABORTED: self._on_finished}
        #: What each airborne state does once the checks common to all of them have passed.
        self._airborne: dict[MissionState, Callable[[float, MocapVerdict, float | None], PositionSetpoint | None]] = {
            _TAKEOFF: self._on_takeoff, _APPROACH: self._on_flying, _DESCEND: self._on_flying,
            _HOLD_MOCAP: self._on_hold_mocap, _HOLD_FAULT: self._on_hold_fault,
            _LANDING_SAFE: self._on_landing_safe}
        #: A controller that takes decisions of its own (core/assurance.py) hands them over here.
        self._controller_events = getattr(controller, "drain_events", None)
        controller.reset()

    # ------------------------------------------------------------------ inputs
    def _emit(self, t: float, kind: str, reason: str, **data: object) -> None:
        ev = Event(t, kind, reason, dict(data))
        self.events.append(ev)
        self._pending.append(ev)

    def _noisy(self, t: float, kind: str, reason: str, **data: object) -> None:
        last = self._noisy_last.get(kind)
        if last is None or t - last >= NOISY_EVENT_PERIOD_S:
            self._noisy_last[kind] = t
            self._emit(t, kind, reason, **data)

    def on_mocap(self, sample: MocapSample) -> None:
        """Feed one mocap sample (any body; unknown bodies are ignored): the estimator takes it and
        says what it did; a rejected pose or a new jump is an event (at most one a second each)."""
        out = self._estimator_on_mocap(sample)
        verdict = out.verdict
        if verdict is _ACCEPTED:
            return
        if verdict is _JUMP:
            self._noisy(sample.received_at, "pose_jump",
                        f"{out.body}: implausible jump of {out.jump_m:.2f} m held back",
                        body=out.body, jump_m=out.jump_m, count=out.count)
        elif verdict is _REJECTED:
            self._noisy(sample.received_at, "pose_rejected", f"{out.body}: {out.detail}",
                        body=out.body, count=out.count)

    def on_telemetry(self, now: float, *, battery_v: float | None = None, link_ok: bool = True,
                     supervisor_info: int | None = None,
                     onboard: tuple[float, Vec3, Vec3] | None = None,
                     thrust: tuple[float, float] | None = None) -> None:
        """Feed what the drone reports: battery voltage (V), whether the radio link is up (lost:
        the flight ends, see the module docstring), its supervisor bits (`supervisor.info`:
        preflight refuses a locked/crashed/tumbled/flying drone; a lock or crash in the air ends the
        flight, as the firmware has stopped the motors; after an emergency stop the locked bit
        confirms it), its own state estimate `onboard` = (time received, position m, velocity
        m/s), same frame as mocap, and its collective thrust command `thrust` = (time received,
        fraction of full scale), which the drone estimate handed to the controller then carries
        (`DroneEstimate.firmware_thrust`: a format-6 policy observes it)."""
        if thrust is not None:
            self._firmware_thrust = thrust
        if supervisor_info is not None:
            self._on_supervisor(now, int(supervisor_info))
        if onboard is not None:
            self._onboard = onboard
        if battery_v is not None:
            self._battery_known = True
            if self.battery.update(now, battery_v) and self.state in _ACTIVE \
                    and self.state is not _LANDING_SAFE:
                self._start_landing(now, f"battery low: {battery_v:.2f} V below "
                                         f"{self.safety.battery_land_v:.2f} V", "battery_low")
        if supervisor_info is not None and self.state is _ESTOP:
            self._watch_estop(now, int(supervisor_info))
        if not link_ok and not self.link_lost:
            self.link_lost = True
            self._emit(now, "link_lost", "radio link lost: the firmware watchdog will bring the drone down")
            if not self.state.finished and self.state is not _ESTOP:
                # nothing the ground station sends reaches the drone now: the flight is over
                self._result = LINK_LOST_OUTCOME
                self._emit(now, "flight_ended", "radio link lost: the firmware watchdog brings the drone "
                           "down; check the radio and the drone")
                self._set_state(now, _ABORTED, "radio link lost")
        elif link_ok and self.link_lost:
            self.link_lost = False
            self._emit(now, "link_restored", "radio link back")

    def _on_supervisor(self, now: float, info: int) -> None:
        before, self.supervisor_info = self.supervisor_info, info
        if self.state not in _ACTIVE:
            return
        for number, kind, what in ((SUP_LOCKED, "drone_locked", "the drone locked itself"),
                                   (SUP_CRASHED, "drone_crashed", "the drone reports a crash")):
            if bit(info, number) and not (before is not None and bit(before, number)):
                self._result = f"motors off: {what}"
                self._emit(now, kind, f"{what} (supervisor.info 0x{info:04x}): its motors are off; "
                           "sending stop", supervisor_info=info)
                self._cut(now, None, f"{what}: motors off")
                return

    def _watch_estop(self, now: float, info: int) -> None:
        """The drone's supervisor reports locked after the emergency stop: it has taken it."""
        if not self._estop_confirmed and bit(info, SUP_LOCKED) and self._estop_at is not None:
            self._estop_confirmed = True
            self._emit(now, "emergency_stop_confirmed", f"the drone reports its supervisor locked "
                       f"{now - self._estop_at:.2f} s after the emergency stop", sent=self._estop_sent)

    @property
    def outcome(self) -> str:
        """The flight's final outcome once `state.finished` (what it is so far before that): an
        emergency stop, a lost link, a landing or safety landing, a refusal; an operator's landing
        request says so first ("operator abort (...)"): it is not a landing, wherever it came down."""
        result = self._result or (self.state.value if self.state.finished else "")
        if self._operator_abort and result != EMERGENCY_STOP_OUTCOME:
            return f"operator abort ({result})" if result else "operator abort"
        return result

    @property
    def operator_abort(self) -> bool:
        """The operator asked for the landing (request_land) and no emergency stop followed."""
        return self._operator_abort and self._result != EMERGENCY_STOP_OUTCOME

    @property
    def emergency_stopped(self) -> bool:
        """The operator's emergency stop was asked for (its outcome is EMERGENCY_STOP_OUTCOME)."""
        return self._result == EMERGENCY_STOP_OUTCOME

    def emergency_stop(self, now: float, reason: str) -> None:
        """The operator's emergency stop (a second Ctrl-C): from the next tick on, every Decision
        says `emergency_stop` for ESTOP_RESEND_S; the drone's locked bit in `supervisor_info` is
        watched (`emergency_stop_confirmed`, else `emergency_stop_unconfirmed` at ESTOP_RECORD_S),
        then the flight is finished.  Asked again while it lasts (a third Ctrl-C): finish now."""
        if self.state is _ESTOP:
            self._estop_record_until = min(self._estop_record_until, now)
            return
        self._result = EMERGENCY_STOP_OUTCOME
        self._emit(now, "emergency_stop", reason + f"; sent again every tick for {ESTOP_RESEND_S:g} s")
        if self.state.finished:
            return          # the flight was over: the shell sends it once, nothing is left to fly
        self._estop_at, self._estop_record_until = now, now + ESTOP_RECORD_S
        self._set_state(now, _ESTOP, reason)

    def request_land(self, now: float, reason: str, *, operator: bool = True) -> None:
        """Ask for a landing now: the operator (Ctrl-C; the outcome then says "operator abort"), or
        the service itself (`operator=False`)."""
        if operator and not self.state.finished:
            self._operator_abort = True
        if self.state is _PREFLIGHT:
            self._finish(now, _ABORTED, f"landing requested before takeoff: {reason}", "aborted")
        elif self.state in _ACTIVE and self.state is not _LANDING_SAFE:
            self._start_landing(now, f"landing requested: {reason}", "land_requested")

    # ------------------------------------------------------------------ transitions
    def _set_state(self, now: float, new: MissionState, reason: str, **data: object) -> None:
        """The one place the state changes: checked against TRANSITIONS, logged as a `state` event."""
        old = self.state
        if new is old:
            return
        if new not in TRANSITIONS[old]:
            what = f"illegal mission transition {old.value} -> {new.value} ({reason})"
            if self.strict_transitions:
                raise IllegalTransition(what)
            self._emit(now, "illegal_transition", f"BUG: {what}; made anyway, the drone is not left "
                       "without a decision: report this", old=old.value, new=new.value)
        self.state = new
        self._emit(now, "state", f"{old.value} -> {new.value}: {reason}", old=old.value, new=new.value, **data)

    def _finish(self, now: float, state: MissionState, reason: str, outcome: str) -> None:
        self._result = outcome
        self._set_state(now, state, reason)

    def _motors_cut(self, now: float, where: str | None) -> None:
        """The one place the motor cut is recorded (touchdown_at, touchdown_where)."""
        self.touchdown_at = now
        self.touchdown_where = where

    def _cut(self, now: float, where: str | None, reason: str) -> None:
        self._motors_cut(now, where)
        data: dict[str, object] = {"where": where}
        d, p = self.drone, self.pad
        if d is not None and p is not None:
            data.update(offset_m=[round(d.position[0] - p.position[0], 4), round(d.position[1] - p.position[1], 4)],
                        height_m=round(d.position[2] - p.position[2], 4),
                        rel_vz_mps=round(d.velocity[2] - p.velocity[2], 3))
        self._emit(now, "motor_cut", reason, **data)
        self._set_state(now, _TOUCHDOWN, reason)

    def _start_landing(self, now: float, reason: str, kind: str) -> None:
        d = self.drone
        start = d.position if d is not None else (
            Vec3(self.last_setpoint.x, self.last_setpoint.y, self.last_setpoint.z)
            if self.last_setpoint is not None else None)
        if start is None:
            self._emit(now, kind, reason)
            self._cut(now, None, f"{reason}; no position known: motors off")
            return
        self._landing_from = start
        self._landing_started = now
        self._onboard_down_since, self._onboard_descended = None, False
        self._emit(now, kind, reason, from_position=list(start))
        self._set_state(now, _LANDING_SAFE, reason)

    def mocap_rate_hz(self, body: str) -> float:
        """Rate (Hz) of used samples of `body` (the estimator's, over its RATE_WINDOW_S)."""
        return self.estimator.rate_hz(body)

    def _hold_setpoint(self) -> PositionSetpoint | None:
        if self.last_setpoint is not None:
            return self.last_setpoint
        if self.drone is not None:
            p = self.drone.position
            return PositionSetpoint(p[0], p[1], p[2], self._yaw)
        return None

    def _touchdown_check(self, now: float) -> str | None:
        """'pad' or 'floor' once the drone has sat on one for TOUCHDOWN_CONFIRM_TICKS ticks."""
        d, p = self.drone, self.pad
        where = None
        if d is not None:
            dx, dy, dz = d.position
            dvz = d.velocity[2]
            pad_fresh = p is not None and now - p.sample_t <= self.safety.mocap_land_after_s
            if pad_fresh:
                px, py, pz = p.position
                rx, ry = dx - px, dy - py
                h = dz - pz
                inner = self.pad_half_size_m - TOUCHDOWN_EDGE_MARGIN_M
                if (abs(rx) <= inner and abs(ry) <= inner and -0.05 < h < self.touchdown_height_m
                        and abs(dvz - p.velocity[2]) < TOUCHDOWN_MAX_REL_VZ_MPS):
                    where = "pad"
            if where is None and dz < max(self.touchdown_height_m, FLOOR_DETECT_HEIGHT_M) \
                    and abs(dvz) < TOUCHDOWN_MAX_REL_VZ_MPS:
                where = "floor"
        self._touch_count = self._touch_count + 1 if where else 0
        return where if self._touch_count >= TOUCHDOWN_CONFIRM_TICKS else None

    # ------------------------------------------------------------------ tick
    def tick(self, now: float) -> Decision:
        """Decide what to send now (call once per control period); the controller is asked inline."""
        if self.state is _ESTOP:
            return self._estop_tick(now)
        setpoint = self._begin(now)
        if setpoint is _ASK:
            d, p = self.drone, self.pad
            try:
                setpoint = self._shape(now, self.controller.command(now, d, p))
            except Exception as exc:  # noqa: BLE001 - any controller failure must end in a safe hold
                setpoint = self._controller_fault(now, exc)
        return self._end(now, setpoint)

    def begin_tick(self, now: float) -> bool:
        """First half of a tick for a shell that runs the controller itself (with a deadline).

        True: ask `controller.command(now, self.drone, self.pad)`, then call `finish_tick`
        with what came back.  False: no controller this tick; call `finish_tick(now)`."""
        if self.state is _ESTOP:
            self._tick_setpoint = None
            return False
        self._tick_setpoint = self._begin(now)
        return self._tick_setpoint is _ASK

    def finish_tick(self, now: float, setpoint: PositionSetpoint | None = None, *,
                    error: BaseException | None = None, late_since: float | None = None,
                    overran: bool = True) -> Decision:
        """Second half: the controller's `setpoint`, or the `error` it raised, or `late_since`: the
        time (same clock as `now`) of the call that has not answered yet (this tick's or an older one);
        `overran`: that call used more than its budget itself (False: it was only kept waiting)."""
        sp, self._tick_setpoint = self._tick_setpoint, None
        if self.state is _ESTOP:          # asked for between begin_tick and finish_tick
            return self._estop_tick(now)
        if sp is _ASK:
            if late_since is not None:
                sp = self._controller_late(now, late_since, overran)
            elif error is not None or setpoint is None:
                sp = self._controller_fault(now, error or ValueError("returned no setpoint"))
            else:
                try:
                    sp = self._shape(now, setpoint)
                except Exception as exc:  # noqa: BLE001 - a non-finite setpoint
                    sp = self._controller_fault(now, exc)
        return self._end(now, sp)  # type: ignore[arg-type]

    def _begin(self, now: float) -> object:
        if self._first_tick is None:
            self._first_tick = now
        self.drone, self.pad = self.estimates(now)
        return self._handlers[self.state](now)

    def estimates(self, now: float) -> tuple[DroneEstimate | None, PadEstimate | None]:
        """The drone's and the pad's estimates at `now`, the drone's carrying the latest thrust report
        (what a tick hands the controller; None before a body's first pose)."""
        est = self.estimator      # StateEstimator.drone_estimate / pad_estimate, one call less
        d = est.drone.estimate(now, DroneEstimate)
        if self._firmware_thrust is not None and d is not None:
            d = DroneEstimate(d.t, d.position, d.orientation, d.velocity, d.angular_velocity,
                              d.sample_t, d.velocity_valid, d.measured_position, self._firmware_thrust)
        return d, est.pad.estimate(now, PadEstimate)  # type: ignore[return-value]

    def _end(self, now: float, setpoint: PositionSetpoint | None) -> Decision:
        if self._controller_events is not None:   # decisions of the controller's own (runtime assurance)
            for ev in self._controller_events():
                self._emit(ev.t, ev.kind, ev.reason, **ev.data)
        st = self.state
        stop = st is _TOUCHDOWN or st is _DONE or (st is _ABORTED and self.mission_start is not None)
        if stop:
            setpoint = None
        if setpoint is not None:
            self.last_setpoint = setpoint
        events, self._pending = self._pending, []
        return Decision(setpoint, stop, events, st)

    # ------------------------------------------------------------------ one handler per state
    def _on_finished(self, now: float) -> None:
        return None

    def _on_touchdown(self, now: float) -> None:
        """Motors cut: keep sending stop while it settles, then DONE (or ABORTED off any surface)."""
        if self.touchdown_at is not None and now - self.touchdown_at >= SETTLE_AFTER_CUT_S:
            done = self.touchdown_where is not None
            self._finish(now, _DONE if done else _ABORTED, "motors off, settled", self._result or "landed")
        return None

    def _estop_tick(self, now: float) -> Decision:
        """EMERGENCY_STOP's handler: send it again (while ESTOP_RESEND_S lasts and the link is up),
        keep recording, finish at ESTOP_RECORD_S."""
        at = self._estop_at if self._estop_at is not None else now
        send = now - at <= ESTOP_RESEND_S and not self.link_lost
        if send:
            self._estop_sent += 1
        if now >= self._estop_record_until:
            if not self._estop_confirmed:
                self._emit(now, "emergency_stop_unconfirmed",
                           f"sent {self._estop_sent} times; no telemetry showed the drone locked "
                           f"within {now - at:.2f} s: check that its motors are off", sent=self._estop_sent)
            self._set_state(now, _ABORTED, "emergency stop recorded")
        events, self._pending = self._pending, []
        return Decision(None, True, events, self.state, send)

    def _in_air(self, now: float) -> PositionSetpoint | None:
        """The checks every airborne state shares (drone mocap age, time cap, flight volume), then
        the state's own handler (`_airborne`)."""
        st = self.state
        d = self.drone
        age = now - d.sample_t if d is not None else None
        verdict = mocap_verdict(age, self.safety)
        if st is not _LANDING_SAFE:           # a landing decides its own cut and ignores the rest
            if verdict is _V_CUT:
                self._result = "motors cut: no drone mocap"
                self._emit(now, "mocap_lost", f"no drone pose for {age if age is not None else math.inf:.2f} s "
                           f"(> {self.safety.mocap_cut_after_s} s): motors off", age_s=age)
                self._motors_cut(now, None)
                self._finish(now, _ABORTED, "drone mocap lost: motors off", self._result)
                return None
            if self.mission_start is not None and now - self.mission_start > self.mission.episode_s:
                self._start_landing(now, f"time cap of {self.mission.episode_s:g} s reached", "timeout")
            elif verdict is _V_LAND:
                self._start_landing(now, f"no drone pose for {age:.2f} s (> {self.safety.mocap_land_after_s} s): "
                                         "landing on the onboard estimate", "mocap_stale_land")
            elif d is not None and verdict is _V_OK and not inside_volume(d.position, self.volume):
                self._start_landing(now, f"drone at {tuple(round(v, 2) for v in d.position)} is outside "
                                         "the flight volume", "outside_volume")
        st = self.state
        if st is _APPROACH or st is _DESCEND:     # the hot path: `_on_flying`, inlined
            if verdict is _V_HOLD:
                return self._enter_hold_mocap(now, age)
            return self._fly(now)
        return self._airborne[st](now, verdict, age)

    def _enter_hold_mocap(self, now: float, age: float | None) -> PositionSetpoint | None:
        self._held_from = self.state
        self._emit(now, "mocap_stale_hold", f"no drone pose for {age:.2f} s: holding position", age_s=age)
        self._set_state(now, _HOLD_MOCAP, "drone mocap stale")
        return self._hold_setpoint()

    def _on_takeoff(self, now: float, verdict: MocapVerdict, age: float | None) -> PositionSetpoint | None:
        if verdict is _V_HOLD:
            return self._enter_hold_mocap(now, age)
        return self._takeoff(now)

    def _on_flying(self, now: float, verdict: MocapVerdict, age: float | None) -> PositionSetpoint | None:
        """APPROACH and DESCEND: the controller flies."""
        if verdict is _V_HOLD:
            return self._enter_hold_mocap(now, age)
        return self._fly(now)

    def _on_hold_mocap(self, now: float, verdict: MocapVerdict, age: float | None) -> PositionSetpoint | None:
        """Stale drone mocap: hold; fresh again: back to the state it interrupted."""
        if verdict is _V_HOLD:
            return self._hold_setpoint()
        self._set_state(now, self._held_from, "drone mocap back")
        if self.state is _TAKEOFF:
            return self._takeoff(now)
        return self._fly(now)

    def _on_hold_fault(self, now: float, verdict: MocapVerdict, age: float | None) -> PositionSetpoint | None:
        """After a controller fault: hold for safety.controller_fault_hold_s, then land without it."""
        if verdict is not _V_HOLD and now - (self._hold_since or now) >= self.safety.controller_fault_hold_s:
            self._start_landing(now, "controller fault: landing after holding", "fault_land")
            return self._decide_landing(now)
        return self._hold_setpoint()

    def _on_landing_safe(self, now: float, verdict: MocapVerdict, age: float | None) -> PositionSetpoint | None:
        """The safety layer's own vertical landing, with mocap (touchdown detector, time bound) or
        without it (the onboard estimate, time bound)."""
        d = self.drone
        if verdict is _V_OK:
            self._onboard_down_since = None
            where = self._touchdown_check(now)
            if where:
                self._result = self._result or f"safety landing on the {where}"
                self._cut(now, where, f"touchdown on the {where} during a safety landing")
                return None
            if self._landing_started is not None and now - self._landing_started > self.landing_bound_s():
                # The setpoint has been at the floor for the whole margin and the drone is still
                # not confirmed down (resting tilted on the pad's edge, say): a safety landing
                # never goes on for ever: motors off.
                self._result = self._result or "safety landing: motors cut at its time bound"
                self._cut(now, None, f"safety landing not confirmed down {self.landing_bound_s():.1f} s "
                                     "after it started (the descent to the floor and its margin): motors off")
                return None
        elif self._landed_without_mocap(now, age):
            return None
        sp = landing_setpoint(self._landing_from or d.position, self._landing_started, now,  # type: ignore[union-attr]
                              self.safety.land_descent_speed_mps, self.volume.min_m[2], self._yaw)
        return self._shape(now, sp)

    def _on_preflight(self, now: float) -> PositionSetpoint | None:
        return self._preflight(now)

    def landing_bound_s(self) -> float:
        """Longest a safety landing lasts (s from its start), with mocap or without: the descent from
        the height it started at to the floor at land_descent_speed_mps, plus
        safety.mocap_landing_margin_s."""
        start_z = self._landing_from[2] if self._landing_from is not None else self.volume.max_m[2]
        drop_m = max(start_z - self.volume.min_m[2], 0.0)
        return drop_m / self.safety.land_descent_speed_mps + self.safety.mocap_landing_margin_s

    def _landed_without_mocap(self, now: float, age: float | None) -> bool:
        """Landing blind: cut the motors once the onboard estimate says the drone is down, or when
        the descent from the height at the loss must be over (landing_bound_s); True if cut."""
        sp = self.last_setpoint
        onboard = self._onboard
        down = False
        if onboard is not None and sp is not None and now - onboard[0] <= ONBOARD_FRESH_S:
            _, (ox, oy, oz), (ovx, ovy, ovz) = onboard
            floor_z = self.volume.min_m[2]
            if ovz < -ONBOARD_DESCENT_SEEN_MPS:
                self._onboard_descended = True
            resting = self._onboard_descended and (oz - sp.z >= ONBOARD_DOWN_GAP_M
                       or (sp.z <= floor_z + 0.01 and oz - floor_z < FLOOR_DETECT_HEIGHT_M))
            if resting and abs(ovz) < ONBOARD_STILL_MPS:
                if self._onboard_down_since is None:
                    self._onboard_down_since = now
                down = now - self._onboard_down_since >= ONBOARD_DOWN_CONFIRM_S
            else:
                self._onboard_down_since = None
        landing_s = now - self._landing_started
        bound_s = self.landing_bound_s()
        if not down and landing_s < bound_s:
            return False
        age_text = f"{age:.2f} s" if age is not None else "ever"
        data: dict[str, object] = {"age_s": age, "landing_s": round(landing_s, 3), "bound_s": round(bound_s, 3)}
        if onboard is not None:
            data.update(onboard_z=round(onboard[1][2], 4), onboard_vz=round(onboard[2][2], 4))
        if down:
            why = (f"the onboard estimate says the drone is down (z {onboard[1][2]:.2f} m, "  # type: ignore[index]
                   f"vz {onboard[2][2]:+.2f} m/s, not following the descent)")
        else:
            why = f"the descent from {self._landing_from[2] if self._landing_from else 0.0:.2f} m is over by now " \
                  f"({bound_s:.1f} s)"
        self._result = "landed without mocap on the onboard estimate"
        self._emit(now, "mocap_lost", f"no drone pose for {age_text}: {why}: motors off", **data)
        self._cut(now, None, f"landing without mocap ended: {why}")
        return True

    def _decide_landing(self, now: float) -> PositionSetpoint:
        sp = landing_setpoint(self._landing_from or Vec3(0, 0, 0), self._landing_started, now,
                              self.safety.land_descent_speed_mps, self.volume.min_m[2], self._yaw)
        return self._shape(now, sp)

    def _shape(self, now: float, sp: PositionSetpoint) -> PositionSetpoint:
        ref = self.drone.position if self.drone is not None else Vec3(sp.x, sp.y, sp.z)
        return self.shaper.shape(now, sp, ref)

    def _preflight(self, now: float) -> PositionSetpoint | None:
        d, p = self.drone, self.pad
        waited = now - (self._first_tick or now)
        problems: list[str] = []
        if d is None or d.age(now) > self.safety.mocap_hold_after_s:
            problems.append(f"no fresh pose of the drone body {self.drone_body!r}")
        if p is None or p.age(now) > self.safety.mocap_hold_after_s:
            problems.append(f"no fresh pose of the pad body {self.pad_body!r}")
        if not self.airborne_start:
            for body in (self.drone_body, self.pad_body):
                rate = self.mocap_rate_hz(body)
                if rate < self.safety.min_mocap_rate_hz:
                    problems.append(f"{body!r} tracked at {rate:.0f} Hz (< {self.safety.min_mocap_rate_hz:g} Hz)")
            if not self._battery_known:
                problems.append("no battery reading yet")
            elif self.battery.last_v is not None and self.battery.last_v < self.safety.battery_min_takeoff_v:
                problems.append(f"battery {self.battery.last_v:.2f} V below "
                                f"{self.safety.battery_min_takeoff_v:.2f} V needed to take off")
            if d is not None and not inside_volume(d.position, self.volume):
                problems.append("drone outside the flight volume")
            if self.supervisor_info is not None:
                refused = refusal_reasons(self.supervisor_info, include_cannot_fly=False)
                problems += [r for r in refusal_reasons(self.supervisor_info) if r not in refused]
                if refused:   # none of these clears by waiting: refuse at once
                    self._finish(now, _ABORTED, "preflight failed: " + "; ".join(refused),
                                 "preflight failed")
                    self._emit(now, "preflight_failed", "; ".join(refused), problems=refused,
                               stage="drone_state", supervisor_info=self.supervisor_info)
                    return None
        if problems:
            if waited >= self.safety.preflight_timeout_s:
                self._finish(now, _ABORTED, "preflight failed: " + "; ".join(problems),
                             "preflight failed")
                self._emit(now, "preflight_failed", "; ".join(problems), problems=problems, stage="checks")
            return None
        assert d is not None and p is not None
        self._yaw = euler_from_quat(d.orientation)[2]
        self.mission_start = now
        self._emit(now, "preflight_ok", "mocap, battery and link ready",
                   drone_rate_hz=self.mocap_rate_hz(self.drone_body),
                   pad_rate_hz=self.mocap_rate_hz(self.pad_body),
                   battery_v=self.battery.last_v)
        if self.airborne_start:
            self._set_state(now, _APPROACH, "airborne start: controller takes over")
            return self._fly(now)
        self._takeoff_from = d.position
        self._takeoff_target_z = max(d.position[2], p.position[2]) + self.approach_height_m + TAKEOFF_CLEARANCE_M
        self._set_state(now, _TAKEOFF, f"taking off to {self._takeoff_target_z:.2f} m")
        return self._takeoff(now)

    def _takeoff(self, now: float) -> PositionSetpoint | None:
        start = self._takeoff_from
        assert start is not None and self.mission_start is not None
        z = min(start[2] + 0.05 + TAKEOFF_SPEED_MPS * (now - self.mission_start), self._takeoff_target_z)
        d = self.drone
        risen = d.position[2] - start[2] if d is not None else 0.0
        if not self._lifted_off and risen >= self.safety.liftoff_height_m:
            self._lifted_off = True
        elif not self._lifted_off and now - self.mission_start > self.safety.liftoff_timeout_s:
            reason = (f"takeoff: the drone rose only {risen:.3f} m in {self.safety.liftoff_timeout_s:g} s "
                      f"(needs {self.safety.liftoff_height_m:g} m): motors off; check the propellers, "
                      "motors, battery and firmware params")
            self._result = "takeoff failed: never left the ground"
            self._emit(now, "takeoff_failed", reason, risen_m=round(risen, 4),
                       supervisor_info=self.supervisor_info)
            self._cut(now, None, reason)
            return None
        if d is not None and d.position[2] >= self._takeoff_target_z - 0.1:
            self._set_state(now, _APPROACH, "takeoff height reached: controller takes over")
            return self._fly(now)
        return self._shape(now, PositionSetpoint(start[0], start[1], z, self._yaw))

    def _fly(self, now: float) -> PositionSetpoint | None:
        d, p = self.drone, self.pad
        assert d is not None
        where = self._touchdown_check(now)
        if where:
            self._result = "landed on the pad" if where == "pad" else "missed the pad: on the floor"
            self._cut(now, where, f"touchdown on the {where}: motors off")
            return None
        pad_age = now - p.sample_t if p is not None else math.inf
        if p is None or pad_age > self.safety.mocap_cut_after_s:
            self._start_landing(now, f"no pad pose for {pad_age:.2f} s: landing where the drone is",
                                "pad_lost")
            return self._decide_landing(now)
        if pad_age > self.safety.mocap_land_after_s:
            self._noisy(now, "pad_stale_hold", f"no pad pose for {pad_age:.2f} s: holding")
            return self._hold_setpoint()
        # geometry label: approach vs descend (for the log; control is the controller's)
        (dx, dy, dz), (px, py, pz) = d.position, p.position
        horiz = math.hypot(dx - px, dy - py)
        h = dz - pz
        if self.state is _APPROACH and horiz < self.pad_half_size_m \
                and h < self.approach_height_m + 0.05:
            self._set_state(now, _DESCEND, "over the pad, below the approach height",
                            offset_m=round(horiz, 3), height_m=round(h, 3))
        elif self.state is _DESCEND and (horiz > self.pad_half_size_m + 0.1
                                                     or h > self.approach_height_m + 0.15):
            self._set_state(now, _APPROACH, "off the pad again", offset_m=round(horiz, 3),
                            height_m=round(h, 3))
        return _ASK   # type: ignore[return-value]  # the controller decides this tick

    @property
    def controller_name(self) -> str:
        return str(getattr(self.controller, "name", "") or type(self.controller).__name__)

    def _controller_fault(self, now: float, exc: BaseException) -> PositionSetpoint | None:
        """The controller raised or gave a setpoint that cannot be flown: hold, then land."""
        self._hold_since = now
        self._emit(now, "controller_fault", f"{self.controller_name} failed: {type(exc).__name__}: {exc}; "
                   "holding position")
        self._set_state(now, _HOLD_FAULT, "controller fault")
        return self._hold_setpoint()

    def _controller_late(self, now: float, asked_at: float, overran: bool = True) -> PositionSetpoint | None:
        """No answer by the budget: hold this tick; a hung or repeatedly overrunning controller -> land."""
        name = self.controller_name
        waited = now - asked_at
        if waited >= self.safety.controller_fault_hold_s:
            self._start_landing(now, f"{name} has not answered for {waited:.2f} s "
                                     f"(safety.controller_fault_hold_s {self.safety.controller_fault_hold_s:g} s): "
                                     "landing without it", "controller_hung")
            return self._decide_landing(now)
        if not overran:
            self.controller_waits += 1
            self._noisy(now, "controller_late", f"{name} had no answer within its "
                        f"{self.controller_budget_s * 1e3:.1f} ms budget, having used less CPU than "
                        f"that: the machine is busy; holding this tick ({self.controller_waits} so far)",
                        controller=name, total=self.controller_waits)
            return self._hold_setpoint()
        if asked_at != self._late_call:       # each late call counts once, however many ticks it takes
            self._late_call = asked_at
            self.controller_overruns += 1
            window = self._overruns
            window.append(now)
            while window and window[0] <= now - OVERRUN_WINDOW_S:
                window.popleft()
            budget_ms = self.controller_budget_s * 1e3
            self._noisy(now, "controller_overrun", f"{name} did not answer within its {budget_ms:.1f} ms budget "
                        f"({len(window)} in the last {OVERRUN_WINDOW_S:g} s): holding this tick",
                        controller=name, budget_s=self.controller_budget_s, in_window=len(window),
                        total=self.controller_overruns)
            if len(window) >= self.safety.controller_overruns_to_land:
                self._start_landing(now, f"{name} overran its {budget_ms:.1f} ms budget {len(window)} times "
                                         f"in {OVERRUN_WINDOW_S:g} s: landing without it", "controller_overruns")
                return self._decide_landing(now)
        return self._hold_setpoint()
