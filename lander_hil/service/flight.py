"""The flight service: a thin asyncio shell that runs the sans-I/O Pilot against a real drone and mocap.

`run()` reads as the flight does: set up, fly, close, report.

- set up (`service/flight_setup.py`, its own small state machine): mocap -> link -> the drone's
  own state (a locked, crashed, tumbled or already flying drone is refused before anything is
  sent to it, and let go without a stop that could cut another station's flight) -> firmware
  params applied and read back -> onboard estimator reset and converged on extpose -> the drone's
  state again.  A failure there ends the flight with nothing but extpose and params sent.
- fly: every control period is one `core.control_step.control_tick(pilot, port, now, ask)` (the
  drone's telemetry in, the Pilot's tick, its decision out through `service.link_port.CflibDronePort`)
  and then one record (`recording.Recorder`: flight log and rerun) and one judge's trace row.
  Every decision is the Pilot's: the Pilot's own preflight (mocap rates, battery, volume,
  supervisor bits) -> takeoff -> ... -> a finished state; a lost link (telemetry says so) ends the
  flight in the Pilot; an emergency stop is the Pilot's to resend and to confirm.
- close: the final stops, the controller's worker, the mocap source, the link, the recordings.
- report: the Pilot's outcome (only a set-up failure or a bug in this shell gives its own).

What this shell owns::

    mocap source --sample--> Pilot.on_mocap ; drone pose --extpose--> link   (as samples arrive)
    100 Hz schedule --tick--> control_tick(pilot, port, now, ask=the controller's worker, waited for
        at most safety.controller_budget_s; inline if it cannot block) --Decision--> port
    SIGINT / SIGTERM --> Pilot.request_land ; a second one --> Pilot.emergency_stop (sent from the next tick)

Recording (flight log, rerun) happens after the datagram has gone, and a failure there never stops
the control loop: a flight-log file that cannot be written (disk full, a file-size limit, the
folder gone) is switched off with a `log_sink_failed` event (on stderr and in every sink that still
works), a rerun recording that fails is dropped the same way (`viewer_failed`), and the flight goes
on and lands (recording/recorder.py).
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from lander_hil.config.flight import FlightConfig
from lander_hil.core.control_step import control_tick
from lander_hil.core.events import MissionState
from lander_hil.service.link_port import CflibDronePort
from lander_hil.recording.flight_log import RRD_FILE, FlightLogWriter
from lander_hil.recording.recorder import FlightLogSink, Recorder, RerunSink
from lander_hil.service.controller_worker import ControllerWorker, InlineController, controller_runner
from lander_hil.service.flight_setup import DroneRefusedError, FlightSetup, FlightSetupError
from lander_hil.service.memory_probe import MemoryProbe
from lander_hil.service.scheduler import FixedRateScheduler
from lander_hil.service.timing import TimingMonitor, format_timing

__all__ = ["FlightPlan", "FlightReport", "FlightService", "FlightSetupError", "DroneRefusedError",
           "format_report", "FLIGHT_METRICS_NOTE"]

log = logging.getLogger(__name__)

#: Waiting for the first pose of each body before anything else (s).
MOCAP_WAIT_S = 5.0
#: Stops sent after the Pilot finishes, so a lost datagram cannot leave the motors running.
FINAL_STOPS = 5
#: Phase-lock the schedule to the drone's mocap frames (and run each tick on its frame) when the
#: mocap's rate is within this fraction of the control rate: a 100 Hz mocap and a 100 Hz loop.
#: Half the lock's largest slew (scheduler.MAX_PHASE_STEP_S per period, 1 %), so the lock keeps
#: up with any mocap clock this close; a real system's crystal is within ~0.01 %.  A mocap at
#: another rate (120, 240 Hz) runs the loop on its own fixed grid instead.
PHASE_LOCK_RATE_TOLERANCE = 0.005

EXIT_LANDED, EXIT_FAILED = 0, 1
#: The operator stopped the flight (Ctrl-C, SIGTERM): 128 + SIGINT, as a shell reports an
#: interrupted command.  Never 0, even when the drone happened to come down on the pad.
EXIT_OPERATOR_ABORT = 130


@dataclass
class FlightPlan:
    """Everything a flight needs, already validated by the command (nothing here is checked again)."""

    flight: FlightConfig
    controller: Any                           # a core Controller (TrackerController, PolicyController)
    controller_label: str                     # "tracker" or "policy model.pt" for the log and summary
    uri: str                                  # radio://... or udp://...
    mocap_uri: str                            # vrpn://...
    params: Mapping[str, float | int]         # firmware params, validated
    log_dir: Path                             # this flight's folder
    rrd_path: Path | None = None              # None: <log_dir>/flight.rrd
    spawn_viewer: bool = False
    viewer_port: int | None = None            # the spawned viewer's port (None: rerun's 9876)
    meta: dict[str, Any] = field(default_factory=dict)
    connect_timeout_s: float = 10.0
    estimator_timeout_s: float = 5.0
    mocap_wait_s: float = MOCAP_WAIT_S
    use_viewer: bool = True                   # False: no rerun at all (benchmarks)


@dataclass
class FlightReport:
    """How the flight ended: printed at the end and stored as summary.json."""

    outcome: str
    exit_code: int
    final_state: str
    log_dir: Path
    rrd_path: Path | None
    landing: dict[str, Any] | None
    timing: dict[str, Any]
    link_lost: bool = False
    emergency_stop: bool = False
    operator_abort: bool = False
    events: int = 0
    #: runtime-assurance hand-overs from the learned policy to the tracker (core/assurance.py)
    assurance_handovers: int = 0
    #: flight-log files switched off because they could not be written, and whether summary.json was
    log_failures: list[str] = field(default_factory=list)
    summary_written: bool = True

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["log_dir"], d["rrd_path"] = str(self.log_dir), (str(self.rrd_path) if self.rrd_path else None)
        return d


#: Where cflib caches the drone's TOCs between flights (faster connects).
TOC_CACHE_DIR = Path.home() / ".cache" / "lander-hil" / "cflib"


def _default_link_factory(uri: str, flight: FlightConfig) -> Any:
    from lander_hil.link import CrazyflieLink

    cache: str | None = None
    try:
        TOC_CACHE_DIR.mkdir(parents=True, exist_ok=True)
        cache = str(TOC_CACHE_DIR)
    except OSError:
        pass
    return CrazyflieLink(uri, cache_dir=cache, link_lost_after_s=flight.safety.link_lost_after_s)


def _default_mocap_factory(uri: str, bodies: list[str]) -> Any:
    from lander_hil.mocap import open_mocap

    return open_mocap(uri, bodies)


def _telemetry_values(tel: Any) -> dict[str, float]:
    """Numeric onboard values from the link's Telemetry (whatever shape it has)."""
    if tel is None:
        return {}
    if isinstance(tel, Mapping):
        raw = dict(tel)
    elif dataclasses.is_dataclass(tel):
        raw = {f.name: getattr(tel, f.name) for f in dataclasses.fields(tel)}
    else:
        raw = {k: v for k, v in vars(tel).items() if not k.startswith("_")} if hasattr(tel, "__dict__") else {}
    values = raw.pop("values", None)
    out: dict[str, float] = {}
    if isinstance(values, Mapping):
        raw.update(values)
    for k, v in raw.items():
        if k.endswith("_t"):
            continue  # receive times, not onboard values
        if isinstance(v, bool):
            out[k] = float(v)
        elif isinstance(v, (int, float)) and math.isfinite(float(v)):
            out[k] = float(v)
        elif isinstance(v, (tuple, list)) and len(v) <= 4 and all(isinstance(c, (int, float)) for c in v):
            for i, c in enumerate(v):
                out[f"{k}.{'xyzw'[i]}"] = float(c)
    return out


class FlightService:
    """Runs one flight.  `link_factory(uri, flight)` and `mocap_factory(uri, bodies)` default to the real ones."""

    def __init__(self, plan: FlightPlan, *, link_factory: Callable[[str, FlightConfig], Any] | None = None,
                 mocap_factory: Callable[[str, list[str]], Any] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 say: Callable[[str], None] = print) -> None:
        from lander_hil.core.pilot import Pilot
        from lander_hil.evaluation.trace import PilotEstimates, TraceRecorder

        self.plan = plan
        self.flight = plan.flight
        self._mocap_factory = mocap_factory or _default_mocap_factory
        self._clock = clock
        self._say = say
        self.drone_body = self.flight.mocap.drone_body
        self.pad_body = self.flight.mocap.pad_body
        # a flight always starts on the ground: the Pilot's preflight checks rates and battery
        self.pilot = Pilot(self.flight, plan.controller, airborne_start=False)
        self.timing = TimingMonitor(1.0 / self.flight.control_rate_hz, self.drone_body,
                                    (self.drone_body, self.pad_body))
        #: the judge's trace from what the mocap saw (the Pilot's estimates), one row a tick
        self.trace = TraceRecorder(PilotEstimates(self.pilot))
        self.scheduler: FixedRateScheduler | None = None
        self.recorder = Recorder(clock=clock, warn=self._warn)
        self.flog: FlightLogWriter | None = None
        self._log_sink: FlightLogSink | None = None
        self._seen: dict[str, int] = {self.drone_body: 0, self.pad_body: 0}
        self.setup = FlightSetup(plan, link_factory=link_factory or _default_link_factory, seen=self._seen,
                                 mocap_error=lambda: self._mocap_error, mocap_names=self._mocap_names,
                                 event=self._event, say=self._tell, meta=self.recorder.meta, clock=clock)
        self.link: Any = None
        self.port: CflibDronePort | None = None
        self.worker: ControllerWorker | InlineController | None = None
        self._signals = 0                 # SIGINT/SIGTERM so far: 1 lands, 2 emergency stop, 3 ends it
        self._setup_task: asyncio.Task[Any] | None = None
        self._phase_lock = False
        self._flying = False              # the control loop has commanded the drone
        self._loop_done = False
        self._shell_outcome = ""          # a set-up failure or a bug in this shell (not the Pilot's)
        self._mocap_error: str | None = None
        self._mocap_source: Any = None
        self._unlogged: list[Any] = []    # mocap samples to record after the next tick's datagram

    # --------------------------------------------------------------------------- messages
    def _event(self, now: float, kind: str, reason: str = "", data: Mapping[str, Any] | None = None,
               *, say: bool = True) -> None:
        """A decision of the shell itself (link up, params, signals): recorded like the Pilot's."""
        self.recorder.event(now, kind, reason, data)
        if say:
            self._tell(f"[{self.recorder.rel(now):7.2f} s] {kind}: {reason}")

    def _tell(self, line: str) -> None:
        """A line for the person at the bench; a closed or full stdout does not stop the flight."""
        try:
            self._say(line)
        except Exception:  # noqa: BLE001 - e.g. BrokenPipeError when piped into `head`
            pass

    def _warn(self, line: str) -> None:
        """A problem with the ground station itself, on stderr (which may be broken too)."""
        try:
            print(f"lander-hil fly: {line}", file=sys.stderr, flush=True)
        except Exception:  # noqa: BLE001
            pass

    def _mocap_names(self) -> str | None:
        """The names the mocap system announced (for a body that never comes), if it says."""
        summary = getattr(self._mocap_source, "announced_summary", None)
        return summary() if callable(summary) else None

    # --------------------------------------------------------------------------- signals
    def _on_signal(self, signame: str) -> None:
        now = self._clock()
        self._signals += 1
        if self._signals == 1:
            self._event(now, "operator_land", f"{signame}: landing now (again to stop the motors at once)")
            self.pilot.request_land(now, f"operator {signame}")
            if not self._flying and self._setup_task is not None:
                self._setup_task.cancel()
            return
        first = not self.pilot.emergency_stopped
        before = len(self.pilot.events)
        self.pilot.emergency_stop(now, f"second {signame}: emergency stop" if first else f"{signame} again")
        if not self._flying or self._loop_done or self.pilot.state.finished:
            # no tick will come: send it once now and record the Pilot's events here.  (In flight the
            # next tick, within one control period, sends it and again every tick for ESTOP_RESEND_S.)
            if first and self.port is not None:
                self.port.send_emergency_stop(now)
            self._record_events(self.pilot.events[before:])

    # --------------------------------------------------------------------------- mocap
    async def _pump_mocap(self, source: Any) -> None:
        """Every sample: Pilot, timing, extpose to the drone, then record it."""
        self._mocap_source = source   # for the names it announced, if a body never comes
        drone = self.drone_body
        setup, pilot, timing = self.setup, self.pilot, self.timing
        try:
            async for sample in source:
                pilot.on_mocap(sample)
                on_lock = None
                if sample.body == drone:
                    link = setup.link
                    if setup.drone_cleared and not link.link_lost and not pilot.emergency_stopped:
                        pose = sample.pose
                        link.send_extpose(pose.position, pose.orientation)
                    sched = self.scheduler
                    if self._phase_lock and sched is not None:
                        on_lock = sched.on_lock(sched.lock_to(sample.received_at))
                timing.on_mocap(sample.body, sample.received_at, on_lock=on_lock)
                if on_lock is not None and self.scheduler is not None:
                    self.scheduler.frame_arrived(sample.received_at)   # its tick runs on it
                if sample.body in self._seen:
                    self._seen[sample.body] += 1
                if self._flying and not self._loop_done:
                    self._unlogged.append(sample)   # recorded after the next tick's setpoint has gone
                else:
                    self._record_mocap(sample)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - the Pilot sees the mocap go stale and acts
            self._mocap_error = str(exc)
            self._event(self._clock(), "mocap_source_error", f"mocap stopped: {exc}")

    def _record_mocap(self, sample: Any) -> None:
        pose = sample.pose
        self.recorder.mocap(pose.t, sample.body, pose.position, pose.orientation, sample.received_at,
                            sample.source_time)

    # --------------------------------------------------------------------------- control
    def _record_events(self, events: list[Any]) -> None:
        """The Pilot's events: recorded, and told to the person at the bench."""
        rec = self.recorder
        for ev in events:
            rec.event(ev.t, ev.kind, ev.reason, ev.data)
            self._tell(f"[{rec.rel(ev.t):7.2f} s] {ev.kind}: {ev.reason}")

    def _record_tick(self, now: float, decision: Any, tick_timing: Any) -> None:
        """Everything about one tick, after the datagram has gone: mocap that came, the Pilot's
        events, the tick, the drone's telemetry and motor samples (each through every sink once)."""
        rec = self.recorder
        unlogged, self._unlogged = self._unlogged, []
        for sample in unlogged:
            self._record_mocap(sample)
        self._record_events(decision.events)
        pilot = self.pilot
        rec.tick(now, decision, pilot.drone, pilot.pad, pilot.controller, tick_timing,
                 self.drone_body, self.pad_body)
        link = self.link
        rec.telemetry_values(now, _telemetry_values(getattr(link, "telemetry", None)))
        drain = getattr(link, "drain_motor_samples", None)
        if drain is not None:
            for s in drain():
                rec.motors(s.received_t, s.drone_time_ms, s.m1, s.m2, s.m3, s.m4, s.vbat)

    async def _control_loop(self) -> None:
        """Tick -> send (control_tick), then record; until the Pilot says the flight is finished."""
        pilot, port, sched, rec = self.pilot, self.port, self.scheduler, self.recorder
        assert sched is not None and port is not None
        self._flying = True
        probe = MemoryProbe.from_env(self.plan.log_dir)   # off unless LANDER_HIL_MEMPROBE is set
        # the controller answers within the budget (from its own thread unless it cannot block), or
        # the Pilot holds / lands
        worker = self.worker = controller_runner(pilot.controller, clock=self._clock)
        budget = self.flight.controller_budget_s

        def ask(now: float, drone: Any, pad: Any) -> Any:
            return worker.ask(now, drone, pad, budget)

        while True:
            tick = await sched.next_tick()
            now = tick.woke_at
            decision = control_tick(pilot, port, now, ask)
            sent_at = self._clock()
            tt = self.timing.on_tick(deadline=tick.deadline, woke_at=tick.woke_at, sent_at=sent_at,
                                     missed=tick.missed, setpoint_sent=port.sent_setpoint)
            self.trace.record(now, decision.stop_motors)
            self._record_tick(now, decision, tt)
            rec.flush_if_due(sent_at)
            if probe is not None:
                probe.poll(sent_at)
            if decision.state.finished:
                for _ in range(FINAL_STOPS):
                    port.send_stop(self._clock())
                    await asyncio.sleep(0.01)
                break

    # --------------------------------------------------------------------------- run
    async def run(self) -> FlightReport:
        """Fly the plan; always returns a report (and leaves a readable log)."""
        loop = asyncio.get_running_loop()
        rrd = self._open_recording(loop)
        handled = self._handle_signals(loop)
        source = None
        pump: asyncio.Task[None] | None = None
        try:
            source = self._mocap_factory(self.plan.mocap_uri, [self.drone_body, self.pad_body])
            await source.__aenter__()
            pump = asyncio.create_task(self._pump_mocap(source), name="mocap pump")
            await self._set_up()
            await self._fly()
        except FlightSetupError as exc:
            self._shell_outcome = f"not flown: {exc}"
            # the same kind as the Pilot's failed checks (battery, rates, volume); stage tells them apart
            self._event(self._clock(), "preflight_failed", str(exc), {"stage": exc.stage})
        except Exception as exc:  # noqa: BLE001 - whatever it is, the drone is brought down and it is recorded
            self._shell_failed(exc)
        finally:
            for sig in handled:
                loop.remove_signal_handler(sig)
            await self._close(pump, source)
        return self._finish(rrd)

    def _open_recording(self, loop: asyncio.AbstractEventLoop) -> Path | None:
        """The flight log (always) and the rerun recording (unless off or unavailable)."""
        plan = self.plan
        meta = {"flight": self.flight.name, "scenario": self.flight.scenario,
                "controller": plan.controller_label, "uri": plan.uri, "mocap": plan.mocap_uri,
                "bodies": {"drone": self.drone_body, "pad": self.pad_body},
                "control_rate_hz": self.flight.control_rate_hz,
                "flight_config": self.flight.model_dump(mode="json"),
                "firmware_params": dict(plan.params), **plan.meta}
        start = self._clock()
        rec = self.recorder
        rec.t0 = start
        self.flog = FlightLogWriter(plan.log_dir, meta, t0=start, on_failure=rec.log_file_failed)
        self._log_sink = rec.add(FlightLogSink(self.flog))
        if not plan.use_viewer:
            return None
        rrd = plan.rrd_path or (plan.log_dir / RRD_FILE)
        from lander_hil.recording.viewer import FlightViewer

        try:
            viewer = FlightViewer(rrd_path=rrd, spawn=plan.spawn_viewer, viewer_port=plan.viewer_port,
                                  recording_name=f"{self.flight.name} {plan.controller_label}")
            viewer.scene(volume_min_m=self.flight.volume.min_m, volume_max_m=self.flight.volume.max_m,
                         pad_size_m=self.flight.pad.size_m)
        except Exception as exc:  # noqa: BLE001 - no viewer is no reason not to fly safely
            log.warning("rerun unavailable (%s): flying without a recording", exc)
            return None
        rec.add(RerunSink(viewer, t0=start, drone_body=self.drone_body, watch=not plan.spawn_viewer))
        rec.watch(loop)
        return rrd

    def _handle_signals(self, loop: asyncio.AbstractEventLoop) -> list[signal.Signals]:
        handled = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig.name)
                handled.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        return handled

    async def _set_up(self) -> None:
        """The set-up state machine (service/flight_setup.py), the schedule its preflight locks."""
        rate = self.flight.mocap.rate_hz
        self._phase_lock = abs(rate - self.flight.control_rate_hz) <= PHASE_LOCK_RATE_TOLERANCE * self.flight.control_rate_hz
        self.scheduler = FixedRateScheduler(self.flight.control_rate_hz, clock=self._clock,
                                            frame_trigger=self._phase_lock)
        self._setup_task = asyncio.create_task(self._run_setup(), name="flight setup")
        try:
            await self._setup_task
        except asyncio.CancelledError:
            if self._signals == 0:
                raise
            raise FlightSetupError("stopped by the operator before takeoff", self.setup.failed_stage()) from None

    async def _run_setup(self) -> None:
        try:
            await self.setup.run()
        finally:
            # the link is made in the LINK stage: it must be closed whatever happens after
            self.link = self.setup.link
            if self.link is not None and self.port is None:
                self.port = CflibDronePort(self.link)

    async def _fly(self) -> None:
        # A full garbage collection walks every object torch, cflib and rerun made (~200,000,
        # 60 ms here): collect once now, then freeze them so none lands in the flight.
        gc.collect()
        gc.freeze()
        assert self.scheduler is not None
        self.scheduler.resume()   # the phase lock made in preflight carries on
        try:
            await self._control_loop()
        finally:
            self._loop_done = True      # mocap is recorded as it comes until the source closes
            gc.unfreeze()
            if self.worker is not None:
                self.worker.close()

    def _shell_failed(self, exc: BaseException) -> None:
        """Not the Pilot's decision: a failure of this shell (or of the mocap client starting)."""
        if not self._flying:  # e.g. the mocap client refused to start: nothing was flown
            self._shell_outcome = f"not flown: {type(exc).__name__}: {exc}"
            self._event(self._clock(), "preflight_failed", self._shell_outcome, {"stage": "setup"})
            return
        log.exception("flight service failed")   # a bug in the shell while flying: motors off, record it
        self._shell_outcome = f"service error: {type(exc).__name__}: {exc}"
        if self.port is not None:
            try:
                self.port.send_stop(self._clock())
            except Exception:  # noqa: BLE001 - the link's own watchdog is the last resort
                pass
        self._event(self._clock(), "service_error", self._shell_outcome + " (motors stopped)")

    async def _close(self, pump: asyncio.Task[None] | None, source: Any) -> None:
        if pump is not None:
            pump.cancel()
            await asyncio.gather(pump, return_exceptions=True)
        if source is not None:
            try:
                await source.__aexit__(None, None, None)
            except Exception as exc:  # noqa: BLE001
                log.warning("closing the mocap source: %s", exc)
        if self.link is not None:
            try:
                # a drone this service never flew is let go without a stop: it may be flying
                # under another ground station, and a stop would cut its motors
                await asyncio.wait_for(self.link.close(command_motors=self._flying), 5.0)
            except Exception as exc:  # noqa: BLE001
                log.warning("closing the link: %s", exc)

    def _finish(self, rrd: Path | None) -> FlightReport:
        """Close the recordings, write the summary; the report."""
        rec, flog, log_sink = self.recorder, self.flog, self._log_sink
        assert flog is not None and log_sink is not None
        rec.close(leave_open=[log_sink])     # the rerun recording first: its failure is reported
        report = self._report(rrd)
        report.log_failures = rec.failed_parts()
        try:
            flog.write_summary(report.as_dict())
        except OSError as exc:
            report.summary_written = False
            self._warn(f"flight log: summary.json cannot be written ({exc.strerror or exc}); "
                       f"the outcome is printed below only")
        rec.close()
        return report

    # --------------------------------------------------------------------------- report
    def _report(self, rrd: Path | None) -> FlightReport:
        pilot = self.pilot
        state = pilot.state
        landing = self._landing_metrics()
        estop = pilot.emergency_stopped
        aborted = pilot.operator_abort        # an emergency stop says so itself
        if self._shell_outcome and not estop:
            outcome = f"operator abort ({self._shell_outcome})" if aborted else self._shell_outcome
        else:
            outcome = pilot.outcome or state.value
        link_lost = pilot.link_lost
        landed_on_pad = (state == MissionState.DONE and pilot.touchdown_where == "pad"
                         and not estop and not link_lost and not self._shell_outcome)
        exit_code = EXIT_LANDED if landed_on_pad else EXIT_FAILED
        if aborted:
            # an operator abort is not a landing, wherever the drone came down
            exit_code = EXIT_OPERATOR_ABORT
            if landing and "error" not in landing:
                landing = {**landing, "success": False, "operator_abort": True,
                           "outcome": f"operator abort: {landing.get('outcome', '')}".rstrip(": ")}
        shift = self.scheduler.phase_shift_total_s if self.scheduler else 0.0
        return FlightReport(outcome=outcome, exit_code=exit_code,
                            final_state=state.value, log_dir=self.plan.log_dir, rrd_path=rrd,
                            landing=landing, timing=self._timing_summary(shift), link_lost=link_lost,
                            emergency_stop=estop, operator_abort=aborted, events=len(pilot.events),
                            assurance_handovers=sum(1 for e in pilot.events if e.kind == "assurance_handover"))

    def _timing_summary(self, shift: float) -> dict[str, Any]:
        t = dict(self.timing.summary(shift))
        w = self.worker
        if w is not None:
            t.update(controller_budget_ms=round(self.flight.controller_budget_s * 1e3, 3),
                     controller_calls=w.calls, controller_overruns=self.pilot.controller_overruns,
                     controller_late_on_a_busy_machine=self.pilot.controller_waits,
                     controller_longest_in_budget_ms=round(w.longest_s * 1e3, 3),
                     controller_stuck_at_end=w.stuck, controller_thread=isinstance(w, ControllerWorker))
        sched = self.scheduler
        if self._phase_lock and sched is not None:
            t.update(phase_locked_at_end=sched.locked, phase_lock_losses=sched.lock_losses,
                     frames_ignored_by_lock=sched.frames_off_lock,
                     ticks_run_by_frame=sched.ticks_by_frame, ticks_without_frame=sched.ticks_without_frame)
        return t

    def _landing_metrics(self) -> dict[str, Any] | None:
        """The eval metrics (evaluation/judge.py) from what the mocap saw during the flight."""
        if len(self.trace) == 0:
            return None
        try:
            from lander_hil.evaluation.judge import WorldFacts, judge_episode

            trace = self.trace.trace([e.as_dict() for e in self.pilot.events], self.pilot.mission_start)
            facts = WorldFacts(pad_half_size_m=self.flight.pad.size_m / 2.0, episode_s=self.flight.episode_s)
            return judge_episode(trace, facts).as_dict()
        except Exception as exc:  # noqa: BLE001 - a summary problem must not hide the flight's end
            log.warning("landing metrics unavailable: %s", exc)
            return {"error": str(exc)}


#: What a flight's (and a dry run's) landing metrics measure, unlike eval's: said with them.
FLIGHT_METRICS_NOTE = ("from the takeoff off the floor, with the service's own takeoff and approach; "
                       "lander-hil eval starts each episode airborne, so its times and precisions are "
                       "not comparable with these")


def format_report(report: FlightReport) -> str:
    """The end-of-flight text for the person at the bench."""
    lines = [f"flight: {report.outcome} (final state {report.final_state}, exit {report.exit_code})"]
    m = report.landing
    if m and "error" not in m:
        parts = []
        for key, label, fmt in (("success", "success", "{}"), ("precision_m", "precision", "{:.3f} m"),
                                ("velocity_correlation", "velocity correlation", "{:.3f}"),
                                ("time_to_land_s", "time to land", "{:.2f} s")):
            if m.get(key) is not None:
                parts.append(f"{label} {fmt.format(m[key])}")
        if parts:
            lines.append("landing: " + ", ".join(parts)
                         + (" (operator abort: not a landing, wherever it came down)" if report.operator_abort
                            else ""))
            lines.append(f"  ({FLIGHT_METRICS_NOTE})")
    elif m:
        lines.append(f"landing: metrics unavailable ({m['error']})")
    if report.timing.get("ticks"):
        lines.append(format_timing(report.timing))
    lines.append(f"log: {report.log_dir}" + (f"  rerun: {report.rrd_path}" if report.rrd_path else ""))
    if report.log_failures or not report.summary_written:
        lost = list(report.log_failures) + ([] if report.summary_written else ["summary.json"])
        lines.append(f"log: cut short, could not be written: {', '.join(lost)}")
    return "\n".join(lines)
