"""CRTP framing and the byte layouts of every packet the simulated Crazyflie understands.

One UDP datagram carries one CRTP packet: a header byte (port in bits 7..4, the reserved "link
bits" 3..2, channel in bits 1..0) and 0..30 payload bytes.  cflib sets the reserved bits on
uplink; the firmware leaves them at 0 on downlink, and cflib ignores them.  See
`shared/reference/crtp.md` §1.

This module is the single source of truth for the layouts: the simulator decodes with these
`struct.Struct`s and the tests and benchmark encode uplink packets with the same ones.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

#: Largest CRTP payload (bytes); the firmware asserts it on every downlink packet.
MAX_PAYLOAD = 30
#: The two reserved header bits cflib sets on uplink ("legacy support of the bootloader").
UPLINK_RESERVED_BITS = 0x0C
#: The firmware's test for the null packet (port 15, channel 3, any reserved bits).
NULL_MASK, NULL_VALUE = 0xF3, 0xF3

#: Protocol version the simulated firmware reports (firmware 2026.08); cflib's choices hang on it.
PROTOCOL_VERSION = 12
#: Link-source answer: cflib reads the first 18 bytes; the firmware pads with zeros to 30.
LINK_SOURCE_MAGIC = b"Bitcraze Crazyflie"
FIRMWARE_TAG = "2026.08"
DEVICE_TYPE_NAME = "Crazyflie 2.1"


class Port(IntEnum):
    CONSOLE = 0
    PARAM = 2
    COMMANDER = 3
    MEM = 4
    LOGGING = 5
    LOCALIZATION = 6
    GENERIC_COMMANDER = 7
    HIGH_LEVEL = 8
    SUPERVISOR = 9
    PLATFORM = 13
    LINK = 15


class Errno(IntEnum):
    """The errno values the firmware answers with (newlib numbering, as cflib decodes them)."""

    OK = 0
    ENOENT = 2
    E2BIG = 7
    ENOEXEC = 8
    ENOMEM = 12
    EACCES = 13
    EBUSY = 16
    EEXIST = 17
    EINVAL = 22


class MalformedPacket(ValueError):
    """A datagram that is not a CRTP packet, or a packet whose payload has the wrong length."""


@dataclass(frozen=True, slots=True)
class Packet:
    """One CRTP packet: port (0..15), channel (0..3) and payload (0..30 bytes)."""

    port: int
    channel: int
    payload: bytes

    @property
    def is_null(self) -> bool:
        return self.port == Port.LINK and self.channel == 3


def parse_datagram(datagram: bytes) -> Packet:
    """Split a datagram into a Packet; raise MalformedPacket if it cannot be one."""
    if not datagram:
        raise MalformedPacket("empty datagram")
    if len(datagram) > 1 + MAX_PAYLOAD:
        raise MalformedPacket(f"datagram of {len(datagram)} bytes; CRTP carries at most "
                              f"{1 + MAX_PAYLOAD}")
    header = datagram[0]
    return Packet(header >> 4, header & 0x03, bytes(datagram[1:]))


def header_byte(port: int, channel: int, *, uplink: bool = False) -> int:
    """The header byte for port:channel; uplink sets the reserved bits as cflib does."""
    if not 0 <= port <= 15 or not 0 <= channel <= 3:
        raise ValueError(f"no CRTP port {port} channel {channel}")
    return (port << 4) | channel | (UPLINK_RESERVED_BITS if uplink else 0)


def build_datagram(port: int, channel: int, payload: bytes = b"", *, uplink: bool = False) -> bytes:
    """One datagram for port:channel; a payload over 30 bytes is a programming error."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"CRTP payload of {len(payload)} bytes > {MAX_PAYLOAD}")
    return bytes((header_byte(port, channel, uplink=uplink),)) + bytes(payload)


def unpack_exact(layout: struct.Struct, data: bytes, what: str) -> tuple:
    """Unpack `data` that must be exactly `layout.size` bytes (the firmware checks sizes too)."""
    if len(data) != layout.size:
        raise MalformedPacket(f"{what}: {len(data)} bytes, expected {layout.size}")
    return layout.unpack(data)


def unpack_prefix(layout: struct.Struct, data: bytes, what: str) -> tuple:
    """Unpack the first `layout.size` bytes; trailing bytes are tolerated (firmware does so)."""
    if len(data) < layout.size:
        raise MalformedPacket(f"{what}: {len(data)} bytes, expected at least {layout.size}")
    return layout.unpack_from(data)


# --- link control, port 15 ----------------------------------------------------------------
LINK_ECHO, LINK_SOURCE, LINK_SINK = 0, 1, 2

# --- platform, port 13 ---------------------------------------------------------------------
PLATFORM_COMMAND, PLATFORM_VERSION, PLATFORM_APP = 0, 1, 2
PLATFORM_SET_CONT_WAVE, PLATFORM_REQUEST_ARMING, PLATFORM_REQUEST_CRASH_RECOVERY = 0, 1, 2
PLATFORM_USER_NOTIFICATION = 3
VERSION_GET_PROTOCOL, VERSION_GET_FIRMWARE, VERSION_GET_DEVICE_TYPE = 0, 1, 2
PROTOCOL_VERSION_REPLY = struct.Struct("<Bi")          # cmd, int32 version

# --- params, port 2 ------------------------------------------------------------------------
PARAM_TOC, PARAM_READ, PARAM_WRITE, PARAM_MISC = 0, 1, 2, 3
TOC_GET_ITEM_V2, TOC_GET_INFO_V2 = 2, 3
PARAM_TOC_INFO_V2 = struct.Struct("<BHI")             # cmd, count, crc
LOG_TOC_INFO_V2 = struct.Struct("<BHIBB")             # cmd, count, crc, max blocks, max ops
TOC_ITEM_REQUEST = struct.Struct("<BH")               # cmd, id
PARAM_ID = struct.Struct("<H")
MISC_SET_BY_NAME, MISC_VALUE_UPDATED, MISC_GET_EXTENDED_TYPE = 0, 1, 2
MISC_PERSISTENT_STORE, MISC_PERSISTENT_GET_STATE, MISC_PERSISTENT_CLEAR = 3, 4, 5
MISC_GET_DEFAULT_VALUE, MISC_GET_EXTENDED_TYPE_V2, MISC_GET_DEFAULT_VALUE_V2 = 6, 7, 8
MISC_ID_REQUEST = struct.Struct("<BH")                # cmd, id

# --- memory, port 4 ------------------------------------------------------------------------
MEM_INFO = 0
MEM_GET_NUMBER, MEM_GET_INFO = 1, 2

# --- logging, port 5 -----------------------------------------------------------------------
LOG_TOC, LOG_CONTROL, LOG_DATA = 0, 1, 2
LOG_DELETE_BLOCK, LOG_START, LOG_STOP, LOG_RESET = 2, 3, 4, 5
LOG_CREATE_BLOCK_V2, LOG_APPEND_BLOCK_V2, LOG_START_V2 = 6, 7, 8
LOG_CREATE_BLOCK_V1, LOG_APPEND_BLOCK_V1 = 0, 1
LOG_OP = struct.Struct("<BH")                         # type byte (fetch | stored << 4), var id
LOG_START_REQUEST = struct.Struct("<BBB")             # cmd, block, period in 10 ms units
LOG_START_V2_REQUEST = struct.Struct("<BBH")          # cmd, block, period ms
LOG_CONTROL_REPLY = struct.Struct("<BBB")             # cmd, block, errno
#: Log data header: block id and the 24-bit ms timestamp (low three bytes of a u32).
LOG_DATA_HEADER_SIZE = 4
MAX_LOG_BLOCKS, MAX_LOG_OPS, MAX_LOG_BLOCK_BYTES = 16, 128, MAX_PAYLOAD - LOG_DATA_HEADER_SIZE
LOG_RAW_MEMORY_ID = 0xFFFF

# --- legacy commander, port 3 --------------------------------------------------------------
RPYT_SETPOINT = struct.Struct("<fffH")                # roll deg, pitch deg, yawrate deg/s, thrust

# --- generic commander, port 7 -------------------------------------------------------------
GENERIC_SETPOINT, GENERIC_META = 0, 1
SETPOINT_STOP, SETPOINT_VELOCITY_WORLD_LEGACY, SETPOINT_ZDISTANCE_LEGACY = 0, 1, 2
SETPOINT_HOVER_LEGACY, SETPOINT_POSITION, SETPOINT_VELOCITY_WORLD = 5, 7, 8
SETPOINT_ZDISTANCE, SETPOINT_HOVER, SETPOINT_MANUAL = 9, 10, 11
FOUR_FLOATS = struct.Struct("<ffff")                  # the layout of types 1, 2, 5, 7, 8, 9, 10
MANUAL_SETPOINT = struct.Struct("<fffHB")             # roll, pitch, yawrate, thrust, rate mode
META_NOTIFY_SETPOINT_STOP = 0
NOTIFY_SETPOINT_STOP = struct.Struct("<I")            # remain valid (ms), ignored by firmware

# --- localization, port 6 ------------------------------------------------------------------
LOC_EXT_POSITION, LOC_GENERIC, LOC_EXT_POSITION_PACKED = 0, 1, 2
EXT_POSITION = struct.Struct("<fff")                  # x, y, z (m)
LOC_EMERGENCY_STOP, LOC_EMERGENCY_STOP_WATCHDOG, LOC_EXT_POSE, LOC_EXT_POSE_PACKED = 3, 4, 8, 9
EXT_POSE = struct.Struct("<fffffff")                  # x, y, z (m), qx, qy, qz, qw

# --- supervisor, port 9 --------------------------------------------------------------------
SUPERVISOR_INFO, SUPERVISOR_COMMAND = 0, 1
SUPERVISOR_GET_STATE_BITFIELD = 0x0C
SUPERVISOR_ARM, SUPERVISOR_RECOVER, SUPERVISOR_EMERGENCY_STOP = 1, 2, 3
SUPERVISOR_EMERGENCY_STOP_WATCHDOG = 4
SUPERVISOR_REPLY_FLAG = 0x80
SUPERVISOR_BITFIELD_REPLY = struct.Struct("<BH")
#: Single-bit queries 1..11 ask for bit (cmd - 1) of the bitfield (cflib's BIT_* order).
SUPERVISOR_BIT_QUERIES = range(0x01, 0x0C)

# --- high-level commander, port 8 ----------------------------------------------------------
HL_SET_GROUP_MASK, HL_STOP, HL_GO_TO_V1 = 0, 3, 4
HL_TAKEOFF_2, HL_LAND_2, HL_GO_TO_2 = 7, 8, 12
HL_STOP_REQUEST = struct.Struct("<B")                 # group mask
HL_TAKEOFF_LAND_2 = struct.Struct("<BffBf")           # mask, height m, yaw rad, use current yaw, s
HL_GO_TO_V1_REQUEST = struct.Struct("<BBfffff")       # mask, relative, x, y, z, yaw rad, s
HL_GO_TO_2_REQUEST = struct.Struct("<BBBfffff")       # mask, relative, linear, x, y, z, yaw rad, s


def encode_uplink(port: int, channel: int, *parts: bytes | int) -> bytes:
    """An uplink datagram built from byte strings and single byte values (tests, benchmarks)."""
    payload = b"".join(bytes((p,)) if isinstance(p, int) else p for p in parts)
    return build_datagram(port, channel, payload, uplink=True)


def encode_position_setpoint(x: float, y: float, z: float, yaw_deg: float) -> bytes:
    """The datagram cflib's `send_position_setpoint` sends (m, degrees)."""
    return encode_uplink(Port.GENERIC_COMMANDER, GENERIC_SETPOINT, SETPOINT_POSITION,
                         FOUR_FLOATS.pack(x, y, z, yaw_deg))


def encode_ext_pose(x: float, y: float, z: float, qx: float, qy: float, qz: float,
                    qw: float) -> bytes:
    """The datagram cflib's `extpos.send_extpose` sends (m, unit quaternion x, y, z, w)."""
    return encode_uplink(Port.LOCALIZATION, LOC_GENERIC, LOC_EXT_POSE,
                         EXT_POSE.pack(x, y, z, qx, qy, qz, qw))


def encode_echo(payload: bytes) -> bytes:
    return encode_uplink(Port.LINK, LINK_ECHO, payload)
