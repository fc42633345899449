"""`udp://bind_addr:port`: a minimal datagram format for custom mocap bridges, and its source.

Any bridge (a ROS node, a Motive script, a microcontroller) can feed lander-hil by sending one
datagram per mocap frame to the bound port.  Format "LHM1", big-endian, at most 1472 bytes:

========  =========  =================================================================
offset    type       meaning
========  =========  =================================================================
0         4 bytes    magic ``b"LHM1"``
4         float64    source time stamp (s, the bridge's clock); NaN when it has none
12        uint16     N, the number of bodies in this frame (1..32)
14        per body   uint8 L (1..63), L bytes of UTF-8 name, then 7 × float64:
                     x, y, z (m, world frame, z up), qx, qy, qz, qw (unit quaternion)
========  =========  =================================================================

Example (Python): ``encode_frame(time.time(), {"cf1": ((0.1, 0.2, 1.0), (0, 0, 0, 1))})``.
A datagram that does not parse is dropped, counted and logged with the reason.  Only one sender
is listened to: the IP given as ``?from=IP``, or else the first one heard (others are dropped).
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import struct
import time
from typing import Mapping, Sequence

from lander_hil.mocap.source import MocapError, MocapSource

log = logging.getLogger(__name__)

MAGIC = b"LHM1"
FRAME_HEADER = struct.Struct("!4sdH")  # magic, time stamp, body count
POSE = struct.Struct("!7d")
MAX_DATAGRAM_SIZE = 1472
MAX_BODIES = 32
MAX_NAME_BYTES = 63

BodyPose = tuple[Sequence[float], Sequence[float]]


class FrameError(ValueError):
    """A datagram that is not a valid LHM1 frame; the message says what is wrong."""


def encode_frame(timestamp_s: float | None, bodies: Mapping[str, BodyPose]) -> bytes:
    """One LHM1 datagram for `bodies` (name -> (position, quaternion x y z w))."""
    if not 1 <= len(bodies) <= MAX_BODIES:
        raise FrameError(f"a frame carries 1..{MAX_BODIES} bodies, not {len(bodies)}")
    out = bytearray(FRAME_HEADER.pack(MAGIC, math.nan if timestamp_s is None else timestamp_s, len(bodies)))
    for name, (position, orientation) in bodies.items():
        raw = name.encode("utf-8")
        if not 1 <= len(raw) <= MAX_NAME_BYTES:
            raise FrameError(f"body name {name!r} must be 1..{MAX_NAME_BYTES} bytes of UTF-8")
        out += bytes([len(raw)]) + raw + POSE.pack(*position, *orientation)
    if len(out) > MAX_DATAGRAM_SIZE:
        raise FrameError(f"frame of {len(out)} bytes is over {MAX_DATAGRAM_SIZE}: send fewer bodies per datagram")
    return bytes(out)


def decode_frame(data: bytes) -> tuple[float | None, list[tuple[str, tuple[float, ...], tuple[float, ...]]]]:
    """(time stamp or None, [(name, position, quaternion)]) of one datagram; raise FrameError."""
    if len(data) > MAX_DATAGRAM_SIZE:
        raise FrameError(f"datagram of {len(data)} bytes is over {MAX_DATAGRAM_SIZE}")
    if len(data) < FRAME_HEADER.size:
        raise FrameError(f"datagram of {len(data)} bytes is shorter than the {FRAME_HEADER.size}-byte header")
    magic, stamp, count = FRAME_HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise FrameError(f"datagram starts with {magic!r}, not {MAGIC!r}")
    if not 1 <= count <= MAX_BODIES:
        raise FrameError(f"body count {count} is outside 1..{MAX_BODIES}")
    offset = FRAME_HEADER.size
    bodies = []
    for i in range(count):
        if offset >= len(data):
            raise FrameError(f"datagram ends before body {i + 1} of {count}")
        length = data[offset]
        offset += 1
        if not 1 <= length <= MAX_NAME_BYTES or offset + length + POSE.size > len(data):
            raise FrameError(f"body {i + 1}: name length {length} does not fit the datagram")
        try:
            name = data[offset:offset + length].decode("utf-8")
        except UnicodeDecodeError:
            raise FrameError(f"body {i + 1}: name is not UTF-8") from None
        offset += length
        values = POSE.unpack_from(data, offset)
        offset += POSE.size
        bodies.append((name, values[:3], values[3:]))
    if offset != len(data):
        raise FrameError(f"{len(data) - offset} unexpected bytes after the last body")
    return (None if math.isnan(stamp) else stamp), bodies


class _Receiver(asyncio.DatagramProtocol):
    def __init__(self, source: "UdpSource") -> None:
        self.source = source

    def datagram_received(self, data: bytes, addr: tuple) -> None:  # type: ignore[override]
        self.source._on_datagram(data, addr, time.monotonic())


class UdpSource(MocapSource):
    """Listens on host:port for LHM1 frames from one bridge."""

    def __init__(self, host: str, port: int, bodies: Sequence[str], *, allowed_source: str | None = None,
                 **options: object) -> None:
        super().__init__(bodies, **options)  # type: ignore[arg-type]
        self.host = host
        self.port = port
        self.allowed_source = allowed_source
        self.bad_datagrams = 0
        self.dropped_foreign = 0
        self.bound = asyncio.Event()

    def _on_datagram(self, data: bytes, addr: tuple, received_at: float) -> None:
        ip = addr[0]
        if self.allowed_source is None:
            self.allowed_source = ip
            log.info("udp mocap: listening to bridge %s from now on", ip)
        if ip != self.allowed_source:
            self.dropped_foreign += 1
            self._warn("foreign", "", received_at, "udp mocap: dropped datagram from %s (only %s is listened to; "
                       "%d dropped so far)", ip, self.allowed_source, self.dropped_foreign)
            return
        try:
            stamp, bodies = decode_frame(data)
        except FrameError as exc:
            self.bad_datagrams += 1
            self._warn("bad datagram", "", received_at, "udp mocap: bad datagram from %s (%d so far): %s", ip,
                       self.bad_datagrams, exc)
            return
        wall = time.time()
        for name, position, orientation in bodies:
            self._announce(name)
            self._deliver(name, position, orientation, received_at=received_at, source_time=stamp,
                          latency_s=None if stamp is None else wall - stamp)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Receiver(self), local_addr=(self.host, self.port), family=socket.AF_INET)
        except OSError as exc:
            raise MocapError(f"udp://{self.host}:{self.port}: cannot listen: {exc.strerror or exc}") from None
        self.port = transport.get_extra_info("sockname")[1]
        self.bound.set()
        try:
            await asyncio.Event().wait()
        finally:
            transport.close()
