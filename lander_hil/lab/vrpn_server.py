"""asyncio VRPN tracker server: publishes named bodies as vrpn_Trackers (sensor 0) at a fixed rate.

What a stock VRPN 07.xx client expects (reference §3, §8), and what this does:

* TCP and UDP listening on the same port (default 3883) on `host` only (loopback by default).
* A UDP "lob" ("<IP> <port>\\0") makes us open a fresh UDP receive socket, call the client back
  over TCP (TCP_NODELAY), exchange cookies and describe ourselves; once the client's
  UDP_DESCRIPTION arrives, reports go over UDP (before that, over TCP).  A lob is honoured only
  when the IP it names is the datagram's own source (no reflection to third parties), and a
  repeated lob for a call-back already under way is ignored, as VRPN discards queued lobs.
* A connection accepted on the TCP port is TCP-only: everything, reports included, on the stream.
* Pings are answered with pongs; a client that does not drain its TCP stream (more than
  `MAX_TCP_BACKLOG_BYTES` unsent) is dropped rather than buffered without bound.

Each cycle calls `bodies()` once and sends every body's Pos_Quat, header-stamped with the wall
clock, batched into one datagram (<= 1472 bytes) per client.

Two ways to drive the cycles: a timer of the server's own at `rate_hz`, or (`rate_hz=None`) the
caller, who calls `publish()` the moment a frame exists -- as a real Vicon/OptiTrack sends each
frame when it is captured, on the capture clock rather than on a second, unsynchronised one.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from typing import Callable, Mapping

from lander_hil.types import Pose
from lander_hil.protocols.vrpn import wire
from lander_hil.protocols.vrpn.connection import BadMessage, State, UdpDescribed, VrpnEndpoint

log = logging.getLogger(__name__)

#: A client whose unsent TCP backlog exceeds this (bytes) is disconnected.
MAX_TCP_BACKLOG_BYTES = 1 << 20
#: Give up a call-back connect after this (s).
CALLBACK_TIMEOUT_S = 2.0


class _ClientConnection(asyncio.Protocol):
    """One connected client: its endpoint, its TCP transport and its UDP sockets."""

    def __init__(self, server: "VrpnServer", endpoint: VrpnEndpoint, label: str,
                 udp_receive: asyncio.DatagramTransport | None = None) -> None:
        self.server = server
        self.endpoint = endpoint
        self.label = label
        self.transport: asyncio.Transport | None = None
        self.peer_ip: str | None = None
        self.udp_receive = udp_receive
        self.udp_send: socket.socket | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        self.peer_ip = transport.get_extra_info("peername")[0]
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.endpoint.start(time.time())
        self.server._clients.add(self)
        log.info("VRPN client %s connected (%s)", self.peer_ip, self.label)
        self.flush()

    def data_received(self, data: bytes) -> None:
        for ev in self.endpoint.receive_tcp(data, time.time()):
            if isinstance(ev, UdpDescribed):
                self._open_udp(ev)
            elif isinstance(ev, BadMessage):
                self.server.bad_messages += 1
                log.debug("VRPN client %s: %s", self.peer_ip, ev.reason)
        if self.endpoint.state is State.CLOSED:
            log.warning("VRPN client %s dropped: protocol error", self.peer_ip)
            self.close()
            return
        self.flush()

    def _open_udp(self, ev: UdpDescribed) -> None:
        if ev.host != self.peer_ip:
            log.warning("VRPN client %s asked for UDP to %s: refused, reports stay on TCP", self.peer_ip, ev.host)
            self.endpoint.udp_target = None
            return
        if self.udp_send is not None:
            self.udp_send.close()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.bind((self.server.host, 0))
        sock.connect((ev.host, ev.port))
        self.udp_send = sock

    def flush(self) -> None:
        if self.transport is None or self.transport.is_closing():
            return
        data = self.endpoint.data_to_send()
        if data:
            self.transport.write(data)
            if self.transport.get_write_buffer_size() > MAX_TCP_BACKLOG_BYTES:
                log.warning("VRPN client %s does not read its stream: disconnected", self.peer_ip)
                self.close()
                return
        for datagram in self.endpoint.datagrams_to_send():
            if self.udp_send is None:
                break
            try:
                self.udp_send.send(datagram)
            except OSError:  # full buffer or ICMP unreachable: UDP is lossy by design
                self.server.udp_send_errors += 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        self.server._clients.discard(self)
        self.endpoint.close()
        if self.udp_send is not None:
            self.udp_send.close()
        if self.udp_receive is not None:
            self.udp_receive.close()
        log.info("VRPN client %s disconnected (%s)", self.peer_ip, self.label)


class _LobListener(asyncio.DatagramProtocol):
    def __init__(self, server: "VrpnServer") -> None:
        self.server = server

    def datagram_received(self, data: bytes, addr: tuple) -> None:  # type: ignore[override]
        self.server._on_lob(data, addr)


class _Ignore(asyncio.DatagramProtocol):
    """The per-client UDP receive socket: a tracker server gets no low-latency traffic."""


class VrpnServer:
    """Serve `bodies()` (name -> Pose, called once per cycle) as VRPN trackers at `rate_hz`.

    `rate_hz=None`: no timer; each `publish()` call is a cycle (externally driven, e.g. by the
    simulator at each mocap frame).  `port=0` picks a free port (see `.port` after `start()`).
    """

    def __init__(self, bodies: Callable[[], Mapping[str, Pose]], host: str = "127.0.0.1",
                 port: int = wire.DEFAULT_PORT, rate_hz: float | None = 100.0) -> None:
        if rate_hz is not None and not (math.isfinite(rate_hz) and 0 < rate_hz <= 2000):
            raise ValueError(f"VRPN server rate_hz must be in (0, 2000] or None, got {rate_hz}")
        self._bodies = bodies
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self._clients: set[_ClientConnection] = set()
        self._names: list[str] = []
        self._callbacks: set[tuple[str, int]] = set()
        self._tcp: asyncio.base_events.Server | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task[None] | None = None
        self.cycles = 0
        self.bad_messages = 0
        self.refused_lobs = 0
        self.udp_send_errors = 0
        #: Called with the wall-clock time just before each cycle's reports are sent (benchmarks).
        self.on_cycle: Callable[[float], None] | None = None

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def _senders(self) -> list[str]:
        return list(self._names)

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._poll_names()
        self._tcp = await loop.create_server(
            lambda: _ClientConnection(self, VrpnEndpoint(tcp_only=True, senders=self._senders()), "direct TCP"),
            host=self.host, port=self.port, family=socket.AF_INET, reuse_address=True)
        self.port = self._tcp.sockets[0].getsockname()[1]
        self._udp, _ = await loop.create_datagram_endpoint(
            lambda: _LobListener(self), local_addr=(self.host, self.port), family=socket.AF_INET)
        if self.rate_hz is not None:
            self._task = asyncio.create_task(self._publish(), name="vrpn server publish")
        log.info("VRPN server on %s:%d (TCP and UDP), %s, bodies %s", self.host, self.port,
                 f"{self.rate_hz:.0f} Hz" if self.rate_hz is not None else "driven by publish()",
                 ", ".join(self._names) or "(none yet)")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        for client in list(self._clients):
            client.close()
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        if self._tcp is not None:
            self._tcp.close()
            await self._tcp.wait_closed()
            self._tcp = None
        await asyncio.sleep(0)  # let connection_lost run

    async def __aenter__(self) -> "VrpnServer":
        await self.start()
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.close()

    # --- lob / call-back -------------------------------------------------------------------
    def _on_lob(self, data: bytes, addr: tuple) -> None:
        try:
            host, port = wire.decode_lob(data)
        except wire.WireError as exc:
            self.refused_lobs += 1
            log.warning("VRPN: ignored a connection request from %s: %s", addr[0], exc)
            return
        if host != addr[0] and not (host == "localhost" and addr[0].startswith("127.")):
            self.refused_lobs += 1
            log.warning("VRPN: ignored a request from %s to call back %s (only the sender itself is called back)",
                        addr[0], host)
            return
        key = (addr[0], port)
        if key in self._callbacks or any(c.peer_ip == addr[0] and c.label == f"call-back to {port}"
                                         for c in self._clients):
            return  # a repeat of a lob we already answered
        self._callbacks.add(key)
        asyncio.get_running_loop().create_task(self._call_back(addr[0], port))

    async def _call_back(self, ip: str, port: int) -> None:
        loop = asyncio.get_running_loop()
        udp_rx: asyncio.DatagramTransport | None = None
        try:
            udp_rx, _ = await loop.create_datagram_endpoint(_Ignore, local_addr=(self.host, 0), family=socket.AF_INET)
            udp_port = udp_rx.get_extra_info("sockname")[1]
            endpoint = VrpnEndpoint(tcp_only=False, udp_receive=(self.host, udp_port), senders=self._senders())
            conn = _ClientConnection(self, endpoint, f"call-back to {port}", udp_rx)
            await asyncio.wait_for(loop.create_connection(lambda: conn, ip, port), CALLBACK_TIMEOUT_S)
            udp_rx = None  # owned by the connection now
        except (OSError, asyncio.TimeoutError) as exc:
            log.warning("VRPN: call-back to %s:%d failed: %s", ip, port, exc or type(exc).__name__)
        finally:
            if udp_rx is not None:
                udp_rx.close()
            self._callbacks.discard((ip, port))

    # --- publishing ------------------------------------------------------------------------
    def _poll_names(self) -> Mapping[str, Pose]:
        try:
            poses = self._bodies()
        except Exception as exc:  # the simulator's problem must not kill the server
            log.error("VRPN server: bodies() failed: %s", exc)
            return {}
        self._register_names(poses)
        return poses

    def _register_names(self, poses: Mapping[str, Pose]) -> None:
        for name in poses:
            if name not in self._names:
                wire.encode_name(name)  # a name VRPN cannot carry is a programming error: say so
                self._names.append(name)

    def publish(self, poses: Mapping[str, Pose] | None = None) -> None:
        """One cycle now: send `poses` (default: `bodies()`) to every open client at once.

        The externally-driven mode's entry point (`rate_hz=None`); harmless in timer mode too (an
        extra cycle).  Call it on the event loop's thread.
        """
        if poses is None:
            poses = self._poll_names()
        else:
            self._register_names(poses)
        self._send_cycle(poses)

    def _send_cycle(self, poses: Mapping[str, Pose]) -> None:
        now = time.time()
        if self.on_cycle is not None:
            self.on_cycle(now)
        for client in list(self._clients):
            ep = client.endpoint
            if ep.state is not State.OPEN:
                continue
            for name, pose in poses.items():
                ep.send_tracker_pose(now, name, 0, tuple(pose.position), tuple(pose.orientation))
            client.flush()
        self.cycles += 1

    async def _publish(self) -> None:
        loop = asyncio.get_running_loop()
        assert self.rate_hz is not None
        period = 1.0 / self.rate_hz
        next_at = loop.time()
        while True:
            self._send_cycle(self._poll_names())
            next_at += period
            delay = next_at - loop.time()
            if delay < -period:  # fell behind (suspended, overloaded): do not burst to catch up
                next_at = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))
