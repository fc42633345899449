"""The control loop in lockstep with a simulated drone: eval, the gymnasium env and the benchmark.

The order is the one of every loop (core/control_step.py), decided once: each control period,
`advance()` runs the rig for one period (physics, firmware, mocap) and hands that period's mocap
samples to the Pilot; `tick()` runs `control_tick` at the rig's time (the drone's telemetry in,
the Pilot's decision out to the emulated firmware) and records the tick for the judge at that same
time.  No sleeping, no sockets.  The env cuts its steps inside a tick: `begin_tick()` (telemetry
in, the Pilot's estimates and whether it asks the controller), its agent decides, `finish_tick()`
(the controller's answer, the decision out, the record), exactly what `tick()` does in one go.

`LockstepDrone` is the `DronePort` of the simulated drone: commands go to the firmware emulator as
the radio's setpoints would, and the battery and the supervisor's bits are reported every
`TELEMETRY_EVERY` ticks (10 Hz at 100 Hz, as the flight service's log block does).  For a
controller that observes the firmware's thrust (`wants_firmware_thrust`) the thrust command is
reported every tick, as read one tick earlier: the flight service's 100 Hz thrust log block arrives
a radio round trip after the drone sampled it.
"""

from __future__ import annotations

import math
from typing import Any

from lander_hil.core.control_step import begin_control_tick, control_tick, finish_control_tick
from lander_hil.core.controllers import wants_firmware_thrust
from lander_hil.core.drone_port import Telemetry
from lander_hil.core.observation import THRUST_FULL_SCALE
from lander_hil.core.events import Decision, MissionState
from lander_hil.core.pilot import Pilot
from lander_hil.types import PositionSetpoint
from lander_hil.evaluation.judge import EpisodeTrace
from lander_hil.evaluation.trace import TraceRecorder, WorldTruth

__all__ = ["LockstepDrone", "LockstepLoop", "TELEMETRY_EVERY"]

#: Battery telemetry is fed to the Pilot this often (ticks), as a 10 Hz log block would.
TELEMETRY_EVERY = 10

_FINISHED = (MissionState.DONE, MissionState.ABORTED)   # MissionState.finished, by identity


class LockstepDrone:
    """A SimRig's firmware emulator as a `DronePort` (sim/rig.py, sim/firmware.py)."""

    __slots__ = ("firmware", "report_thrust", "_ticks", "_thrust_read")

    def __init__(self, rig: Any, *, report_thrust: bool = False) -> None:
        self.firmware = rig.firmware
        #: report stabilizer.thrust every tick (a controller observes it)
        self.report_thrust = report_thrust
        self._ticks = 0
        self._thrust_read: float | None = None    # the thrust read at the previous tick (fraction)

    def send_setpoint(self, now: float, setpoint: PositionSetpoint) -> None:
        self.firmware.command_position(now, setpoint.x, setpoint.y, setpoint.z, math.degrees(setpoint.yaw))

    def send_stop(self, now: float) -> None:
        self.firmware.command_stop(now)

    def send_emergency_stop(self, now: float) -> None:
        self.firmware.emergency_stop(now)

    def telemetry(self, now: float) -> Telemetry | None:
        """The battery voltage and the supervisor's bits (supervisor.info: locked, crashed, ...) on
        the first tick and every TELEMETRY_EVERY-th after it, as the flight's log block reports them:
        the Pilot confirms an emergency stop and hears of a crash here as it does over the radio."""
        n = self._ticks
        self._ticks = n + 1
        fw = self.firmware
        thrust = None
        if self.report_thrust:
            read = fw.log_value("stabilizer.thrust") / THRUST_FULL_SCALE
            thrust = (now, read if self._thrust_read is None else self._thrust_read)   # the first: as it is
            self._thrust_read = read
        if n % TELEMETRY_EVERY:
            return None if thrust is None else Telemetry(thrust=thrust)
        return Telemetry(battery_v=fw.log_value("pm.vbat"), supervisor_info=fw.supervisor_info(), thrust=thrust)


class LockstepLoop:
    """A Pilot flying a SimRig, one control period at a time, recording the world's truth."""

    __slots__ = ("rig", "pilot", "drone", "recorder", "period_s", "motors_off", "ticks", "last_decision",
                 "_begun")

    def __init__(self, rig: Any, pilot: Pilot, recorder: TraceRecorder | None = None) -> None:
        self.rig = rig
        self.pilot = pilot
        self.drone = LockstepDrone(rig, report_thrust=wants_firmware_thrust(pilot.controller))
        self.recorder = recorder if recorder is not None else TraceRecorder(WorldTruth(rig.world))
        self.period_s = 1.0 / pilot.mission.control_rate_hz
        #: The motors have been stopped (sticky: the trace's motors_cut from the first stop on).
        self.motors_off = False
        self.ticks = 0
        self.last_decision: Decision | None = None
        self._begun: bool | None = None     # a tick begun (begin_tick): whether it asks the controller

    @property
    def t(self) -> float:
        """The rig's time (s)."""
        return self.rig.t

    @property
    def finished(self) -> bool:
        return self.pilot.state in _FINISHED

    def advance(self) -> None:
        """One control period of the rig; its mocap samples to the Pilot."""
        on_mocap = self.pilot.on_mocap
        for sample in self.rig.advance(self.period_s):
            on_mocap(sample)

    def tick(self) -> Decision:
        """The Pilot's tick at the rig's time, its decision to the firmware, the tick recorded."""
        if self._begun is not None:
            raise RuntimeError("a tick was begun (begin_tick): finish it with finish_tick")
        return self._recorded(control_tick(self.pilot, self.drone, self.rig.t))

    def begin_tick(self) -> bool:
        """`tick` cut in two, for the env (its agent decides between the halves): the telemetry in and
        the Pilot's begin_tick; True when this tick asks the controller (about pilot.drone, pilot.pad)."""
        if self._begun is not None:
            raise RuntimeError("begin_tick twice without finish_tick")
        self._begun = begin_control_tick(self.pilot, self.drone, self.rig.t)
        return self._begun

    @property
    def tick_begun(self) -> bool:
        return self._begun is not None

    def finish_tick(self) -> Decision:
        """The begun tick's second half: the controller asked inline (as Pilot.tick asks it), the
        decision to the firmware, the tick recorded."""
        asks, self._begun = self._begun, None
        if asks is None:
            raise RuntimeError("finish_tick without begin_tick")
        pilot, now = self.pilot, self.rig.t
        if not asks:
            return self._recorded(finish_control_tick(pilot, self.drone, now))
        try:
            answer = pilot.controller.command(now, pilot.drone, pilot.pad)
        except Exception as exc:  # noqa: BLE001 - the Pilot holds, then lands (as in Pilot.tick)
            return self._recorded(finish_control_tick(pilot, self.drone, now, error=exc))
        return self._recorded(finish_control_tick(pilot, self.drone, now, answer))

    def _recorded(self, decision: Decision) -> Decision:
        """The tick counted, the motors' state kept, the tick recorded at its own time."""
        self.ticks += 1
        if decision.stop_motors or decision.emergency_stop:
            self.motors_off = True
        self.recorder.record(self.rig.t, self.motors_off)
        self.last_decision = decision
        return decision

    def run(self, t_end_s: float) -> None:
        """advance + tick until the Pilot has finished or the rig reaches `t_end_s`.

        The two halves are written out here with local names (eval's hot path: three calls a tick
        less); tests/test_one_loop.py checks it flies what advance + begin_tick / finish_tick fly."""
        if self._begun is not None:
            raise RuntimeError("a tick was begun (begin_tick): finish it with finish_tick")
        rig, pilot, drone, period = self.rig, self.pilot, self.drone, self.period_s
        rig_advance, on_mocap, record = rig.advance, pilot.on_mocap, self.recorder.record
        ticks, motors_off, decision = self.ticks, self.motors_off, self.last_decision
        try:
            while pilot.state not in _FINISHED and rig.t < t_end_s:
                for sample in rig_advance(period):              # advance()
                    on_mocap(sample)
                now = rig.t                                     # tick()
                decision = control_tick(pilot, drone, now)
                ticks += 1
                if decision.stop_motors or decision.emergency_stop:
                    motors_off = True
                record(now, motors_off)
        finally:
            self.ticks, self.motors_off, self.last_decision = ticks, motors_off, decision

    def trace(self) -> EpisodeTrace:
        """The recorded ticks with the Pilot's events, for the judge."""
        pilot = self.pilot
        return self.recorder.trace([e.as_dict() for e in pilot.events], pilot.mission_start)
