"""`lander-hil replay LOG [LOG ...]`: flight logs back into rerun, and PNG plots of the flight.

examples:
  lander-hil replay flight_logs/20250101-120000-spl
  lander-hil replay flight_logs --plots /tmp/plots      # the newest log under flight_logs/
  lander-hil replay flight_logs/20250101-120000-spl --rrd spl.rrd --viewer
  lander-hil replay flight_logs/a flight_logs/b --rrd both.rrd    # b's trajectories drawn over a's flight
  lander-hil replay flight_logs --serve-web 9090       # look at it in a browser: http://127.0.0.1:9090

Writes replay.rrd and plots/*.png into the log folder, or the recording into --rrd FILE and the
plots into --plots DIR (then nothing is written into the log folder: a flight log is a record).
A log cut short by a crash replays up to where it ends.  With several logs the first is replayed
in full and every one's drone and pad paths and touchdown are drawn in the same scene
(world/flights/<name>).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from lander_hil import palette

HELP = "replay flight logs into rerun (a file, the viewer or a browser) and write their plots (PNG)"

#: The plots replay writes, by file name (one source of truth for the tests and the README);
#: action.png only for a flight whose controller logged actions (a policy).
PLOT_FILES = ("trajectory_xy.png", "height.png", "velocity.png", "observation.png", "action.png",
              "timing.png", "battery.png")
OPTIONAL_PLOTS = ("action.png",)
#: Default rerun viewer port (rerun's own default), for --viewer.
DEFAULT_VIEWER_PORT = 9876


def configure(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "examples:" + __doc__.split("examples:", 1)[1].split("Writes", 1)[0].rstrip() \
        if __doc__ else None
    parser.add_argument("log", metavar="LOG", nargs="+",
                        help="a flight log folder, or a folder of them (the newest); several: overlaid")
    parser.add_argument("--rrd", metavar="FILE",
                        help="rerun recording to write (default: replay.rrd in --plots DIR, else in LOG)")
    parser.add_argument("--plots", metavar="DIR", help="folder for the PNG plots (default LOG/plots)")
    parser.add_argument("--viewer", action="store_true", help="also spawn the rerun viewer")
    parser.add_argument("--viewer-port", metavar="PORT", type=int, default=None,
                        help=f"port of the spawned viewer (default {DEFAULT_VIEWER_PORT})")
    parser.add_argument("--serve-web", metavar="PORT", type=int, default=None,
                        help="serve rerun's web viewer on 127.0.0.1:PORT (gRPC on PORT+1) and wait for Ctrl-C")
    parser.add_argument("--no-plots", action="store_true", help="only the rerun recording")


def _floats(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [math.nan if r.get(key) is None or isinstance(r.get(key), str) else float(r[key]) for r in rows]


def _numbered(rows: list[dict[str, Any]], prefix: str) -> list[str]:
    """Columns prefix0, prefix1, ... of a stream, in order."""
    return sorted({k for r in rows[:1] for k in r if k.startswith(prefix) and k[1:].isdigit()},
                  key=lambda k: int(k[1:]))


def observation_columns(rows: list[dict[str, Any]]) -> list[str]:
    """observation.csv's columns in layout order: the named ones, or o0..o14 of older logs."""
    from lander_hil.core.observation import OBSERVATION_COLUMNS

    if rows and all(c in rows[0] for c in OBSERVATION_COLUMNS):
        return list(OBSERVATION_COLUMNS)
    return _numbered(rows, "o")


def _drone_body(flight_log: Any) -> str:
    return (flight_log.meta.get("bodies") or {}).get("drone", "cf1")


def touchdown(flight_log: Any) -> dict[str, Any] | None:
    """Where and when the motors were cut: {'t', 'x', 'y', 'where'} from the motor_cut event and mocap."""
    cut = next((e for e in flight_log.events if e["kind"] == "motor_cut"), None)
    if cut is None:
        return None
    body = _drone_body(flight_log)
    drone = [r for r in flight_log.rows("mocap") if r["body"] == body and r["t"] <= cut["t"]]
    if not drone:
        return None
    last = drone[-1]
    return {"t": cut["t"], "x": float(last["x"]), "y": float(last["y"]), "z": float(last["z"]),
            "where": (cut.get("data") or {}).get("where")}


def _pad_size_m(flight_log: Any) -> float:
    return float(((flight_log.meta.get("flight_config") or {}).get("pad") or {}).get("size_m", 0.5))


def _open_viewer(args: argparse.Namespace, rrd: Path | None, name: str) -> Any:
    from lander_hil.service.viewer import FlightViewer

    return FlightViewer(rrd_path=rrd, spawn=bool(args.viewer), viewer_port=args.viewer_port,
                        serve_web_port=args.serve_web, recording_name=name)


def replay_into_rerun(flight_log: Any, viewer: Any) -> None:
    """Send every logged row to rerun through the same FlightViewer the live service uses."""
    cfg = flight_log.meta.get("flight_config", {}) or {}
    vol = cfg.get("volume", {})
    viewer.scene(volume_min_m=vol.get("min_m", (-2.5, -2.5, 0.0)), volume_max_m=vol.get("max_m", (2.5, 2.5, 2.5)),
                 pad_size_m=_pad_size_m(flight_log))
    drone_body = _drone_body(flight_log)
    for r in flight_log.rows("mocap"):
        which = "drone" if r["body"] == drone_body else "pad"
        viewer.pose(r["t"], which, (r["x"], r["y"], r["z"]), (r["qx"], r["qy"], r["qz"], r["qw"]))
    for r in flight_log.rows("setpoint"):
        if r.get("stop"):
            viewer.setpoint(r["t"], math.nan, math.nan, math.nan, math.nan, stop=True)
        else:
            viewer.setpoint(r["t"], r["x"], r["y"], r["z"], r.get("yaw") or 0.0)
    observation = flight_log.rows("observation")
    columns = observation_columns(observation)
    for r in observation:
        viewer.observation(r["t"], [r[k] for k in columns])
    actions = flight_log.rows("action")
    keys = _numbered(actions, "a")
    for r in actions:
        viewer.action(r["t"], [r[k] for k in keys])
    for r in flight_log.rows("estimate"):
        viewer.velocities(r["t"], [r.get(f"drone_v{a}") for a in "xyz"], [r.get(f"pad_v{a}") for a in "xyz"])
    for r in flight_log.rows("timing"):
        viewer.timing(r["t"], latency_s=r.get("latency_s"), period_s=r.get("period_s"),
                      compute_s=r.get("compute_s"), drone_age_s=r.get("drone_age_s"))
    for r in flight_log.rows("telemetry"):
        if isinstance(r.get("value"), float):
            viewer.telemetry(r["t"], str(r["name"]), r["value"])
    for e in flight_log.events:
        viewer.event(e["t"], e["kind"], e.get("reason", ""))


def overlay_into_rerun(flight_log: Any, name: str, viewer: Any) -> None:
    """One flight's whole drone and pad paths and its touchdown, drawn static under world/flights/NAME."""
    body = _drone_body(flight_log)
    mocap = flight_log.rows("mocap")
    drone = [(r["x"], r["y"], r["z"]) for r in mocap if r["body"] == body]
    pad = [(r["x"], r["y"], r["z"]) for r in mocap if r["body"] != body]
    td = touchdown(flight_log)
    viewer.overlay(name, drone, pad, None if td is None else (td["x"], td["y"], td["z"]))


def write_plots(flight_log: Any, folder: Path) -> list[Path]:
    """The flight's PNG plots (PLOT_FILES); a plot with no data says so, action.png only with actions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from lander_hil.core.observation import OBSERVATION_GROUP_SIZE, OBSERVATION_GROUPS, OBSERVATION_LAYOUT

    drone_c, pad_c, sp_c = palette.mpl(palette.DRONE), palette.mpl(palette.PAD), palette.mpl(palette.SETPOINT)
    folder.mkdir(parents=True, exist_ok=True)
    meta = flight_log.meta
    drone_body = _drone_body(flight_log)
    title = f"{meta.get('flight', 'flight')} - {meta.get('controller', '')}"
    mocap = flight_log.rows("mocap")
    drone = [r for r in mocap if r["body"] == drone_body]
    pad = [r for r in mocap if r["body"] != drone_body]
    est = flight_log.rows("estimate")
    sp = [r for r in flight_log.rows("setpoint") if not r.get("stop")]
    td = touchdown(flight_log)
    written: list[Path] = []

    marks: list[tuple[float, str]] = []       # (t, label): state changes and the motor cut
    for e in flight_log.events:
        if e["kind"] == "state":
            text = (e.get("data") or {}).get("new") or e.get("reason", "").split(":", 1)[0].split("->")[-1].strip()
        elif e["kind"] == "motor_cut":
            text = "motor cut"
        elif "land" in e["kind"] or "stop" in e["kind"]:
            text = e["kind"]
        else:
            continue
        if marks and e["t"] - marks[-1][0] < 0.2:     # one line, both names
            marks[-1] = (marks[-1][0], f"{marks[-1][1]} / {text}")
        else:
            marks.append((e["t"], text))

    def event_lines(ax: Any, labels: bool = True) -> None:
        """State changes and the motor cut as labelled vertical lines."""
        for t, text in marks:
            ax.axvline(t, color="grey", lw=0.6, ls=":")
            if labels:
                ax.text(t, 0.98, text, transform=ax.get_xaxis_transform(), rotation=90, va="top", ha="right",
                        fontsize=7, color="dimgrey", bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 1})

    def save(fig: Any, name: str) -> None:
        fig.suptitle(f"{title}: {name.removesuffix('.png').replace('_', ' ')}")
        fig.tight_layout()
        path = folder / name
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

    def empty(ax: Any, what: str) -> None:
        ax.text(0.5, 0.5, f"no {what} in this log", ha="center", va="center", transform=ax.transAxes)

    fig, ax = plt.subplots(figsize=(6, 6))
    if drone or pad:
        ax.plot(_floats(drone, "x"), _floats(drone, "y"), color=drone_c, label="drone")
        ax.plot(_floats(pad, "x"), _floats(pad, "y"), color=pad_c, label="pad centre")
        if sp:
            ax.plot(_floats(sp, "x"), _floats(sp, "y"), color=sp_c, lw=0.7, ls="--", label="setpoint")
        if drone:
            ax.plot(drone[0]["x"], drone[0]["y"], "o", color=drone_c, ms=5, label="drone start")
        half = _pad_size_m(flight_log) / 2.0
        at = td["t"] if td is not None else (pad[-1]["t"] if pad else None)
        pad_then = [r for r in pad if at is not None and r["t"] <= at] or pad[-1:]
        if pad_then:
            px, py = float(pad_then[-1]["x"]), float(pad_then[-1]["y"])
            ax.add_patch(Rectangle((px - half, py - half), 2 * half, 2 * half, fill=False, ec=pad_c, lw=1.2,
                                   label="pad outline" + (" at touchdown" if td is not None else " at the end")))
        if td is not None:
            off = math.hypot(td["x"] - px, td["y"] - py) if pad_then else math.nan
            ax.plot(td["x"], td["y"], "X", color=palette.mpl(palette.TOUCHDOWN), ms=9,
                    label=f"touchdown ({off * 100:.1f} cm from the pad centre)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8, loc="best")
    else:
        empty(ax, "mocap")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    save(fig, "trajectory_xy.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    if drone or pad:
        ax.plot(_floats(drone, "t"), _floats(drone, "z"), color=drone_c, label="drone z")
        ax.plot(_floats(pad, "t"), _floats(pad, "z"), color=pad_c, label="pad top z")
        if sp:
            ax.plot(_floats(sp, "t"), _floats(sp, "z"), color=sp_c, ls="--", lw=0.8, label="setpoint z")
        ax.legend(loc="center right")
        event_lines(ax)
    else:
        empty(ax, "mocap")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height (m)")
    save(fig, "height.png")

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, (ax, a) in enumerate(zip(axes, "xyz")):
        if est:
            ax.plot(_floats(est, "t"), _floats(est, f"drone_v{a}"), color=drone_c, label=f"drone v{a}")
            ax.plot(_floats(est, "t"), _floats(est, f"pad_v{a}"), color=pad_c, label=f"pad v{a}")
            ax.legend(loc="upper right")
            event_lines(ax, labels=i == 0)
        else:
            empty(ax, "estimates")
        ax.set_ylabel("m/s")
    axes[-1].set_xlabel("t (s)")
    save(fig, "velocity.png")

    rows = flight_log.rows("observation")
    cols = observation_columns(rows)
    n = OBSERVATION_GROUP_SIZE
    fig, axes = plt.subplots(len(OBSERVATION_GROUPS), 1, figsize=(9, 10), sharex=True)
    for g, (ax, (_key, what)) in enumerate(zip(axes, OBSERVATION_GROUPS)):
        if rows and len(cols) == len(OBSERVATION_LAYOUT):
            for k, label in zip(cols[g * n:(g + 1) * n], OBSERVATION_LAYOUT[g * n:(g + 1) * n]):
                ax.plot(_floats(rows, "t"), _floats(rows, k), lw=0.8, label=label)
            ax.legend(ncol=3, fontsize=7, loc="lower right")
            event_lines(ax, labels=g == 0)
        else:
            empty(ax, "observations")
        ax.set_ylabel("normalised")
        ax.set_title(what, fontsize=9)
        ax.set_ylim(-1.05, 1.05)
    axes[-1].set_xlabel("t (s)")
    save(fig, "observation.png")

    actions = flight_log.rows("action")
    keys = _numbered(actions, "a")
    if actions and keys:
        fig, ax = plt.subplots(figsize=(9, 4))
        for k in keys:
            ax.plot(_floats(actions, "t"), _floats(actions, k), lw=0.8, label=k)
        ax.legend(ncol=len(keys), fontsize=7, loc="upper right")
        event_lines(ax)
        ax.set_ylabel("policy action (normalised)")
        ax.set_xlabel("t (s)")
        save(fig, "action.png")

    timing = flight_log.rows("timing")
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    if timing:
        lat = [r for r in timing if r.get("latency_s") is not None]
        axes[0].plot(_floats(lat, "t"), [v * 1e3 for v in _floats(lat, "latency_s")], ".", ms=2,
                     label="mocap->setpoint latency")
        axes[0].plot(_floats(timing, "t"), [v * 1e3 for v in _floats(timing, "drone_age_s")], lw=0.6,
                     label="drone pose age")
        axes[0].set_ylabel("ms")
        axes[0].legend(loc="upper right")
        per = [r for r in timing if r.get("period_s") is not None]
        axes[1].plot(_floats(per, "t"), [v * 1e3 for v in _floats(per, "period_s")], lw=0.6, label="loop period")
        axes[1].set_ylabel("ms")
        axes[1].legend(loc="upper right")
    else:
        empty(axes[0], "timing")
    axes[-1].set_xlabel("t (s)")
    save(fig, "timing.png")

    tel = flight_log.rows("telemetry")
    bat = [r for r in tel if r.get("name") in ("battery_v", "pm.vbat")]
    fig, ax = plt.subplots(figsize=(9, 3))
    if bat:
        ax.plot(_floats(bat, "t"), _floats(bat, "value"), color=drone_c)
        ax.set_ylabel("battery (V)")
        event_lines(ax, labels=False)
    else:
        empty(ax, "battery telemetry")
    ax.set_xlabel("t (s)")
    save(fig, "battery.png")
    return written


def _resolve(folder: Path) -> Path:
    from lander_hil.cli import UserError
    from lander_hil.service.flight_log import META_FILE, find_latest_log

    if not folder.exists():
        raise UserError(f"{folder}: no such flight log folder")
    if not (folder / META_FILE).is_file():
        latest = find_latest_log(folder)
        if latest is None:
            raise UserError(f"{folder} is not a flight log (no {META_FILE}) and holds none")
        print(f"replaying the newest log under {folder}: {latest}")
        return latest
    return folder


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    from lander_hil.service.flight_log import FlightLogError, read_flight_log

    for port, flag in ((args.viewer_port, "--viewer-port"), (args.serve_web, "--serve-web")):
        if port is not None and not 1 <= port <= 65534:
            raise UserError(f"{flag} {port}: give a port between 1 and 65534")
    if args.viewer_port is not None and not args.viewer:
        raise UserError("--viewer-port needs --viewer")
    folders = [_resolve(Path(p)) for p in args.log]
    logs = []
    for folder in folders:
        try:
            logs.append(read_flight_log(folder))
        except FlightLogError as exc:
            raise UserError(str(exc)) from None
    flight_log, folder = logs[0], folders[0]
    if not flight_log.complete:
        print(f"note: {folder} has no summary.json: the flight did not end normally; replaying the "
              f"{flight_log.last_t():.2f} s it recorded")
    plots_dir = Path(args.plots) if args.plots else None
    if args.rrd:
        rrd = Path(args.rrd)
    elif plots_dir is not None:
        rrd = plots_dir / "replay.rrd"
    else:
        rrd = folder / "replay.rrd"
    if rrd.is_dir() or (rrd.parent.exists() and not rrd.parent.is_dir()):
        raise UserError(f"--rrd {rrd}: give a file name")
    meta = flight_log.meta
    viewer = _open_viewer(args, rrd, f"replay {meta.get('flight', '')} {meta.get('controller', '')}".strip())
    try:
        replay_into_rerun(flight_log, viewer)
        if len(logs) > 1:
            for log_, folder_ in zip(logs, folders):
                overlay_into_rerun(log_, folder_.name, viewer)
        viewer.flush()
        if args.serve_web is None:
            viewer.close()
        print(f"rerun recording: {rrd}  (open it with: rerun {rrd})")
        if not args.no_plots:
            plots = write_plots(flight_log, plots_dir if plots_dir is not None else folder / "plots")
            print(f"plots: {', '.join(str(p) for p in plots)}")
        s = flight_log.summary
        if s:
            print(f"flight outcome: {s.get('outcome')}")
            landing = s.get("landing") or {}
            if landing.get("outcome"):
                print(f"landing: {landing['outcome']}")
        if args.serve_web is not None:
            print(f"serving rerun's web viewer at {viewer.web_url}  (Ctrl-C to stop)", flush=True)
            try:
                while True:
                    time.sleep(3600)
            except KeyboardInterrupt:
                print("stopped serving")
    finally:
        viewer.close()
    return 0
