"""The flight service: a thin asyncio shell that runs the sans-I/O Pilot against a real drone and mocap.

What it owns (and nothing else: every control and safety decision is the Pilot's)::

    mocap source --sample--> Pilot.on_mocap ; drone pose --extpose--> link   (as samples arrive)
    100 Hz schedule --tick--> Pilot.begin_tick(now) [-> ControllerWorker.ask: the controller in its
        own thread, waited for at most safety.controller_budget_s; inline if it cannot block]
        -> Pilot.finish_tick
        --Decision--> link.send_position_setpoint / send_stop
    link.telemetry --> Pilot.on_telemetry (battery, link up, the onboard estimate)
    SIGINT / SIGTERM --> Pilot.request_land ; a second one --> link.emergency_stop, sent again every
        tick for ESTOP_RESEND_S, and the log kept for ESTOP_RECORD_S

The order of a flight: mocap first, both bodies seen, link up, the drone's own state checked
(supervisor bits and stabilizer.stop: a locked, crashed, tumbled or already flying drone is refused
before anything is sent to it, and let go without a stop that could cut another station's flight),
then extpose streamed, firmware params applied and read back, the onboard estimator reset and
converged, the drone's state checked again, then the Pilot's own preflight (mocap rates, battery,
volume, supervisor bits) -> takeoff -> ... -> DONE.  Anything that fails before the first setpoint
ends the flight with nothing but extpose and params sent.

The hot path is: tick -> Pilot.begin_tick -> controller (worker thread, or inline) -> Pilot.finish_tick -> link call.  Logging (flight log, rerun) happens after the
datagram has gone, and a failure there never stops the control loop: a flight-log stream that
cannot be written (disk full, a file-size limit, the folder gone) is switched off with a
`log_sink_failed` event (on stderr and in every sink that still works), a rerun recording that
fails is dropped the same way (`viewer_failed`), and the flight goes on and lands.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
from array import array
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from lander_hil.config.flight import FlightConfig
from lander_hil.core.events import Decision, MissionState
from lander_hil.service.controller_worker import ControllerWorker, InlineController, controller_runner
from lander_hil.service.flight_log import RRD_FILE, FlightLogWriter, LogSinkFailure
from lander_hil.service.memory_probe import MemoryProbe
from lander_hil.service.scheduler import FixedRateScheduler
from lander_hil.service.timing import TimingMonitor, format_timing

log = logging.getLogger(__name__)

#: Waiting for the first pose of each body before anything else (s).
MOCAP_WAIT_S = 5.0
#: Stops sent after the Pilot finishes, so a lost datagram cannot leave the motors running.
FINAL_STOPS = 5
#: Telemetry log rows are written at most this often per value (s).
TELEMETRY_LOG_PERIOD_S = 0.1
#: Phase-lock the schedule to the drone's mocap frames (and run each tick on its frame) when the
#: mocap's rate is within this fraction of the control rate: a 100 Hz mocap and a 100 Hz loop.
#: Half the lock's largest slew (scheduler.MAX_PHASE_STEP_S per period, 1 %), so the lock keeps
#: up with any mocap clock this close; a real system's crystal is within ~0.01 %.  A mocap at
#: another rate (120, 240 Hz) runs the loop on its own fixed grid instead.
PHASE_LOCK_RATE_TOLERANCE = 0.005

EXIT_LANDED, EXIT_FAILED = 0, 1
#: After an emergency stop: it is sent again (with a stop setpoint) every tick for this long (s), one
#: lost datagram must not leave the motors running, and the loop keeps recording (mocap, telemetry,
#: the supervisor's locked bit that confirms it) for this long (s) before the service shuts down.
ESTOP_RESEND_S = 0.5
ESTOP_RECORD_S = 1.5
#: How often the rerun recording's sink is checked for a failed write (s); off the control loop.
VIEWER_CHECK_PERIOD_S = 1.0
#: The operator stopped the flight (Ctrl-C, SIGTERM): 128 + SIGINT, as a shell reports an
#: interrupted command.  Never 0, even when the drone happened to come down on the pad.
EXIT_OPERATOR_ABORT = 130

#: One row of the judge's trace per tick: time, drone pose/velocity, pad position/velocity, cut.
#: It is the only thing kept for the end-of-flight judge that grows with the flight: 18 doubles =
#: 144 bytes a tick, 0.82 MiB a minute at 100 Hz, bounded by the flight's time cap (episode_s,
#: at most 600 s: 8.2 MiB, plus the landing after it).  The timing figures are bounded rings
#: (service/timing.py); the Pilot's events are one per decision, not per tick.
TRACE_FIELDS = ("t", "dx", "dy", "dz", "dqx", "dqy", "dqz", "dqw", "dvx", "dvy", "dvz",
                "px", "py", "pz", "pvx", "pvy", "pvz", "cut")


class FlightSetupError(RuntimeError):
    """Something needed before takeoff failed (link, params, estimator, mocap): nothing was flown."""

    stage = "setup"


class DroneRefusedError(FlightSetupError):
    """The drone's own state forbids taking it over (locked, crashed, tumbled, already flying)."""

    stage = "drone_state"


#: Longest wait (s) for the drone's first supervisor state after the link is up (the status log
#: block comes every 0.1 s).
SUPERVISOR_WAIT_S = 2.0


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

        self.plan = plan
        self.flight = plan.flight
        self._link_factory = link_factory or _default_link_factory
        self._mocap_factory = mocap_factory or _default_mocap_factory
        self._clock = clock
        self._say = say
        self.drone_body = self.flight.mocap.drone_body
        self.pad_body = self.flight.mocap.pad_body
        # a flight always starts on the ground: the Pilot's preflight checks rates and battery
        self.pilot = Pilot(self.flight, plan.controller, airborne_start=False)
        self.timing = TimingMonitor(1.0 / self.flight.control_rate_hz, self.drone_body,
                                    (self.drone_body, self.pad_body))
        self.scheduler: FixedRateScheduler | None = None
        self.link: Any = None
        self.flog: FlightLogWriter | None = None
        self.viewer: Any = None
        self._seen: dict[str, int] = {self.drone_body: 0, self.pad_body: 0}
        self._signals = 0
        self._setup_task: asyncio.Task[Any] | None = None
        self._emergency = False
        self._estop_at = self._estop_record_until = 0.0
        self._estop_sent = 0
        self._estop_confirmed = False
        self._loop_done = False
        self._link_lost = False
        self._phase_lock = False
        self._outcome = ""
        self._tel_last: dict[str, tuple[float, float]] = {}
        self._log_errors = 0
        self._mocap_error: str | None = None
        self._mocap_source: Any = None
        self._flying = False
        self._drone_cleared = False   # the drone's state was checked: extpose may go to it
        # the judge's trace, one row per tick (TRACE_FIELDS); array('d') keeps it at 8 bytes a value
        self._trace = array("d")
        self._unlogged: list[Any] = []
        self._viewer_stop = threading.Event()
        self._viewer_failure: str | None = None
        self.worker: ControllerWorker | InlineController | None = None

    # --------------------------------------------------------------------------- logging
    def _event(self, now: float, kind: str, reason: str = "", data: Mapping[str, Any] | None = None,
               *, say: bool = True) -> None:
        """A decision of the shell itself (link up, params, signals): logged like the Pilot's."""
        flog = self.flog
        t = flog.rel(now) if flog is not None else 0.0
        if flog is not None:
            self._guard(flog.event, now, kind, reason, data)
        if self.viewer is not None:
            self._guard_viewer(self.viewer.event, t, kind, reason)
        if say:
            self._tell(f"[{t:7.2f} s] {kind}: {reason}")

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

    def _guard(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        """Logging must never stop the control loop: report its first failure, then count them."""
        try:
            fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001
            self._log_errors += 1
            if self._log_errors == 1:
                self._warn(f"writing the flight log failed (control continues): {type(exc).__name__}: {exc}")
                log.debug("flight log write failed", exc_info=True)

    def _guard_viewer(self, fn: Callable[..., Any], *args: Any) -> None:
        """A rerun call; if it fails the recording is dropped for the rest of the flight."""
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001
            self._viewer_failed(f"{type(exc).__name__}: {exc}")

    def _viewer_failed(self, reason: str) -> None:
        """Drop the rerun recording (its sink failed); the flight log and the flight go on."""
        viewer, self.viewer = self.viewer, None
        if viewer is None:
            return
        self._viewer_failure = reason
        self._viewer_stop.set()
        try:
            viewer.abandon()
        except Exception:  # noqa: BLE001
            pass
        now = self._clock()
        message = (f"rerun recording {viewer.rrd_path or ''} failed ({reason}); "
                   "it is off for the rest of the flight, which goes on")
        self._warn(message)
        self._event(now, "viewer_failed", message, {"reason": reason}, say=False)

    def _on_log_failure(self, failure: LogSinkFailure) -> None:
        """FlightLogWriter switched a file off: say so on stderr and in every sink still working."""
        self._warn(failure.sentence())
        flog = self.flog
        if flog is not None:
            now = self._clock()
            flog.event(now, "log_sink_failed", failure.sentence(), {"sink": failure.sink, "reason": failure.reason})
            if self.viewer is not None:
                self._guard_viewer(self.viewer.event, flog.rel(now), "log_sink_failed", failure.sentence())

    def _watch_viewer(self, loop: asyncio.AbstractEventLoop) -> None:
        """Thread: rerun reports a failed file write only to a flush; flush it here, off the loop."""
        while not self._viewer_stop.wait(VIEWER_CHECK_PERIOD_S):
            viewer = self.viewer
            if viewer is None:
                return
            try:
                viewer.check_sink()
            except Exception as exc:  # noqa: BLE001
                try:
                    loop.call_soon_threadsafe(self._viewer_failed, str(exc))
                except RuntimeError:
                    pass   # the loop is gone: the flight is over
                return

    # --------------------------------------------------------------------------- signals
    def _on_signal(self, signame: str) -> None:
        now = self._clock()
        self._signals += 1
        if self._signals == 1:
            self._event(now, "operator_land", f"{signame}: landing now (again to stop the motors at once)")
            self.pilot.request_land(now, f"operator {signame}")
            if not self._flying and self._setup_task is not None:
                self._setup_task.cancel()
        else:
            self._emergency_stop(now, f"second {signame}: emergency stop")

    def _emergency_stop(self, now: float, reason: str) -> None:
        if self._emergency:
            if self._signals > 2 and self._estop_record_until > now:
                self._estop_record_until = now      # a third Ctrl-C: stop recording, shut down now
            return
        self._emergency = True
        self._estop_at, self._estop_record_until = now, now + ESTOP_RECORD_S
        if self.link is not None:
            try:
                self._send_estop()
            except Exception as exc:  # noqa: BLE001 - we still record that we tried (and try again)
                reason += f" (sending it failed: {exc})"
        self._event(now, "emergency_stop", reason + f"; sent again every tick for {ESTOP_RESEND_S:g} s")

    def _send_estop(self) -> None:
        self.link.emergency_stop()
        self.link.send_stop()
        self._estop_sent += 1

    def _estop_tick(self, now: float, tick: Any) -> bool:
        """One tick after an emergency stop: send it again, watch for the drone's lock, record."""
        link = self.link
        since = now - self._estop_at
        sent_at = self._clock()
        if link is not None and not self._link_lost and since <= ESTOP_RESEND_S:
            try:
                self._send_estop()
                sent_at = self._clock()
            except Exception:  # noqa: BLE001 - the next tick tries again
                pass
        self._feed_telemetry(now)
        tel = getattr(link, "telemetry", None)
        if not self._estop_confirmed and tel is not None and getattr(tel, "locked", None) \
                and (getattr(tel, "supervisor_t", None) or 0.0) >= self._estop_at:
            self._estop_confirmed = True
            self._event(now, "emergency_stop_confirmed", f"the drone reports its supervisor locked "
                        f"{since:.2f} s after the emergency stop", {"sent": self._estop_sent})
        decision = Decision(None, True, [], self.pilot.state)
        tt = self.timing.on_tick(deadline=tick.deadline, woke_at=tick.woke_at, sent_at=sent_at,
                                 missed=tick.missed, setpoint_sent=False)
        self._trace_row(now, True)
        self._log_telemetry_now(now)
        self._guard(self._record_tick, now, decision, tt)
        self.flog.flush_if_due(sent_at)  # type: ignore[union-attr]
        if now < self._estop_record_until:
            return True
        if not self._estop_confirmed:
            self._event(now, "emergency_stop_unconfirmed",
                        f"sent {self._estop_sent} times; no telemetry showed the drone locked "
                        f"within {since:.2f} s: check that its motors are off", {"sent": self._estop_sent})
        return False

    # --------------------------------------------------------------------------- mocap
    async def _pump_mocap(self, source: Any) -> None:
        """Every sample: Pilot, timing, extpose to the drone, then log."""
        self._mocap_source = source   # for the names it announced, if a body never comes
        drone = self.drone_body
        try:
            async for sample in source:
                self.pilot.on_mocap(sample)
                pose = sample.pose
                on_lock = None
                if sample.body == drone:
                    if self._drone_cleared and not self._emergency and not self._link_lost:
                        self.link.send_extpose(pose.position, pose.orientation)
                    if self._phase_lock and self.scheduler is not None:
                        sched = self.scheduler
                        error = sched.lock_to(sample.received_at)
                        on_lock = sched.on_lock(error)
                self.timing.on_mocap(sample.body, sample.received_at, on_lock=on_lock)
                if on_lock is not None and self.scheduler is not None:
                    self.scheduler.frame_arrived(sample.received_at)   # its tick runs on it
                if sample.body in self._seen:
                    self._seen[sample.body] += 1
                if self._flying and not self._loop_done:
                    self._unlogged.append(sample)   # logged after the next tick's setpoint has gone
                else:
                    self._guard(self._log_mocap, sample)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - the Pilot sees the mocap go stale and acts
            self._mocap_error = str(exc)
            self._event(self._clock(), "mocap_source_error", f"mocap stopped: {exc}")

    def _log_mocap(self, sample: Any) -> None:
        flog, pose = self.flog, sample.pose
        if flog is None:
            return
        p, q = pose.position, pose.orientation
        flog.write("mocap", pose.t, body=sample.body, x=p[0], y=p[1], z=p[2], qx=q[0], qy=q[1], qz=q[2],
                   qw=q[3], received_at=round(flog.rel(sample.received_at), 6),
                   source_time=sample.source_time)
        if self.viewer is not None:
            which = "drone" if sample.body == self.drone_body else "pad"
            self._guard_viewer(self.viewer.pose, flog.rel(pose.t), which, p, q)

    async def _wait_for_bodies(self) -> None:
        deadline = self._clock() + self.plan.mocap_wait_s
        while self._clock() < deadline:
            if all(self._seen.values()):
                return
            if self._mocap_error:
                break
            await asyncio.sleep(0.02)
        missing = [b for b, n in self._seen.items() if not n]
        why = f" ({self._mocap_error})" if self._mocap_error else ""
        summary = getattr(self._mocap_source, "announced_summary", None)
        has = f"; the mocap system has: {summary()}" if callable(summary) else ""
        raise FlightSetupError(f"no pose of {', '.join(repr(b) for b in missing)} from {self.plan.mocap_uri} "
                               f"within {self.plan.mocap_wait_s:g} s{why}{has}: is the mocap running and are the "
                               f"rigid bodies named like mocap.drone_body / mocap.pad_body in the flight file?")

    # --------------------------------------------------------------------------- setup
    async def _setup_link(self) -> None:
        now = self._clock
        link = self._link_factory(self.plan.uri, self.flight)
        self.link = link
        self._say(f"connecting to {self.plan.uri} ...")
        try:
            await link.connect(timeout_s=self.plan.connect_timeout_s)
        except Exception as exc:  # noqa: BLE001
            raise FlightSetupError(f"cannot connect to the Crazyflie at {self.plan.uri}: {exc}") from exc
        self._event(now(), "link_up", f"connected to {self.plan.uri}")
        await self._check_drone_state("before configuring it")
        self._drone_cleared = True
        if self.plan.params:
            try:
                read_back = await link.apply_params(dict(self.plan.params))
            except Exception as exc:  # noqa: BLE001
                raise FlightSetupError(f"firmware params were not applied: {exc}") from exc
            applied = {"params": dict(self.plan.params), "read_back": dict(read_back or {})}
            self._event(now(), "params_applied", f"{len(self.plan.params)} firmware params set and read back",
                        applied)
            if self.flog is not None:
                self._guard(self.flog.update_meta, firmware_params_applied=applied)
        try:
            await link.reset_estimator(timeout_s=self.plan.estimator_timeout_s)
        except Exception as exc:  # noqa: BLE001
            raise FlightSetupError(f"the drone's estimator did not converge on the mocap pose: {exc}") from exc
        self._event(now(), "estimator_converged", "onboard estimator reset and converged on extpose")
        await self._check_drone_state("after configuring it")

    async def _check_drone_state(self, when: str) -> None:
        """Refuse a drone whose supervisor says it is locked, crashed, tumbled or already flying."""
        from lander_hil.firmware.supervisor import refusal_reasons

        link = self.link
        try:
            info = await link.wait_for_supervisor(SUPERVISOR_WAIT_S)
        except Exception as exc:  # noqa: BLE001
            raise DroneRefusedError(f"cannot read the drone's state: {exc}") from exc
        stop_value = None
        try:
            raw = link.param_values().get("stabilizer.stop")
            stop_value = int(float(raw)) if raw not in (None, "") else None
        except Exception:  # noqa: BLE001 - a drone without the param: the supervisor bits decide
            pass
        if info is None:
            self._event(self._clock(), "drone_state_unknown",
                        "the drone logs no supervisor.info (old firmware?): lock, crash and "
                        "flying state not checked")
        # a plain "cannot fly" may pass by itself: the Pilot's preflight waits for it (up to
        # safety.preflight_timeout_s); lock, crash, tumble and flying refuse now
        reasons = refusal_reasons(info, stabilizer_stop=stop_value, include_cannot_fly=False)
        data = {"supervisor_info": info, "stabilizer_stop": stop_value, "when": when}
        if reasons:
            self._event(self._clock(), "drone_refused", "; ".join(reasons), {**data, "reasons": reasons})
            raise DroneRefusedError("the drone refused " + when + ": " + "; ".join(reasons))
        self._event(self._clock(), "drone_state_ok",
                    f"the drone may fly ({when}; supervisor.info "
                    f"{'unknown' if info is None else f'0x{info:04x}'})", data, say=False)

    # --------------------------------------------------------------------------- control
    def _feed_telemetry(self, now: float) -> None:
        link = self.link
        lost = bool(getattr(link, "link_lost", False))
        tel = getattr(link, "telemetry", None)
        battery = getattr(tel, "battery_v", None) if tel is not None else None
        if battery is not None and not (isinstance(battery, (int, float)) and math.isfinite(battery)):
            battery = None
        info = getattr(tel, "supervisor_info", None) if tel is not None else None
        onboard = None
        if tel is not None:
            est_t, pos, vel = (getattr(tel, "estimate_t", None), getattr(tel, "position", None),
                               getattr(tel, "velocity", None))
            if est_t is not None and pos is not None and vel is not None:
                onboard = (est_t, pos, vel)
        self.pilot.on_telemetry(now, battery_v=battery, link_ok=not lost,
                                supervisor_info=info if isinstance(info, int) else None, onboard=onboard)
        if lost and not self._link_lost:
            self._link_lost = True

    def _log_telemetry_now(self, now: float) -> None:
        """Telemetry rows, after the tick's datagram has gone (writing them is not latency)."""
        tel = getattr(self.link, "telemetry", None)
        if self.flog is not None and tel is not None:
            self._guard(self._log_telemetry, now, tel)
        if self.flog is not None:
            self._guard(self._log_motors)

    def _log_motors(self) -> None:
        """The motor block's samples since the last tick, one row each (link.drain_motor_samples)."""
        drain = getattr(self.link, "drain_motor_samples", None)
        if drain is None or self.flog is None:
            return
        for s in drain():
            self.flog.write("motors", s.received_t, drone_time_ms=s.drone_time_ms, m1=s.m1, m2=s.m2, m3=s.m3,
                            m4=s.m4, vbat=round(s.vbat, 4))

    def _log_telemetry(self, now: float, tel: Any) -> None:
        for name, value in _telemetry_values(tel).items():
            last = self._tel_last.get(name)
            if last is not None and (now - last[0] < TELEMETRY_LOG_PERIOD_S or last[1] == value):
                continue
            self._tel_last[name] = (now, value)
            self.flog.write("telemetry", now, name=name, value=value)  # type: ignore[union-attr]
            if self.viewer is not None:
                self._guard_viewer(self.viewer.telemetry, self.flog.rel(now), name, value)  # type: ignore[union-attr]

    def _record_tick(self, now: float, decision: Decision, tick_timing: Any) -> None:
        """Everything about one tick, after the datagram has gone: flight log, then rerun."""
        flog = self.flog
        assert flog is not None
        unlogged, self._unlogged = self._unlogged, []
        for sample in unlogged:
            self._log_mocap(sample)
        for ev in decision.events:
            flog.event(ev.t, ev.kind, ev.reason, ev.data)
            self._tell(f"[{flog.rel(ev.t):7.2f} s] {ev.kind}: {ev.reason}")
        sp = decision.setpoint
        if sp is not None:
            flog.write("setpoint", now, x=sp.x, y=sp.y, z=sp.z, yaw=sp.yaw, stop=0)
        elif decision.stop_motors:
            flog.write("setpoint", now, x=None, y=None, z=None, yaw=None, stop=1)
        d, p = self.pilot.drone, self.pilot.pad
        obs = action = None
        if d is not None and p is not None:
            row = {}
            for who, e in (("drone", d), ("pad", p)):
                for a, v in zip("xyz", e.position):
                    row[f"{who}_{a}"] = v
                for a, v in zip("xyz", e.velocity):
                    row[f"{who}_v{a}"] = v
                for a, v in zip("xyz", e.angular_velocity):
                    row[f"{who}_w{a}"] = v
                row[f"{who}_age_s"] = round(e.age(now), 6)
            for a, v in zip(("qx", "qy", "qz", "qw"), d.orientation):
                row[f"drone_{a}"] = v
            row["state"] = decision.state.value
            row["cut"] = int(decision.stop_motors)
            flog.write("estimate", now, **row)
            obs = getattr(self.pilot.controller, "last_observation", None)
            if obs is None:
                from lander_hil.core.observation import build_observation
                obs = build_observation(d, p)
            flog.write_observation(now, obs)
            action = getattr(self.pilot.controller, "last_action", None)
            if action is not None:
                flog.write_vector("action", now, "a", action)
        tt = tick_timing
        ages = tt.ages_s
        flog.write("timing", now, period_s=tt.period_s, latency_s=tt.latency_s, compute_s=round(tt.compute_s, 7),
                   drone_age_s=ages.get(self.drone_body), pad_age_s=ages.get(self.pad_body))
        if self.viewer is not None:
            self._guard_viewer(self._view_tick, flog.rel(now), decision, obs, action, tt)

    def _view_tick(self, t: float, decision: Decision, obs: Any, action: Any, tt: Any) -> None:
        """The rerun side of one tick (a failure here drops only the recording)."""
        viewer, flog = self.viewer, self.flog
        assert viewer is not None and flog is not None
        for ev in decision.events:
            viewer.event(flog.rel(ev.t), ev.kind, ev.reason)
        sp = decision.setpoint
        if sp is not None:
            viewer.setpoint(t, sp.x, sp.y, sp.z, sp.yaw)
        elif decision.stop_motors:
            viewer.setpoint(t, math.nan, math.nan, math.nan, math.nan, stop=True)
        d, p = self.pilot.drone, self.pilot.pad
        if obs is not None and d is not None and p is not None:
            viewer.observation(t, obs)
            if action is not None:
                viewer.vector(t, "action", action, "a")
            viewer.velocities(t, d.velocity, p.velocity)
        viewer.timing(t, latency_s=tt.latency_s, period_s=tt.period_s, compute_s=tt.compute_s,
                      drone_age_s=tt.ages_s.get(self.drone_body))

    def _trace_row(self, now: float, cut: bool) -> None:
        d, p = self.pilot.drone, self.pilot.pad
        if d is None or p is None or self.pilot.mission_start is None:
            return
        self._trace.extend((now, *d.position, *d.orientation, *d.velocity, *p.position, *p.velocity,
                            1.0 if cut else 0.0))

    async def _control_loop(self) -> None:
        link, pilot = self.link, self.pilot
        sched = self.scheduler
        assert sched is not None and self.flog is not None
        self._flying = True
        probe = MemoryProbe.from_env(self.plan.log_dir)   # off unless LANDER_HIL_MEMPROBE is set
        # the controller answers within the budget (from its own thread unless it cannot block), or
        # the Pilot holds / lands
        worker = self.worker = controller_runner(pilot.controller, clock=self._clock)
        budget = self.flight.controller_budget_s
        while True:
            tick = await sched.next_tick()
            now = tick.woke_at
            if self._emergency:
                if self._estop_tick(now, tick):
                    continue
                break
            self._feed_telemetry(now)
            if pilot.begin_tick(now):
                answer, error, late_since, overran = worker.ask(now, pilot.drone, pilot.pad, budget)
                decision = pilot.finish_tick(now, answer, error=error, late_since=late_since, overran=overran)
            else:
                decision = pilot.finish_tick(now)
            sp = decision.setpoint
            if self._link_lost:
                sent_at = self._clock()
            elif sp is not None:
                link.send_position_setpoint(sp.x, sp.y, sp.z, math.degrees(sp.yaw))
                sent_at = self._clock()
            elif decision.stop_motors:
                link.send_stop()
                sent_at = self._clock()
            else:
                sent_at = self._clock()
            tt = self.timing.on_tick(deadline=tick.deadline, woke_at=tick.woke_at, sent_at=sent_at,
                                     missed=tick.missed, setpoint_sent=sp is not None and not self._link_lost)
            self._trace_row(now, decision.stop_motors)
            self._log_telemetry_now(now)
            self._guard(self._record_tick, now, decision, tt)
            self.flog.flush_if_due(sent_at)
            if probe is not None:
                probe.poll(sent_at)
            if self._link_lost:
                self._outcome = "radio link lost"
                self._event(self._clock(), "flight_ended", "radio link lost: the firmware watchdog "
                            "brings the drone down; check the radio and the drone")
                break
            if decision.state.finished:
                for _ in range(FINAL_STOPS):
                    link.send_stop()
                    await asyncio.sleep(0.01)
                break

    # --------------------------------------------------------------------------- run
    async def run(self) -> FlightReport:
        """Fly the plan; always returns a report (and leaves a readable log)."""
        plan = self.plan
        loop = asyncio.get_running_loop()
        start = self._clock()
        meta = {"flight": self.flight.name, "scenario": self.flight.scenario,
                "controller": plan.controller_label, "uri": plan.uri, "mocap": plan.mocap_uri,
                "bodies": {"drone": self.drone_body, "pad": self.pad_body},
                "control_rate_hz": self.flight.control_rate_hz,
                "flight_config": self.flight.model_dump(mode="json"),
                "firmware_params": dict(plan.params), **plan.meta}
        self.flog = FlightLogWriter(plan.log_dir, meta, t0=start, on_failure=self._on_log_failure)
        rrd = plan.rrd_path or (plan.log_dir / RRD_FILE)
        if plan.use_viewer:
            from lander_hil.service.viewer import FlightViewer

            try:
                self.viewer = FlightViewer(rrd_path=rrd, spawn=plan.spawn_viewer, viewer_port=plan.viewer_port,
                                           recording_name=f"{self.flight.name} {plan.controller_label}")
                self.viewer.scene(volume_min_m=self.flight.volume.min_m, volume_max_m=self.flight.volume.max_m,
                                  pad_size_m=self.flight.pad.size_m)
            except Exception as exc:  # noqa: BLE001 - no viewer is no reason not to fly safely
                log.warning("rerun unavailable (%s): flying without a recording", exc)
                self.viewer, rrd = None, None
        else:
            rrd = None
        if self.viewer is not None and not plan.spawn_viewer:
            # file only: a failed write shows at a flush.  (With a live viewer a flush also waits on
            # the viewer, and closing its window must not drop the recording.)
            threading.Thread(target=self._watch_viewer, args=(loop,), name="rerun sink check",
                             daemon=True).start()
        handled = []
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self._on_signal, sig.name)
                handled.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):
                pass
        rate = self.flight.mocap.rate_hz
        self._phase_lock = abs(rate - self.flight.control_rate_hz) <= PHASE_LOCK_RATE_TOLERANCE * self.flight.control_rate_hz
        self.scheduler = FixedRateScheduler(self.flight.control_rate_hz, clock=self._clock,
                                            frame_trigger=self._phase_lock)
        pump: asyncio.Task[None] | None = None
        source = None
        try:
            source = self._mocap_factory(plan.mocap_uri, [self.drone_body, self.pad_body])
            await source.__aenter__()
            pump = asyncio.create_task(self._pump_mocap(source), name="mocap pump")
            self._setup_task = asyncio.create_task(self._setup(), name="flight setup")
            try:
                await self._setup_task
            except asyncio.CancelledError:
                if self._signals == 0:
                    raise
                raise FlightSetupError("stopped by the operator before takeoff") from None
            # A full garbage collection walks every object torch, cflib and rerun made (~200,000,
            # 60 ms here): collect once now, then freeze them so none lands in the flight.
            gc.collect()
            gc.freeze()
            self.scheduler.resume()   # the phase lock made in preflight carries on
            try:
                await self._control_loop()
            finally:
                self._loop_done = True      # mocap is logged as it comes until the source closes
                gc.unfreeze()
                if self.worker is not None:
                    self.worker.close()
        except FlightSetupError as exc:
            self._outcome = f"not flown: {exc}"
            # the same kind as the Pilot's failed checks (battery, rates, volume); stage tells them apart
            self._event(self._clock(), "preflight_failed", str(exc), {"stage": exc.stage})
        except Exception as exc:  # noqa: BLE001
            if not self._flying:  # e.g. the mocap client refused to start: nothing was flown
                self._outcome = f"not flown: {type(exc).__name__}: {exc}"
                self._event(self._clock(), "preflight_failed", self._outcome, {"stage": "setup"})
            else:  # a bug in the shell while flying: motors off, record it
                log.exception("flight service failed")
                self._outcome = f"service error: {type(exc).__name__}: {exc}"
                if self.link is not None and not self._link_lost:
                    try:
                        self.link.send_stop()
                    except Exception:  # noqa: BLE001
                        pass
                self._event(self._clock(), "service_error", self._outcome + " (motors stopped)")
        finally:
            for sig in handled:
                loop.remove_signal_handler(sig)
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
        self._viewer_stop.set()
        if self.viewer is not None:
            viewer = self.viewer
            self._guard_viewer(viewer.close)
        report = self._report(rrd)
        report.log_failures = sorted(self.flog.failed) + ([rrd.name] if rrd and self._viewer_failure else [])
        try:
            self.flog.write_summary(report.as_dict())
        except OSError as exc:
            report.summary_written = False
            self._warn(f"flight log: summary.json cannot be written ({exc.strerror or exc}); "
                       f"the outcome is printed below only")
        self.flog.close()
        return report

    async def _setup(self) -> None:
        await self._wait_for_bodies()
        self._event(self._clock(), "mocap_up", f"both bodies seen on {self.plan.mocap_uri}",
                    {b: n for b, n in self._seen.items()})
        await self._setup_link()

    # --------------------------------------------------------------------------- report
    def _report(self, rrd: Path | None) -> FlightReport:
        pilot = self.pilot
        state = pilot.state
        landing = self._landing_metrics()
        if self._emergency:
            outcome = "emergency stop"
        elif self._link_lost:
            outcome = "radio link lost"
        elif self._outcome:
            outcome = self._outcome
        else:
            outcome = pilot.outcome or state.value
        landed_on_pad = (state == MissionState.DONE and pilot.touchdown_where == "pad"
                         and not self._emergency and not self._link_lost)
        aborted = self._signals > 0 and not self._emergency   # (an emergency stop says so itself)
        exit_code = EXIT_LANDED if landed_on_pad else EXIT_FAILED
        if aborted:
            # an operator abort is not a landing, wherever the drone came down
            if not outcome.startswith("operator abort"):   # Pilot.outcome says so already
                outcome = f"operator abort ({outcome})"
            exit_code = EXIT_OPERATOR_ABORT
            if landing and "error" not in landing:
                landing = {**landing, "success": False, "operator_abort": True,
                           "outcome": f"operator abort: {landing.get('outcome', '')}".rstrip(": ")}
        shift = self.scheduler.phase_shift_total_s if self.scheduler else 0.0
        return FlightReport(outcome=outcome, exit_code=exit_code,
                            final_state=state.value, log_dir=self.plan.log_dir, rrd_path=rrd,
                            landing=landing, timing=self._timing_summary(shift), link_lost=self._link_lost,
                            emergency_stop=self._emergency, operator_abort=aborted, events=len(pilot.events),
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
        n = len(TRACE_FIELDS)
        if len(self._trace) < n:
            return None
        try:
            import numpy as np

            rows = np.frombuffer(self._trace, dtype=np.float64).reshape(-1, n)
            return judge_rows(rows, self.flight, self.pilot.mission_start,
                              [e.as_dict() for e in self.pilot.events])
        except Exception as exc:  # noqa: BLE001 - a summary problem must not hide the flight's end
            log.warning("landing metrics unavailable: %s", exc)
            return {"error": str(exc)}


def judge_rows(rows: Any, flight: FlightConfig, mission_start: float | None,
               events: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Judge a flight from trace rows (columns TRACE_FIELDS) with the eval's judge; a dict of metrics."""
    import numpy as np

    from lander_hil.evaluation.judge import EpisodeTrace, WorldFacts, judge_episode

    r = np.asarray(rows, dtype=np.float64)
    col = {name: i for i, name in enumerate(TRACE_FIELDS)}

    def cols(*names: str) -> Any:
        return r[:, [col[n] for n in names]]

    trace = EpisodeTrace(t=r[:, col["t"]], drone_position=cols("dx", "dy", "dz"),
                         drone_velocity=cols("dvx", "dvy", "dvz"),
                         drone_orientation=cols("dqx", "dqy", "dqz", "dqw"),
                         pad_position=cols("px", "py", "pz"), pad_velocity=cols("pvx", "pvy", "pvz"),
                         motors_cut=r[:, col["cut"]] > 0.5, on_pad_contact=None,
                         events=list(events or []), mission_start=mission_start)
    result = judge_episode(trace, WorldFacts(pad_half_size_m=flight.pad.size_m / 2.0,
                                             episode_s=flight.episode_s))
    return result.as_dict()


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
