"""The Pilot: the sans-I/O mission core that the flight service and the eval runner both drive.

Mocap samples go in (`on_mocap`), telemetry goes in (`on_telemetry`), and once per control period
`tick(now)` returns a `Decision`: the position setpoint to send, whether to stop the motors, and
the events that explain it.  The Pilot never reads a clock and never touches a socket, so the
asyncio service (real time, cflib) and the lockstep eval runner (SimRig) run it unchanged.

Mission::

    PREFLIGHT -> TAKEOFF -> APPROACH <-> DESCEND -> TOUCHDOWN (motors cut) -> DONE
         |  (airborne_start skips TAKEOFF)      \\-> HOLD -> (back, or) LANDING_SAFE -> TOUCHDOWN
         \\-> ABORTED (preflight failed / motors cut in the air because the mocap was lost)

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

The touchdown detector decides the motor cut for every controller: the drone over the pad (its
centre inside the top face by `TOUCHDOWN_EDGE_MARGIN_M`), within the touchdown height of the top
face and not moving vertically relative to it (`TOUCHDOWN_MAX_REL_VZ_MPS`) for
`TOUCHDOWN_CONFIRM_TICKS` ticks; or anywhere near the floor if it missed the pad.
"""

from __future__ import annotations

import math
from collections import deque

from lander_hil.config.flight import FlightConfig
from lander_hil.core.controllers import Controller
from lander_hil.firmware.supervisor import SUP_CRASHED, SUP_LOCKED, bit, refusal_reasons
from lander_hil.core.estimator import DroneEstimate, PadEstimate, StateEstimator
from lander_hil.core.events import Decision, Event, MissionState
from lander_hil.core.safety import (BatteryMonitor, MocapVerdict, SetpointShaper, inside_volume,
                                    landing_setpoint, mocap_verdict)
from lander_hil.types import MocapSample, PositionSetpoint, PoseRejected, Vec3, euler_from_quat

__all__ = ["Pilot", "Decision", "Event", "MissionState", "TOUCHDOWN_EDGE_MARGIN_M"]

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
#: Window (s) over which the mocap rate is measured for the preflight check.
RATE_WINDOW_S = 0.5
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


class _AskController:
    """The tick needs the controller's answer (begin_tick -> True)."""


_ASK = _AskController()

# Enum members are singletons: the hot path compares them by identity (`is`), module aliases
# save the class attribute look-ups.
_PREFLIGHT, _TAKEOFF, _APPROACH, _DESCEND = (MissionState.PREFLIGHT, MissionState.TAKEOFF,
                                             MissionState.APPROACH, MissionState.DESCEND)
_HOLD, _LANDING_SAFE, _TOUCHDOWN = MissionState.HOLD, MissionState.LANDING_SAFE, MissionState.TOUCHDOWN
_DONE, _ABORTED = MissionState.DONE, MissionState.ABORTED
_V_OK, _V_HOLD, _V_LAND, _V_CUT = MocapVerdict.OK, MocapVerdict.HOLD, MocapVerdict.LAND, MocapVerdict.CUT

_ACTIVE = (MissionState.TAKEOFF, MissionState.APPROACH, MissionState.DESCEND, MissionState.HOLD,
           MissionState.LANDING_SAFE)


class Pilot:
    """Mission state machine + touchdown detector + safety around one Controller."""

    def __init__(self, flight: FlightConfig, controller: Controller, *, airborne_start: bool) -> None:
        self.flight = flight
        self.controller = controller
        self.airborne_start = airborne_start
        self.safety = flight.safety
        self.estimator = StateEstimator(flight.mocap.drone_body, flight.mocap.pad_body)
        self.shaper = SetpointShaper(flight.volume, flight.safety.max_setpoint_speed_mps)
        self.battery = BatteryMonitor(flight.safety)
        ctl = flight.controller
        self.touchdown_height_m = (ctl.policy.touchdown_height_m
                                   if getattr(controller, "name", "") == "policy"
                                   else ctl.tracker.touchdown_height_m)
        self.approach_height_m = ctl.tracker.approach_height_m
        self.pad_half_size_m = flight.pad.size_m / 2.0
        self.state = MissionState.PREFLIGHT
        self.events: list[Event] = []          # every event of the flight
        self._pending: list[Event] = []        # not yet returned by tick()
        self._first_tick: float | None = None
        self.mission_start: float | None = None   # left PREFLIGHT
        self.touchdown_at: float | None = None     # motor cut time
        self.touchdown_where: str | None = None    # "pad" / "floor" / None
        self.outcome: str = ""
        self._touch_count = 0
        self._takeoff_from: Vec3 | None = None
        self._lifted_off = False
        self._takeoff_target_z = 0.0
        self._hold_since: float | None = None
        self._hold_for_fault = False
        self._resume_state = MissionState.APPROACH
        self._landing_from: Vec3 | None = None
        self._landing_started = 0.0
        self._yaw = 0.0
        self._arrivals = {flight.mocap.drone_body: deque(), flight.mocap.pad_body: deque()}
        # body name -> (its estimator, its arrival times); the drone wins if both names are equal,
        # as in StateEstimator.on_mocap
        self._route = {flight.mocap.pad_body: (self.estimator.pad, self._arrivals[flight.mocap.pad_body]),
                       flight.mocap.drone_body: (self.estimator.drone,
                                                 self._arrivals[flight.mocap.drone_body])}
        self._noisy_last: dict[str, float] = {}
        self._tick_setpoint: object = None       # begin_tick's decision, for finish_tick
        self._overruns: deque[float] = deque()   # tick times of recent controller overruns
        self._late_call: float | None = None     # the call last counted as an overrun (its start)
        self.controller_overruns = 0
        self.controller_waits = 0                # late only because the machine was busy
        self._onboard: tuple[float, Vec3, Vec3] | None = None   # (receipt time, position, velocity)
        self._onboard_down_since: float | None = None
        self._onboard_descended = False
        self._battery_known = False
        self.supervisor_info: int | None = None   # the drone's supervisor bits, when reported
        self.link_lost = False
        self.last_setpoint: PositionSetpoint | None = None
        self.drone: DroneEstimate | None = None
        self.pad: PadEstimate | None = None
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
        """Feed one mocap sample (any body; unknown bodies are ignored)."""
        route = self._route.get(sample.body)
        if route is None:
            return
        est, arrivals = route        # the same routing as StateEstimator.on_mocap
        stats = est.stats
        jumps = stats.jumps
        try:
            used = est.add(sample.pose)
        except PoseRejected as exc:
            self._noisy(sample.received_at, "pose_rejected", f"{sample.body}: {exc}",
                        body=sample.body, count=est.stats.rejected)
            return
        if stats.jumps != jumps:
            self._noisy(sample.received_at, "pose_jump",
                        f"{sample.body}: implausible jump of {est.last_jump_m:.2f} m held back",
                        body=sample.body, jump_m=est.last_jump_m, count=est.stats.jumps)
        if used:
            t = sample.pose.t
            arrivals.append(t)
            oldest = t - RATE_WINDOW_S
            while arrivals and arrivals[0] < oldest:
                arrivals.popleft()

    def on_telemetry(self, now: float, *, battery_v: float | None = None, link_ok: bool = True,
                     supervisor_info: int | None = None,
                     onboard: tuple[float, Vec3, Vec3] | None = None) -> None:
        """Feed what the drone reports: battery voltage (V), whether the radio link is up, its
        supervisor bits (`supervisor.info`: preflight refuses a locked/crashed/tumbled/flying drone;
        a lock or crash in the air ends the flight, as the firmware has stopped the motors), and its
        own state estimate `onboard` = (time received, position m, velocity m/s), same frame as mocap."""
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
        if not link_ok and not self.link_lost:
            self.link_lost = True
            self._emit(now, "link_lost", "radio link lost: the firmware watchdog will bring the drone down")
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
                self.outcome = f"motors off: {what}"
                self._emit(now, kind, f"{what} (supervisor.info 0x{info:04x}): its motors are off; "
                           "sending stop", supervisor_info=info)
                self._cut(now, None, f"{what}: motors off")
                return

    def request_land(self, now: float, reason: str) -> None:
        """Operator (Ctrl-C) or service asks for a landing now."""
        if self.state is _PREFLIGHT:
            self._finish(now, MissionState.ABORTED, f"landing requested before takeoff: {reason}",
                         "aborted")
        elif self.state in _ACTIVE and self.state is not _LANDING_SAFE:
            self._start_landing(now, f"landing requested: {reason}", "land_requested")

    # ------------------------------------------------------------------ helpers
    def _set_state(self, now: float, new: MissionState, reason: str, **data: object) -> None:
        if new != self.state:
            old = self.state
            self.state = new
            self._emit(now, "state", f"{old.value} -> {new.value}: {reason}",
                       old=old.value, new=new.value, **data)

    def _finish(self, now: float, state: MissionState, reason: str, outcome: str) -> None:
        self.outcome = outcome
        self._set_state(now, state, reason)

    def _cut(self, now: float, where: str | None, reason: str) -> None:
        self.touchdown_at = now
        self.touchdown_where = where
        data: dict[str, object] = {"where": where}
        d, p = self.drone, self.pad
        if d is not None and p is not None:
            data.update(offset_m=[round(d.position[0] - p.position[0], 4), round(d.position[1] - p.position[1], 4)],
                        height_m=round(d.position[2] - p.position[2], 4),
                        rel_vz_mps=round(d.velocity[2] - p.velocity[2], 3))
        self._emit(now, "motor_cut", reason, **data)
        self._set_state(now, MissionState.TOUCHDOWN, reason)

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
        self._set_state(now, MissionState.LANDING_SAFE, reason)

    def mocap_rate_hz(self, body: str) -> float:
        """Rate (Hz) of used samples of `body` over the last RATE_WINDOW_S."""
        a = self._arrivals.get(body)
        if not a or len(a) < 2:
            return 0.0
        return (len(a) - 1) / max(a[-1] - a[0], 1e-9)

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
        self._tick_setpoint = self._begin(now)
        return self._tick_setpoint is _ASK

    def finish_tick(self, now: float, setpoint: PositionSetpoint | None = None, *,
                    error: BaseException | None = None, late_since: float | None = None,
                    overran: bool = True) -> Decision:
        """Second half: the controller's `setpoint`, or the `error` it raised, or `late_since`: the
        time (same clock as `now`) of the call that has not answered yet (this tick's or an older one);
        `overran`: that call used more than its budget itself (False: it was only kept waiting)."""
        sp, self._tick_setpoint = self._tick_setpoint, None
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
        est = self.estimator      # StateEstimator.drone_estimate / pad_estimate, one call less
        self.drone = est.drone.estimate(now, DroneEstimate)  # type: ignore[assignment]
        self.pad = est.pad.estimate(now, PadEstimate)  # type: ignore[assignment]
        return self._decide(now)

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

    def _decide(self, now: float) -> PositionSetpoint | None:
        st = self.state
        if st is _DONE or st is _ABORTED:
            return None
        if st is _TOUCHDOWN:
            if self.touchdown_at is not None and now - self.touchdown_at >= SETTLE_AFTER_CUT_S:
                done = self.touchdown_where is not None
                self._finish(now, MissionState.DONE if done else MissionState.ABORTED,
                             "motors off, settled", self.outcome or "landed")
            return None
        if st is _PREFLIGHT:
            return self._preflight(now)

        d = self.drone
        age = now - d.sample_t if d is not None else None
        verdict = mocap_verdict(age, self.safety)
        if verdict is _V_CUT and st is not _LANDING_SAFE:   # a landing decides its own cut (below)
            self.outcome = "motors cut: no drone mocap"
            self._emit(now, "mocap_lost", f"no drone pose for {age if age is not None else math.inf:.2f} s "
                       f"(> {self.safety.mocap_cut_after_s} s): motors off", age_s=age)
            self.touchdown_at = now
            self._finish(now, MissionState.ABORTED, "drone mocap lost: motors off", self.outcome)
            return None
        # time cap
        if self.mission_start is not None and now - self.mission_start > self.flight.episode_s \
                and st is not _LANDING_SAFE:
            self._start_landing(now, f"time cap of {self.flight.episode_s:g} s reached", "timeout")
            st = self.state
        if verdict is _V_LAND and st is not _LANDING_SAFE:
            self._start_landing(now, f"no drone pose for {age:.2f} s (> {self.safety.mocap_land_after_s} s): "
                                     "landing on the onboard estimate", "mocap_stale_land")
            st = self.state
        if d is not None and verdict is _V_OK and st is not _LANDING_SAFE \
                and not inside_volume(d.position, self.flight.volume):
            self._start_landing(now, f"drone at {tuple(round(v, 2) for v in d.position)} is outside "
                                     "the flight volume", "outside_volume")
            st = self.state

        if st is _LANDING_SAFE:
            if verdict is _V_OK:
                self._onboard_down_since = None
                where = self._touchdown_check(now)
                if where:
                    self.outcome = self.outcome or f"safety landing on the {where}"
                    self._cut(now, where, f"touchdown on the {where} during a safety landing")
                    return None
                if self._landing_started is not None and now - self._landing_started > self.landing_bound_s():
                    # The setpoint has been at the floor for the whole margin and the drone is still
                    # not confirmed down (resting tilted on the pad's edge, say): a safety landing
                    # never goes on for ever: motors off.
                    self.outcome = self.outcome or "safety landing: motors cut at its time bound"
                    self._cut(now, None, f"safety landing not confirmed down {self.landing_bound_s():.1f} s "
                                         "after it started (the descent to the floor and its margin): motors off")
                    return None
            elif self._landed_without_mocap(now, age):
                return None
            sp = landing_setpoint(self._landing_from or d.position, self._landing_started, now,
                                  self.safety.land_descent_speed_mps, self.flight.volume.min_m[2],
                                  self._yaw)
            return self._shape(now, sp)

        if verdict is _V_HOLD:
            if st is not _HOLD:
                self._resume_state = st if st is not _HOLD else self._resume_state
                self._hold_since = now
                self._hold_for_fault = False
                self._emit(now, "mocap_stale_hold", f"no drone pose for {age:.2f} s: holding position",
                           age_s=age)
                self._set_state(now, MissionState.HOLD, "drone mocap stale")
            return self._hold_setpoint()
        if st is _HOLD:
            if self._hold_for_fault:
                if now - (self._hold_since or now) >= self.safety.controller_fault_hold_s:
                    self._start_landing(now, "controller fault: landing after holding", "fault_land")
                    return self._decide_landing(now)
                return self._hold_setpoint()
            self._set_state(now, self._resume_state, "drone mocap back")
            st = self.state

        if st is _TAKEOFF:
            return self._takeoff(now)
        return self._fly(now)

    def landing_bound_s(self) -> float:
        """Longest a safety landing lasts (s from its start), with mocap or without: the descent from
        the height it started at to the floor at land_descent_speed_mps, plus
        safety.mocap_landing_margin_s."""
        start_z = self._landing_from[2] if self._landing_from is not None else self.flight.volume.max_m[2]
        drop_m = max(start_z - self.flight.volume.min_m[2], 0.0)
        return drop_m / self.safety.land_descent_speed_mps + self.safety.mocap_landing_margin_s

    def _landed_without_mocap(self, now: float, age: float | None) -> bool:
        """Landing blind: cut the motors once the onboard estimate says the drone is down, or when
        the descent from the height at the loss must be over (landing_bound_s); True if cut."""
        sp = self.last_setpoint
        onboard = self._onboard
        down = False
        if onboard is not None and sp is not None and now - onboard[0] <= ONBOARD_FRESH_S:
            _, (ox, oy, oz), (ovx, ovy, ovz) = onboard
            floor_z = self.flight.volume.min_m[2]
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
        self.outcome = "landed without mocap on the onboard estimate"
        self._emit(now, "mocap_lost", f"no drone pose for {age_text}: {why}: motors off", **data)
        self._cut(now, None, f"landing without mocap ended: {why}")
        return True

    def _decide_landing(self, now: float) -> PositionSetpoint:
        sp = landing_setpoint(self._landing_from or Vec3(0, 0, 0), self._landing_started, now,
                              self.safety.land_descent_speed_mps, self.flight.volume.min_m[2], self._yaw)
        return self._shape(now, sp)

    def _shape(self, now: float, sp: PositionSetpoint) -> PositionSetpoint:
        ref = self.drone.position if self.drone is not None else Vec3(sp.x, sp.y, sp.z)
        return self.shaper.shape(now, sp, ref)

    def _preflight(self, now: float) -> PositionSetpoint | None:
        d, p = self.drone, self.pad
        waited = now - (self._first_tick or now)
        problems: list[str] = []
        if d is None or d.age(now) > self.safety.mocap_hold_after_s:
            problems.append(f"no fresh pose of the drone body {self.flight.mocap.drone_body!r}")
        if p is None or p.age(now) > self.safety.mocap_hold_after_s:
            problems.append(f"no fresh pose of the pad body {self.flight.mocap.pad_body!r}")
        if not self.airborne_start:
            for body in self._arrivals:
                rate = self.mocap_rate_hz(body)
                if rate < self.safety.min_mocap_rate_hz:
                    problems.append(f"{body!r} tracked at {rate:.0f} Hz (< {self.safety.min_mocap_rate_hz:g} Hz)")
            if not self._battery_known:
                problems.append("no battery reading yet")
            elif self.battery.last_v is not None and self.battery.last_v < self.safety.battery_min_takeoff_v:
                problems.append(f"battery {self.battery.last_v:.2f} V below "
                                f"{self.safety.battery_min_takeoff_v:.2f} V needed to take off")
            if self.link_lost:
                problems.append("radio link down")
            if d is not None and not inside_volume(d.position, self.flight.volume):
                problems.append("drone outside the flight volume")
            if self.supervisor_info is not None:
                refused = refusal_reasons(self.supervisor_info, include_cannot_fly=False)
                problems += [r for r in refusal_reasons(self.supervisor_info) if r not in refused]
                if refused:   # none of these clears by waiting: refuse at once
                    self._finish(now, MissionState.ABORTED, "preflight failed: " + "; ".join(refused),
                                 "preflight failed")
                    self._emit(now, "preflight_failed", "; ".join(refused), problems=refused,
                               stage="drone_state", supervisor_info=self.supervisor_info)
                    return None
        if problems:
            if waited >= self.safety.preflight_timeout_s:
                self._finish(now, MissionState.ABORTED, "preflight failed: " + "; ".join(problems),
                             "preflight failed")
                self._emit(now, "preflight_failed", "; ".join(problems), problems=problems, stage="checks")
            return None
        assert d is not None and p is not None
        self._yaw = euler_from_quat(d.orientation)[2]
        self.mission_start = now
        self._emit(now, "preflight_ok", "mocap, battery and link ready",
                   drone_rate_hz=self.mocap_rate_hz(self.flight.mocap.drone_body),
                   pad_rate_hz=self.mocap_rate_hz(self.flight.mocap.pad_body),
                   battery_v=self.battery.last_v)
        if self.airborne_start:
            self._set_state(now, MissionState.APPROACH, "airborne start: controller takes over")
            return self._fly(now)
        self._takeoff_from = d.position
        self._takeoff_target_z = max(d.position[2], p.position[2]) + self.approach_height_m + TAKEOFF_CLEARANCE_M
        self._set_state(now, MissionState.TAKEOFF, f"taking off to {self._takeoff_target_z:.2f} m")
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
            self.outcome = "takeoff failed: never left the ground"
            self._emit(now, "takeoff_failed", reason, risen_m=round(risen, 4),
                       supervisor_info=self.supervisor_info)
            self._cut(now, None, reason)
            return None
        if d is not None and d.position[2] >= self._takeoff_target_z - 0.1:
            self._set_state(now, MissionState.APPROACH, "takeoff height reached: controller takes over")
            return self._fly(now)
        return self._shape(now, PositionSetpoint(start[0], start[1], z, self._yaw))

    def _fly(self, now: float) -> PositionSetpoint | None:
        d, p = self.drone, self.pad
        assert d is not None
        where = self._touchdown_check(now)
        if where:
            self.outcome = "landed on the pad" if where == "pad" else "missed the pad: on the floor"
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
            self._set_state(now, MissionState.DESCEND, "over the pad, below the approach height",
                            offset_m=round(horiz, 3), height_m=round(h, 3))
        elif self.state is _DESCEND and (horiz > self.pad_half_size_m + 0.1
                                                     or h > self.approach_height_m + 0.15):
            self._set_state(now, MissionState.APPROACH, "off the pad again", offset_m=round(horiz, 3),
                            height_m=round(h, 3))
        return _ASK   # type: ignore[return-value]  # the controller decides this tick

    @property
    def controller_name(self) -> str:
        return str(getattr(self.controller, "name", "") or type(self.controller).__name__)

    def _controller_fault(self, now: float, exc: BaseException) -> PositionSetpoint | None:
        """The controller raised or gave a setpoint that cannot be flown: hold, then land."""
        self._hold_for_fault = True
        self._hold_since = now
        self._emit(now, "controller_fault", f"{self.controller_name} failed: {type(exc).__name__}: {exc}; "
                   "holding position")
        self._set_state(now, MissionState.HOLD, "controller fault")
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
                        f"{self.flight.controller_budget_s * 1e3:.1f} ms budget, having used less CPU than "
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
            budget_ms = self.flight.controller_budget_s * 1e3
            self._noisy(now, "controller_overrun", f"{name} did not answer within its {budget_ms:.1f} ms budget "
                        f"({len(window)} in the last {OVERRUN_WINDOW_S:g} s): holding this tick",
                        controller=name, budget_s=self.flight.controller_budget_s, in_window=len(window),
                        total=self.controller_overruns)
            if len(window) >= self.safety.controller_overruns_to_land:
                self._start_landing(now, f"{name} overran its {budget_ms:.1f} ms budget {len(window)} times "
                                         f"in {OVERRUN_WINDOW_S:g} s: landing without it", "controller_overruns")
                return self._decide_landing(now)
        return self._hold_setpoint()
