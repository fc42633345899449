"""The Recorder: one `record` call, fanned out to every sink (the CSV flight log, the rerun recording).

The flight service records each control tick once, after the tick's datagram has gone; `lander-hil
replay` reads a flight log back and records it through the same calls into a rerun sink, so a
replayed flight is drawn by the same code as the live one.

A sink that fails never stops the flight:

- the CSV flight log switches off, file by file, what cannot be written (disk full, a file-size
  limit, the folder gone); each such file is reported once as a `log_sink_failed` event (on stderr
  and in every sink that still works), and the other files go on.  An exception from a record call
  itself (a bug in a row) is reported once on stderr and counted; the log stays on.
- the rerun recording is switched off for the rest of the flight on its first failure
  (`viewer_failed`, said the same way); a file-only recording reports a failed write only to a flush,
  so `watch` flushes it from its own thread every `SINK_CHECK_PERIOD_S`, off the control loop.

Times: every call takes `now` on the Pilot's clock (`time.monotonic()` in a flight, the log's
relative `t` in a replay, where `t0` is 0); sinks store `now - t0`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Protocol, Sequence

if TYPE_CHECKING:
    from lander_hil.core.events import Decision
    from lander_hil.types import PositionSetpoint
    from lander_hil.recording.flight_log import FlightLogWriter, LogSinkFailure
    from lander_hil.recording.viewer import FlightViewer

log = logging.getLogger(__name__)

#: How often a sink that reports failed writes only when flushed (the rerun file) is checked (s).
SINK_CHECK_PERIOD_S = 1.0
#: Telemetry values are recorded at most this often per value (s), and only when they change.
TELEMETRY_RECORD_PERIOD_S = 0.1

Vector = Sequence[float]


class RecordSink(Protocol):
    """One place a recording goes.  Every method takes `now` on the recorder's clock."""

    name: str                   # for messages: the folder or the .rrd file
    what: str                   # for messages: "flight log", "rerun recording"
    failure_event: str          # the event kind when it fails: log_sink_failed / viewer_failed
    switch_off_on_error: bool   # an exception from a call switches the whole sink off

    def scene(self, volume_min_m: Vector, volume_max_m: Vector, pad_size_m: float) -> None: ...
    def mocap(self, now: float, body: str, position: Vector, orientation: Vector,
              received_at: float | None, source_time: float | None) -> None: ...
    def event(self, now: float, kind: str, reason: str, data: Mapping[str, Any] | None) -> None: ...
    def setpoint(self, now: float, setpoint: "PositionSetpoint | None") -> None: ...
    def estimate(self, now: float, row: Mapping[str, Any]) -> None: ...
    def observation(self, now: float, values: Vector) -> None: ...
    def action(self, now: float, values: Vector) -> None: ...
    def policy_input(self, now: float, names: Sequence[str], values: Vector) -> None: ...
    def timing(self, now: float, period_s: float | None, latency_s: float | None, compute_s: float | None,
               drone_age_s: float | None, pad_age_s: float | None) -> None: ...
    def telemetry(self, now: float, name: str, value: float) -> None: ...
    def motors(self, now: float, drone_time_ms: int, m1: int, m2: int, m3: int, m4: int, vbat: float) -> None: ...
    def meta(self, values: Mapping[str, Any]) -> None: ...
    def flush_if_due(self, now: float) -> None: ...
    def check(self) -> None: ...            # raise if the sink has failed (may block: off the loop)
    def needs_watch(self) -> bool: ...      # whether `check` must be called from a thread
    def abandon(self) -> None: ...          # stop using a failed sink without waiting on it
    def close(self) -> None: ...
    def failed_parts(self) -> list[str]: ...   # file names that could not be written


class FlightLogSink:
    """The CSV flight log (recording/flight_log.py) as a sink; its rows are the log's streams."""

    failure_event = "log_sink_failed"
    switch_off_on_error = False
    what = "flight log"

    def __init__(self, writer: "FlightLogWriter") -> None:
        self.writer = writer
        self.name = str(writer.folder)

    def scene(self, volume_min_m: Vector, volume_max_m: Vector, pad_size_m: float) -> None:
        pass   # meta.json holds the flight config

    def mocap(self, now: float, body: str, position: Vector, orientation: Vector,
              received_at: float | None, source_time: float | None) -> None:
        w, p, q = self.writer, position, orientation
        w.write("mocap", now, body=body, x=p[0], y=p[1], z=p[2], qx=q[0], qy=q[1], qz=q[2], qw=q[3],
                received_at=None if received_at is None else round(w.rel(received_at), 6),
                source_time=source_time)

    def event(self, now: float, kind: str, reason: str, data: Mapping[str, Any] | None) -> None:
        self.writer.event(now, kind, reason, data)

    def setpoint(self, now: float, setpoint: "PositionSetpoint | None") -> None:
        sp = setpoint
        if sp is None:
            self.writer.write("setpoint", now, x=None, y=None, z=None, yaw=None, stop=1)
        else:
            self.writer.write("setpoint", now, x=sp.x, y=sp.y, z=sp.z, yaw=sp.yaw, stop=0)

    def estimate(self, now: float, row: Mapping[str, Any]) -> None:
        self.writer.write("estimate", now, **row)

    def observation(self, now: float, values: Vector) -> None:
        self.writer.write_observation(now, values)

    def action(self, now: float, values: Vector) -> None:
        self.writer.write_vector("action", now, "a", values)

    def policy_input(self, now: float, names: Sequence[str], values: Vector) -> None:
        self.writer.write_policy_input(now, names, values)

    def timing(self, now: float, period_s: float | None, latency_s: float | None, compute_s: float | None,
               drone_age_s: float | None, pad_age_s: float | None) -> None:
        self.writer.write("timing", now, period_s=period_s, latency_s=latency_s,
                          compute_s=None if compute_s is None else round(compute_s, 7),
                          drone_age_s=drone_age_s, pad_age_s=pad_age_s)

    def telemetry(self, now: float, name: str, value: float) -> None:
        self.writer.write("telemetry", now, name=name, value=value)

    def motors(self, now: float, drone_time_ms: int, m1: int, m2: int, m3: int, m4: int, vbat: float) -> None:
        self.writer.write("motors", now, drone_time_ms=drone_time_ms, m1=m1, m2=m2, m3=m3, m4=m4,
                          vbat=round(vbat, 4))

    def meta(self, values: Mapping[str, Any]) -> None:
        self.writer.update_meta(**values)

    def flush_if_due(self, now: float) -> None:
        self.writer.flush_if_due(now)

    def check(self) -> None:
        pass

    def needs_watch(self) -> bool:
        return False

    def abandon(self) -> None:
        self.writer.close()

    def close(self) -> None:
        self.writer.close()

    def failed_parts(self) -> list[str]:
        return sorted(self.writer.failed)


class RerunSink:
    """The rerun recording (recording/viewer.py's FlightViewer) as a sink, on the log's relative time."""

    failure_event = "viewer_failed"
    switch_off_on_error = True
    what = "rerun recording"

    def __init__(self, viewer: "FlightViewer", *, t0: float, drone_body: str, watch: bool = True) -> None:
        self.viewer = viewer
        self.t0 = t0
        self.drone_body = drone_body
        self.name = str(viewer.rrd_path or "")
        self._watch = watch
        self.switched_off = False

    def scene(self, volume_min_m: Vector, volume_max_m: Vector, pad_size_m: float) -> None:
        self.viewer.scene(volume_min_m=volume_min_m, volume_max_m=volume_max_m, pad_size_m=pad_size_m)

    def mocap(self, now: float, body: str, position: Vector, orientation: Vector,
              received_at: float | None, source_time: float | None) -> None:
        self.viewer.pose(now - self.t0, "drone" if body == self.drone_body else "pad", position, orientation)

    def event(self, now: float, kind: str, reason: str, data: Mapping[str, Any] | None) -> None:
        self.viewer.event(now - self.t0, kind, reason)

    def setpoint(self, now: float, setpoint: "PositionSetpoint | None") -> None:
        sp = setpoint
        if sp is None:
            self.viewer.setpoint(now - self.t0, math.nan, math.nan, math.nan, math.nan, stop=True)
        else:
            self.viewer.setpoint(now - self.t0, sp.x, sp.y, sp.z, sp.yaw)

    def estimate(self, now: float, row: Mapping[str, Any]) -> None:
        g = row.get
        self.viewer.velocities(now - self.t0, (g("drone_vx"), g("drone_vy"), g("drone_vz")),
                               (g("pad_vx"), g("pad_vy"), g("pad_vz")))

    def observation(self, now: float, values: Vector) -> None:
        self.viewer.observation(now - self.t0, values)

    def action(self, now: float, values: Vector) -> None:
        self.viewer.action(now - self.t0, values)

    def policy_input(self, now: float, names: Sequence[str], values: Vector) -> None:
        pass   # the viewer plots the observation and the action; the whole input is the log's

    def timing(self, now: float, period_s: float | None, latency_s: float | None, compute_s: float | None,
               drone_age_s: float | None, pad_age_s: float | None) -> None:
        self.viewer.timing(now - self.t0, latency_s=latency_s, period_s=period_s, compute_s=compute_s,
                           drone_age_s=drone_age_s)

    def telemetry(self, now: float, name: str, value: float) -> None:
        self.viewer.telemetry(now - self.t0, name, value)

    def motors(self, now: float, drone_time_ms: int, m1: int, m2: int, m3: int, m4: int, vbat: float) -> None:
        pass   # for `lander-hil identify`, from motors.csv; not drawn

    def meta(self, values: Mapping[str, Any]) -> None:
        pass

    def flush_if_due(self, now: float) -> None:
        pass   # rerun batches by itself

    def check(self) -> None:
        self.viewer.check_sink()

    def needs_watch(self) -> bool:
        # file only: a failed write shows at a flush.  (With a live viewer a flush also waits on the
        # viewer, and closing its window must not drop the recording.)
        return self._watch

    def abandon(self) -> None:
        self.switched_off = True
        self.viewer.abandon()

    def close(self) -> None:
        self.viewer.close()

    def failed_parts(self) -> list[str]:
        path = self.viewer.rrd_path
        return [path.name] if self.switched_off and path is not None else []


def _warn_nowhere(line: str) -> None:
    log.warning("%s", line)


class Recorder:
    """Fans each record out to its sinks; switches a failing sink off and says so in the others.

    One owner (the event loop) calls it; `watch` adds a thread per sink that reports failures only
    when flushed, which only flushes it and reports back through the loop.
    """

    def __init__(self, sinks: Iterable[RecordSink] = (), *, t0: float = 0.0,
                 clock: Callable[[], float] | None = None,
                 warn: Callable[[str], None] = _warn_nowhere) -> None:
        self.t0 = t0
        self._clock = clock
        self._warn = warn
        self.sinks: list[RecordSink] = list(sinks)
        self._all: list[RecordSink] = list(self.sinks)
        #: the sinks still on, as a tuple a record call iterates over (no copy per call)
        self._live: tuple[RecordSink, ...] = tuple(self.sinks)
        #: exceptions from record calls of sinks that stay on (a bug in a row), counted
        self.errors = 0
        #: sink name -> why it was switched off
        self.switched_off: dict[str, str] = {}
        self._telemetry_last: dict[str, tuple[float, float]] = {}
        self._last_policy_input: Any = None     # the decision already recorded (by identity)
        self._stop_watch = threading.Event()

    # ------------------------------------------------------------------ sinks
    def add(self, sink: RecordSink) -> RecordSink:
        self.sinks.append(sink)
        self._all.append(sink)
        self._live = tuple(self.sinks)
        return sink

    def rel(self, now: float) -> float:
        """Seconds since the recording's origin."""
        return now - self.t0

    def _now(self) -> float:
        return self._clock() if self._clock is not None else self.t0

    def _each(self, method: str, *args: Any, **kwargs: Any) -> None:
        """Call `method` on every live sink; a sink that raises is switched off, the others go on."""
        for sink in self._live:
            try:
                getattr(sink, method)(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001
                self._failed(sink, exc)

    def _failed(self, sink: RecordSink, exc: BaseException) -> None:
        if sink.switch_off_on_error:
            self.switch_off(sink, f"{type(exc).__name__}: {exc}")
            return
        self._record_error(exc)

    def _record_error(self, exc: BaseException) -> None:
        self.errors += 1
        if self.errors == 1:
            self._warn(f"writing the flight log failed (control continues): {type(exc).__name__}: {exc}")
            log.debug("record call failed", exc_info=True)

    def switch_off(self, sink: RecordSink, reason: str) -> None:
        """Stop using `sink` for the rest of the recording; say so on stderr and in the other sinks."""
        if sink not in self.sinks:
            return
        self.sinks.remove(sink)
        self._live = tuple(self.sinks)
        self.switched_off[sink.name] = reason
        try:
            sink.abandon()
        except Exception:  # noqa: BLE001 - it is broken already
            pass
        message = (f"{sink.what} {sink.name} failed ({reason}); it is off for the rest of the flight, "
                   "which goes on")
        self.report(sink.failure_event, message, {"reason": reason})

    def report(self, kind: str, sentence: str, data: Mapping[str, Any]) -> None:
        """A recording problem: on stderr and as an event in every sink still working."""
        self._warn(sentence)
        self.event(self._now(), kind, sentence, data)

    def log_file_failed(self, failure: "LogSinkFailure") -> None:
        """FlightLogWriter's `on_failure`: one file of the log is off (`log_sink_failed`)."""
        self.report("log_sink_failed", failure.sentence(), {"sink": failure.sink, "reason": failure.reason})

    def watch(self, loop: asyncio.AbstractEventLoop) -> None:
        """Check the sinks that report failures only when flushed, each from its own thread."""
        for sink in self.sinks:
            if sink.needs_watch():
                threading.Thread(target=self._watch_one, args=(sink, loop), name=f"check {sink.name}",
                                 daemon=True).start()

    def _watch_one(self, sink: RecordSink, loop: asyncio.AbstractEventLoop) -> None:
        while not self._stop_watch.wait(SINK_CHECK_PERIOD_S):
            if sink not in self.sinks:
                return
            try:
                sink.check()
            except Exception as exc:  # noqa: BLE001
                try:
                    loop.call_soon_threadsafe(self.switch_off, sink, str(exc))
                except RuntimeError:
                    pass   # the loop is gone: the flight is over
                return

    def failed_parts(self) -> list[str]:
        """Every file that could not be written, sink by sink (for the flight's summary)."""
        return [part for sink in self._all for part in sink.failed_parts()]

    # ------------------------------------------------------------------ records
    def scene(self, volume_min_m: Vector, volume_max_m: Vector, pad_size_m: float) -> None:
        self._each("scene", volume_min_m, volume_max_m, pad_size_m)

    def mocap(self, now: float, body: str, position: Vector, orientation: Vector,
              received_at: float | None = None, source_time: float | None = None) -> None:
        self._each("mocap", now, body, position, orientation, received_at, source_time)

    def event(self, now: float, kind: str, reason: str = "", data: Mapping[str, Any] | None = None) -> None:
        self._each("event", now, kind, reason, data)

    def setpoint(self, now: float, setpoint: "PositionSetpoint | None") -> None:
        """What went to the drone: a position setpoint, or None for the motor stop."""
        self._each("setpoint", now, setpoint)

    def estimate(self, now: float, row: Mapping[str, Any]) -> None:
        self._each("estimate", now, row)

    def observation(self, now: float, values: Vector) -> None:
        self._each("observation", now, values)

    def action(self, now: float, values: Vector) -> None:
        self._each("action", now, values)

    def policy_input(self, now: float, names: Sequence[str], values: Vector) -> None:
        """A learned policy's whole input at one of its decisions, named by its layout."""
        self._each("policy_input", now, names, values)

    def timing(self, now: float, *, period_s: float | None = None, latency_s: float | None = None,
               compute_s: float | None = None, drone_age_s: float | None = None,
               pad_age_s: float | None = None) -> None:
        self._each("timing", now, period_s, latency_s, compute_s, drone_age_s, pad_age_s)

    def telemetry(self, now: float, name: str, value: float) -> None:
        self._each("telemetry", now, name, value)

    def telemetry_values(self, now: float, values: Mapping[str, float]) -> None:
        """The drone's onboard values, each when it changed and at most every TELEMETRY_RECORD_PERIOD_S."""
        last_by_name = self._telemetry_last
        for name, value in values.items():
            last = last_by_name.get(name)
            if last is not None and (now - last[0] < TELEMETRY_RECORD_PERIOD_S or last[1] == value):
                continue
            last_by_name[name] = (now, value)
            self.telemetry(now, name, value)

    def motors(self, now: float, drone_time_ms: int, m1: int, m2: int, m3: int, m4: int, vbat: float) -> None:
        self._each("motors", now, drone_time_ms, m1, m2, m3, m4, vbat)

    def meta(self, **values: Any) -> None:
        """Facts learnt during set-up (the params' read-back), for the log's meta.json."""
        self._each("meta", values)

    def tick(self, now: float, decision: "Decision", drone: Any, pad: Any, controller: Any,
             timing: Any, drone_body: str, pad_body: str) -> None:
        """Everything about one control tick (after its datagram has gone): the setpoint, the
        estimates with the mission state, the observation and action the controller saw, timing.

        `drone`/`pad` are the Pilot's estimates (None until seen); `timing` the TimingMonitor's tick.
        A failure building the rows is reported like a failed write (once, counted): never raised.
        """
        try:
            self._tick(now, decision, drone, pad, controller, timing, drone_body, pad_body)
        except Exception as exc:  # noqa: BLE001 - recording never stops the control loop
            self._record_error(exc)

    def _tick(self, now: float, decision: "Decision", drone: Any, pad: Any, controller: Any,
              timing: Any, drone_body: str, pad_body: str) -> None:
        sp = decision.setpoint
        if sp is not None:
            self.setpoint(now, sp)
        elif decision.stop_motors:
            self.setpoint(now, None)
        if drone is not None and pad is not None:
            row: dict[str, Any] = {}
            for who, e in (("drone", drone), ("pad", pad)):
                for a, v in zip("xyz", e.position):
                    row[f"{who}_{a}"] = v
                for a, v in zip("xyz", e.velocity):
                    row[f"{who}_v{a}"] = v
                for a, v in zip("xyz", e.angular_velocity):
                    row[f"{who}_w{a}"] = v
                row[f"{who}_age_s"] = round(e.age(now), 6)
            for a, v in zip(("qx", "qy", "qz", "qw"), drone.orientation):
                row[f"drone_{a}"] = v
            row["state"] = decision.state.value
            row["cut"] = int(decision.stop_motors)
            if getattr(controller, "pad_feedforward", None) is not None:
                fx, fy = controller.last_feedforward_m      # the setpoint's lead on the pad (m)
                row["feedforward_x"], row["feedforward_y"] = fx, fy
            self.estimate(now, row)
            obs = getattr(controller, "last_observation", None)
            if obs is None:
                from lander_hil.core.observation import build_observation
                obs = build_observation(drone, pad)
            self.observation(now, obs)
            action = getattr(controller, "last_action", None)
            if action is not None:
                self.action(now, action)
            given = getattr(controller, "last_policy_input", None)
            layout = getattr(controller, "input_layout", None)
            if given is not None and layout is not None and given is not self._last_policy_input:
                self._last_policy_input = given      # once per decision, not every 100 Hz tick
                self.policy_input(now, layout, given)
        ages = timing.ages_s
        self.timing(now, period_s=timing.period_s, latency_s=timing.latency_s, compute_s=timing.compute_s,
                    drone_age_s=ages.get(drone_body), pad_age_s=ages.get(pad_body))

    def flush_if_due(self, now: float) -> None:
        self._each("flush_if_due", now)

    def close(self, *, leave_open: Sequence[RecordSink] = ()) -> None:
        """Close every sink (the last added first) but `leave_open`; a failure at close is reported."""
        self._stop_watch.set()
        for sink in reversed(list(self.sinks)):
            if sink in leave_open:
                continue
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                self._failed(sink, exc)
            if sink in self.sinks:
                self.sinks.remove(sink)
                self._live = tuple(self.sinks)
