"""`lander-hil params apply FILE --uri URI` / `lander-hil params dump --uri URI`.

apply: validate the whole `firmware_params/*.yaml` set against the param table, then write it to
the drone and verify every value it echoes back.  dump: print every parameter the drone has.
"""

from __future__ import annotations

import argparse
import asyncio
import sys

HELP = "apply a firmware_params/*.yaml set to a Crazyflie (verified), or dump its parameters"


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="params_action", metavar="ACTION", required=True)
    apply_p = sub.add_parser("apply", help="write a parameter file and verify the read-back",
                             description="example: lander-hil params apply "
                             "firmware_params/mocap_pid_kalman.yaml --uri udp://127.0.0.1:19850")
    apply_p.add_argument("file", help="firmware_params/*.yaml (params: {group.name: value}), "
                                      "or a shipped set by name (mocap_pid_kalman)")
    dump_p = sub.add_parser("dump", help="print every parameter of the drone",
                            description="example: lander-hil params dump --uri radio://0/80/2M/E7E7E7E7E7")
    for p in (apply_p, dump_p):
        p.add_argument("--uri", required=True,
                       help="radio://0/80/2M/E7E7E7E7E7 (Crazyradio) or udp://127.0.0.1:19850 (lander-hil sim)")
        p.add_argument("--timeout", type=float, default=10.0, help="connect timeout (s), default 10")


async def _apply(uri: str, values: dict, timeout_s: float) -> None:
    from lander_hil.firmware.supervisor import FLYING_REASON, is_flying
    from lander_hil.link import CrazyflieLink, LinkError

    link = CrazyflieLink(uri)
    await link.connect(timeout_s)
    try:
        # changing gains or resetting anything under another station's flight can drop the drone
        if is_flying(await link.wait_for_supervisor()):
            raise LinkError(f"not changing any parameter: {FLYING_REASON}")
        await link.apply_params(values)
        kept = link.param_values()
        for name in values:
            print(f"{name} = {kept.get(name, '?')}  (verified)")
    finally:
        await link.close(command_motors=False)   # this command never flies: never touch the motors


async def _dump(uri: str, timeout_s: float) -> None:
    from lander_hil.firmware.params import PARAMS
    from lander_hil.link import CrazyflieLink
    from lander_hil.protocols.crtp.client_compat import CLIENT_PARAMS

    client_param_names = {s.full_name for s in CLIENT_PARAMS}
    link = CrazyflieLink(uri)
    await link.connect(timeout_s)
    try:
        values = link.param_values()
        for name in link.param_names():
            known = ("" if name in PARAMS else "   # for cfclient (simulator only)" if name in client_param_names
                     else "   # not in lander-hil's table")
            print(f"{name}: {values.get(name, '?')}{known}")
    finally:
        await link.close(command_motors=False)   # a flying drone (another station's) flies on


def run(args: argparse.Namespace) -> int:
    from lander_hil.cli import UserError, check_positive_seconds
    from lander_hil.firmware.params import ParamError, load_param_file
    from lander_hil.link import LinkError

    check_positive_seconds(args.timeout, "--timeout")
    if not args.uri.strip():
        raise UserError("--uri is empty; give the drone's URI, e.g. radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850")
    try:
        if args.params_action == "apply":
            values = load_param_file(args.file)          # all errors before connecting
            asyncio.run(_apply(args.uri, values, args.timeout))
            print(f"applied {len(values)} parameters from {args.file} to {args.uri}")
        else:
            asyncio.run(_dump(args.uri, args.timeout))
    except ParamError as exc:
        raise UserError(str(exc)) from None
    except LinkError as exc:
        print(f"lander-hil params: {exc}", file=sys.stderr)
        return 1
    return 0
