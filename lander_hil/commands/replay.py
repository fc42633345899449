"""`lander-hil replay LOG`: a flight log back into rerun, and PNG plots of the flight.

examples:
  lander-hil replay flight_logs/20250101-120000-spl
  lander-hil replay flight_logs --plots /tmp/plots      # the newest log under flight_logs/
  lander-hil replay flight_logs/20250101-120000-spl --rrd spl.rrd --viewer

Writes LOG/replay.rrd (or --rrd FILE) and LOG/plots/*.png (or --plots DIR).  A log cut short by
a crash replays up to where it ends.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

HELP = "replay a flight log into rerun and write its plots (PNG)"

#: The plots replay writes, by file name (one source of truth for the tests and the README).
PLOT_FILES = ("trajectory_xy.png", "height.png", "velocity.png", "observation.png", "action.png",
              "timing.png", "battery.png")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "examples:" + __doc__.split("examples:", 1)[1].split("Writes", 1)[0].rstrip() \
        if __doc__ else None
    parser.add_argument("log", metavar="LOG", help="a flight log folder, or a folder of them (the newest)")
    parser.add_argument("--rrd", metavar="FILE", help="rerun recording to write (default LOG/replay.rrd)")
    parser.add_argument("--plots", metavar="DIR", help="folder for the PNG plots (default LOG/plots)")
    parser.add_argument("--viewer", action="store_true", help="also spawn the rerun viewer")
    parser.add_argument("--no-plots", action="store_true", help="only the rerun recording")


def _floats(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [math.nan if r.get(key) is None or isinstance(r.get(key), str) else float(r[key]) for r in rows]


def replay_into_rerun(flight_log: Any, rrd: Path | None, *, spawn: bool = False) -> None:
    """Send every logged row to rerun through the same FlightViewer the live service uses."""
    from lander_hil.service.viewer import FlightViewer

    meta = flight_log.meta
    cfg = meta.get("flight_config", {}) or {}
    viewer = FlightViewer(rrd_path=rrd, spawn=spawn,
                          recording_name=f"replay {meta.get('flight', '')} {meta.get('controller', '')}".strip())
    vol = cfg.get("volume", {})
    viewer.scene(volume_min_m=vol.get("min_m", (-2.5, -2.5, 0.0)), volume_max_m=vol.get("max_m", (2.5, 2.5, 2.5)),
                 pad_size_m=float(cfg.get("pad", {}).get("size_m", 0.5)))
    drone_body = (meta.get("bodies") or {}).get("drone", "cf1")
    for r in flight_log.rows("mocap"):
        which = "drone" if r["body"] == drone_body else "pad"
        viewer.pose(r["t"], which, (r["x"], r["y"], r["z"]), (r["qx"], r["qy"], r["qz"], r["qw"]))
    for r in flight_log.rows("setpoint"):
        if r.get("stop"):
            viewer.setpoint(r["t"], math.nan, math.nan, math.nan, math.nan, stop=True)
        else:
            viewer.setpoint(r["t"], r["x"], r["y"], r["z"], r.get("yaw") or 0.0)
    for stream, prefix in (("observation", "o"), ("action", "a")):
        for r in flight_log.rows(stream):
            keys = sorted((k for k in r if k.startswith(prefix) and k[1:].isdigit()), key=lambda k: int(k[1:]))
            viewer.vector(r["t"], stream, [r[k] for k in keys], prefix)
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
    viewer.close()


def write_plots(flight_log: Any, folder: Path) -> list[Path]:
    """The flight's PNG plots (PLOT_FILES); a plot with no data says so instead of being left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    meta = flight_log.meta
    drone_body = (meta.get("bodies") or {}).get("drone", "cf1")
    title = f"{meta.get('flight', 'flight')} - {meta.get('controller', '')}"
    mocap = flight_log.rows("mocap")
    drone = [r for r in mocap if r["body"] == drone_body]
    pad = [r for r in mocap if r["body"] != drone_body]
    est = flight_log.rows("estimate")
    sp = [r for r in flight_log.rows("setpoint") if not r.get("stop")]
    written: list[Path] = []

    def event_lines(ax: Any) -> None:
        for e in flight_log.events:
            if e["kind"] in ("state", "motor_cut") or "land" in e["kind"] or "stop" in e["kind"]:
                ax.axvline(e["t"], color="grey", lw=0.5, ls=":")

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
        ax.plot(_floats(drone, "x"), _floats(drone, "y"), label="drone")
        ax.plot(_floats(pad, "x"), _floats(pad, "y"), label="pad")
        if sp:
            ax.plot(_floats(sp, "x"), _floats(sp, "y"), lw=0.7, ls="--", label="setpoint")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend()
    else:
        empty(ax, "mocap")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    save(fig, "trajectory_xy.png")

    fig, ax = plt.subplots(figsize=(9, 4))
    if drone or pad:
        ax.plot(_floats(drone, "t"), _floats(drone, "z"), label="drone z")
        ax.plot(_floats(pad, "t"), _floats(pad, "z"), label="pad top z")
        if sp:
            ax.plot(_floats(sp, "t"), _floats(sp, "z"), ls="--", lw=0.8, label="setpoint z")
        ax.legend()
        event_lines(ax)
    else:
        empty(ax, "mocap")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("height (m)")
    save(fig, "height.png")

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, a in zip(axes, "xyz"):
        if est:
            ax.plot(_floats(est, "t"), _floats(est, f"drone_v{a}"), label=f"drone v{a}")
            ax.plot(_floats(est, "t"), _floats(est, f"pad_v{a}"), label=f"pad v{a}")
            ax.legend(loc="upper right")
            event_lines(ax)
        else:
            empty(ax, "estimates")
        ax.set_ylabel("m/s")
    axes[-1].set_xlabel("t (s)")
    save(fig, "velocity.png")

    for stream, prefix, name in (("observation", "o", "observation.png"), ("action", "a", "action.png")):
        rows = flight_log.rows(stream)
        keys = sorted({k for r in rows[:1] for k in r if k.startswith(prefix) and k[1:].isdigit()},
                      key=lambda k: int(k[1:]))
        fig, ax = plt.subplots(figsize=(9, 4))
        if rows and keys:
            for k in keys:
                ax.plot(_floats(rows, "t"), _floats(rows, k), lw=0.8, label=k)
            ax.legend(ncol=min(8, len(keys)), fontsize=7, loc="upper right")
            event_lines(ax)
        else:
            empty(ax, f"{stream}s (the tracker has no policy action)" if stream == "action" else stream)
        ax.set_xlabel("t (s)")
        save(fig, name)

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
        ax.plot(_floats(bat, "t"), _floats(bat, "value"))
        ax.set_ylabel("battery (V)")
    else:
        empty(ax, "battery telemetry")
    ax.set_xlabel("t (s)")
    save(fig, "battery.png")
    return written


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    from lander_hil.service.flight_log import META_FILE, FlightLogError, find_latest_log, read_flight_log

    folder = Path(args.log)
    if not folder.exists():
        raise UserError(f"{folder}: no such flight log folder")
    if not (folder / META_FILE).is_file():
        latest = find_latest_log(folder)
        if latest is None:
            raise UserError(f"{folder} is not a flight log (no {META_FILE}) and holds none")
        print(f"replaying the newest log under {folder}: {latest}")
        folder = latest
    try:
        flight_log = read_flight_log(folder)
    except FlightLogError as exc:
        raise UserError(str(exc)) from None
    if not flight_log.complete:
        print(f"note: {folder} has no summary.json: the flight did not end normally; replaying the "
              f"{flight_log.last_t():.2f} s it recorded")
    rrd = Path(args.rrd) if args.rrd else folder / "replay.rrd"
    replay_into_rerun(flight_log, rrd, spawn=args.viewer)
    print(f"rerun recording: {rrd}  (open it with: rerun {rrd})")
    if not args.no_plots:
        plots = write_plots(flight_log, Path(args.plots) if args.plots else folder / "plots")
        print(f"plots: {', '.join(str(p) for p in plots)}")
    s = flight_log.summary
    if s:
        print(f"flight outcome: {s.get('outcome')}")
        landing = s.get("landing") or {}
        if landing.get("outcome"):
            print(f"landing: {landing['outcome']}")
    return 0
