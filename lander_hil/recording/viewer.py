"""rerun traces of a flight: a live 3-D scene, time series and events, saved as an .rrd recording.

One `FlightViewer` serves the live service and `lander-hil replay` alike: both call the same
methods with plain values, so a replayed flight looks exactly like the live one.

Entity layout (timeline `flight_time`, seconds since the flight log was opened)::

    world/volume                   Boxes3D, static: the flight volume
    world/drone, world/pad         Transform3D from mocap (pad: its top-face centre), with a static
                                   labelled box under each (world/drone/body, world/pad/cube)
    world/drone_drop               LineStrips3D: a plumb line from the drone to the floor (height)
    world/trajectory/{drone,pad}   LineStrips3D: the last TRAIL_S seconds of each body (10 Hz)
    world/setpoint                 Points3D: the position setpoint sent to the drone
    world/events                   Points3D: every decision so far, at the drone, labelled with it
    series/distance/{horizontal,height}   drone-to-pad horizontal distance, height above the pad top (m)
    series/position/{x,y,z}/{drone,pad,setpoint}   one axis of each (m): the drone against its setpoint
    series/velocity/{drone,pad}    drone vx.. and pad vx.. (m/s, the estimator's)
    series/observation/<group>     the normalised observation, one entity per paper component
                                   (attitude, velocity, angular_rate, relative_position,
                                   relative_velocity; names from core/observation.py)
    series/action                  the policy's action a0..a2 (normalised; none for the tracker)
    series/timing/<name>_ms        latency_ms, period_ms, compute_ms, drone_age_ms (ms)
    series/telemetry/<unit>/<name> onboard values grouped by unit (TELEMETRY_GROUPS): battery (V),
                                   attitude (deg), position (m), velocity (m/s), status (flags)
    events                         TextLog: every decision with its reason, at a level per kind

Each multi-series entity logs one batch per time step (one rerun call, not one per value: at
100 Hz that matters), its series names logged once as a static SeriesLines.

The default layout (`blueprint`) shows only panels that have data: it is sent again when a panel's
first data arrives (the action of a policy, a telemetry group), so the tracker has no empty action
panel.  The recording is written without a footer while the flight runs (bounded memory, see
`FlightViewer.__init__`) and finished at `close()` by `rerun rrd optimize`, so `rerun rrd verify`
accepts it; a process killed outright leaves the unfinished, still readable file.

`read_recording` reads an .rrd back (rerun.chunk.RrdReader): the tests and `replay` use it.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
from collections import deque
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from lander_hil import palette
from lander_hil.core.observation import OBSERVATION_GROUP_SIZE, OBSERVATION_GROUPS, OBSERVATION_LAYOUT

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
#: per value and tick cost ~30 us each, ~0.5 ms a tick on the control loop's thread.  With ~30
#: series the live view lags ~0.3 s.
SERIES_SEND_EVERY_S = 0.01
#: How often rerun's chunk batcher cuts chunks when only a file is written (s).  Every cut makes one
#: chunk per entity (about 30 entities log continuously); rerun's default (0.2 s) makes ~150 chunks/s,
#: a larger and slower recording.  With a live viewer (`spawn=True`) rerun's own default is kept so
#: the view stays live.  A process killed outright loses at most this much of the .rrd (the flight
#: log's CSVs are the durable record, flushed every 0.25 s).
FILE_FLUSH_TICK_S = 1.0
#: Crazyflie 2.x frame, motor to motor (m): the drawn body size.
DRONE_SIZE_M = (0.092, 0.092, 0.03)
#: The 3-D event markers kept on screen (the newest; the TextLog keeps every event).
EVENT_MARKERS_MAX = 64
#: Longest a 3-D event label gets (characters); the events panel has the whole reason.
EVENT_LABEL_CHARS = 48
#: The default camera: from this offset (m) to a point EYE_LOOK_ABOVE_M above the pad's first
#: pose (or the floor's centre), ~2.6 m away: the 9 cm drone and the pad fill a good part of it.
EYE_OFFSET_M = (-1.6, -1.8, 1.1)
EYE_LOOK_ABOVE_M = 0.4
#: How long finishing the recording (`rerun rrd optimize`) may take at the end (s).
FINISH_TIMEOUT_S = 120.0
#: The rerun log target that warns about a footerless FileSink: we write one on purpose (memory)
#: and finish the file at the end, so the warning is silenced for that target only.
_FILE_SINK_LOG_TARGET = "re_log_encoding::rrd::file_sink"

#: rerun TextLog level of every event kind the service emits (core/pilot.py, service/flight.py).
#: A kind not listed here is shown at WARN: an unclassified decision deserves a look.
EVENT_LEVELS: dict[str, str] = {
    # the normal course of a flight
    "mocap_up": "INFO", "link_up": "INFO", "params_applied": "INFO", "estimator_converged": "INFO",
    "preflight_ok": "INFO", "state": "INFO", "link_restored": "INFO",
    "drone_state_ok": "INFO",
    # something the safety layer handled, or the operator asked for
    "pose_rejected": "WARN", "pose_jump": "WARN", "mocap_stale_hold": "WARN", "pad_stale_hold": "WARN",
    "operator_land": "WARN", "land_requested": "WARN", "timeout": "WARN", "battery_low": "WARN",
    "mocap_stale_land": "WARN", "pad_lost": "WARN", "outside_volume": "WARN", "fault_land": "WARN",
    "assurance_handover": "WARN", "controller_late": "WARN", "controller_overrun": "WARN",
    "drone_state_unknown": "WARN",
    # the flight failed or cannot go on as planned
    "link_lost": "ERROR", "flight_ended": "ERROR", "mocap_lost": "ERROR", "controller_fault": "ERROR",
    "preflight_failed": "ERROR", "service_error": "ERROR", "mocap_source_error": "ERROR",
    "controller_hung": "ERROR", "takeoff_failed": "ERROR", "drone_refused": "ERROR",
    "drone_locked": "ERROR", "drone_crashed": "ERROR",
    # a bug in lander-hil's own state machine (made anyway, said loudly)
    "illegal_transition": "ERROR",
    # motors stopped at once
    "emergency_stop": "CRITICAL", "emergency_stop_unconfirmed": "CRITICAL", "emergency_stop_confirmed": "WARN",
}
EVENT_LEVEL_UNKNOWN = "WARN"

#: Onboard telemetry grouped by unit, one panel each: (group, panel title, test on the log name).
#: drone_time_ms (the firmware's clock) is no signal and stays in telemetry.csv only.
TELEMETRY_GROUPS: tuple[tuple[str, str], ...] = (
    ("battery", "battery (V)"),
    ("attitude", "onboard attitude (deg)"),
    ("position", "onboard position estimate (m)"),
    ("velocity", "onboard velocity estimate (m/s)"),
    ("status", "onboard status (flags, codes)"),
    ("other", "other onboard values"),
)
_TELEMETRY_NOT_PLOTTED = ("drone_time_ms",)


def telemetry_group(name: str) -> str | None:
    """The unit group of an onboard log value ('battery_v' -> 'battery'); None: not plotted."""
    n = name.lower()
    if n in _TELEMETRY_NOT_PLOTTED or n.endswith("_t"):
        return None
    if n in ("battery_v", "pm.vbat") or n.endswith("vbat"):
        return "battery"
    if n.startswith(("attitude_deg", "stabilizer.")):
        return "attitude"
    if n.startswith(("position.", "stateestimate.x", "stateestimate.y", "stateestimate.z")):
        return "position"
    if n.startswith(("velocity.", "stateestimate.v")):
        return "velocity"
    if n in ("pm_state", "supervisor_info", "pm.state", "supervisor.info") or n.startswith("sys."):
        return "status"
    return "other"


def event_level(kind: str, reason: str = "") -> str:
    """rerun TextLog level of an event ('link_up' -> INFO, 'link_lost' -> ERROR); see EVENT_LEVELS.

    A motor cut is INFO when it is the touchdown on the pad and WARN anywhere else.
    """
    if kind == "motor_cut":
        return "INFO" if "on the pad" in reason else "WARN"
    return EVENT_LEVELS.get(kind, EVENT_LEVEL_UNKNOWN)


def event_label(kind: str, reason: str = "") -> str:
    """A short label for the 3-D marker: the state change for 'state' events, else the kind."""
    if kind == "state" and "->" in reason:
        text = reason.split(":", 1)[0]
    elif reason:
        text = f"{kind}: {reason}"
    else:
        text = kind
    return text if len(text) <= EVENT_LABEL_CHARS else text[:EVENT_LABEL_CHARS - 1] + "\u2026"


def _quiet_rerun_logging() -> None:
    """Silence rerun's footerless-FileSink warning (we finish the file ourselves) and its colour
    codes when stderr is not a terminal.  rerun reads these once, when it is first imported."""
    current = os.environ.get("RUST_LOG", "")
    if _FILE_SINK_LOG_TARGET not in current:
        os.environ["RUST_LOG"] = f"{current or 'warn'},{_FILE_SINK_LOG_TARGET}=error"
    if not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
        os.environ.setdefault("NO_COLOR", "1")


_quiet_rerun_logging()


def _rerun_cli() -> list[str]:
    """The rerun command line tool that ships with rerun-sdk (its binary, else `python -m rerun`)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.is_file():
            return [str(exe)]
    except ImportError:
        pass
    return [sys.executable, "-m", "rerun"]


def finish_recording(path: str | Path, timeout_s: float = FINISH_TIMEOUT_S) -> bool:
    """Rewrite a footerless .rrd with its footer (and compacted chunks) in place: True if done.

    `rerun rrd optimize` reads the file in a separate process, so the flight process's memory is
    untouched; on any failure the original (readable, unverifiable) file is kept.
    """
    src = Path(path)
    tmp = src.with_name(src.name + ".finishing")
    try:
        done = subprocess.run([*_rerun_cli(), "rrd", "optimize", str(src), "-o", str(tmp)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              timeout=timeout_s, env={**os.environ, "NO_COLOR": "1"}, check=False)
        if done.returncode != 0 or not tmp.is_file() or tmp.stat().st_size == 0:
            last = done.stderr.decode(errors="replace").strip().splitlines()[-1:] or ["no output"]
            log.warning("%s: could not finish the recording (`rerun rrd optimize` exit %d: %s); it "
                        "replays but `rerun rrd verify` will refuse it", src, done.returncode, last[0])
            tmp.unlink(missing_ok=True)
            return False
        os.replace(tmp, src)
        return True
    except (OSError, subprocess.SubprocessError) as exc:
        log.warning("%s: could not finish the recording (%s); it replays but `rerun rrd verify` "
                    "will refuse it", src, exc)
        tmp.unlink(missing_ok=True)
        return False


class FlightViewer:
    """Writes one flight to rerun: a recording file, a spawned viewer and/or a served web viewer.

    Logging to rerun is cheap but not free; the service calls these methods after the setpoint
    has gone out, never before.
    """

    def __init__(self, *, rrd_path: str | Path | None, spawn: bool = False, viewer_port: int | None = None,
                 serve_web_port: int | None = None, recording_name: str = "flight",
                 recording_id: str | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        live = spawn or serve_web_port is not None
        # Memory: rerun's FileSink by default keeps metadata of every chunk it writes in memory until
        # the stream closes (for the .rrd footer's chunk manifest): RSS then grows for the whole
        # flight (~0.27 MiB per 1000 chunks, ~2 MiB/min here).  So the flight is written without a
        # footer, in fewer, larger chunks, and `close()` adds the footer from outside the process.
        batcher = None if live else rr.ChunkBatcherConfig(flush_tick=FILE_FLUSH_TICK_S)
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, batcher_config=batcher)
        sinks: list[Any] = []
        self.web_url: str | None = None
        if spawn:
            # Spawns `rerun` as a detached process; it keeps running after the flight ends.
            port = viewer_port or 9876
            self.rec.spawn(port=port, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        if serve_web_port is not None:
            grpc_port = (viewer_port or serve_web_port + 1)
            sinks.append(rr.GrpcServerSink("127.0.0.1", grpc_port))
            rr.serve_web_viewer(web_port=serve_web_port, open_browser=False,
                                connect_to=f"rerun+http://127.0.0.1:{grpc_port}/proxy")
            # "localhost", not 127.0.0.1: the gRPC server's default CORS policy admits localhost pages
            self.web_url = f"http://localhost:{serve_web_port}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc_port}%2Fproxy"
        if self.rrd_path is not None:
            self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.rrd_path), write_footer=False))
        self._panels: set[str] = set()
        self._eye: tuple[list[float], list[float]] | None = None
        self._aimed_at_pad = False
        self._has_sinks = bool(sinks)
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=self.blueprint())
        self.rec.send_recording_name(recording_name)
        self._trail: dict[str, deque[tuple[float, float, float]]] = {}
        self._trail_last_t: dict[str, float] = {}
        self._scene_last_t: dict[str, float] = {}
        self._last_pos: dict[str, tuple[float, float, float]] = {}
        self._events: deque[tuple[list[float], str]] = deque(maxlen=EVENT_MARKERS_MAX)
        self._named: set[str] = set()
        self._t = 0.0
        self._series: dict[str, tuple[list[float], list[list[float]]]] = {}
        self._series_order: deque[str] = deque()
        self._series_sent_t = -1e9
        self._closed = False

    # -------------------------------------------------------------------------------- layout
    def blueprint(self) -> Any:
        """The default layout: the scene and the events; the landing; the observation and the link."""
        import rerun.blueprint as rrb

        def plot(origin: str, name: str) -> Any:
            return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=True))

        eye = None
        if self._eye is not None:
            eye = rrb.EyeControls3D(position=self._eye[0], look_target=self._eye[1], eye_up=[0.0, 0.0, 1.0])
        scene = rrb.Spatial3DView(origin="world", name="scene (drone blue, pad red, setpoint green)",
                                  eye_controls=eye)
        landing = [plot("series/distance", "drone to pad (m)"),
                   plot("series/position/x", "x (m): drone, pad, setpoint"),
                   plot("series/position/y", "y (m): drone, pad, setpoint"),
                   plot("series/position/z", "z (m): drone, pad top, setpoint"),
                   plot("series/velocity", "velocity (m/s): drone and pad")]
        if "action" in self._panels:
            landing.append(plot("series/action", "policy action (normalised)"))
        observation = [plot(f"series/observation/{key}", f"observation: {title} (normalised)")
                       for key, title in OBSERVATION_GROUPS]
        link = [plot("series/timing", "timing (ms)")]
        link += [plot(f"series/telemetry/{group}", title) for group, title in TELEMETRY_GROUPS
                 if f"telemetry/{group}" in self._panels]
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(scene, rrb.TextLogView(origin="events", name="events"), row_shares=[3, 1]),
                rrb.Vertical(*landing, name="landing"),
                rrb.Tabs(rrb.Vertical(*observation, name="observation"),
                         rrb.Vertical(*link, name="timing and telemetry"), active_tab=0),
                column_shares=[5, 3, 3],
            ),
            rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="following"),
            collapse_panels=True,
        )

    def _panel(self, key: str) -> None:
        """A panel that shows only once it has data: send the layout again with it."""
        if key not in self._panels:
            self._panels.add(key)
            if self._has_sinks:
                self.rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)

    # -------------------------------------------------------------------------------- static
    def scene(self, *, volume_min_m: Sequence[float], volume_max_m: Sequence[float],
              pad_size_m: float, look_at_m: Sequence[float] | None = None) -> None:
        """Static parts: axes convention, flight volume, body shapes, and a camera near the pad.

        The default camera looks at `look_at_m` (else the pad's first pose, else the volume's
        floor centre) from ~2.6 m away, so the 9 cm drone is visible without zooming.
        """
        rr = self._rr
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        lo, hi = list(volume_min_m), list(volume_max_m)
        self.rec.log("world/volume", rr.Boxes3D(mins=[lo], sizes=[[h - l for l, h in zip(lo, hi)]],
                                                colors=[palette.VOLUME], labels=["flight volume"],
                                                show_labels=False),
                     static=True)
        half = pad_size_m / 2.0
        self.rec.log("world/pad/cube", rr.Boxes3D(centers=[[0, 0, -half]], half_sizes=[[half, half, half]],
                                                  colors=[palette.PAD], labels=["pad"]), static=True)
        self.rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[s / 2 for s in DRONE_SIZE_M]],
                                                    colors=[palette.DRONE], labels=["drone"], radii=[0.004],
                                                    fill_mode="solid"), static=True)
        if look_at_m is not None:
            self._aimed_at_pad = True
        self._aim(look_at_m if look_at_m is not None else [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])

    def _aim(self, at_m: Sequence[float]) -> None:
        """Point the default camera at a spot (m) from EYE_OFFSET_M away; the layout is sent again."""
        target = [float(at_m[0]), float(at_m[1]), float(at_m[2]) + EYE_LOOK_ABOVE_M]
        self._eye = ([target[i] + EYE_OFFSET_M[i] for i in range(3)], target)
        if self._has_sinks:
            self.rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)

    # ------------------------------------------------------------------------------- dynamic
    def _time(self, t: float) -> None:
        self._t = t
        if t - self._series_sent_t >= SERIES_SEND_EVERY_S:
            self._series_sent_t = t
            self._send_one_series()
        self.rec.set_time(TIMELINE, duration=t)

    def pose(self, t: float, which: str, position: Sequence[float], orientation: Sequence[float]) -> None:
        """A mocap pose of 'drone' or 'pad' (position m, quaternion x, y, z, w)."""
        p = (float(position[0]), float(position[1]), float(position[2]))
        self._last_pos[which] = p
        self._t = t
        for axis, v in zip("xyz", p):
            self._single(f"series/position/{axis}/{which}", f"{which} {axis}", palette.DRONE
                         if which == "drone" else palette.PAD, v)
        if which == "drone" and "pad" in self._last_pos:
            pad = self._last_pos["pad"]
            self._single("series/distance/horizontal", "drone-pad horizontal distance", palette.DISTANCE,
                         math.hypot(p[0] - pad[0], p[1] - pad[1]))
            self._single("series/distance/height", "drone height above the pad top", palette.DRONE,
                         p[2] - pad[2])
        if which == "pad" and not self._aimed_at_pad:
            self._aimed_at_pad = True
            self._aim(p)
        last = self._scene_last_t.get(which)
        if last is not None and t - last < 1.0 / SCENE_RATE_HZ:
            return
        self._scene_last_t[which] = t
        rr = self._rr
        self._time(t)
        self.rec.log(f"world/{which}", rr.Transform3D(translation=list(p),
                                                     quaternion=rr.Quaternion(xyzw=list(orientation))))
        if which == "drone":
            self.rec.log("world/drone_drop", rr.LineStrips3D([[list(p), [p[0], p[1], 0.0]]],
                                                             colors=[palette.DRONE], radii=[0.002]))
        last_trail = self._trail_last_t.get(which)
        if last_trail is None or t - last_trail >= 1.0 / TRAIL_RATE_HZ:
            self._trail_last_t[which] = t
            trail = self._trail.setdefault(which, deque(maxlen=int(TRAIL_S * TRAIL_RATE_HZ)))
            trail.append(p)
            if len(trail) >= 2:
                # a (n, 3) array converts ~20x faster than n tuples
                self.rec.log(f"world/trajectory/{which}",
                             rr.LineStrips3D([np.asarray(trail, dtype=np.float32)],
                                             colors=[palette.DRONE if which == "drone" else palette.PAD],
                                             radii=[0.004]))

    def setpoint(self, t: float, x: float, y: float, z: float, yaw: float = 0.0, stop: bool = False) -> None:
        """The position setpoint sent to the drone (m, yaw rad), or the motor stop."""
        rr = self._rr
        self._time(t)
        if stop:
            self.rec.log("world/setpoint", rr.Clear(recursive=False))
            return
        last = self._scene_last_t.get("setpoint")
        if last is None or t - last >= 1.0 / SCENE_RATE_HZ:
            self._scene_last_t["setpoint"] = t
            self.rec.log("world/setpoint", rr.Points3D([[x, y, z]], colors=[palette.SETPOINT], radii=[0.015]))
        for axis, v in zip("xyz", (x, y, z)):
            self._single(f"series/position/{axis}/setpoint", f"setpoint {axis}", palette.SETPOINT, v)

    def _single(self, entity: str, name: str, colour: palette.RGB, value: float) -> None:
        """One named, coloured series in its own entity (names are sent once, static)."""
        if entity not in self._named:
            self._named.add(entity)
            self.rec.log(entity, self._rr.SeriesLines(names=[name], colors=[colour]), static=True)
        self._buffer(entity, (float(value),))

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

    def observation(self, t: float, values: Iterable[float]) -> None:
        """The normalised observation (15 values in OBSERVATION_LAYOUT order), one entity per group."""
        self._time(t)
        vals = [float(v) for v in values]
        n = OBSERVATION_GROUP_SIZE
        for g, (key, _title) in enumerate(OBSERVATION_GROUPS):
            self._batch(f"series/observation/{key}", OBSERVATION_LAYOUT[g * n:(g + 1) * n], vals[g * n:(g + 1) * n])

    def action(self, t: float, values: Iterable[float]) -> None:
        """The policy's normalised action a0..: its panel appears with the first one."""
        self._time(t)
        vals = [float(v) for v in values]
        self._panel("action")
        self._batch("series/action", [f"a{i}" for i in range(len(vals))], vals)

    def vector(self, t: float, kind: str, values: Iterable[float], prefix: str = "") -> None:
        """An observation (kind='observation') or action (kind='action'); see those methods."""
        if kind == "observation":
            self.observation(t, values)
        elif kind == "action":
            self.action(t, values)
        else:
            raise ValueError(f"unknown vector kind {kind!r}: 'observation' or 'action'")

    def velocities(self, t: float, drone_v: Sequence[float] | None, pad_v: Sequence[float] | None) -> None:
        """The estimated velocities of the drone and the pad (m/s), named after whose they are."""
        self._time(t)
        for who, v in (("drone", drone_v), ("pad", pad_v)):
            if v is not None:
                self._batch(f"series/velocity/{who}", (f"{who} vx", f"{who} vy", f"{who} vz"), v)

    def timing(self, t: float, **values_s: float | None) -> None:
        """Timing figures given in seconds (latency_s=...), plotted in milliseconds."""
        self._time(t)
        for k, v in values_s.items():
            if v is not None:
                self._buffer(f"series/timing/{k.removesuffix('_s')}_ms", (float(v) * 1e3,))

    def telemetry(self, t: float, name: str, value: float) -> None:
        """An onboard value, in the panel of its unit (TELEMETRY_GROUPS); clocks are not plotted."""
        group = telemetry_group(name)
        if group is None:
            return
        self._time(t)
        self._panel(f"telemetry/{group}")
        self._buffer(f"series/telemetry/{group}/{name}", (float(value),))

    def event(self, t: float, kind: str, reason: str = "") -> None:
        """An event: a text log line at its level, and a labelled marker in the 3-D scene at the drone."""
        rr = self._rr
        self._time(t)
        text = f"{kind}: {reason}" if reason else kind
        self.rec.log("events", rr.TextLog(text, level=event_level(kind, reason)))
        drone = self._last_pos.get("drone")
        if drone is not None:
            self._events.append((list(drone), event_label(kind, reason)))
            self.rec.log("world/events", rr.Points3D([p for p, _ in self._events],
                                                     labels=[label for _, label in self._events],
                                                     colors=[palette.EVENT], radii=[0.012], show_labels=True))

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

    def overlay(self, name: str, drone_m: Sequence[Sequence[float]], pad_m: Sequence[Sequence[float]],
                touchdown_m: Sequence[float] | None) -> None:
        """Another flight or trial drawn whole and static in the scene (world/flights/NAME): its drone
        and pad paths (m) and its touchdown point, to compare several in one recording."""
        rr = self._rr
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "flight"
        root = f"world/flights/{safe}"
        for who, path, colour in (("drone", drone_m, palette.DRONE), ("pad", pad_m, palette.PAD)):
            pts = np.asarray(path, dtype=np.float32).reshape(-1, 3)
            if len(pts) >= 2:
                step = max(1, len(pts) // 2000)     # plenty for a path; keeps the file small
                self.rec.log(f"{root}/{who}", rr.LineStrips3D([pts[::step]], colors=[colour], radii=[0.002]),
                             static=True)
        if touchdown_m is not None:
            self.rec.log(f"{root}/touchdown", rr.Points3D([list(touchdown_m)], colors=[palette.TOUCHDOWN],
                                                          radii=[0.01], labels=[name]), static=True)

    def flush(self) -> None:
        """Send everything buffered to the sinks now (the recording stays open)."""
        self.flush_series()
        self.rec.flush()

    def close(self, *, finish: bool = True) -> None:
        """Flush the recording to its sinks and finish the .rrd (footer: `rerun rrd verify` passes)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush_series()
            self.rec.flush()
        finally:
            self.rec.disconnect()
        if finish and self.rrd_path is not None and self.rrd_path.is_file():
            finish_recording(self.rrd_path)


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


def recording_view_names(path: str | Path) -> set[str]:
    """The names of the views in an .rrd's layouts (its blueprints): what a user sees as panels."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    names: set[str] = set()
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            col = "ViewBlueprint:display_name"
            if col in batch.schema.names:
                for v in batch.column(batch.schema.names.index(col)).to_pylist():
                    names.update(v if isinstance(v, list) else [v])
    names.discard(None)  # type: ignore[arg-type]
    return names
