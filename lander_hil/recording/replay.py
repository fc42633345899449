"""A flight log read back into a recording: `lander-hil replay` draws a logged flight through the
same `Recorder` calls the live service makes, so a replayed flight looks like the live one.

`replay_log` feeds the log's streams, one after the other, to a `Recorder` (usually with one
`RerunSink`, on the log's relative time: t0 = 0); `overlay_into_rerun` draws a whole flight static
under world/flights/NAME to compare several in one recording.  A log cut short by a crash replays
up to where it ends.
"""

from __future__ import annotations

from typing import Any

from lander_hil.types import PositionSetpoint
from lander_hil.recording.recorder import Recorder


def numbered(rows: list[dict[str, Any]], prefix: str) -> list[str]:
    """Columns prefix0, prefix1, ... of a stream, in order."""
    return sorted({k for r in rows[:1] for k in r if k.startswith(prefix) and k[1:].isdigit()},
                  key=lambda k: int(k[1:]))


def observation_columns(rows: list[dict[str, Any]]) -> list[str]:
    """observation.csv's columns in layout order: the named ones, or o0..o14 of older logs."""
    from lander_hil.core.observation import OBSERVATION_COLUMNS

    if rows and all(c in rows[0] for c in OBSERVATION_COLUMNS):
        return list(OBSERVATION_COLUMNS)
    return numbered(rows, "o")


def drone_body(flight_log: Any) -> str:
    return (flight_log.meta.get("bodies") or {}).get("drone", "cf1")


def touchdown(flight_log: Any) -> dict[str, Any] | None:
    """Where and when the motors were cut: {'t', 'x', 'y', 'where'} from the motor_cut event and mocap."""
    cut = next((e for e in flight_log.events if e["kind"] == "motor_cut"), None)
    if cut is None:
        return None
    body = drone_body(flight_log)
    drone = [r for r in flight_log.rows("mocap") if r["body"] == body and r["t"] <= cut["t"]]
    if not drone:
        return None
    last = drone[-1]
    return {"t": cut["t"], "x": float(last["x"]), "y": float(last["y"]), "z": float(last["z"]),
            "where": (cut.get("data") or {}).get("where")}


def pad_size_m(flight_log: Any) -> float:
    return float(((flight_log.meta.get("flight_config") or {}).get("pad") or {}).get("size_m", 0.5))


def replay_log(flight_log: Any, recorder: Recorder) -> None:
    """Record every logged row again, stream by stream (times: the log's relative t)."""
    cfg = flight_log.meta.get("flight_config", {}) or {}
    vol = cfg.get("volume", {})
    recorder.scene(vol.get("min_m", (-2.5, -2.5, 0.0)), vol.get("max_m", (2.5, 2.5, 2.5)), pad_size_m(flight_log))
    for r in flight_log.rows("mocap"):
        recorder.mocap(r["t"], str(r["body"]), (r["x"], r["y"], r["z"]), (r["qx"], r["qy"], r["qz"], r["qw"]))
    for r in flight_log.rows("setpoint"):
        recorder.setpoint(r["t"], None if r.get("stop") else
                          PositionSetpoint(r["x"], r["y"], r["z"], r.get("yaw") or 0.0))
    observation = flight_log.rows("observation")
    columns = observation_columns(observation)
    for r in observation:
        recorder.observation(r["t"], [r[k] for k in columns])
    actions = flight_log.rows("action")
    keys = numbered(actions, "a")
    for r in actions:
        recorder.action(r["t"], [r[k] for k in keys])
    for r in flight_log.rows("estimate"):
        recorder.estimate(r["t"], r)
    for r in flight_log.rows("timing"):
        recorder.timing(r["t"], latency_s=r.get("latency_s"), period_s=r.get("period_s"),
                        compute_s=r.get("compute_s"), drone_age_s=r.get("drone_age_s"), pad_age_s=r.get("pad_age_s"))
    for r in flight_log.rows("telemetry"):
        if isinstance(r.get("value"), float):
            recorder.telemetry(r["t"], str(r["name"]), r["value"])
    for e in flight_log.events:
        recorder.event(e["t"], e["kind"], e.get("reason", ""), e.get("data"))


def overlay_into_rerun(flight_log: Any, name: str, viewer: Any) -> None:
    """One flight's whole drone and pad paths and its touchdown, drawn static under world/flights/NAME."""
    body = drone_body(flight_log)
    mocap = flight_log.rows("mocap")
    drone = [(r["x"], r["y"], r["z"]) for r in mocap if r["body"] == body]
    pad = [(r["x"], r["y"], r["z"]) for r in mocap if r["body"] != body]
    td = touchdown(flight_log)
    viewer.overlay(name, drone, pad, None if td is None else (td["x"], td["y"], td["z"]))
