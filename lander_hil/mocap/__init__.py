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

The VRPN default port is 3883.  Body names are the tracker / rigid-body names in the mocap system.
"""

from __future__ import annotations

from typing import Any, Sequence
from urllib.parse import parse_qs, urlsplit

from lander_hil.mocap.source import BodyStats, MocapError, MocapSource
from lander_hil.protocols.vrpn.wire import DEFAULT_PORT as VRPN_DEFAULT_PORT

__all__ = ["BodyStats", "MocapError", "MocapSource", "open_mocap", "SCHEMES"]

SCHEMES = ("vrpn", "vrpn+tcp", "udp", "vicon", "optitrack", "qualisys", "sim")


def _host_port(uri: str, default_port: int | None) -> tuple[str, int | None]:
    parts = urlsplit(uri)
    try:
        port = parts.port
    except ValueError:
        raise MocapError(f"{uri}: the port must be a number in 0..65535") from None
    host = parts.hostname or ""
    if not host:
        raise MocapError(f"{uri}: no host given (e.g. {parts.scheme}://192.168.1.10)")
    return host, port if port is not None else default_port


def open_mocap(uri: str, bodies: Sequence[str], **options: Any) -> MocapSource:
    """The MocapSource for `uri` (not yet started: use `async with`).  Raises MocapError on a bad URI."""
    bodies = [b.strip() for b in bodies if b.strip()]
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
        return UdpSource(host, port, bodies, allowed_source=allowed, **options)
    if scheme in ("vicon", "optitrack", "qualisys"):
        from lander_hil.mocap.libmotioncapture import LibMotionCaptureSource
        host, port = _host_port(uri, None)
        return LibMotionCaptureSource(scheme, host, port, bodies, **options)
    from lander_hil.mocap.sim import SimMocapSource
    target = uri.split("://", 1)[1]
    return SimMocapSource(target, bodies, **options)
