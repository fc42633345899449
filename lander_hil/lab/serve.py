"""The whole simulated lab in one call: a SimRig in real time behind a CRTP and a VRPN server.

One entry point, two callers: `lander-hil sim` (commands/sim.py, a thin wrapper) and the dry run's
child process, started as `python -m lander_hil.lab` with `LabSettings.argv()` (lab/dry_run.py).
Both parse the same arguments (`add_lab_arguments`), so the launcher depends on this module, not
on the command line's sub-command table.

What the lab prints on stdout is read back by `dry_run.SimulatorProcess` (`CRAZYFLIE_LINE` and
`VRPN_LINE` name the URIs); everything else is for the person at the bench.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from dataclasses import dataclass
from typing import Callable

from lander_hil.lab import DEFAULT_CRTP_PORT
from lander_hil.protocols.vrpn.wire import DEFAULT_PORT as DEFAULT_VRPN_PORT
from lander_hil.sim.onboard import FIRMWARE_ARG_HELP, FIRMWARE_CONTROLLERS

#: The lines announcing the servers (the dry run reads the URIs out of them).
CRAZYFLIE_LINE = "  Crazyflie : {uri}   (cflib: SyncCrazyflie('{uri}'))"
VRPN_LINE = "  VRPN mocap: {uri}   bodies '{drone}' (drone), '{pad}' (pad) at {rate_hz:g} Hz"

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class LabSetupError(ValueError):
    """Settings the lab cannot start with (a flight or drone file, a port, the firmware choice);
    the message is one line for the person who gave them."""


@dataclass(frozen=True)
class LabSettings:
    """What one simulated lab serves, and where."""

    flight: str = "spl"                  # a flight file, or a shipped scenario name
    drone: str | None = None             # a drone model name or file; None: the flight's own
    seed: int = 0                        # world seed
    host: str = "127.0.0.1"              # address the servers bind
    crtp_port: int = DEFAULT_CRTP_PORT   # 0: a free port (read the announced URI)
    vrpn_port: int = DEFAULT_VRPN_PORT   # 0: a free port
    extpose_only: bool = False           # the drone's estimator fed only by the client's extpose
    upside_down: bool = False            # fault injection: a drone on its back
    gui: bool = False                    # the pybullet window
    serve_vrpn: bool = True              # False: CRTP only
    firmware: str = "emulator"           # the simulated drone's PID controller (FIRMWARE_CONTROLLERS)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "LabSettings":
        """The settings parsed by a parser that `add_lab_arguments` configured."""
        return cls(flight=args.flight, drone=args.drone, seed=args.seed, host=args.host,
                   crtp_port=args.port, vrpn_port=args.vrpn_port, extpose_only=args.extpose_only,
                   upside_down=args.upside_down, gui=args.gui, serve_vrpn=not args.no_vrpn,
                   firmware=args.firmware)

    def argv(self) -> list[str]:
        """The arguments of `python -m lander_hil.lab` that give back exactly these settings."""
        out = ["--flight", self.flight, "--seed", str(self.seed), "--host", self.host,
               "--port", str(self.crtp_port), "--vrpn-port", str(self.vrpn_port), "--firmware", self.firmware]
        if self.drone is not None:
            out += ["--drone", self.drone]
        flags = {"--extpose-only": self.extpose_only, "--upside-down": self.upside_down, "--gui": self.gui,
                 "--no-vrpn": not self.serve_vrpn}
        return out + [flag for flag, on in flags.items() if on]


def add_lab_arguments(parser: argparse.ArgumentParser) -> None:
    """The lab's options (`lander-hil sim` and `python -m lander_hil.lab` alike)."""
    from lander_hil.config.drone import DRONE_ARG_HELP

    defaults = LabSettings()
    parser.add_argument("--flight", default=defaults.flight,
                        help="flight file or shipped scenario name (spl, lmpl, cmpl, ctl); default spl")
    parser.add_argument("--port", type=int, default=defaults.crtp_port,
                        help=f"CRTP UDP port (default {defaults.crtp_port})")
    parser.add_argument("--vrpn-port", type=int, default=defaults.vrpn_port,
                        help=f"VRPN port (default {defaults.vrpn_port})")
    parser.add_argument("--host", default=defaults.host,
                        help="address to bind (default loopback; 0.0.0.0 exposes it to the network)")
    parser.add_argument("--extpose-only", action="store_true",
                        help="feed the drone's estimator only from the extpose a client sends "
                        "(as on a real drone), not from the simulated mocap")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="world seed (default 0)")
    parser.add_argument("--upside-down", action="store_true",
                        help="fault injection: the drone starts on its back on the floor, as one put "
                        "down the wrong way up (its supervisor reports it tumbled)")
    parser.add_argument("--gui", action="store_true", help="show the pybullet window")
    parser.add_argument("--no-vrpn", action="store_true", help="serve CRTP only")
    parser.add_argument("--drone", metavar="NAME|FILE", default=defaults.drone, help=DRONE_ARG_HELP)
    parser.add_argument("--firmware", default=defaults.firmware, choices=FIRMWARE_CONTROLLERS,
                        help=FIRMWARE_ARG_HELP)


def prepare_lab(settings: LabSettings):
    """The flight the lab will serve (`FlightConfig`, with the drone model applied), every setting
    checked first; LabSetupError names what is wrong."""
    from lander_hil.config.drone import DroneConfigError, with_drone
    from lander_hil.config.flight import FlightConfigError, load_flight

    if settings.firmware == "cffirmware":
        from lander_hil.sim.onboard.cffirmware_controller import CffirmwareUnavailable, load_cffirmware

        try:
            load_cffirmware()
        except CffirmwareUnavailable as exc:
            raise LabSetupError(str(exc)) from None
    elif settings.firmware not in FIRMWARE_CONTROLLERS:
        raise LabSetupError(f"--firmware must be one of {', '.join(FIRMWARE_CONTROLLERS)}, got {settings.firmware!r}")
    for flag, port in (("--port", settings.crtp_port), ("--vrpn-port", settings.vrpn_port)):
        if not 0 <= port <= 65535:
            raise LabSetupError(f"{flag} must be 0..65535, got {port}")
    try:
        flight = load_flight(settings.flight)
    except FlightConfigError as exc:
        raise LabSetupError(str(exc)) from None
    try:
        return with_drone(flight, settings.drone)
    except DroneConfigError as exc:
        raise LabSetupError(f"{'--drone' if settings.drone else 'drone.model'}: {exc}") from None


async def serve_lab(settings: LabSettings, flight, *, announce: Callable[[str], None] | None = None) -> None:
    """Serve `flight` (from `prepare_lab`) until SIGINT/SIGTERM; LabSetupError when a port is taken."""
    from lander_hil.lab.crtp_server import CLIENT_SILENCE_S, RealTimeSimulator
    from lander_hil.lab.vrpn_server import VrpnServer
    from lander_hil.sim.rig import SimRig

    say = announce or (lambda line: print(line, flush=True))
    rig = SimRig(flight, settings.seed, gui=settings.gui, airborne_start=False, firmware_params=None,
                 estimator_source="extpose" if settings.extpose_only else "mocap", firmware=settings.firmware,
                 start_upside_down=settings.upside_down)
    names = {flight.mocap.drone_body, flight.mocap.pad_body}

    def serve_vrpn(poses):
        # rate_hz=None: no timer of its own; the simulator publishes each mocap frame
        # when the rig produces it, on the rig's clock (flight.mocap.rate_hz)
        return VrpnServer(lambda: {k: v for k, v in poses().items() if k in names},
                          host=settings.host, port=settings.vrpn_port, rate_hz=None)
    sim = RealTimeSimulator(rig, host=settings.host, crtp_port=settings.crtp_port, announce=say,
                            vrpn_factory=serve_vrpn if settings.serve_vrpn else None)
    try:
        await sim.start()
    except OSError as exc:
        rig.close()
        raise LabSetupError(f"cannot bind {settings.host}:{settings.crtp_port} or VRPN port {settings.vrpn_port}: "
                            f"{exc.strerror} (is another simulator running?)") from None
    # stop cleanly on SIGINT/SIGTERM from here on: a launcher may signal as soon as it reads the URIs
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, sim.stop)
        except (NotImplementedError, RuntimeError):
            pass
    source = "client extpose only" if settings.extpose_only else "the simulated mocap"
    say(f"lander-hil sim: flight {flight.name or settings.flight}, seed {settings.seed}, drone {rig.model.name}")
    say(CRAZYFLIE_LINE.format(uri=sim.crtp.uri))
    if sim.vrpn is not None:
        say(VRPN_LINE.format(uri=f"vrpn://{settings.host}:{sim.vrpn.port}", drone=flight.mocap.drone_body,
                             pad=flight.mocap.pad_body, rate_hz=flight.mocap.rate_hz))
    say(f"  estimator fed from {source}; Ctrl-C stops")
    say(f"  one ground station at a time: another is answered once the current one has been "
        f"silent {CLIENT_SILENCE_S:g} s")
    try:
        await sim.run()
    finally:
        rig.close()
    st = sim.crazyflie.stats
    say(f"lander-hil sim: stopped after {rig.t:.1f} s sim time; {sim.crtp.connections} "
        f"connection(s), {st.datagrams} datagrams, {st.malformed} malformed, "
        f"{st.unsupported} unsupported, {sim.crtp.refused_datagrams} refused from a second client, "
        f"{sim.behind_events} fall-behind events")


def run_lab(settings: LabSettings) -> None:
    """`prepare_lab` then `serve_lab` on a fresh event loop (blocks until stopped)."""
    flight = prepare_lab(settings)
    asyncio.run(serve_lab(settings, flight))


def main(argv: list[str] | None = None) -> int:
    """`python -m lander_hil.lab`: the lab as a process of its own (the dry run's child)."""
    parser = argparse.ArgumentParser(prog="python -m lander_hil.lab",
                                     description="the simulated lab: a Crazyflie over CRTP/UDP and VRPN mocap")
    add_lab_arguments(parser)
    settings = LabSettings.from_args(parser.parse_args(argv))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    logging.getLogger("cflib").setLevel(logging.ERROR)
    try:
        run_lab(settings)
    except LabSetupError as exc:
        print(f"lander-hil lab: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("lander-hil lab: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


__all__ = ["LabSettings", "LabSetupError", "add_lab_arguments", "prepare_lab", "serve_lab", "run_lab", "main",
           "CRAZYFLIE_LINE", "VRPN_LINE"]
