"""Motion-capture input: one `open_mocap(uri, bodies)` for every system, one MocapSample type out.

URIs:

=============================  ===============================================================
``vrpn://host[:port]``         VRPN (Vicon Tracker, Motive, vrpn_server...), UDP lob + TCP call-back
``vrpn+tcp://host[:port]``     VRPN, direct TCP only (through firewalls/NAT that block the call-back)
``udp://bind_addr:port``       lander-hil's plain datagram format for custom bridges (`mocap.udp`);
                               ``?from=IP`` accepts only that sender (default: the first one seen)
``vicon://host``               Vicon DataStream SDK via the `motioncapture` package
``optitrack://host``           OptiTrack NatNet via `motioncapture`
``qualisys://host[:port]``     Qualisys RT via `motioncapture`
``sim://spl``, ``sim://f.yaml``  the simulated mocap of a SimRig in-process (``rig=`` to share one)
=============================  ===============================================================

The VRPN default port is 3883.  Body names are the tracker / rigid-body names in the mocap system;
a name with '@' is refused (servers cut names there: VRPN's ``name@host``).  VRPN and udp:// are
IPv4 only, so an IPv6 address is refused here rather than failing later in the resolver.
"""

from __future__ import annotations

import ipaddress
from typing import Any, Sequence
from urllib.parse import parse_qs, urlsplit

from lander_hil.mocap.source import BodyStats, MocapError, MocapSource
from lander_hil.protocols.vrpn.wire import DEFAULT_PORT as VRPN_DEFAULT_PORT
from lander_hil.types import BODY_NAME_FORBIDDEN

__all__ = ["BodyStats", "MocapError", "MocapSource", "open_mocap", "check_body_names", "SCHEMES"]

SCHEMES = ("vrpn", "vrpn+tcp", "udp", "vicon", "optitrack", "qualisys", "sim")
#: Schemes whose sockets are AF_INET only (VRPN's lob carries a dotted IPv4 address).
IPV4_ONLY_SCHEMES = ("vrpn", "vrpn+tcp", "udp")


def check_body_names(bodies: Sequence[str]) -> list[str]:
    """The names stripped and without blanks; MocapError for a name no mocap server could send."""
    names = [b.strip() for b in bodies if b.strip()]
    for name in names:
        if BODY_NAME_FORBIDDEN in name:
            raise MocapError(f"body name {name!r} contains '{BODY_NAME_FORBIDDEN}': mocap servers cut names "
                             "there (VRPN's name@host), so it could never match; give the rigid body's own name")
    return names


def _host_port(uri: str, default_port: int | None) -> tuple[str, int | None]:
    try:
        parts = urlsplit(uri)
    except ValueError as exc:  # e.g. 'vrpn://[::1': an unclosed IPv6 bracket
        raise MocapError(f"{uri!r} is not a valid URI ({exc})") from None
    try:
        port = parts.port
    except ValueError:
        raise MocapError(f"{uri}: the port must be a number in 0..65535") from None
    host = parts.hostname or ""
    if not host:
        raise MocapError(f"{uri}: no host given (e.g. {parts.scheme}://192.168.1.10)")
    if ":" in host and parts.scheme.lower() in IPV4_ONLY_SCHEMES:
        why = " (VRPN has no IPv6)" if parts.scheme.lower().startswith("vrpn") else ""
        raise MocapError(f"{uri}: {parts.scheme}:// is IPv4 only{why}; give an IPv4 address or a host "
                         f"name, e.g. {parts.scheme}://192.168.1.10")
    return host, port if port is not None else default_port


def open_mocap(uri: str, bodies: Sequence[str], **options: Any) -> MocapSource:
    """The MocapSource for `uri` (not yet started: use `async with`).  Raises MocapError on a bad URI."""
    bodies = check_body_names(bodies)
    scheme = uri.split("://", 1)[0].lower() if "://" in uri else ""
    if scheme not in SCHEMES:
        raise MocapError(f"{uri!r}: unknown mocap URI; use one of " + ", ".join(f"{s}://" for s in SCHEMES))
    if scheme in ("vrpn", "vrpn+tcp"):
        from lander_hil.mocap.vrpn_client import VrpnSource
        host, port = _host_port(uri, VRPN_DEFAULT_PORT)
        assert port is not None
        return VrpnSource(host, port, bodies, tcp_only=(scheme == "vrpn+tcp"), **options)
    if scheme == "udp":
        from lander_hil.mocap.udp import UdpSource
        host, port = _host_port(uri, None)
        if port is None:
            raise MocapError(f"{uri}: udp:// needs the port to listen on, e.g. udp://0.0.0.0:9870 (0 = any free port)")
        query = parse_qs(urlsplit(uri).query)
        allowed = query.get("from", [None])[0]
        if allowed is not None:
            try:
                ipaddress.IPv4Address(allowed)
            except ValueError:
                raise MocapError(f"{uri}: ?from= takes the bridge's IPv4 address (e.g. ?from=192.168.1.20), "
                                 f"not {allowed!r}") from None
        return UdpSource(host, port, bodies, allowed_source=allowed, **options)
    if scheme in ("vicon", "optitrack", "qualisys"):
        from lander_hil.mocap.libmotioncapture import LibMotionCaptureSource
        host, port = _host_port(uri, None)
        return LibMotionCaptureSource(scheme, host, port, bodies, **options)
    from lander_hil.mocap.sim import SimMocapSource
    target = uri.split("://", 1)[1]
    return SimMocapSource(target, bodies, **options)
