"""Sans-I/O VRPN connection endpoint: one explicit state machine for a client or a server side.

The caller owns the sockets.  It feeds the TCP byte stream to `receive_tcp()` and each UDP
datagram to `receive_udp()`, and gets events back (like h11's `receive_data()`/`next_event()`);
it sends what `data_to_send()` (TCP) and `datagrams_to_send()` (UDP, to `udp_target`) return.
Every method takes `now`, the wall-clock time in seconds (`time.time()`): VRPN header time
stamps are the sender's gettimeofday, and ping repeats are timed on it.

States::

    AWAIT_COOKIE --(valid peer cookie)--> OPEN --(framing error / bad cookie / close())--> CLOSED

Bad input never raises: a message that cannot be used is counted in `counters` and reported as
a `BadMessage` event (the shell logs it); a TCP stream that cannot be re-synchronised (a length
word outside 24..64000) closes the endpoint with `ConnectionBroken`.  Memory is bounded: the
receive buffer never holds more than one incomplete message (at most 64000 bytes + padding),
and the peer's name tables are capped at `max_peer_names` entries each.
"""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass
from typing import Iterable, Literal

from lander_hil.protocols.vrpn import wire

Channel = Literal["tcp", "udp"]


class State(enum.Enum):
    AWAIT_COOKIE = "await_cookie"
    OPEN = "open"
    CLOSED = "closed"


# --- events ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class PeerCookie:
    """The peer's cookie was accepted; `version` e.g. '07.38', `log_mode` 0..3."""

    version: str
    log_mode: int


@dataclass(frozen=True, slots=True)
class SenderDescribed:
    peer_id: int
    name: str


@dataclass(frozen=True, slots=True)
class TypeDescribed:
    peer_id: int
    name: str


@dataclass(frozen=True, slots=True)
class UdpDescribed:
    """The peer receives low-latency messages on UDP at host:port (ignored when TCP-only)."""

    host: str
    port: int


@dataclass(frozen=True, slots=True)
class TrackerPose:
    """`vrpn_Tracker Pos_Quat` of one sensor; `source_time` is the sender's header time (s)."""

    sender: str
    sensor: int
    source_time: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    channel: Channel


@dataclass(frozen=True, slots=True)
class TrackerVelocity:
    """`vrpn_Tracker Velocity`: linear velocity (m/s) and the rotation over `dt_s` as a quaternion."""

    sender: str
    sensor: int
    source_time: float
    velocity: tuple[float, float, float]
    velocity_quat: tuple[float, float, float, float]
    dt_s: float
    channel: Channel


@dataclass(frozen=True, slots=True)
class PingReceived:
    sender: str


@dataclass(frozen=True, slots=True)
class PongReceived:
    sender: str


@dataclass(frozen=True, slots=True)
class BadMessage:
    """A message (or datagram remainder) that was dropped, and why, in words for a person."""

    reason: str
    channel: Channel


@dataclass(frozen=True, slots=True)
class ConnectionBroken:
    reason: str


Event = (PeerCookie | SenderDescribed | TypeDescribed | UdpDescribed | TrackerPose | TrackerVelocity
         | PingReceived | PongReceived | BadMessage | ConnectionBroken)

#: A remote object repeats its unanswered ping this often (s), as VRPN's vrpn_BaseClass does.
PING_INTERVAL_S = 1.0


class VrpnEndpoint:
    """One side of one VRPN connection (a client's, or a server's for one client).

    `senders` are this side's sender names (ids 1.. after `VRPN Control` = 0); `types` its type
    names (ids 0..).  `tcp_only` is True for a `tcp://` client and for a server's accepted TCP
    connection: no UDP_DESCRIPTION is sent and every message goes over TCP.  `udp_receive` is the
    (host, port) this side receives UDP on, announced to the peer when not TCP-only.
    """

    def __init__(self, *, tcp_only: bool, udp_receive: tuple[str, int] | None = None,
                 senders: Iterable[str] = (), types: Iterable[str] = wire.STANDARD_TYPES,
                 max_peer_names: int = 4096) -> None:
        self.tcp_only = tcp_only
        self.udp_receive = None if tcp_only else udp_receive
        self.state = State.AWAIT_COOKIE
        self.peer_version: str | None = None
        self.counters: Counter[str] = Counter()
        self._max_peer_names = max_peer_names
        self._senders: dict[str, int] = {}
        self._types: dict[str, int] = {}
        self.peer_senders: dict[int, str] = {}
        self.peer_types: dict[int, str] = {}
        #: Where this side sends low-latency messages: set by the peer's UDP_DESCRIPTION.
        self.udp_target: tuple[str, int] | None = None
        self._rx = bytearray()
        self._tx = bytearray()
        self._udp_out: list[bytearray] = []
        self._seq_tcp = 0
        self._seq_udp = 0
        self._started = False
        # sender name -> time of the last ping sent (s) while unanswered
        self._pending_pings: dict[str, float | None] = {}
        for name in (wire.CONTROL_SENDER, *senders):
            self._add(self._senders, name)
        for name in types:
            self._add(self._types, name)

    # --- registration ----------------------------------------------------------------------
    @staticmethod
    def _add(table: dict[str, int], name: str) -> tuple[int, bool]:
        if name in table:
            return table[name], False
        wire.encode_name(name)  # validates the name (length, NUL)
        table[name] = len(table)
        return table[name], True

    def sender_id(self, name: str) -> int | None:
        return self._senders.get(name)

    @property
    def senders(self) -> list[str]:
        return list(self._senders)

    def register_sender(self, name: str, now: float) -> int:
        """Our id for sender `name`; a new name is described to the peer at once (late registration)."""
        sid, new = self._add(self._senders, name)
        if new and self.state is State.OPEN:
            self._reliable(now, sid, wire.SENDER_DESCRIPTION, wire.encode_name(name))
        return sid

    def register_type(self, name: str, now: float) -> int:
        tid, new = self._add(self._types, name)
        if new and self.state is State.OPEN:
            self._reliable(now, tid, wire.TYPE_DESCRIPTION, wire.encode_name(name))
        return tid

    # --- lifecycle ------------------------------------------------------------------------
    def start(self, now: float) -> None:
        """Queue our cookie: each side writes it without waiting for the peer's."""
        if not self._started:
            self._started = True
            self._tx += wire.COOKIE

    def close(self, reason: str = "closed locally") -> ConnectionBroken:
        self.state = State.CLOSED
        self._udp_out.clear()
        return ConnectionBroken(reason)

    def watch(self, name: str, now: float) -> None:
        """Act as a remote object for `name`: describe it and ping it until the peer pongs."""
        self.register_sender(name, now)
        self._pending_pings[name] = None
        self.tick(now)

    def tick(self, now: float) -> None:
        """Send pings that are due (first one once open, then every PING_INTERVAL_S until ponged)."""
        if self.state is not State.OPEN:
            return
        ping = self._types.get(wire.TYPE_PING)
        if ping is None:
            return
        for name, last in self._pending_pings.items():
            if last is None or now - last >= PING_INTERVAL_S or now < last:
                self._reliable(now, self._senders[name], ping, b"")
                self._pending_pings[name] = now
                self.counters["pings_sent"] += 1

    @property
    def unanswered_pings(self) -> list[str]:
        return list(self._pending_pings)

    # --- sending ---------------------------------------------------------------------------
    def _reliable(self, now: float, sender: int, type_id: int, payload: bytes) -> None:
        self._tx += wire.encode_message(now, sender, type_id, self._seq_tcp, payload)
        self._seq_tcp += 1

    def _low_latency(self, now: float, sender: int, type_id: int, payload: bytes) -> None:
        """UDP when the peer gave us its UDP port (and we are not TCP-only), otherwise TCP."""
        if self.udp_target is None:
            self._reliable(now, sender, type_id, payload)
            return
        msg = wire.encode_message(now, sender, type_id, self._seq_udp, payload)
        self._seq_udp += 1
        if not self._udp_out or len(self._udp_out[-1]) + len(msg) > wire.MAX_DATAGRAM_SIZE:
            self._udp_out.append(bytearray())
        self._udp_out[-1] += msg

    def send_tracker_pose(self, now: float, sender: str, sensor: int,
                          position: tuple[float, float, float],
                          orientation: tuple[float, float, float, float]) -> None:
        """Queue a Pos_Quat report (low-latency class), header time `now`."""
        if self.state is not State.OPEN:
            return
        sid = self.register_sender(sender, now)
        tid = self.register_type(wire.TYPE_POS_QUAT, now)
        self._low_latency(now, sid, tid, wire.POS_QUAT.pack(sensor, sensor, *position, *orientation))

    def send_tracker_velocity(self, now: float, sender: str, sensor: int,
                              velocity: tuple[float, float, float],
                              velocity_quat: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
                              dt_s: float = 0.0) -> None:
        if self.state is not State.OPEN:
            return
        sid = self.register_sender(sender, now)
        tid = self.register_type(wire.TYPE_VELOCITY, now)
        self._low_latency(now, sid, tid, wire.VELOCITY.pack(sensor, sensor, *velocity, *velocity_quat, dt_s))

    def data_to_send(self) -> bytes:
        """Bytes for the TCP stream (empties the buffer)."""
        out, self._tx = bytes(self._tx), bytearray()
        return out

    def datagrams_to_send(self) -> list[bytes]:
        """Whole UDP datagrams (each <= 1472 bytes, never splitting a message) for `udp_target`."""
        out = [bytes(d) for d in self._udp_out]
        self._udp_out.clear()
        return out

    @property
    def pending_tcp_bytes(self) -> int:
        return len(self._tx)

    # --- receiving -------------------------------------------------------------------------
    def receive_tcp(self, data: bytes, now: float) -> list[Event]:
        """Feed bytes read from the TCP stream; any split or join of segments is fine."""
        if self.state is State.CLOSED:
            return []
        self._rx += data
        events: list[Event] = []
        if self.state is State.AWAIT_COOKIE:
            if len(self._rx) < wire.COOKIE_SIZE:
                return events
            cookie = bytes(self._rx[:wire.COOKIE_SIZE])
            del self._rx[:wire.COOKIE_SIZE]
            try:
                log_mode = wire.check_cookie(cookie)
            except wire.WireError as exc:
                self._rx.clear()
                return [self.close(f"bad cookie: {exc}")]
            self.peer_version = wire.cookie_version(cookie)
            self.state = State.OPEN
            events.append(PeerCookie(self.peer_version, log_mode))
            self._describe_all(now)
        rx = self._rx
        offset = 0
        while len(rx) - offset >= wire.HEADER_SIZE and self.state is State.OPEN:
            header = wire.decode_header(rx, offset)
            if not wire.HEADER_SIZE <= header.length <= wire.MAX_MESSAGE_SIZE:
                self.counters["bad_messages"] += 1
                events.append(self.close(f"TCP message length {header.length} is outside "
                                         f"{wire.HEADER_SIZE}..{wire.MAX_MESSAGE_SIZE}: stream cannot be resynchronised"))
                break
            if len(rx) - offset < header.wire_size:
                break
            start = offset + wire.HEADER_SIZE
            self._dispatch(header, bytes(rx[start:start + header.payload_length]), "tcp", now, events)
            offset += header.wire_size
        if self.state is State.CLOSED:
            self._rx.clear()
        elif offset:
            del self._rx[:offset]
        return events

    def receive_udp(self, datagram: bytes, now: float) -> list[Event]:
        """Feed one UDP datagram; it holds whole messages, each 8-byte aligned."""
        if self.state is not State.OPEN:
            self.counters["udp_before_open"] += 1
            return []
        events: list[Event] = []
        offset = 0
        while offset < len(datagram):
            if len(datagram) - offset < wire.HEADER_SIZE:
                self._bad(events, "udp", f"{len(datagram) - offset} stray bytes at the end of a datagram")
                break
            header = wire.decode_header(datagram, offset)
            if not wire.HEADER_SIZE <= header.length <= wire.MAX_DATAGRAM_SIZE:
                self._bad(events, "udp", f"UDP message length {header.length} is impossible; rest of datagram dropped")
                break
            if offset + wire.HEADER_SIZE + header.payload_length > len(datagram):
                self._bad(events, "udp", f"UDP message of {header.length} bytes truncated by its datagram")
                break
            start = offset + wire.HEADER_SIZE
            payload = datagram[start:start + header.payload_length]
            if header.type < 0:
                self._bad(events, "udp", f"system message {header.type} over UDP ignored (it must come over TCP)")
            else:
                self._dispatch(header, payload, "udp", now, events)
            offset += header.wire_size
        return events

    def _bad(self, events: list[Event], channel: Channel, reason: str) -> None:
        self.counters["bad_messages"] += 1
        events.append(BadMessage(reason, channel))

    def _describe_all(self, now: float) -> None:
        """After the cookies: UDP_DESCRIPTION (unless TCP-only), all senders, all types."""
        if self.udp_receive is not None:
            host, port = self.udp_receive
            self._reliable(now, port, wire.UDP_DESCRIPTION, wire.encode_udp_description(host))
        for name, sid in self._senders.items():
            self._reliable(now, sid, wire.SENDER_DESCRIPTION, wire.encode_name(name))
        for name, tid in self._types.items():
            self._reliable(now, tid, wire.TYPE_DESCRIPTION, wire.encode_name(name))
        self.tick(now)

    def _learn(self, table: dict[int, str], peer_id: int, payload: bytes, what: str,
               channel: Channel, events: list[Event]) -> str | None:
        try:
            name = wire.decode_name(payload)
        except wire.WireError as exc:
            self._bad(events, channel, f"{what} description {peer_id}: {exc}")
            return None
        if peer_id not in table and len(table) >= self._max_peer_names:
            self._bad(events, channel, f"peer described more than {self._max_peer_names} {what}s; {name!r} ignored")
            return None
        table[peer_id] = name
        return name

    def _dispatch(self, header: wire.Header, payload: bytes, channel: Channel, now: float,
                  events: list[Event]) -> None:
        self.counters["messages"] += 1
        t = header.type
        if t < 0:
            if t == wire.SENDER_DESCRIPTION:
                name = self._learn(self.peer_senders, header.sender, payload, "sender", channel, events)
                if name is not None:
                    events.append(SenderDescribed(header.sender, name))
            elif t == wire.TYPE_DESCRIPTION:
                name = self._learn(self.peer_types, header.sender, payload, "type", channel, events)
                if name is not None:
                    events.append(TypeDescribed(header.sender, name))
            elif t == wire.UDP_DESCRIPTION:
                try:
                    host = wire.decode_udp_description(payload)
                except wire.WireError as exc:
                    self._bad(events, channel, str(exc))
                    return
                if not 1 <= header.sender <= 65535:
                    self._bad(events, channel, f"UDP_DESCRIPTION port {header.sender} is not a port")
                    return
                if not self.tcp_only:
                    self.udp_target = (host, header.sender)
                events.append(UdpDescribed(host, header.sender))
            elif t == wire.LOG_DESCRIPTION:
                self.counters["log_requests_ignored"] += 1  # we keep no VRPN log files
            else:
                self._bad(events, channel, f"unknown system message type {t}")
            return
        type_name = self.peer_types.get(t)
        if type_name is None:
            self.counters["unknown_type"] += 1  # VRPN drops these silently too
            return
        sender = self.peer_senders.get(header.sender)
        if sender is None:
            self._bad(events, channel, f"{type_name} from undescribed sender id {header.sender}")
            return
        if type_name == wire.TYPE_POS_QUAT:
            if len(payload) != wire.POS_QUAT.size:
                self._bad(events, channel, f"Pos_Quat from {sender!r} has {len(payload)} bytes, not {wire.POS_QUAT.size}")
                return
            sensor, _filler, x, y, z, qx, qy, qz, qw = wire.POS_QUAT.unpack(payload)
            events.append(TrackerPose(sender, sensor, header.timestamp_s, (x, y, z), (qx, qy, qz, qw), channel))
        elif type_name == wire.TYPE_VELOCITY:
            if len(payload) != wire.VELOCITY.size:
                self._bad(events, channel, f"Velocity from {sender!r} has {len(payload)} bytes, not {wire.VELOCITY.size}")
                return
            sensor, _f, vx, vy, vz, qx, qy, qz, qw, dt = wire.VELOCITY.unpack(payload)
            events.append(TrackerVelocity(sender, sensor, header.timestamp_s, (vx, vy, vz), (qx, qy, qz, qw), dt, channel))
        elif type_name == wire.TYPE_PING:
            sid = self._senders.get(sender)
            pong = self._types.get(wire.TYPE_PONG)
            if sid is not None and pong is not None:
                self._reliable(now, sid, pong, b"")
            events.append(PingReceived(sender))
        elif type_name == wire.TYPE_PONG:
            self._pending_pings.pop(sender, None)
            events.append(PongReceived(sender))
        else:
            self.counters["ignored"] += 1
