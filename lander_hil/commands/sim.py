"""`lander-hil sim`: the simulated world in real time, served as a Crazyflie (CRTP over UDP) and a
VRPN motion-capture server, so unmodified cflib scripts and `lander-hil fly` run against it.

example: lander-hil sim --flight flights/lmpl.yaml --port 19850 --vrpn-port 3883
"""

from __future__ import annotations

import argparse
import asyncio
import signal

from lander_hil.commands.firmware_option import add_firmware_argument, check_firmware_argument

HELP = "run the simulated Crazyflie (udp://) and simulated VRPN mocap in real time"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--flight", default="spl",
                        help="flight file or shipped scenario name (spl, lmpl, cmpl, ctl); default spl")
    parser.add_argument("--port", type=int, default=19850, help="CRTP UDP port (default 19850)")
    parser.add_argument("--vrpn-port", type=int, default=3883, help="VRPN port (default 3883)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default loopback; 0.0.0.0 exposes it to the network)")
    parser.add_argument("--extpose-only", action="store_true",
                        help="feed the drone's estimator only from the extpose a client sends "
                        "(as on a real drone), not from the simulated mocap")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    parser.add_argument("--upside-down", action="store_true",
                        help="fault injection: the drone starts on its back on the floor, as one put "
                        "down the wrong way up (its supervisor reports it tumbled)")
    parser.add_argument("--gui", action="store_true", help="show the pybullet window")
    parser.add_argument("--no-vrpn", action="store_true", help="serve CRTP only")
    from lander_hil.config.drone import DRONE_ARG_HELP

    parser.add_argument("--drone", metavar="NAME|FILE", default=None, help=DRONE_ARG_HELP)
    add_firmware_argument(parser)


def _check_port(name: str, port: int) -> None:
    from lander_hil.cli import UserError

    if not 0 <= port <= 65535:
        raise UserError(f"{name} must be 0..65535, got {port}")


async def _serve(args: argparse.Namespace, flight) -> None:
    from lander_hil.lab.crtp_server import CLIENT_SILENCE_S, RealTimeSimulator
    from lander_hil.sim.rig import SimRig

    rig = SimRig(flight, args.seed, gui=args.gui, airborne_start=False,
                 firmware_params=None,
                 estimator_source="extpose" if args.extpose_only else "mocap", firmware=args.firmware,
                 start_upside_down=args.upside_down)
    vrpn_factory = None
    if not args.no_vrpn:
        try:
            from lander_hil.lab.vrpn_server import VrpnServer
        except ImportError:
            print("warning: lander_hil.lab.vrpn_server is not available; serving CRTP only")
        else:
            names = {flight.mocap.drone_body, flight.mocap.pad_body}

            def vrpn_factory(poses):
                # rate_hz=None: no timer of its own; the simulator publishes each mocap frame
                # when the rig produces it, on the rig's clock (flight.mocap.rate_hz)
                return VrpnServer(lambda: {k: v for k, v in poses().items() if k in names},
                                  host=args.host, port=args.vrpn_port, rate_hz=None)
    sim = RealTimeSimulator(rig, host=args.host, crtp_port=args.port,
                            announce=lambda line: print(line, flush=True),
                            vrpn_factory=vrpn_factory)
    try:
        await sim.start()
    except OSError as exc:
        from lander_hil.cli import UserError
        raise UserError(f"cannot bind {args.host}:{args.port} or VRPN port {args.vrpn_port}: "
                        f"{exc.strerror} (is another simulator running?)") from None
    source = "client extpose only" if args.extpose_only else "the simulated mocap"
    print(f"lander-hil sim: flight {flight.name or args.flight}, seed {args.seed}, drone {rig.model.name}", flush=True)
    print(f"  Crazyflie : {sim.crtp.uri}   (cflib: SyncCrazyflie('{sim.crtp.uri}'))", flush=True)
    if sim.vrpn is not None:
        print(f"  VRPN mocap: vrpn://{args.host}:{sim.vrpn.port}   bodies "
              f"'{flight.mocap.drone_body}' (drone), '{flight.mocap.pad_body}' (pad) at "
              f"{flight.mocap.rate_hz:g} Hz", flush=True)
    print(f"  estimator fed from {source}; Ctrl-C stops", flush=True)
    print(f"  one ground station at a time: another is answered once the current one has been "
          f"silent {CLIENT_SILENCE_S:g} s", flush=True)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, sim.stop)
        except (NotImplementedError, RuntimeError):
            pass
    await sim.run()
    st = sim.crazyflie.stats
    print(f"lander-hil sim: stopped after {rig.t:.1f} s sim time; {sim.crtp.connections} "
          f"connection(s), {st.datagrams} datagrams, {st.malformed} malformed, "
          f"{st.unsupported} unsupported, {sim.crtp.refused_datagrams} refused from a second client, "
          f"{sim.behind_events} fall-behind events", flush=True)


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError
    from lander_hil.config.flight import FlightConfigError, load_flight

    check_firmware_argument(args.firmware)
    _check_port("--port", args.port)
    _check_port("--vrpn-port", args.vrpn_port)
    from lander_hil.config.drone import DroneConfigError, with_drone

    try:
        flight = load_flight(args.flight)
    except FlightConfigError as exc:
        raise UserError(str(exc)) from None
    try:
        flight = with_drone(flight, args.drone)
    except DroneConfigError as exc:
        raise UserError(f"{'--drone' if args.drone else 'drone.model'}: {exc}") from None
    asyncio.run(_serve(args, flight))
    return 0
