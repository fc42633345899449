"""VRPN 07.xx wire layouts: the one place where byte offsets, sizes and names live.

Facts from `shared/reference/vrpn-protocol.md` (VRPN 07.38 source and loopback captures):
everything is big-endian; a message is a 24-byte header plus a payload padded up to a multiple
of 8 bytes; the header's length word counts the header and the *unpadded* payload; padding
bytes are garbage and never checked; ids of senders and types are per direction and learnt
from SENDER_/TYPE_DESCRIPTION messages by name.

Pure functions only: no sockets, no clocks (timestamps are passed in, in seconds).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Final

#: Default VRPN port, for TCP and UDP alike.
DEFAULT_PORT: Final = 3883

#: Every message starts on a multiple of this, relative to the stream (after the cookie) or datagram.
ALIGNMENT: Final = 8

# --- cookie ---------------------------------------------------------------------------------
#: The version we announce; peers check the text up to the last '.', minor differences only warn.
VERSION_TEXT: Final = b"vrpn: ver. 07.38"
#: What a peer's cookie must start with to be accepted (major version 07).
COOKIE_PREFIX: Final = b"vrpn: ver. 07."
COOKIE_SIZE: Final = 24
#: The 24-byte cookie with remote-logging mode 0 (none): text, two spaces, a digit, 5 NULs.
COOKIE: Final = VERSION_TEXT + b"  0" + b"\0" * 5

# --- header ---------------------------------------------------------------------------------
#: length, time seconds, time microseconds, sender id, type id, sequence number.
HEADER: Final = struct.Struct("!IIIiiI")
HEADER_SIZE: Final = HEADER.size  # 24
#: Largest message (header + payload) we accept: VRPN's own TCP buffer is 64000 bytes.
MAX_MESSAGE_SIZE: Final = 64000
#: A UDP datagram never exceeds this, and never splits a message.
MAX_DATAGRAM_SIZE: Final = 1472

# --- system message types (negative ids, always reliable = TCP) ----------------------------
SENDER_DESCRIPTION: Final = -1
TYPE_DESCRIPTION: Final = -2
UDP_DESCRIPTION: Final = -3
LOG_DESCRIPTION: Final = -4
DISCONNECT: Final = -5  # only in log files, never on the wire

#: A sender or type description whose payload is over this is refused (VRPN's own limit).
MAX_DESCRIPTION_PAYLOAD: Final = 100
MAX_NAME_LENGTH: Final = MAX_DESCRIPTION_PAYLOAD - 4 - 1  # 95 characters
_LENGTH_WORD = struct.Struct("!i")

# --- names ---------------------------------------------------------------------------------
CONTROL_SENDER: Final = "VRPN Control"
TYPE_POS_QUAT: Final = "vrpn_Tracker Pos_Quat"
TYPE_VELOCITY: Final = "vrpn_Tracker Velocity"
TYPE_ACCELERATION: Final = "vrpn_Tracker Acceleration"
TYPE_TEXT: Final = "vrpn_Base text_message"
TYPE_PING: Final = "vrpn_Base ping_message"
TYPE_PONG: Final = "vrpn_Base pong_message"

#: The types a VRPN tracker server (and a client with a remote tracker) registers, in the order
#: the capture shows them.  The four connection names are local events, described, never sent.
STANDARD_TYPES: Final = (
    "VRPN_Connection_Got_First_Connection",
    "VRPN_Connection_Got_Connection",
    "VRPN_Connection_Dropped_Connection",
    "VRPN_Connection_Dropped_Last_Connection",
    TYPE_POS_QUAT,
    TYPE_VELOCITY,
    TYPE_ACCELERATION,
    "vrpn_Tracker To_Room",
    "vrpn_Tracker Unit_To_Sensor",
    "vrpn_Tracker Request_Tracker_To_Room",
    "vrpn_Tracker Request_Unit_To_Sensor",
    "vrpn_Tracker Workspace",
    "vrpn_Tracker Request_Tracker_Workspace",
    "vrpn_Tracker set_update_rate",
    "vrpn_Tracker Reset_Origin",
    TYPE_TEXT,
    TYPE_PING,
    TYPE_PONG,
)

# --- tracker payloads ----------------------------------------------------------------------
#: sensor, filler (the stock server repeats the sensor), x y z, qx qy qz qw.
POS_QUAT: Final = struct.Struct("!ii3d4d")  # 64 bytes
#: sensor, filler, vx vy vz, velocity quaternion qx qy qz qw (rotation over dt), dt (s).
VELOCITY: Final = struct.Struct("!ii3d4dd")  # 72 bytes
ACCELERATION: Final = VELOCITY  # same layout, a different meaning


def padded_size(payload_length: int) -> int:
    """Payload length rounded up to the 8-byte alignment (the length word leaves this out)."""
    return (payload_length + ALIGNMENT - 1) // ALIGNMENT * ALIGNMENT


def split_time(timestamp_s: float) -> tuple[int, int]:
    """Seconds (32-bit wrap) and microseconds of a wall-clock time in seconds."""
    if not math.isfinite(timestamp_s) or timestamp_s < 0:
        timestamp_s = 0.0
    seconds = int(timestamp_s)
    micros = min(999_999, int(round((timestamp_s - seconds) * 1e6)))
    return seconds & 0xFFFFFFFF, micros


@dataclass(frozen=True, slots=True)
class Header:
    """A decoded message header.  `length` counts header + unpadded payload."""

    length: int
    seconds: int
    microseconds: int
    sender: int
    type: int
    sequence: int

    @property
    def timestamp_s(self) -> float:
        return self.seconds + self.microseconds * 1e-6

    @property
    def payload_length(self) -> int:
        return self.length - HEADER_SIZE

    @property
    def wire_size(self) -> int:
        """Bytes this message occupies in a stream or datagram, padding included."""
        return HEADER_SIZE + padded_size(self.payload_length)


def decode_header(buf: bytes | bytearray | memoryview, offset: int = 0) -> Header:
    return Header(*HEADER.unpack_from(buf, offset))


def encode_message(timestamp_s: float, sender: int, type_id: int, sequence: int,
                   payload: bytes = b"") -> bytes:
    """One whole message: header, payload and zero padding to the 8-byte boundary."""
    seconds, micros = split_time(timestamp_s)
    length = HEADER_SIZE + len(payload)
    pad = padded_size(len(payload)) - len(payload)
    return HEADER.pack(length, seconds, micros, sender, type_id, sequence & 0xFFFFFFFF) + payload + b"\0" * pad


# --- description payloads ------------------------------------------------------------------
class WireError(ValueError):
    """A message whose payload does not have the layout its type requires."""


def encode_name(name: str) -> bytes:
    """SENDER_/TYPE_DESCRIPTION payload: int32 N = strlen + 1, then the name and its NUL."""
    raw = name.encode("utf-8")
    if not raw or len(raw) > MAX_NAME_LENGTH or b"\0" in raw:
        raise WireError(f"VRPN name {name!r} must be 1..{MAX_NAME_LENGTH} bytes without NUL")
    return _LENGTH_WORD.pack(len(raw) + 1) + raw + b"\0"


def decode_name(payload: bytes | memoryview) -> str:
    """The name in a SENDER_/TYPE_DESCRIPTION payload; the length word places the terminator."""
    if len(payload) > MAX_DESCRIPTION_PAYLOAD:
        raise WireError(f"description payload of {len(payload)} bytes is over VRPN's {MAX_DESCRIPTION_PAYLOAD}")
    if len(payload) < 5:
        raise WireError(f"description payload of {len(payload)} bytes is too short for a name")
    (n,) = _LENGTH_WORD.unpack_from(payload, 0)
    if n < 2 or 4 + n > len(payload):
        raise WireError(f"description length word {n} does not fit its {len(payload)}-byte payload")
    raw = bytes(payload[4:4 + n - 1]).split(b"\0", 1)[0]
    if not raw:
        raise WireError("description with an empty name")
    return raw.decode("utf-8", errors="replace")


def encode_udp_description(host: str) -> bytes:
    """UDP_DESCRIPTION payload: the NUL-terminated IP; the port travels in the header's sender word."""
    return host.encode("ascii") + b"\0"


def decode_udp_description(payload: bytes | memoryview) -> str:
    raw = bytes(payload).split(b"\0", 1)[0]
    try:
        host = raw.decode("ascii")
    except UnicodeDecodeError:
        raise WireError("UDP_DESCRIPTION address is not ASCII") from None
    if not host or len(host) > 255:
        raise WireError("UDP_DESCRIPTION without an address")
    return host


# --- cookie ---------------------------------------------------------------------------------
def check_cookie(cookie: bytes) -> int:
    """Validate a peer's 24-byte cookie as VRPN does; return its remote-logging mode (0..3)."""
    if len(cookie) < COOKIE_SIZE:
        raise WireError("cookie shorter than 24 bytes")
    if not cookie.startswith(COOKIE_PREFIX):
        text = cookie[:16].decode("ascii", errors="replace")
        raise WireError(f"peer is not VRPN 07.xx: its cookie reads {text!r}")
    digit = cookie[18:19]
    if digit not in (b"0", b"1", b"2", b"3"):
        raise WireError(f"cookie log mode {digit!r} is not 0..3")
    return int(digit)


def cookie_version(cookie: bytes) -> str:
    return cookie[:16].decode("ascii", errors="replace").removeprefix("vrpn: ver. ")


# --- lob request (client -> server UDP port) ------------------------------------------------
#: The server reads at most this many bytes of a lob datagram.
MAX_LOB_SIZE: Final = 199
#: A call-back port below this is refused (VRPN's rule).
MIN_CALLBACK_PORT: Final = 1024


def encode_lob(host: str, port: int) -> bytes:
    """The UDP connection request: ASCII "<client IP> <TCP listen port>" and a NUL."""
    return f"{host} {port}".encode("ascii") + b"\0"


def decode_lob(datagram: bytes) -> tuple[str, int]:
    """Parse a lob request as a stock server would; raise WireError when it would drop it."""
    text = datagram[:MAX_LOB_SIZE].split(b"\0", 1)[0]
    parts = text.split(b" ")
    if len(parts) < 2 or not parts[0] or not parts[1].strip().isdigit():
        raise WireError(f"connection request {text[:40]!r} is not '<host> <port>'")
    host_raw, port_raw = parts[0], parts[1].strip()
    if not all(chr(c).isascii() and (chr(c).isalnum() or c == ord(".")) for c in host_raw):
        raise WireError(f"connection request host {host_raw[:40]!r} has characters other than letters, digits and '.'")
    port = int(port_raw)
    if not MIN_CALLBACK_PORT <= port <= 65535:
        raise WireError(f"connection request call-back port {port} is outside {MIN_CALLBACK_PORT}..65535")
    return host_raw.decode("ascii"), port
