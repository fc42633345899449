"""`lander-hil fly`: fly the Crazyflie onto the pad from the mocap ground station.

examples:
  lander-hil fly --dry-run --controller tracker --flight flights/spl.yaml
  lander-hil fly --flight flights/lmpl.yaml --policy model.pt --uri radio://0/80/2M/E7E7E7E7E7 \\
      --mocap vrpn://192.168.1.10 --params firmware_params/mocap_pid_kalman.yaml --viewer

Every input (flight file, parameter file, model file, controller, URIs, log folder) is checked
before anything is sent to the drone; a bad one is one clear error and exit code 2.
Exit codes: 0 landed on the pad, 1 flown (or started) but not landed on the pad, or refused by the
drone's own state (locked, crashed, tumbled, already flying, held by another ground station),
2 bad input, 130 stopped by the operator (Ctrl-C or SIGTERM: never a success, wherever it came down).
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import os
import re
import sys
from pathlib import Path
from typing import Any

from lander_hil.commands.firmware_option import add_firmware_argument, check_firmware_argument

HELP = "fly onto the pad (real drone, or --dry-run against the simulator over the same protocols)"

DEFAULT_URI = "radio://0/80/2M/E7E7E7E7E7"
DEFAULT_LOG_DIR = "flight_logs"
#: The param set a mocap flight needs when neither --params nor the flight file names one.
DEFAULT_PARAMS = "firmware_params/mocap_pid_kalman.yaml"

_RADIO_URI = re.compile(r"^radio://\d+/(\d+)/(250K|1M|2M)(/[0-9A-Fa-f]{1,10})?(\?.*)?$")
_UDP_URI = re.compile(r"^udp://([0-9A-Za-z.\-]+):(\d+)$")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__.split("examples:", 1)[1].split("Every input", 1)[0].rstrip() \
        if __doc__ else None
    parser.add_argument("--flight", required=True,
                        help="flight file (flights/*.yaml) or shipped scenario name (spl, lmpl, cmpl, ctl)")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="MODEL.pt", help="exported policy file (lander-hil export), or a "
                                                            "shipped one by name: shipped (= robust), ppo-s6")
    who.add_argument("--controller", metavar="NAME",
                     help="'tracker' (the EKF-PID baseline), or MODULE:FACTORY for your own "
                          "controller class (called with the flight config)")
    parser.add_argument("--uri", default=None, help=f"Crazyflie URI (default {DEFAULT_URI})")
    parser.add_argument("--mocap", default=None, metavar="URI",
                        help="motion capture, e.g. vrpn://192.168.1.10 (required unless --dry-run)")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="firmware_params/*.yaml applied and read back before takeoff "
                             f"(default: the flight file's firmware_params, else {DEFAULT_PARAMS})")
    parser.add_argument("--dry-run", action="store_true",
                        help="start the simulated Crazyflie and VRPN mocap for this flight on loopback "
                             "and fly against them in real time")
    parser.add_argument("--seed", type=int, default=0, help="dry run: the simulated world's seed")
    from lander_hil.config.drone import DRONE_ARG_HELP

    parser.add_argument("--drone", metavar="NAME|FILE", default=None, help="dry run: " + DRONE_ARG_HELP)
    parser.add_argument("--assurance", choices=("on", "off"), default=None,
                        help="runtime assurance of a --policy: the tracker takes over when the policy leaves the "
                             "flight file's controller.assurance envelope (default: the flight file's, on)")
    add_firmware_argument(parser)
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--viewer", action="store_true", help="spawn the rerun viewer (recording kept too)")
    out.add_argument("--rrd", metavar="FILE", help="save the rerun recording here (default: in the log folder)")
    parser.add_argument("--viewer-port", metavar="PORT", type=int, default=None,
                        help="with --viewer: the spawned rerun viewer's port (default 9876)")
    parser.add_argument("--log-dir", default=DEFAULT_LOG_DIR, metavar="DIR",
                        help=f"folder for flight logs (default {DEFAULT_LOG_DIR}/)")
    parser.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                        help="radio connect timeout (s), default 10")


def check_crazyflie_uri(uri: str) -> str:
    """A Crazyflie URI cflib can open, or UserError saying what a good one looks like."""
    from lander_hil.cli import UserError

    m = _RADIO_URI.match(uri)
    if m:
        if not 0 <= int(m.group(1)) <= 125:
            raise UserError(f"--uri {uri}: radio channel must be 0..125")
        return uri
    m = _UDP_URI.match(uri)
    if m:
        if not 0 < int(m.group(2)) <= 65535:
            raise UserError(f"--uri {uri}: port must be 1..65535")
        return uri
    raise UserError(f"--uri {uri!r} is not a Crazyflie URI; use radio://0/80/2M/E7E7E7E7E7 "
                    "(Crazyradio: device/channel/rate/address) or udp://127.0.0.1:19850 (lander-hil sim)")


def build_controller(args: argparse.Namespace, flight: Any) -> tuple[Any, str]:
    """The controller and its label; UserError for a bad model file or controller name."""
    from lander_hil.cli import UserError

    if args.policy:
        from lander_hil.core.controllers import PolicyController
        from lander_hil.policy.model_file import PolicyFileError, load_policy

        try:
            policy = load_policy(args.policy, inference_budget_s=flight.controller_budget_s)
        except PolicyFileError as exc:
            raise UserError(f"--policy: {exc}") from None
        try:
            from lander_hil.core.assurance import assured, with_assurance

            assured_flight = with_assurance(flight, getattr(args, "assurance", None))
            controller = assured(PolicyController(policy), assured_flight)
            return controller, f"policy {args.policy}"
        except ValueError as exc:
            raise UserError(f"--policy {args.policy}: {exc}") from None
    name = args.controller
    if name == "tracker":
        from lander_hil.core.controllers import TrackerController

        return TrackerController(flight.controller.tracker), "tracker"
    if ":" not in name:
        raise UserError(f"--controller {name!r}: use 'tracker', or MODULE:FACTORY for your own controller "
                        "(or --policy MODEL.pt for a learned policy)")
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UserError(f"--controller {name}: cannot import {module_name!r}: {exc}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise UserError(f"--controller {name}: {module_name} has no callable {attr!r}")
    try:
        controller = factory(flight)
    except Exception as exc:  # noqa: BLE001 - the user's code: say so and stop
        raise UserError(f"--controller {name}: building it failed: {type(exc).__name__}: {exc}") from None
    for needed in ("reset", "command"):
        if not callable(getattr(controller, needed, None)):
            raise UserError(f"--controller {name}: the object has no {needed}() method "
                            "(see lander_hil/core/controllers.py Controller)")
    return controller, f"controller {name}"


def provenance(args: argparse.Namespace, ready: dict[str, Any]) -> dict[str, Any]:
    """What meta.json records so the log says what flew: the flight file as loaded (path, SHA-256;
    its validated content is meta's flight_config), the param set, the model file (SHA-256 and its
    embedded metadata: training command, steps, seed) and the software (version, git describe)."""
    import json

    from lander_hil.provenance import file_record, software_version

    out: dict[str, Any] = {"flight_file": file_record(ready["flight_path"]),
                           "params_file": {**file_record(ready["params_path"]),
                                           "values": dict(ready["params"])},
                           "software": software_version()}
    if args.policy:
        controller = ready["controller"]
        controller = getattr(controller, "primary", controller)     # inside runtime assurance
        policy = getattr(controller, "policy", None)
        metadata = getattr(getattr(policy, "metadata", None), "to_json", None)
        out["policy"] = {**file_record(getattr(policy, "path", None) or args.policy),   # a shipped name: its file
                         "metadata": json.loads(metadata()) if callable(metadata) else None}
    return out


def prepare(args: argparse.Namespace) -> dict[str, Any]:
    """Check every input; return what the flight needs.  Nothing touches the drone here."""
    from lander_hil.cli import UserError, check_positive_seconds
    from lander_hil.config.flight import FlightConfigError, load_flight, resolve_flight_path
    from lander_hil.firmware.params import ParamError, load_param_file, resolve_param_file

    try:
        flight_path = resolve_flight_path(args.flight)
        flight = load_flight(flight_path)
    except FlightConfigError as exc:
        raise UserError(str(exc)) from None
    params_name = args.params if args.params is not None else (flight.firmware_params or DEFAULT_PARAMS)
    try:
        params_path = resolve_param_file(params_name)
        params = load_param_file(str(params_path))
    except ParamError as exc:
        raise UserError(f"{'--params' if args.params is not None else 'firmware params'}: {exc}") from None
    controller, label = build_controller(args, flight)
    if args.firmware != "emulator" and not args.dry_run:
        raise UserError("--firmware chooses the simulated drone's controller: it needs --dry-run")
    drone = None
    if args.dry_run:
        check_firmware_argument(args.firmware)
        from lander_hil.config.drone import DroneConfigError, drone_reference

        try:
            drone = drone_reference(args.drone or flight.drone.model or "cf2")
        except DroneConfigError as exc:
            raise UserError(f"{'--drone' if args.drone else 'drone.model'}: {exc}") from None
    elif args.drone:
        raise UserError("--drone picks the simulated drone: only with --dry-run (a real flight flies the real one)")
    if args.dry_run:
        if args.uri is not None or args.mocap is not None:
            print("lander-hil fly: --dry-run flies against its own simulator; ignoring --uri/--mocap",
                  file=sys.stderr)
        uri, mocap = None, None
    else:
        uri = check_crazyflie_uri(args.uri if args.uri is not None else DEFAULT_URI)
        if not args.mocap:
            raise UserError("--mocap is required for a real flight (e.g. --mocap vrpn://192.168.1.10); "
                            "or use --dry-run")
        mocap = args.mocap
        from lander_hil.mocap import MocapError, open_mocap

        try:
            open_mocap(mocap, [flight.mocap.drone_body, flight.mocap.pad_body])
        except MocapError as exc:
            raise UserError(f"--mocap: {exc}") from None
    check_positive_seconds(args.connect_timeout, "--connect-timeout")
    from lander_hil.recording.flight_log import new_log_dir

    root = Path(args.log_dir)
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / ".lander-hil-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"--log-dir {root}: cannot write there: {exc.strerror or exc}") from None
    if args.viewer_port is not None and not (args.viewer and 1 <= args.viewer_port <= 65535):
        raise UserError(f"--viewer-port {args.viewer_port}: needs --viewer and a port between 1 and 65535")
    rrd = Path(args.rrd) if args.rrd else None
    if rrd is not None and (rrd.is_dir() or not rrd.parent.exists()):
        raise UserError(f"--rrd {rrd}: give a file name in an existing folder")
    return {"flight": flight, "flight_path": flight_path, "params": params, "params_path": params_path,
            "controller": controller, "label": label, "uri": uri, "mocap": mocap,
            "log_dir": new_log_dir(root, flight.name or flight_path.stem), "rrd": rrd, "drone": drone}


#: The GIL switch interval while flying (s); see run().
GIL_SWITCH_INTERVAL_S = 0.0005


async def _fly(args: argparse.Namespace, ready: dict[str, Any]) -> int:
    from lander_hil.lab.dry_run import SimulatorError, SimulatorProcess
    from lander_hil.service.flight import FlightPlan, FlightService, format_report

    log_dir: Path = ready["log_dir"]
    log_dir.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"command": sys.argv, **provenance(args, ready), "dry_run": bool(args.dry_run)}
    sim = None
    uri, mocap = ready["uri"], ready["mocap"]
    try:
        if args.dry_run:
            sim = SimulatorProcess(str(ready["flight_path"]), seed=args.seed, output=log_dir / "sim.log",
                                   drone=ready["drone"], firmware=args.firmware)
            meta["drone"] = ready["drone"]
            meta["firmware"] = args.firmware
            print(f"dry run: starting the simulator for {ready['flight_path']} (seed {args.seed}) ...",
                  flush=True)
            try:
                uri, mocap = await sim.start()
            except SimulatorError as exc:
                print(f"lander-hil fly: {exc}", file=sys.stderr)
                return 1
            meta.update(sim_pid=sim.pid, sim_command=sim.command())
            print(f"dry run: simulated Crazyflie at {uri}, VRPN mocap at {mocap}", flush=True)
        plan = FlightPlan(flight=ready["flight"], controller=ready["controller"],
                          controller_label=ready["label"], uri=uri, mocap_uri=mocap, params=ready["params"],
                          log_dir=log_dir, rrd_path=ready["rrd"], spawn_viewer=bool(args.viewer),
                          viewer_port=args.viewer_port, meta=meta,
                          connect_timeout_s=args.connect_timeout)
        service = FlightService(plan, say=lambda line: print(line, flush=True))
        report = await service.run()
    finally:
        if sim is not None:
            await sim.stop()
    print(format_report(report), flush=True)
    return report.exit_code


def run(args: argparse.Namespace) -> int:
    import logging

    if not getattr(args, "verbose", False):
        # its INFO lines drown the flight's events; a lost link is the service's own event
        logging.getLogger("cflib").setLevel(logging.ERROR)
    from lander_hil.cli import UserError
    from lander_hil.policy.model_file import probes_stuck

    try:
        ready = prepare(args)
    except UserError as exc:
        if probes_stuck():   # a model that never answered its probes: see _end_now
            print(f"lander-hil fly: error: {exc}", file=sys.stderr, flush=True)
            os._exit(2)
        raise
    print(f"flight {ready['flight'].name!r} with {ready['label']}; log {ready['log_dir']}", flush=True)
    # cflib's receive threads and the control loop share the GIL; a thread holding it keeps the
    # loop waiting up to the switch interval (5 ms by default) when a mocap frame arrives
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    code = asyncio.run(_fly(args, ready))
    from lander_hil.service.controller_worker import any_stuck

    if any_stuck():
        # a controller call never came back (a policy looping in TorchScript): the thread cannot be
        # stopped, and the interpreter's shutdown would tear torch down under it; the log is closed
        print("lander-hil fly: the controller never returned from its last call; ending the process",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)
    return code
