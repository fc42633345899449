"""rerun traces of a flight: a live 3-D scene, time series and events, saved as an .rrd recording.

One `FlightViewer` serves the live service and `lander-hil replay` alike: both call the same
methods with plain values, so a replayed flight looks exactly like the live one.

Entity layout (timeline `flight_time`, seconds since the flight log was opened)::

    world/volume                 Boxes3D, static: the flight volume
    world/drone, world/pad       Transform3D from mocap (pad: its top-face centre), with a static
                                 box under each (world/drone/body, world/pad/cube)
    world/trajectory/{drone,pad} LineStrips3D: the last TRAIL_S seconds of each body (10 Hz)
    world/setpoint               Points3D: the position setpoint sent to the drone
    world/events                 Points3D labelled with the event kind, at the drone's position
    series/observation           Scalars, 15 series named o0..o14
    series/action                Scalars, a0..a2
    series/setpoint              Scalars x, y, z (m), yaw (rad)
    series/velocity/{drone,pad}  Scalars vx, vy, vz (m/s, from the estimator)
    series/timing/<name>_ms      Scalars: latency_ms, period_ms, compute_ms, drone_age_ms, ...
    series/telemetry/<log name>  Scalars (battery: series/telemetry/pm.vbat)

Each multi-series entity logs one batch per time step (one rerun call, not one per value: at
100 Hz that matters), its series names logged once as a static SeriesLines.
    events                       TextLog: every decision with its reason

`read_recording` reads an .rrd back (rerun.chunk.RrdReader): the tests and `replay` use it.
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

log = logging.getLogger(__name__)

APPLICATION_ID = "lander-hil"
TIMELINE = "flight_time"
#: Seconds of trajectory drawn behind each body, and the rate its points are kept at (Hz).
TRAIL_S = 30.0
TRAIL_RATE_HZ = 10.0
#: The 3-D scene is updated at most this often (Hz); the log keeps every sample.
SCENE_RATE_HZ = 30.0
#: Time series are buffered and sent to rerun as columns, one series each SERIES_SEND_EVERY_S of
#: log time (round robin): a `send_columns` of a series' recent rows costs ~0.1 ms where one `log`
#: per value and tick cost ~30 us each, ~0.5 ms a tick on the control loop's thread.  With ~15
#: series the live view lags ~0.15 s.
SERIES_SEND_EVERY_S = 0.01
#: How often rerun's chunk batcher cuts chunks when only a file is written (s).  Every cut makes one
#: chunk per entity (about 30 entities log continuously); rerun's default (0.2 s) makes ~150 chunks/s,
#: a larger and slower recording.  With a live viewer (`spawn=True`) rerun's own default is kept so
#: the view stays live.  A process killed outright loses at most this much of the .rrd (the flight
#: log's CSVs are the durable record, flushed every 0.25 s).
FILE_FLUSH_TICK_S = 1.0
#: Crazyflie 2.x frame, motor to motor (m): the drawn body size.
DRONE_SIZE_M = (0.092, 0.092, 0.03)

_EVENT_LEVELS = {"emergency": "CRITICAL", "abort": "ERROR", "link": "ERROR", "safety": "WARN",
                 "operator": "WARN", "fault": "ERROR"}
_COLOURS = {"drone": (30, 144, 255), "pad": (255, 140, 0), "setpoint": (50, 205, 50),
            "volume": (128, 128, 128), "event": (220, 20, 60)}


def event_level(kind: str) -> str:
    """rerun TextLog level for an event kind ('safety.hold' -> WARN, 'mission.*' -> INFO)."""
    head = kind.split(".", 1)[0].lower()
    for key, level in _EVENT_LEVELS.items():
        if head.startswith(key) or key in kind.lower():
            return level
    return "INFO"


class FlightViewer:
    """Writes one flight to rerun: a recording file and/or a spawned viewer.

    Logging to rerun is cheap but not free; the service calls these methods after the setpoint
    has gone out, never before.
    """

    def __init__(self, *, rrd_path: str | Path | None, spawn: bool = False,
                 recording_name: str = "flight", recording_id: str | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        # Memory: rerun's FileSink by default keeps metadata of every chunk it writes in memory until
        # the stream closes (for the .rrd footer's chunk manifest): RSS then grows for the whole
        # flight, ~13 MiB/min here (see tools/bench_service.py --soak-minutes).  The recording is
        # read start to end (replay, tests, the viewer), so it is written without a footer
        # (`rerun rrd optimize` can add one), and in fewer, larger chunks.
        batcher = None if spawn else rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_TICK_S)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, batcher_config=batcher)
        sinks: list[Any] = []
        if spawn:
            # Spawns `rerun` as a detached process; it keeps running after the flight ends.
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        if self.rrd_path is not None:
            self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.rrd_path), write_footer=False))
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=self._blueprint())
        self.rec.send_recording_name(recording_name)
        self._trail: dict[str, deque[tuple[float, float, float]]] = {}
        self._trail_last_t: dict[str, float] = {}
        self._scene_last_t: dict[str, float] = {}
        self._last_drone: tuple[float, float, float] | None = None
        self._named: set[str] = set()
        self._t = 0.0
        self._series: dict[str, tuple[list[float], list[list[float]]]] = {}
        self._series_order: deque[str] = deque()
        self._series_sent_t = -1e9
        self._closed = False

    # -------------------------------------------------------------------------------- static
    def _blueprint(self) -> Any:
        import rerun.blueprint as rrb

        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="scene"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="series/observation", name="observation"),
                    rrb.TimeSeriesView(origin="series/action", name="action"),
                    rrb.TimeSeriesView(origin="series/velocity", name="velocity (m/s)"),
                    rrb.TimeSeriesView(origin="series/timing", name="timing (ms)"),
                    rrb.TimeSeriesView(origin="series/telemetry", name="telemetry"),
                ),
                rrb.TextLogView(origin="events", name="events"),
                column_shares=[3, 2, 1],
            ),
            collapse_panels=False,
        )

    def scene(self, *, volume_min_m: Sequence[float], volume_max_m: Sequence[float],
              pad_size_m: float) -> None:
        """Static parts: axes convention, flight volume, body shapes."""
        rr = self._rr
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        lo, hi = list(volume_min_m), list(volume_max_m)
        self.rec.log("world/volume", rr.Boxes3D(mins=[lo], sizes=[[h - l for l, h in zip(lo, hi)]],
                                                colors=[_COLOURS["volume"]], labels=["flight volume"]),
                     static=True)
        half = pad_size_m / 2.0
        self.rec.log("world/pad/cube", rr.Boxes3D(centers=[[0, 0, -half]], half_sizes=[[half, half, half]],
                                                  colors=[_COLOURS["pad"]]), static=True)
        self.rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[s / 2 for s in DRONE_SIZE_M]],
                                                    colors=[_COLOURS["drone"]]), static=True)

    # ------------------------------------------------------------------------------- dynamic
    def _time(self, t: float) -> None:
        self._t = t
        if t - self._series_sent_t >= SERIES_SEND_EVERY_S:
            self._series_sent_t = t
            self._send_one_series()
        self.rec.set_time(TIMELINE, duration=t)

    def pose(self, t: float, which: str, position: Sequence[float], orientation: Sequence[float]) -> None:
        """A mocap pose of 'drone' or 'pad' (position m, quaternion x, y, z, w)."""
        if which == "drone":
            self._last_drone = (float(position[0]), float(position[1]), float(position[2]))
        last = self._scene_last_t.get(which)
        if last is not None and t - last < 1.0 / SCENE_RATE_HZ:
            return
        self._scene_last_t[which] = t
        rr = self._rr
        self._time(t)
        self.rec.log(f"world/{which}", rr.Transform3D(translation=list(position),
                                                     quaternion=rr.Quaternion(xyzw=list(orientation))))
        last_trail = self._trail_last_t.get(which)
        if last_trail is None or t - last_trail >= 1.0 / TRAIL_RATE_HZ:
            self._trail_last_t[which] = t
            trail = self._trail.setdefault(which, deque(maxlen=int(TRAIL_S * TRAIL_RATE_HZ)))
            trail.append((float(position[0]), float(position[1]), float(position[2])))
            if len(trail) >= 2:
                # a (n, 3) array converts ~20x faster than n tuples
                self.rec.log(f"world/trajectory/{which}",
                             rr.LineStrips3D([np.asarray(trail, dtype=np.float32)], colors=[_COLOURS[which]],
                                             radii=[0.004]))

    def setpoint(self, t: float, x: float, y: float, z: float, yaw: float = 0.0, stop: bool = False) -> None:
        rr = self._rr
        self._time(t)
        if stop:
            self.rec.log("world/setpoint", rr.Clear(recursive=False))
        else:
            last = self._scene_last_t.get("setpoint")
            if last is None or t - last >= 1.0 / SCENE_RATE_HZ:
                self._scene_last_t["setpoint"] = t
                self.rec.log("world/setpoint", rr.Points3D([[x, y, z]], colors=[_COLOURS["setpoint"]],
                                                           radii=[0.015]))
        self._batch("series/setpoint", ("x", "y", "z", "yaw"), (x, y, z, yaw))

    def _scalars(self, prefix: str, values: dict[str, float | None]) -> None:
        """One entity per value (for series that come and go independently)."""
        for name, v in values.items():
            if v is not None:
                self._buffer(f"{prefix}/{name}", (float(v),))

    def _batch(self, entity: str, names: Sequence[str], values: Sequence[float]) -> None:
        """Several series in one entity and one call; names are sent once (static)."""
        if entity not in self._named:
            self._named.add(entity)
            self.rec.log(entity, self._rr.SeriesLines(names=list(names)), static=True)
        self._buffer(entity, [float(v) for v in values])

    def _buffer(self, entity: str, values: Sequence[float]) -> None:
        """Keep one row of a series at the current time; send the buffers when they are due."""
        buf = self._series.get(entity)
        if buf is None:
            buf = self._series[entity] = ([], [])
            self._series_order.append(entity)
        buf[0].append(self._t)
        buf[1].append(list(values))

    def _send_one_series(self) -> None:
        if self._series_order:
            entity = self._series_order[0]
            self._series_order.rotate(-1)
            self._send_series(entity)

    def _send_series(self, entity: str) -> None:
        rr = self._rr
        ts, rows = self._series[entity]
        if not ts:
            return
        width = len(rows[0])
        if any(len(r) != width for r in rows):      # a series changed width: row by row
            for t, r in zip(ts, rows):
                self.rec.set_time(TIMELINE, duration=t)
                self.rec.log(entity, rr.Scalars(r))
            self.rec.set_time(TIMELINE, duration=self._t)
        else:
            # timedelta64 nanoseconds: a list of float seconds costs ~50x more to convert
            when = (np.asarray(ts, dtype=np.float64) * 1e9).astype("timedelta64[ns]")
            flat = np.asarray(rows, dtype=np.float64).reshape(-1)
            self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=when)],
                                  columns=rr.Scalars.columns(scalars=flat).partition([width] * len(ts)))
        ts.clear()
        rows.clear()

    def flush_series(self) -> None:
        """Send every buffered series row to rerun now."""
        for entity in list(self._series):
            self._send_series(entity)

    def vector(self, t: float, kind: str, values: Iterable[float], prefix: str) -> None:
        """An observation (kind='observation', prefix 'o') or action (kind='action', prefix 'a')."""
        self._time(t)
        vals = [float(v) for v in values]
        self._batch(f"series/{kind}", [f"{prefix}{i}" for i in range(len(vals))], vals)

    def velocities(self, t: float, drone_v: Sequence[float] | None, pad_v: Sequence[float] | None) -> None:
        self._time(t)
        for who, v in (("drone", drone_v), ("pad", pad_v)):
            if v is not None:
                self._batch(f"series/velocity/{who}", ("vx", "vy", "vz"), v)

    def timing(self, t: float, **values_s: float | None) -> None:
        """Timing figures given in seconds (latency_s=...), plotted in milliseconds."""
        self._time(t)
        self._scalars("series/timing", {k.removesuffix("_s") + "_ms": (None if v is None else v * 1e3)
                                        for k, v in values_s.items()})

    def telemetry(self, t: float, name: str, value: float) -> None:
        self._time(t)
        self._scalars("series/telemetry", {name: value})

    def event(self, t: float, kind: str, reason: str = "") -> None:
        """An event: a text log line, and a labelled marker in the 3-D scene at the drone."""
        rr = self._rr
        self._time(t)
        text = f"{kind}: {reason}" if reason else kind
        self.rec.log("events", rr.TextLog(text, level=event_level(kind)))
        if self._last_drone is not None:
            self.rec.log("world/events", rr.Points3D([list(self._last_drone)], labels=[kind],
                                                     colors=[_COLOURS["event"]], radii=[0.02]))

    def check_sink(self, timeout_s: float = 5.0) -> None:
        """Raise if the recording's sink has failed (rerun reports a failed file write only here).

        Blocks while rerun writes what it buffered: call it off the control loop's thread."""
        if not self._closed:
            self.rec.flush(timeout_sec=timeout_s)

    def abandon(self) -> None:
        """Stop using a recording whose sink failed, without waiting on it."""
        self._closed = True
        try:
            self.rec.disconnect()
        except Exception:  # noqa: BLE001 - it is broken already
            pass

    def close(self) -> None:
        """Flush the recording to its sinks (the .rrd is complete after this)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush_series()
            self.rec.flush()
        finally:
            self.rec.disconnect()


# ------------------------------------------------------------------------------------- reading

def read_recording(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """Rows of an .rrd per entity path (leading '/' removed): {'events': [{'t': s, 'TextLog:text': ...}]}.

    Only the `flight_time` timeline is kept (as `t`, seconds); static rows have `t` None.
    A component column holds its batch as a list, or the value itself when the batch has one
    (one scalar, one text, one point).
    """
    from rerun.chunk import RrdReader

    out: dict[str, list[dict[str, Any]]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        times = None
        if TIMELINE in names:
            times = [None if v is None else v / 1e9
                     for v in batch.column(names.index(TIMELINE)).cast("int64").to_pylist()]
        comps = {n: batch.column(i).to_pylist() for i, n in enumerate(names)
                 if ":" in n and not n.startswith("rerun.")}
        rows = out.setdefault(chunk.entity_path.lstrip("/"), [])
        for i in range(batch.num_rows):
            row: dict[str, Any] = {"t": times[i] if times else None}
            for n, col in comps.items():
                v = col[i]
                row[n] = v[0] if isinstance(v, list) and len(v) == 1 else v
            rows.append(row)
    for rows in out.values():
        rows.sort(key=lambda r: (-1.0 if r["t"] is None else r["t"]))
    return out
