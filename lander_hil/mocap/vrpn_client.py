"""asyncio VRPN client (a thin shell over `protocols.vrpn.connection.VrpnEndpoint`).

Two ways in, as stock VRPN clients do (reference §3):

* `vrpn://host[:port]` - the default "lob": we listen on an ephemeral TCP port bound to the local
  address of the route to the server, send "<our IP> <port>\\0" to the server's UDP port (again
  every 2 s), and the server connects back; reports then come over UDP (the first ones over TCP).
* `vrpn+tcp://host[:port]` - direct TCP, everything over the stream, no UDP at all.

Only the server's address may call back and only its IP may send us UDP; anything else is
dropped and counted.  A lost connection is retried with exponential backoff (0.25 s .. 5 s), a
failed DNS lookup included once the server has been reached (a first lookup that fails is a
clear error: the host name is wrong).

"Announced" bodies are the senders the server has published a pose for: a stock vrpn_server
echoes back every sender description, the client's own included, so a description alone would
make a misspelt body look present.  The TCP stream is read `TCP_READ_SIZE` bytes per event-loop
turn at most, so a server that floods it cannot hold the loop (and the control tick) for longer
than decoding that much takes.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from typing import Callable, Sequence

from lander_hil.mocap.source import MocapError, MocapSource
from lander_hil.protocols.vrpn import wire
from lander_hil.protocols.vrpn.connection import (BadMessage, ConnectionBroken, Event, PeerCookie,
                                                  State, TrackerPose, VrpnEndpoint)

log = logging.getLogger(__name__)

#: The first lob waits this long for the call-back (s), then it is re-sent this often (s): VRPN's timing.
LOB_FIRST_WAIT_S = 1.0
LOB_REPEAT_S = 2.0
#: Reconnect backoff (s): first delay, cap.
BACKOFF_FIRST_S = 0.25
BACKOFF_MAX_S = 5.0
#: Most TCP bytes read and decoded per event-loop turn: about 60 tracker reports, 1-4 ms of CPU on
#: the 2 shared development cores when flooded (tools/hostile_mocap.py bench); the endpoint itself
#: bounds what it buffers.
TCP_READ_SIZE = 4096


class _StreamProtocol(asyncio.BufferedProtocol):
    """Feeds TCP bytes to `on_data`, writes what it returns; `closed` resolves when the connection is gone.

    Buffered: asyncio reads at most TCP_READ_SIZE bytes into our buffer per readiness (one per
    event-loop turn), where a plain Protocol would be handed up to 256 KiB at once.
    """

    def __init__(self, on_data: Callable[[bytes], bytes], greeting: Callable[[], bytes]) -> None:
        self.on_data = on_data
        self.greeting = greeting
        self.transport: asyncio.Transport | None = None
        self.closed: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        self._buffer = bytearray(TCP_READ_SIZE)

    def get_buffer(self, sizehint: int) -> memoryview:
        return memoryview(self._buffer)

    def buffer_updated(self, nbytes: int) -> None:
        self.data_received(bytes(self._buffer[:nbytes]))

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        sock = transport.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.write(self.greeting())

    def write(self, data: bytes) -> None:
        if data and self.transport is not None and not self.transport.is_closing():
            self.transport.write(data)

    def data_received(self, data: bytes) -> None:
        self.write(self.on_data(data))

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.closed.done():
            self.closed.set_result(f"connection lost: {exc}" if exc else "server closed the connection")


class _DatagramProtocol(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple], None]) -> None:
        self.on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple) -> None:  # type: ignore[override]
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("VRPN UDP error: %s", exc)


def local_address_towards(host_ip: str, port: int) -> str:
    """The local IP the kernel would use to reach host_ip (127.0.0.1 for a loopback target)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((host_ip, port))
        return probe.getsockname()[0]


class VrpnSource(MocapSource):
    """MocapSource over VRPN: one vrpn_Tracker per body, sensor 0, named like the body."""

    def __init__(self, host: str, port: int, bodies: Sequence[str], *, tcp_only: bool = False,
                 handshake_timeout_s: float = 10.0, local_host: str | None = None, **options: object) -> None:
        super().__init__(bodies, **options)  # type: ignore[arg-type]
        self.host = host
        self.port = port
        self.tcp_only = tcp_only
        self.handshake_timeout_s = handshake_timeout_s
        self.local_host = local_host
        self.connected = asyncio.Event()
        self.connections = 0
        self.dropped_foreign = 0
        self.bad_messages = 0
        self.server_version: str | None = None
        self._endpoint: VrpnEndpoint | None = None

    @property
    def mode(self) -> str:
        return "tcp" if self.tcp_only else "udp lob"

    async def _run(self) -> None:
        delay = BACKOFF_FIRST_S
        while True:
            started = time.monotonic()
            try:
                await self._session()
                reason = "server closed the connection"
            except _LookupFailed as exc:
                if self.connections == 0:  # never reached: the name is wrong, say so and stop
                    raise MocapError(str(exc)) from None
                reason = f"{exc} (DNS may be down; retrying)"
            except (OSError, asyncio.TimeoutError, ConnectionError) as exc:
                reason = str(exc) or type(exc).__name__
            finally:
                self.connected.clear()
                self._endpoint = None
            if time.monotonic() - started > 2 * BACKOFF_MAX_S:
                delay = BACKOFF_FIRST_S  # it had been working: retry quickly
            log.warning("VRPN %s:%d (%s): %s; reconnecting in %.2f s", self.host, self.port, self.mode, reason, delay)
            await asyncio.sleep(delay)
            delay = min(BACKOFF_MAX_S, delay * 2)

    async def _resolve(self) -> str:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(self.host, self.port, family=socket.AF_INET, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise _LookupFailed(f"cannot resolve VRPN host {self.host!r}: {exc.strerror}") from None
        return infos[0][4][0]

    def _handle(self, events: list[Event], received_at: float, wall: float) -> None:
        """Turn endpoint events into samples and log lines; `received_at` (monotonic) and `wall`
        are when the bytes came off the socket, before decoding (latency starts there)."""
        for ev in events:
            if isinstance(ev, TrackerPose):
                self._announce(ev.sender)  # a name the server publishes poses for
                if ev.sensor == 0:
                    self._deliver(ev.sender, ev.position, ev.orientation, received_at=received_at,
                                  source_time=ev.source_time, latency_s=wall - ev.source_time)
            elif isinstance(ev, PeerCookie):
                self.server_version = ev.version
                if not ev.version.startswith("07.38"):
                    log.info("VRPN server speaks version %s (we speak 07.38): fine, minor versions interoperate", ev.version)
            elif isinstance(ev, BadMessage):
                self.bad_messages += 1
                self._warn("bad message", ev.channel, received_at, "VRPN: dropped a bad %s message (%d so far): %s",
                           ev.channel, self.bad_messages, ev.reason[:200])
            elif isinstance(ev, ConnectionBroken):
                log.warning("VRPN: %s", ev.reason)

    async def _session(self) -> None:
        loop = asyncio.get_running_loop()
        server_ip = await self._resolve()
        local_ip = self.local_host or local_address_towards(server_ip, self.port)
        udp_transport: asyncio.DatagramTransport | None = None
        proto: _StreamProtocol | None = None
        endpoint: VrpnEndpoint | None = None

        def on_tcp(data: bytes) -> bytes:
            assert endpoint is not None
            received_at, wall = time.monotonic(), time.time()
            events = endpoint.receive_tcp(data, wall)
            self._handle(events, received_at, wall)
            if any(isinstance(e, PeerCookie) for e in events):
                self.connected.set()
            out = endpoint.data_to_send()
            if endpoint.state is State.CLOSED and proto is not None and proto.transport is not None:
                proto.write(out)
                proto.transport.close()
                return b""
            return out

        def greeting() -> bytes:
            assert endpoint is not None
            return endpoint.data_to_send()

        def on_udp(data: bytes, addr: tuple) -> None:
            if addr[0] != server_ip or endpoint is None:
                self.dropped_foreign += 1
                return
            received_at, wall = time.monotonic(), time.time()
            self._handle(endpoint.receive_udp(data, wall), received_at, wall)

        try:
            if self.tcp_only:
                endpoint = self._new_endpoint(VrpnEndpoint(tcp_only=True))
                _, proto = await asyncio.wait_for(
                    loop.create_connection(lambda: _StreamProtocol(on_tcp, greeting), server_ip, self.port),
                    self.handshake_timeout_s)
            else:
                udp_transport, _ = await loop.create_datagram_endpoint(
                    lambda: _DatagramProtocol(on_udp), local_addr=(local_ip, 0), family=socket.AF_INET)
                udp_port = udp_transport.get_extra_info("sockname")[1]
                endpoint = self._new_endpoint(VrpnEndpoint(tcp_only=False, udp_receive=(local_ip, udp_port)))
                proto = await self._lob_and_wait(server_ip, local_ip, on_tcp, greeting)
            self.connections += 1
            log.info("VRPN connected to %s:%d (%s)", self.host, self.port, self.mode)
            while not proto.closed.done():
                await asyncio.wait([proto.closed], timeout=0.5)
                endpoint.tick(time.time())
                proto.write(endpoint.data_to_send())
            raise ConnectionError(proto.closed.result())
        finally:
            if proto is not None and proto.transport is not None:
                proto.transport.close()
            if udp_transport is not None:
                udp_transport.close()

    def _new_endpoint(self, endpoint: VrpnEndpoint) -> VrpnEndpoint:
        """Watch every body (describe it, ping it) and queue the cookie before any byte arrives."""
        now = time.time()
        for body in self.bodies:
            endpoint.watch(body, now)
        endpoint.start(now)
        self._endpoint = endpoint
        return endpoint

    async def _lob_and_wait(self, server_ip: str, local_ip: str, on_tcp: Callable[[bytes], bytes],
                            greeting: Callable[[], bytes]) -> _StreamProtocol:
        """Listen, lob our address to the server's UDP port, accept the server's call-back."""
        loop = asyncio.get_running_loop()
        accepted: asyncio.Future[_StreamProtocol] = loop.create_future()

        def factory() -> asyncio.Protocol:
            return _Gate(server_ip, on_tcp, greeting, accepted)

        listener = await loop.create_server(factory, host=local_ip, port=0, family=socket.AF_INET,
                                            reuse_address=True, backlog=4)
        lob_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        lob_sock.setblocking(False)
        try:
            listen_port = listener.sockets[0].getsockname()[1]
            lob = wire.encode_lob(local_ip, listen_port)
            deadline = loop.time() + self.handshake_timeout_s
            wait = LOB_FIRST_WAIT_S
            while True:
                try:
                    lob_sock.sendto(lob, (server_ip, self.port))
                except OSError as exc:
                    log.debug("VRPN lob send failed: %s", exc)
                remaining = deadline - loop.time()
                if remaining <= 0:
                    raise asyncio.TimeoutError(
                        f"no call-back from a VRPN server at {self.host}:{self.port} within "
                        f"{self.handshake_timeout_s:.0f} s (is it running? is UDP {self.port} reachable?)")
                done, _ = await asyncio.wait([accepted], timeout=min(wait, remaining))
                if done:
                    return accepted.result()
                wait = LOB_REPEAT_S
        finally:
            lob_sock.close()
            listener.close()
            if not accepted.done():
                accepted.cancel()


class _LookupFailed(OSError):
    """The server's host name did not resolve (a reconnect retries it; a first attempt stops)."""


class _Gate(_StreamProtocol):
    """A call-back connection: accepted only from the server's IP, only the first one."""

    def __init__(self, server_ip: str, on_data: Callable[[bytes], bytes], greeting: Callable[[], bytes],
                 accepted: asyncio.Future[_StreamProtocol]) -> None:
        super().__init__(on_data, greeting)
        self._server_ip = server_ip
        self._accepted = accepted

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        peer = transport.get_extra_info("peername")
        if peer is None or peer[0] != self._server_ip or self._accepted.done():
            # not the server we lobbed to, or a second call-back: refuse it
            log.warning("VRPN: refused a call-back from %s (expected the server at %s)", peer, self._server_ip)
            transport.close()
            return
        super().connection_made(transport)
        self._accepted.set_result(self)
