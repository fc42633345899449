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
import time
from pathlib import Path
from typing import Any

HELP = "replay flight logs into rerun (a file, the viewer or a browser) and write their plots (PNG)"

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


def _open_recorder(args: argparse.Namespace, rrd: Path | None, name: str, drone_body: str) -> tuple[Any, Any]:
    """A Recorder with one rerun sink (the replay's recording, on the log's time) and its viewer."""
    from lander_hil.recording.recorder import Recorder, RerunSink
    from lander_hil.recording.viewer import FlightViewer

    viewer = FlightViewer(rrd_path=rrd, spawn=bool(args.viewer), viewer_port=args.viewer_port,
                          serve_web_port=args.serve_web, recording_name=name)
    return Recorder([RerunSink(viewer, t0=0.0, drone_body=drone_body, watch=False)]), viewer


def _resolve(folder: Path) -> Path:
    from lander_hil.cli import UserError
    from lander_hil.recording.flight_log import META_FILE, find_latest_log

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
    from lander_hil.recording.flight_log import FlightLogError, read_flight_log
    from lander_hil.recording.plots import write_plots
    from lander_hil.recording.replay import drone_body, overlay_into_rerun, replay_log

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
    recorder, viewer = _open_recorder(args, rrd, f"replay {meta.get('flight', '')} {meta.get('controller', '')}".strip(),
                                      drone_body(flight_log))
    try:
        replay_log(flight_log, recorder)
        if len(logs) > 1:
            for log_, folder_ in zip(logs, folders):
                overlay_into_rerun(log_, folder_.name, viewer)
        if recorder.switched_off:
            raise UserError(f"the rerun recording {rrd} failed: {'; '.join(recorder.switched_off.values())}")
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
            try:   # entered before the line is printed: a Ctrl-C right after it is a clean stop too
                print(f"serving rerun's web viewer at {viewer.web_url}  (Ctrl-C to stop)", flush=True)
                while True:
                    time.sleep(3600)
            except KeyboardInterrupt:
                print("stopped serving")
    finally:
        viewer.close()
    return 0
