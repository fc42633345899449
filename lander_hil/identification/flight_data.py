"""Flight log -> `FlightData` for the fit, and a fit -> a drone file.

A log needs `mocap.csv` (the drone body's poses) and `motors.csv` (the motor block: the drone's
timestamp, the four commands and the battery voltage; `lander_hil/link/crazyflie_link.py`).  The
motor samples carry the drone's own millisecond clock; it is put on the log's clock by the
smallest (receive time - drone time) seen, i.e. the least-delayed packet, so radio jitter does
not smear the commands in time.  Mocap poses with the mocap's own time stamps (VRPN) are put on
the log's clock the same way.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from lander_hil.config.drone import DroneConfig
from lander_hil.identification.fit import FitResult, FlightData, IdentificationError
from lander_hil.recording.flight_log import FlightLog, read_flight_log


#: Window (s) over which the least delay between two clocks is taken (drift slower than this is followed).
CLOCK_WINDOW_S = 2.0


def clock_offset(t_local: np.ndarray, local_minus_stamp: np.ndarray, window_s: float = CLOCK_WINDOW_S) -> np.ndarray:
    """Offset (s) from a stream's stamps to the local clock at each sample: the smallest
    local-minus-stamp within `window_s` around it (the least-delayed packets), so latency spikes
    do not move it and slow drift between the clocks (or a simulator falling behind) is followed."""
    order = np.argsort(t_local)
    t, d = t_local[order], local_minus_stamp[order]
    edges = np.arange(t[0], t[-1] + window_s / 2, window_s / 2)
    which = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 1)
    bin_min = np.full(len(edges), np.inf)
    np.minimum.at(bin_min, which, d)
    filled = np.where(np.isfinite(bin_min), bin_min, np.nan)
    left, right = np.roll(filled, 1), np.roll(filled, -1)
    left[0], right[-1] = np.nan, np.nan
    env = np.fmin(filled, np.fmin(left, right))              # min over the bin and its neighbours
    centres = edges + window_s / 4
    ok = np.isfinite(env)
    out = np.empty_like(d)
    out[order] = np.interp(t, centres[ok], env[ok])
    return out


def drone_body_of(log: FlightLog) -> str:
    """The drone's mocap body name as the log's meta.json records it (default cf1)."""
    return str((log.meta.get("bodies") or {}).get("drone") or "cf1")


def base_drone_of(log: FlightLog) -> str | None:
    """The drone model the logged flight was simulated with, when the log says (a dry run)."""
    ref = log.meta.get("drone") or ((log.meta.get("flight_config") or {}).get("drone") or {}).get("model")
    return str(ref) if ref else None


def flight_data_from_log(folder: str | Path) -> tuple[FlightData, FlightLog]:
    """The drone's poses and motor commands of a flight log on the drone's clock (s)."""
    log = read_flight_log(folder)
    body = drone_body_of(log)
    pad_body = str((log.meta.get("bodies") or {}).get("pad") or "pad")
    rows = [r for r in log.rows("mocap") if r.get("body") == body and isinstance(r.get("x"), (int, float))]
    if not rows:
        raise IdentificationError(f"{folder}: mocap.csv has no poses of the drone body {body!r}")
    motors = [r for r in log.rows("motors") if isinstance(r.get("m1"), (int, float))]
    if not motors:
        raise IdentificationError(f"{folder}: no motors.csv rows: the log has no motor commands (fly with a "
                                  "lander-hil that logs the motor block, see README 'identify')")
    t_pose = np.array([r["t"] for r in rows], dtype=float)
    # the mocap's own capture stamps, when it sends them (VRPN), put on the log's clock by the
    # least-delayed frames: free of the ground station's receive jitter
    stamps = [r.get("source_time") for r in rows]
    if all(isinstance(v, (int, float)) for v in stamps):
        src = np.array(stamps, dtype=float)
        t_pose = src + clock_offset(t_pose, t_pose - src)
    order = np.argsort(t_pose, kind="stable")
    pos = np.array([[r["x"], r["y"], r["z"]] for r in rows], dtype=float)[order]
    quat = np.array([[r["qx"], r["qy"], r["qz"], r["qw"]] for r in rows], dtype=float)[order]
    t_pose = t_pose[order]
    drone_s = np.array([r["drone_time_ms"] for r in motors], dtype=float) / 1000.0
    recv = np.array([r["t"] for r in motors], dtype=float)
    # the drone's 24-bit millisecond clock wraps after 4.66 h: unwrap it
    wrap = 2 ** 24 / 1000.0
    drone_s = drone_s + wrap * np.concatenate([[0], np.cumsum(np.diff(drone_s) < -wrap / 2)])
    # the fit runs on the drone's clock (the physics' own time: in a simulator that falls behind
    # the wall clock, the receive times stretch, the drone's stamps do not): poses move onto it
    offset = clock_offset(recv, recv - drone_s)
    t_motor = drone_s
    ro = np.argsort(recv, kind="stable")
    t_pose = t_pose - np.interp(t_pose, recv[ro], offset[ro])
    keep = np.concatenate([[True], np.diff(t_pose) > 1e-6])
    m_order = np.argsort(t_motor, kind="stable")
    cmds = np.array([[r["m1"], r["m2"], r["m3"], r["m4"]] for r in motors], dtype=float)[m_order]
    vbat = np.array([r.get("vbat") if isinstance(r.get("vbat"), (int, float)) else np.nan for r in motors],
                    dtype=float)[m_order]
    pad_rows = [r for r in log.rows("mocap") if r.get("body") == pad_body and isinstance(r.get("x"), (int, float))]
    pad_top = None
    half = 0.25
    fc = log.meta.get("flight_config") or {}
    try:
        half = float(fc["pad"]["size_m"]) / 2.0
    except (KeyError, TypeError, ValueError):
        pass
    if pad_rows:
        pad_top = tuple(float(np.median([r[k] for r in pad_rows])) for k in ("x", "y", "z"))  # type: ignore[assignment]
    data = FlightData(t_pose=t_pose[keep], position=pos[keep], quaternion=quat[keep], t_motor=t_motor[m_order],
                      commands=cmds, battery_v=vbat, pad_top=pad_top, pad_half_size_m=half)
    return data, log


def identified_drone(base: DroneConfig, fit: FitResult, *, name: str, log_folder: str | Path) -> DroneConfig:
    """`base` with the identified mass / thrust, motor time constant and horizontal drag."""
    when = _dt.date.today().isoformat()
    where = f"lander-hil identify {Path(log_folder).name} ({when}; base {base.name})"
    doc = base.model_dump(mode="python")
    sources = dict(doc["sources"])
    s = fit.thrust_scale
    tm = dict(doc["thrust_map"])
    if fit.solve_for == "thrust":
        if tm["kind"] == "pwm_rpm_quadratic":
            doc["thrust_n_per_rpm2"] = base.thrust_n_per_rpm2 * s
            doc["thrust_n_per_rpm"] = base.thrust_n_per_rpm * s
            sources["thrust_n_per_rpm2"] = f"{where}: base x thrust scale {s:.4f} ± {fit.thrust_scale_se:.4f}"
            sources["thrust_n_per_rpm"] = f"{where}: base x thrust scale {s:.4f}"
        else:
            tm["max_force_per_motor_n"] = tm["max_force_per_motor_n"] * s
            sources["thrust_map"] = f"{where}: max force = base x thrust scale {s:.4f} ± {fit.thrust_scale_se:.4f}"
        doc["mass_kg"] = fit.mass_kg
        sources["mass_kg"] = (sources["mass_kg"] if abs(fit.mass_kg - base.mass_kg) < 1e-12
                              else f"given to lander-hil identify (weighed): {fit.mass_kg:.5f} kg")
    else:
        doc["mass_kg"] = fit.mass_kg
        sources["mass_kg"] = f"{where}: fitted with the base thrust curve, ± {fit.mass_kg * fit.thrust_scale_se * 1000:.2f} g"
    doc["thrust_map"] = tm
    doc["motor_time_constant"] = {"spin_up_s": round(fit.motor_tau_s, 5), "spin_down_s": round(fit.motor_tau_s, 5)}
    sources["motor_time_constant"] = f"{where}: one first-order constant fitted along the thrust axis (R² {fit.vertical_r2:.3f})"
    if fit.drag_xy >= 0:
        doc["rotor_drag"] = {"xy": float(f"{fit.drag_xy:.5g}"), "z": base.rotor_drag.z}
        sources["rotor_drag"] = (f"{where}: xy fitted ({fit.drag_xy_at_hover_n_per_mps:.4f} N/(m/s) at hover, "
                                 f"R² {fit.horizontal_r2:.3f}); z from the base: {sources['rotor_drag']}")
    doc["name"] = name
    doc["description"] = f"{base.name} fitted to the flight log {Path(log_folder).name} by lander-hil identify"
    doc["sources"] = sources
    return DroneConfig.model_validate(doc)
