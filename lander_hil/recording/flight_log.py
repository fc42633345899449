"""The flight log: everything a flight saw and decided, written as it goes, readable with common tools.

A flight log is one folder (by default `flight_logs/<YYYYmmdd-HHMMSS>-<flight name>/`)::

    meta.json         written first: flight name, command line, software versions, clock origin
    mocap.csv         t, body, x, y, z, qx, qy, qz, qw, received_at, source_time
    estimate.csv      t, drone_/pad_ x y z (m), vx vy vz (m/s), wx wy wz (rad/s), age_s, then
                      drone_qx..qw, state (mission state), cut (1 = motors off), one row a tick;
                      with a policy that leads the pad (format 5) also feedforward_x/y (m: what
                      the pad feedforward added to the setpoint, core/feedforward.py)
    observation.csv   t, attitude.roll .. relative_velocity.dvz   (the normalised observation the
                      controller saw, named after the paper's components: core/observation.py)
    action.csv        t, a0 .. a2    (policy output in [-1, 1]; the tracker logs its velocity command)
    setpoint.csv      t, x, y, z, yaw, stop     (what went to the drone: m, rad, 1 = motors off)
    telemetry.csv     t, name, value            (onboard values: battery_v, position.x, supervisor_info ...,
                                                 a row when a value changes, at most 10 Hz each)
    timing.csv        t, period_s, latency_s, compute_s, drone_age_s, pad_age_s
    motors.csv        t, drone_time_ms, m1, m2, m3, m4, vbat   (the drone's motor commands 0..65535
                      and battery voltage at 100 Hz, t = receive time; for `lander-hil identify`)
    events.jsonl      one JSON object a line: {"t", "kind", "reason", "data"} (every decision)
    summary.json      written at the end: outcome, landing metrics, timing figures
    flight.rrd        the rerun recording (see recording/viewer.py)

Times: `t` is seconds since the log was opened, on the monotonic clock; `meta.json` holds that
origin as `t0_monotonic_s` (and the wall clock `started_at`), so every row maps back to
`time.monotonic()`; `wall_minus_monotonic_s` maps it onto the wall clock (`time.time()`).  `received_at` in mocap.csv is on the same relative scale; `source_time` is the
mocap system's own stamp (its clock, blank when it has none).

Durability: rows are buffered and flushed to the OS at least every `FLUSH_INTERVAL_S` (the owner
calls `flush_if_due(now)` every control tick; every write checks too), so a process killed with
SIGKILL leaves a log that reads back to within 0.5 s of the kill.  A row cut in half by a kill is
dropped by the reader, which marks the log `complete=False` when `summary.json` is missing.

Failures: a stream that cannot be written (disk full, a file-size limit, a pulled USB stick, the
folder gone) is switched off for the rest of the flight and reported once through `on_failure`;
the other streams go on, and nothing here raises into the control loop (see `LogSinkFailure`).

CSV opens in pandas (`pd.read_csv`), MATLAB, spreadsheets and PlotJuggler; events.jsonl in `jq` or
`pd.read_json(..., lines=True)`.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

#: Longest time (s) a written row may stay in the process's buffers.
FLUSH_INTERVAL_S = 0.25

META_FILE = "meta.json"
SUMMARY_FILE = "summary.json"
EVENTS_FILE = "events.jsonl"
RRD_FILE = "flight.rrd"

#: The CSV streams and their leading columns; a stream may add columns on its first row
#: (estimate, observation and action depend on the controller), then its header is fixed.
STREAM_COLUMNS: dict[str, tuple[str, ...]] = {
    "mocap": ("t", "body", "x", "y", "z", "qx", "qy", "qz", "qw", "received_at", "source_time"),
    "estimate": ("t",),
    "observation": ("t",),
    "action": ("t",),
    "policy_input": ("t",),     # a learned policy's whole input at each of its decisions (layout names)
    "setpoint": ("t", "x", "y", "z", "yaw", "stop"),
    "telemetry": ("t", "name", "value"),
    "timing": ("t", "period_s", "latency_s", "compute_s", "drone_age_s", "pad_age_s"),
    "motors": ("t", "drone_time_ms", "m1", "m2", "m3", "m4", "vbat"),
}


class FlightLogError(ValueError):
    """A folder that is not a readable flight log."""


@dataclass(frozen=True)
class LogSinkFailure:
    """One part of the flight log that stopped working: `sink` is its file name, `reason` the OS's words."""

    sink: str
    reason: str

    def sentence(self) -> str:
        return (f"flight log: {self.sink} cannot be written ({self.reason}); it is off for the rest of "
                "the flight, which goes on")


def _os_reason(exc: BaseException) -> str:
    return (exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)) or type(exc).__name__


def _json_default(obj: Any) -> Any:
    """Make numpy scalars/arrays, tuples and dataclass-ish values JSON-serialisable."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "_asdict"):
        return obj._asdict()
    if hasattr(obj, "__dataclass_fields__"):
        return {k: getattr(obj, k) for k in obj.__dataclass_fields__}
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json")
    return str(obj)


def _finite_or_none(v: Any) -> Any:
    """JSON has no NaN/Inf: write them as null (a non-finite controller output is an event, not a crash)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_none(x) for x in v]
    return v


def dumps(obj: Any) -> str:
    """One-line JSON as the log writes it."""
    return json.dumps(_finite_or_none(json.loads(json.dumps(obj, default=_json_default, allow_nan=True))),
                      allow_nan=False, separators=(",", ":"))


def new_log_dir(root: str | Path, flight_name: str, wall_time: float | None = None) -> Path:
    """A fresh folder `<root>/<YYYYmmdd-HHMMSS>-<name>` (suffixed -2, -3 ... if taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(wall_time))
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in flight_name) or "flight"
    base = Path(root) / f"{stamp}-{safe}"
    path, n = base, 1
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}-{n}")
    return path


def _wall_minus_monotonic() -> float:
    """time.time() - time.monotonic(), read together (the closest of a few tries, ~1 us): maps
    the log's monotonic times onto the wall clock that mocap systems stamp their frames with."""
    best, offset = math.inf, 0.0
    for _ in range(5):
        a = time.monotonic()
        w = time.time()
        b = time.monotonic()
        if b - a < best:
            best, offset = b - a, w - (a + b) / 2
    return offset


class FlightLogWriter:
    """Appends rows to the flight log folder; never blocks the control loop for long.

    Not thread-safe: one owner (the service's event loop) writes.  `now` arguments are
    `time.monotonic()` seconds; rows store `t = now - t0`.
    """

    def __init__(self, folder: str | Path, meta: Mapping[str, Any], *, t0: float | None = None,
                 flush_interval_s: float = FLUSH_INTERVAL_S,
                 on_failure: Callable[[LogSinkFailure], None] | None = None) -> None:
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise FlightLogError(f"cannot create flight log folder {self.folder}: {exc.strerror}") from None
        self.t0 = time.monotonic() if t0 is None else t0
        self.flush_interval_s = flush_interval_s
        self._files: dict[str, io.TextIOWrapper] = {}
        self._writers: dict[str, Any] = {}
        self._columns: dict[str, tuple[str, ...]] = {}
        self._last_flush = self.t0
        self._closed = False
        self.rows_written = 0
        self.on_failure = on_failure
        #: sink (file name) -> why it was switched off; such a sink is never written again
        self.failed: dict[str, LogSinkFailure] = {}
        full_meta = {"format": "lander-hil flight log", "format_version": 1,
                     "t0_monotonic_s": self.t0, "started_at": time.time(),
                     "wall_minus_monotonic_s": _wall_minus_monotonic(),
                     "streams": {k: list(v) for k, v in STREAM_COLUMNS.items()}, **dict(meta)}
        self._meta = full_meta
        self._write_meta()
        self._events: io.TextIOWrapper | None = open(self.folder / EVENTS_FILE, "a", encoding="utf-8",
                                                     buffering=1 << 16)

    def rel(self, now: float) -> float:
        """Seconds since the log was opened."""
        return now - self.t0

    def _fail(self, sink: str, exc: BaseException) -> None:
        """Switch `sink` off for good (its file closed, whatever it still buffered dropped) and report it."""
        if sink in self.failed:
            return
        failure = LogSinkFailure(sink, _os_reason(exc))
        self.failed[sink] = failure
        fh: Any
        if sink == EVENTS_FILE:
            fh, self._events = self._events, None
        elif sink == META_FILE:
            fh = None
        else:
            stream = sink.removesuffix(".csv")
            fh = self._files.pop(stream, None)
            self._writers[stream] = _DISCARD   # later rows of this stream go nowhere, at no cost
        _close_quietly(fh)
        if self.on_failure is not None:
            try:
                self.on_failure(failure)
            except Exception:  # noqa: BLE001 - the reporter must not break the writer either
                pass

    def _open_stream(self, stream: str, row: Mapping[str, Any]) -> None:
        lead = STREAM_COLUMNS.get(stream)
        if lead is None:
            raise ValueError(f"unknown flight-log stream {stream!r}; known: {', '.join(STREAM_COLUMNS)}")
        extra = tuple(k for k in row if k not in lead)
        cols = lead + extra
        self._columns[stream] = cols
        try:
            fh = open(self.folder / f"{stream}.csv", "a", encoding="utf-8", newline="", buffering=1 << 16)
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(cols)
        except OSError as exc:
            self._writers[stream] = _DISCARD
            self._fail(f"{stream}.csv", exc)
            return
        self._files[stream], self._writers[stream] = fh, writer

    def write(self, stream: str, now: float, **values: Any) -> None:
        """Append one row to a CSV stream; `values` are that stream's columns (blank if left out)."""
        if self._closed:
            return
        row = {"t": round(now - self.t0, 6), **values}
        if stream not in self._writers:
            self._open_stream(stream, row)
        cols = self._columns[stream]
        unknown = [k for k in row if k not in cols]
        if unknown:
            raise ValueError(f"flight-log stream {stream!r} has columns {cols}; got unknown {unknown}")
        try:
            self._writers[stream].writerow(["" if row.get(c) is None else row[c] for c in cols])
        except OSError as exc:
            self._fail(f"{stream}.csv", exc)
            return
        self.rows_written += 1
        self.flush_if_due(now)

    def write_vector(self, stream: str, now: float, prefix: str, values: Iterable[float]) -> None:
        """Append a vector (action a0..) as one row."""
        self.write(stream, now, **{f"{prefix}{i}": float(v) for i, v in enumerate(values)})

    def write_observation(self, now: float, observation: Iterable[float]) -> None:
        """Append the normalised observation as one row, one column per named entry."""
        from lander_hil.core.observation import OBSERVATION_COLUMNS

        self.write("observation", now, **{c: float(v) for c, v in zip(OBSERVATION_COLUMNS, observation)})

    def write_policy_input(self, now: float, names: Sequence[str], values: Iterable[float]) -> None:
        """Append what a learned policy was given at one decision, a column per entry of its layout
        (``vx``, ``offset_x``, ``vx@t-1``, ...): with the policy file, its actions can be recomputed."""
        self.write("policy_input", now, **{n: float(v) for n, v in zip(names, values)})

    def event(self, now: float, kind: str, reason: str = "", data: Mapping[str, Any] | None = None) -> None:
        """Append one event line (a safety decision, a mission transition, an operator action)."""
        if self._closed or self._events is None:
            return
        line = dumps({"t": round(now - self.t0, 6), "kind": kind, "reason": reason, "data": dict(data or {})})
        try:
            self._events.write(line + "\n")
        except OSError as exc:
            self._fail(EVENTS_FILE, exc)
            return
        self.flush_if_due(now)

    @property
    def events_ok(self) -> bool:
        """Whether events.jsonl is still being written."""
        return self._events is not None and not self._closed

    def flush_if_due(self, now: float) -> None:
        """Flush every stream if the last flush is older than the flush interval."""
        if now - self._last_flush >= self.flush_interval_s:
            self.flush(now)

    def flush(self, now: float | None = None) -> None:
        """Hand every buffered row to the OS (survives the process being killed); a failing file is switched off."""
        self._last_flush = time.monotonic() if now is None else now
        for stream, fh in list(self._files.items()):
            try:
                fh.flush()
            except OSError as exc:
                self._fail(f"{stream}.csv", exc)
        if self._events is not None:
            try:
                self._events.flush()
            except OSError as exc:
                self._fail(EVENTS_FILE, exc)

    def update_meta(self, **values: Any) -> None:
        """Add facts learnt during set-up (the params' read-back) to meta.json."""
        self._meta.update(values)
        try:
            self._write_meta()
        except OSError as exc:   # the flight goes on without the addition (reported like any sink)
            self._fail(META_FILE, exc)

    def _write_meta(self) -> None:
        """meta.json, atomically: a reader (replay, a watching test) never sees half of it."""
        path = self.folder / META_FILE
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(dumps(self._meta) + "\n", encoding="utf-8")
        os.replace(tmp, path)

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write summary.json atomically (a reader never sees half of it); OSError if the disk refuses it."""
        path = self.folder / SUMMARY_FILE
        tmp = path.with_suffix(".json.tmp")
        try:
            tmp.write_text(json.dumps(_finite_or_none(json.loads(json.dumps(summary, default=_json_default))),
                                      indent=2) + "\n", encoding="utf-8")
            os.replace(tmp, path)
        except OSError:
            try:
                tmp.unlink()
            except OSError:
                pass
            raise
        return path

    def close(self) -> None:
        """Flush and close every file (a failure is reported like any other); later writes are ignored."""
        if self._closed:
            return
        self.flush()
        for stream, fh in list(self._files.items()):
            try:
                fh.close()
            except OSError as exc:
                self._fail(f"{stream}.csv", exc)
        if self._events is not None:
            try:
                self._events.close()
            except OSError as exc:
                self._fail(EVENTS_FILE, exc)
        self._closed = True

    def __enter__(self) -> "FlightLogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Discard:
    """The writer of a stream that was switched off: rows go nowhere."""

    def writerow(self, row: Any) -> None:
        pass


_DISCARD = _Discard()


def _close_quietly(fh: Any) -> None:
    """Close a file whose writes failed: its buffered rows cannot be written either, so drop them."""
    if fh is None:
        return
    try:
        fh.close()
    except (OSError, ValueError):
        pass   # closing still released the descriptor


# ----------------------------------------------------------------------------------------- reader

def _parse_cell(text: str) -> Any:
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


@dataclass
class FlightLog:
    """A flight log read back: rows per stream (dicts), events, meta and summary."""

    folder: Path
    meta: dict[str, Any]
    streams: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None
    dropped_partial_rows: int = 0

    @property
    def complete(self) -> bool:
        """True when the flight ended normally (its summary was written)."""
        return self.summary is not None

    @property
    def t0_monotonic_s(self) -> float:
        return float(self.meta.get("t0_monotonic_s", 0.0))

    def rows(self, stream: str) -> list[dict[str, Any]]:
        return self.streams.get(stream, [])

    def column(self, stream: str, name: str, *, where: Mapping[str, Any] | None = None) -> list[Any]:
        """One column of a stream, optionally only rows whose fields equal `where`."""
        out = []
        for r in self.rows(stream):
            if where and any(r.get(k) != v for k, v in where.items()):
                continue
            out.append(r.get(name))
        return out

    def last_t(self) -> float:
        """Latest `t` (s since start) in any stream or event: how far the log reaches."""
        ts = [rows[-1]["t"] for rows in self.streams.values() if rows and rows[-1].get("t") is not None]
        if self.events:
            ts.append(self.events[-1]["t"])
        return max(ts) if ts else 0.0

    def event_kinds(self) -> list[str]:
        return [e["kind"] for e in self.events]


def _read_csv(path: Path) -> tuple[list[dict[str, Any]], int]:
    """Rows of one stream; a last line cut by a kill (missing its newline or cells) is dropped."""
    text = path.read_text(encoding="utf-8", errors="replace")
    dropped = 0
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        dropped += 1
    lines = list(csv.reader(io.StringIO(text)))
    if not lines:
        return [], dropped
    header, rows = lines[0], []
    for cells in lines[1:]:
        if len(cells) != len(header):
            dropped += 1
            continue
        rows.append({h: _parse_cell(c) for h, c in zip(header, cells)})
    return rows, dropped


def read_flight_log(folder: str | Path) -> FlightLog:
    """Read a flight log folder (complete, or cut short by a crash) for replay and tests."""
    folder = Path(folder)
    meta_path = folder / META_FILE
    if not meta_path.is_file():
        raise FlightLogError(f"{folder} is not a flight log: it has no {META_FILE}")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise FlightLogError(f"{meta_path}: not valid JSON: {exc}") from None
    log = FlightLog(folder=folder, meta=meta)
    for stream in STREAM_COLUMNS:
        p = folder / f"{stream}.csv"
        if p.is_file():
            rows, dropped = _read_csv(p)
            log.streams[stream] = rows
            log.dropped_partial_rows += dropped
    ev = folder / EVENTS_FILE
    if ev.is_file():
        for line in ev.read_text(encoding="utf-8", errors="replace").splitlines():
            try:
                log.events.append(json.loads(line))
            except json.JSONDecodeError:
                log.dropped_partial_rows += 1
    sp = folder / SUMMARY_FILE
    if sp.is_file():
        try:
            log.summary = json.loads(sp.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            log.summary = None
    return log


def find_latest_log(root: str | Path) -> Path | None:
    """The newest flight log folder under `root` (for `replay` without an exact folder)."""
    root = Path(root)
    if not root.is_dir():
        return None
    logs = sorted((p for p in root.iterdir() if (p / META_FILE).is_file()), key=lambda p: p.stat().st_mtime)
    return logs[-1] if logs else None


def rows_to_columns(rows: Sequence[Mapping[str, Any]], names: Sequence[str]) -> dict[str, list[Any]]:
    """Transpose rows to columns (for plotting)."""
    return {n: [r.get(n) for r in rows] for n in names}
