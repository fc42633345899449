"""The simulated Crazyflie's CRTP side, sans-I/O: datagram + `now` in, reply datagrams out.

Every request cflib 0.1.34 makes is answered exactly as firmware 2026.08 answers it, because
cflib never retries over UDP and hangs on a single missing or mis-sized reply
(`shared/reference/crtp.md` §0).  Commands are applied to a firmware backend (the
`FirmwareEmulator` of `lander_hil/sim/firmware.py`); this object owns only protocol state: the
TOCs, the log blocks and the counters.  Garbage is counted and dropped, never raised.

Deviation from the firmware, on purpose: a param write the backend refuses (out of the table's
range, NaN) is answered with the value the drone really kept, so a client's read-back sees the
truth instead of what it asked for.
"""

from __future__ import annotations

import errno as _errno
import logging
import math
import struct
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Protocol

from lander_hil.types import Quat, Vec3
from lander_hil.firmware.params import PARAMS, ParamSpec
from lander_hil.protocols.crtp import codec as c
from lander_hil.protocols.crtp.codec import Errno, MalformedPacket, Packet, Port
from lander_hil.protocols.crtp.toc import (LOG_FORMAT_BY_CODE, PARAM_READ_ONLY_FLAG, Toc,
                                           TocEntry, build_log_toc, build_param_toc, pack_value)

log = logging.getLogger(__name__)

assert Errno.ENOENT == _errno.ENOENT and Errno.EEXIST == _errno.EEXIST  # cflib decodes these

#: Bits of `supervisor.info` (crtp.md §7) this layer reads to answer arming / recovery.
SUPERVISOR_BIT_ARMED, SUPERVISOR_BIT_CRASHED = 1, 7


class CrazyflieBackend(Protocol):
    """What this protocol layer needs from the firmware emulator (docs/interfaces.md)."""

    LOG_VARIABLES: Mapping[str, str]

    def command_position(self, now: float, x: float, y: float, z: float, yaw_deg: float) -> None: ...
    def command_velocity_world(self, now: float, vx: float, vy: float, vz: float,
                               yawrate_dps: float) -> None: ...
    def command_hover(self, now: float, vx: float, vy: float, yawrate_dps: float,
                      z_distance: float) -> None: ...
    def command_rpyt(self, now: float, roll_deg: float, pitch_deg: float, yawrate_dps: float,
                     thrust: int) -> None: ...
    def command_stop(self, now: float) -> None: ...
    def notify_setpoint_stop(self, now: float, remain_valid_ms: int) -> None: ...
    def external_pose(self, now: float, position: Vec3, orientation: Quat) -> None: ...
    def external_position(self, now: float, position: Vec3) -> None: ...
    def emergency_stop(self, now: float) -> None: ...
    def emergency_stop_watchdog(self, now: float) -> None: ...
    def arm(self, now: float, armed: bool) -> tuple[bool, bool] | None: ...  # success, armed
    # high-level commands return the firmware's errno (0 accepted, EBUSY 16 while grounded)
    def hl_takeoff(self, now: float, height_m: float, duration_s: float,
                   yaw_rad: float | None = None) -> int | None: ...
    def hl_land(self, now: float, height_m: float, duration_s: float,
                yaw_rad: float | None = None) -> int | None: ...
    def hl_go_to(self, now: float, x: float, y: float, z: float, yaw_rad: float,
                 duration_s: float, relative: bool) -> int | None: ...
    def hl_stop(self, now: float) -> int | None: ...
    def set_param(self, name: str, value: Any) -> float | int: ...
    def get_param(self, name: str) -> float | int: ...
    def log_value(self, name: str) -> float: ...


@dataclass
class CrtpStats:
    """Counters a person reads when a client misbehaves (printed by `lander-hil sim`)."""

    datagrams: int = 0
    replies: int = 0
    log_packets: int = 0
    malformed: int = 0          # not CRTP, or a payload of the wrong size: dropped
    unsupported: int = 0        # a valid packet this simulator does not implement: dropped
    refused: int = 0            # the firmware backend refused a command or a value
    internal_errors: int = 0    # a bug in this layer; the packet was dropped, the sim lives on
    setpoints: int = 0
    extposes: int = 0
    last_problem: str = ""


@dataclass
class _LogBlock:
    ops: list[tuple[TocEntry, int]] = field(default_factory=list)   # variable, fetch type code
    period_s: float | None = None                                   # None: stopped
    next_due: float = 0.0
    single_shot: bool = False

    @property
    def size(self) -> int:
        return sum(struct.calcsize(LOG_FORMAT_BY_CODE[code]) for _, code in self.ops)


def _ok(port: int, channel: int, payload: bytes) -> bytes:
    return c.build_datagram(port, channel, payload)


class SimulatedCrazyflie:
    """The CRTP protocol state machine of one simulated Crazyflie (any number of sessions)."""

    def __init__(self, backend: CrazyflieBackend, *,
                 log_variables: Mapping[str, str] | None = None,
                 param_specs: Iterable[ParamSpec] | None = None) -> None:
        self.backend = backend
        self.log_toc: Toc = build_log_toc(log_variables if log_variables is not None
                                          else backend.LOG_VARIABLES)
        self._param_specs = list(param_specs if param_specs is not None else PARAMS.values())
        self.param_toc: Toc = build_param_toc(self._param_specs)
        if self.log_toc.crc == self.param_toc.crc:      # cflib's cache would mix them up
            raise ValueError("log and param TOC CRCs collide")
        self._spec_by_name = {s.full_name: s for s in self._param_specs}
        self._blocks: dict[int, _LogBlock] = {}
        self.stats = CrtpStats()
        self.last_setpoint_at: float | None = None      # `now` of the last low-level setpoint
        self._handlers: dict[tuple[int, int], Callable[[Packet, float], list[bytes]]] = {
            (Port.LINK, c.LINK_ECHO): self._link_echo,
            (Port.LINK, c.LINK_SOURCE): self._link_source,
            (Port.LINK, c.LINK_SINK): lambda p, now: [],
            (Port.LINK, 3): lambda p, now: [bytes((c.NULL_VALUE,))],   # scan probe: answer
            (Port.PLATFORM, c.PLATFORM_COMMAND): self._platform_command,
            (Port.PLATFORM, c.PLATFORM_VERSION): self._platform_version,
            (Port.PARAM, c.PARAM_TOC): self._param_toc_request,
            (Port.PARAM, c.PARAM_READ): self._param_read,
            (Port.PARAM, c.PARAM_WRITE): self._param_write,
            (Port.PARAM, c.PARAM_MISC): self._param_misc,
            (Port.LOGGING, c.LOG_TOC): self._log_toc_request,
            (Port.LOGGING, c.LOG_CONTROL): self._log_control,
            (Port.MEM, c.MEM_INFO): self._mem_info,
            (Port.COMMANDER, 0): self._legacy_rpyt,
            (Port.GENERIC_COMMANDER, c.GENERIC_SETPOINT): self._generic_setpoint,
            (Port.GENERIC_COMMANDER, c.GENERIC_META): self._generic_meta,
            (Port.LOCALIZATION, c.LOC_EXT_POSITION): self._ext_position,
            (Port.LOCALIZATION, c.LOC_GENERIC): self._localization_generic,
            (Port.SUPERVISOR, c.SUPERVISOR_INFO): self._supervisor_info,
            (Port.SUPERVISOR, c.SUPERVISOR_COMMAND): self._supervisor_command,
            (Port.HIGH_LEVEL, 0): self._high_level,
        }

    # ---------------------------------------------------------------- entry points
    def receive_datagram(self, datagram: bytes, now: float) -> list[bytes]:
        """Handle one uplink datagram at sim time `now` (s); return the reply datagrams."""
        self.stats.datagrams += 1
        try:
            packet = c.parse_datagram(datagram)
            handler = self._handlers.get((packet.port, packet.channel))
            if handler is None:
                return self._unsupported(f"port {packet.port} channel {packet.channel}")
            replies = handler(packet, now)
        except MalformedPacket as exc:
            self.stats.malformed += 1
            self.stats.last_problem = str(exc)
            return []
        except ValueError as exc:       # the firmware backend refused it (FirmwareError, ParamError)
            self._refused(f"{datagram.hex()}: {exc}")
            return []
        except Exception as exc:  # a device must outlive any packet; count and report the bug
            self.stats.internal_errors += 1
            self.stats.last_problem = f"internal error on {datagram.hex()}: {exc!r}"
            log.exception("simulated Crazyflie: dropped datagram %s", datagram.hex())
            return []
        self.stats.replies += len(replies)
        return replies

    def due_log_packets(self, now: float) -> list[bytes]:
        """Log data datagrams whose period has come at `now` (call at least every few ms)."""
        out: list[bytes] = []
        for block_id, block in self._blocks.items():
            if block.period_s is None or now < block.next_due:
                continue
            out.append(self._log_data(block_id, block, now))
            if block.single_shot:
                block.period_s, block.single_shot = None, False
                continue
            block.next_due += block.period_s
            if block.next_due <= now:          # fell behind: skip, never burst
                block.next_due = now + block.period_s
        self.stats.log_packets += len(out)
        return out

    def next_log_due(self) -> float | None:
        """The earliest `now` at which `due_log_packets` will have something, or None."""
        dues = [b.next_due for b in self._blocks.values() if b.period_s is not None]
        return min(dues) if dues else None

    @property
    def running_log_blocks(self) -> int:
        return sum(1 for b in self._blocks.values() if b.period_s is not None)

    # ---------------------------------------------------------------- helpers
    def _unsupported(self, what: str) -> list[bytes]:
        self.stats.unsupported += 1
        self.stats.last_problem = f"unsupported: {what}"
        return []

    def _refused(self, what: str) -> None:
        self.stats.refused += 1
        self.stats.last_problem = f"refused: {what}"

    def _supervisor_bits(self) -> int:
        try:
            return int(self.backend.log_value("supervisor.info")) & 0xFFFF
        except (KeyError, ValueError):
            return 0

    # ---------------------------------------------------------------- link, platform
    def _link_echo(self, p: Packet, now: float) -> list[bytes]:
        return [_ok(Port.LINK, c.LINK_ECHO, p.payload)]

    def _link_source(self, p: Packet, now: float) -> list[bytes]:
        return [_ok(Port.LINK, c.LINK_SOURCE, c.LINK_SOURCE_MAGIC.ljust(c.MAX_PAYLOAD, b"\0"))]

    def _platform_command(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("platform command without a command byte")
        cmd = p.payload[0]
        if cmd == c.PLATFORM_SET_CONT_WAVE:
            return [_ok(Port.PLATFORM, c.PLATFORM_COMMAND, p.payload)]
        if cmd == c.PLATFORM_REQUEST_ARMING:
            success, armed = self._arm(p.payload, now)
            return [_ok(Port.PLATFORM, c.PLATFORM_COMMAND, bytes((cmd, success, armed)))]
        if cmd == c.PLATFORM_REQUEST_CRASH_RECOVERY:
            success, recovered = self._recover(now)
            return [_ok(Port.PLATFORM, c.PLATFORM_COMMAND, bytes((cmd, success, recovered)))]
        if cmd == c.PLATFORM_USER_NOTIFICATION:
            return [_ok(Port.PLATFORM, c.PLATFORM_COMMAND, b"")]
        return self._unsupported(f"platform command {cmd}")

    def _platform_version(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("version request without a command byte")
        cmd = p.payload[0]
        if cmd == c.VERSION_GET_PROTOCOL:
            return [_ok(Port.PLATFORM, c.PLATFORM_VERSION,
                        c.PROTOCOL_VERSION_REPLY.pack(cmd, c.PROTOCOL_VERSION))]
        if cmd == c.VERSION_GET_FIRMWARE:
            return [_ok(Port.PLATFORM, c.PLATFORM_VERSION, bytes((cmd,)) + c.FIRMWARE_TAG.encode())]
        if cmd == c.VERSION_GET_DEVICE_TYPE:
            return [_ok(Port.PLATFORM, c.PLATFORM_VERSION,
                        bytes((cmd,)) + c.DEVICE_TYPE_NAME.encode())]
        return self._unsupported(f"version command {cmd}")

    # ---------------------------------------------------------------- params
    def _param_toc_request(self, p: Packet, now: float) -> list[bytes]:
        return self._toc_request(p, Port.PARAM, self.param_toc, c.PARAM_TOC_INFO_V2.pack(
            c.TOC_GET_INFO_V2, len(self.param_toc), self.param_toc.crc))

    def _toc_request(self, p: Packet, port: int, toc: Toc, info: bytes) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("TOC request without a command byte")
        cmd = p.payload[0]
        if cmd == c.TOC_GET_INFO_V2:
            return [_ok(port, 0, info)]
        if cmd == c.TOC_GET_ITEM_V2:
            _, ident = c.unpack_exact(c.TOC_ITEM_REQUEST, p.payload, "TOC item request")
            entry = toc.by_id(ident)
            if entry is None:
                return [_ok(port, 0, c.TOC_ITEM_REQUEST.pack(cmd, ident))]
            return [_ok(port, 0, entry.item_payload(cmd))]
        return self._unsupported(f"TOC v1 command {cmd} on port {port}")   # firmware dropped v1

    def _param_value(self, entry: TocEntry) -> bytes:
        return pack_value(entry.fmt, self.backend.get_param(entry.full_name))

    def _param_read(self, p: Packet, now: float) -> list[bytes]:
        (ident,) = c.unpack_exact(c.PARAM_ID, p.payload, "param read")
        entry = self.param_toc.by_id(ident)
        if entry is None:
            return [_ok(Port.PARAM, c.PARAM_READ, p.payload + bytes((Errno.ENOENT,)))]
        return [_ok(Port.PARAM, c.PARAM_READ, p.payload + b"\0" + self._param_value(entry))]

    def _store_param(self, entry: TocEntry, value: float | int) -> None:
        try:
            self.backend.set_param(entry.full_name, value)
        except (ValueError, TypeError) as exc:              # ParamError is a ValueError
            self._refused(f"{entry.full_name}={value!r}: {exc}")

    def _param_write(self, p: Packet, now: float) -> list[bytes]:
        if len(p.payload) < c.PARAM_ID.size:
            raise MalformedPacket("param write without an id")
        (ident,) = c.PARAM_ID.unpack_from(p.payload)
        entry = self.param_toc.by_id(ident)
        if entry is None:
            return [_ok(Port.PARAM, c.PARAM_WRITE, p.payload[:2] + bytes((Errno.ENOENT,)))]
        if entry.type_byte & PARAM_READ_ONLY_FLAG:
            self._refused(f"write to read-only {entry.full_name}")
            return []                                         # the firmware does not answer
        (value,) = c.unpack_exact(struct.Struct(entry.fmt), p.payload[2:],
                                  f"param write {entry.full_name}")
        self._store_param(entry, value)
        return [_ok(Port.PARAM, c.PARAM_WRITE, p.payload[:2] + self._param_value(entry))]

    def _param_misc(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("param misc without a command byte")
        cmd = p.payload[0]
        if cmd == c.MISC_SET_BY_NAME:
            return self._param_set_by_name(p.payload)
        if cmd not in (c.MISC_GET_EXTENDED_TYPE, c.MISC_PERSISTENT_STORE,
                       c.MISC_PERSISTENT_GET_STATE, c.MISC_PERSISTENT_CLEAR,
                       c.MISC_GET_DEFAULT_VALUE, c.MISC_GET_EXTENDED_TYPE_V2,
                       c.MISC_GET_DEFAULT_VALUE_V2):
            return self._unsupported(f"param misc command {cmd}")
        # cflib's param queue waits for an answer starting with these 3 bytes: always answer.
        _, ident = c.unpack_exact(c.MISC_ID_REQUEST, p.payload, f"param misc {cmd}")
        head = p.payload[:3]
        entry = self.param_toc.by_id(ident)
        if entry is None:
            return [_ok(Port.PARAM, c.PARAM_MISC, head + bytes((Errno.ENOENT,)))]
        if cmd == c.MISC_GET_EXTENDED_TYPE:
            body = b"\0"                                      # no extended type: not persistent
        elif cmd == c.MISC_GET_EXTENDED_TYPE_V2:
            body = b"\0\0"                                    # status ok, no extended type
        elif cmd in (c.MISC_GET_DEFAULT_VALUE, c.MISC_GET_DEFAULT_VALUE_V2):
            default = pack_value(entry.fmt, self._spec_by_name[entry.full_name].default)
            body = default if cmd == c.MISC_GET_DEFAULT_VALUE else b"\0" + default
        else:                                                 # persistent ops: none persistent
            body = bytes((Errno.ENOENT,))
        return [_ok(Port.PARAM, c.PARAM_MISC, head + body)]

    def _param_set_by_name(self, payload: bytes) -> list[bytes]:
        parts = payload[1:].split(b"\0", 2)
        if len(parts) != 3 or not parts[2]:
            raise MalformedPacket("set-by-name: expected group NUL name NUL type value")
        group_b, name_b, rest = parts
        reply_head = bytes((c.MISC_SET_BY_NAME,)) + group_b + b"\0" + name_b + b"\0"
        entry = self.param_toc.by_name(f"{group_b.decode('ascii', 'replace')}."
                                       f"{name_b.decode('ascii', 'replace')}")
        if entry is None:
            status = Errno.ENOENT
        elif entry.type_byte & PARAM_READ_ONLY_FLAG:
            status = Errno.EACCES
        elif rest[0] != (entry.type_byte & 0x0F) or len(rest) - 1 != struct.calcsize(entry.fmt):
            status = Errno.EINVAL
        else:
            (value,) = struct.unpack(entry.fmt, rest[1:])
            self._store_param(entry, value)
            status = Errno.OK
        return [_ok(Port.PARAM, c.PARAM_MISC, reply_head + bytes((status,)))]

    # ---------------------------------------------------------------- memory
    def _mem_info(self, p: Packet, now: float) -> list[bytes]:
        if p.payload[:1] == bytes((c.MEM_GET_NUMBER,)):
            return [_ok(Port.MEM, c.MEM_INFO, bytes((c.MEM_GET_NUMBER, 0)))]   # zero memories
        return self._unsupported(f"memory request {p.payload[:2].hex()}")

    # ---------------------------------------------------------------- logging
    def _log_toc_request(self, p: Packet, now: float) -> list[bytes]:
        return self._toc_request(p, Port.LOGGING, self.log_toc, c.LOG_TOC_INFO_V2.pack(
            c.TOC_GET_INFO_V2, len(self.log_toc), self.log_toc.crc,
            c.MAX_LOG_BLOCKS, c.MAX_LOG_OPS))

    def _log_reply(self, cmd: int, block_id: int, status: int) -> list[bytes]:
        return [_ok(Port.LOGGING, c.LOG_CONTROL, c.LOG_CONTROL_REPLY.pack(cmd, block_id, status))]

    def _parse_ops(self, data: bytes) -> list[tuple[TocEntry, int]] | int:
        """Block ops from a create/append payload, or the errno the firmware would answer."""
        if len(data) % c.LOG_OP.size:
            raise MalformedPacket("log block ops are 3 bytes each")
        ops: list[tuple[TocEntry, int]] = []
        for off in range(0, len(data), c.LOG_OP.size):
            type_byte, ident = c.LOG_OP.unpack_from(data, off)
            fetch = type_byte & 0x0F
            entry = None if ident == c.LOG_RAW_MEMORY_ID else self.log_toc.by_id(ident)
            if entry is None or fetch not in LOG_FORMAT_BY_CODE:
                return Errno.ENOENT
            ops.append((entry, fetch))
        return ops

    def _total_ops(self) -> int:
        return sum(len(b.ops) for b in self._blocks.values())

    def _log_control(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("log control without a command byte")
        cmd = p.payload[0]
        if cmd == c.LOG_RESET:
            self._blocks.clear()                  # every stream of an earlier session stops
            return self._log_reply(cmd, 0, Errno.OK)
        if len(p.payload) < 2:
            raise MalformedPacket(f"log control {cmd} without a block id")
        block_id = p.payload[1]
        block = self._blocks.get(block_id)
        if cmd in (c.LOG_CREATE_BLOCK_V2, c.LOG_APPEND_BLOCK_V2):
            if cmd == c.LOG_CREATE_BLOCK_V2 and block is not None:
                return self._log_reply(cmd, block_id, Errno.EEXIST)
            if cmd == c.LOG_APPEND_BLOCK_V2 and block is None:
                return self._log_reply(cmd, block_id, Errno.ENOENT)
            if cmd == c.LOG_CREATE_BLOCK_V2 and len(self._blocks) >= c.MAX_LOG_BLOCKS:
                return self._log_reply(cmd, block_id, Errno.ENOMEM)
            ops = self._parse_ops(p.payload[2:])
            if isinstance(ops, int):
                return self._log_reply(cmd, block_id, ops)
            if self._total_ops() + len(ops) > c.MAX_LOG_OPS:
                return self._log_reply(cmd, block_id, Errno.ENOMEM)
            candidate = _LogBlock(ops=(block.ops if block else []) + ops)
            if candidate.size > c.MAX_LOG_BLOCK_BYTES:
                return self._log_reply(cmd, block_id, Errno.E2BIG)
            if block is None:
                self._blocks[block_id] = candidate
            else:
                block.ops = candidate.ops
            return self._log_reply(cmd, block_id, Errno.OK)
        if cmd in (c.LOG_CREATE_BLOCK_V1, c.LOG_APPEND_BLOCK_V1):
            return self._log_reply(cmd, block_id, Errno.ENOEXEC)
        if cmd in (c.LOG_START, c.LOG_START_V2):
            if cmd == c.LOG_START:
                _, _, period_10ms = c.unpack_exact(c.LOG_START_REQUEST, p.payload, "log start")
                period_ms = period_10ms * 10
            else:
                _, _, period_ms = c.unpack_exact(c.LOG_START_V2_REQUEST, p.payload, "log start")
            if block is None:
                return self._log_reply(cmd, block_id, Errno.ENOENT)
            # period 0 is the firmware's single shot: one packet now, then stopped.
            block.single_shot = period_ms == 0
            block.period_s = period_ms / 1000.0
            block.next_due = now if block.single_shot else now + block.period_s
            return self._log_reply(cmd, block_id, Errno.OK)
        if cmd == c.LOG_STOP:
            if block is None:
                return self._log_reply(cmd, block_id, Errno.ENOENT)
            block.period_s = None
            return self._log_reply(cmd, block_id, Errno.OK)
        if cmd == c.LOG_DELETE_BLOCK:
            if block is None:
                return self._log_reply(cmd, block_id, Errno.ENOENT)
            del self._blocks[block_id]
            return self._log_reply(cmd, block_id, Errno.OK)
        return self._log_reply(cmd, block_id, Errno.ENOEXEC)

    def _log_data(self, block_id: int, block: _LogBlock, now: float) -> bytes:
        stamp_ms = int(max(0.0, now) * 1000.0) & 0xFFFFFF
        parts = [struct.pack("<I", stamp_ms)[:3]]
        for entry, fetch in block.ops:
            try:
                value = float(self.backend.log_value(entry.full_name))
            except (KeyError, ValueError, TypeError):
                value = 0.0
            parts.append(pack_value(LOG_FORMAT_BY_CODE[fetch], value))
        return _ok(Port.LOGGING, c.LOG_DATA, bytes((block_id,)) + b"".join(parts))

    # ---------------------------------------------------------------- setpoints
    def _legacy_rpyt(self, p: Packet, now: float) -> list[bytes]:
        roll, pitch, yawrate, thrust = c.unpack_exact(c.RPYT_SETPOINT, p.payload, "RPYT setpoint")
        self._setpoint(now)
        self.backend.command_rpyt(now, roll, pitch, yawrate, thrust)
        return []

    def _setpoint(self, now: float) -> None:
        self.stats.setpoints += 1
        self.last_setpoint_at = now

    def _generic_setpoint(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("generic setpoint without a type byte")
        kind, data, b = p.payload[0], p.payload[1:], self.backend
        if kind == c.SETPOINT_STOP:
            self._setpoint(now)
            b.command_stop(now)
            return []
        if kind == c.SETPOINT_MANUAL:
            roll, pitch, yawrate, thrust, rate = c.unpack_exact(c.MANUAL_SETPOINT, data, "manual")
            if rate:
                return self._unsupported("manual setpoint in rate mode")
            self._setpoint(now)
            b.command_rpyt(now, roll, pitch, yawrate, thrust)
            return []
        four = {c.SETPOINT_POSITION, c.SETPOINT_VELOCITY_WORLD, c.SETPOINT_VELOCITY_WORLD_LEGACY,
                c.SETPOINT_HOVER, c.SETPOINT_HOVER_LEGACY}
        if kind not in four:
            return self._unsupported(f"generic setpoint type {kind}")
        v = c.unpack_exact(c.FOUR_FLOATS, data, f"setpoint type {kind}")
        if not all(math.isfinite(x) for x in v):
            self._refused(f"non-finite setpoint {v}")       # the firmware would fly it; don't
            return []
        self._setpoint(now)
        # The backend negates the yaw rate as the firmware's legacy decoders (types 1, 5) do;
        # the current types 8 and 10 carry it unnegated, so undo the backend's flip for them.
        if kind == c.SETPOINT_POSITION:
            b.command_position(now, *v)
        elif kind == c.SETPOINT_VELOCITY_WORLD:
            b.command_velocity_world(now, v[0], v[1], v[2], -v[3])
        elif kind == c.SETPOINT_VELOCITY_WORLD_LEGACY:
            b.command_velocity_world(now, *v)
        elif kind == c.SETPOINT_HOVER:
            b.command_hover(now, v[0], v[1], -v[2], v[3])
        else:
            b.command_hover(now, *v)
        return []

    def _generic_meta(self, p: Packet, now: float) -> list[bytes]:
        if p.payload[:1] != bytes((c.META_NOTIFY_SETPOINT_STOP,)):
            return self._unsupported(f"meta command {p.payload[:1].hex()}")
        (remain_ms,) = c.unpack_prefix(c.NOTIFY_SETPOINT_STOP, p.payload[1:], "notify stop")
        self.backend.notify_setpoint_stop(now, remain_ms)
        return []

    # ---------------------------------------------------------------- localization
    def _ext_position(self, p: Packet, now: float) -> list[bytes]:
        x, y, z = c.unpack_exact(c.EXT_POSITION, p.payload, "extpos")
        self.stats.extposes += 1
        self.backend.external_position(now, Vec3(x, y, z))
        return []

    def _localization_generic(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("localization packet without a type byte")
        kind = p.payload[0]
        if kind == c.LOC_EXT_POSE:
            x, y, z, qx, qy, qz, qw = c.unpack_exact(c.EXT_POSE, p.payload[1:], "extpose")
            self.stats.extposes += 1
            self.backend.external_pose(now, Vec3(x, y, z), Quat(qx, qy, qz, qw))
            return []
        if kind == c.LOC_EMERGENCY_STOP:
            self.backend.emergency_stop(now)
            return []
        if kind == c.LOC_EMERGENCY_STOP_WATCHDOG:
            self.backend.emergency_stop_watchdog(now)
            return []
        return self._unsupported(f"localization type {kind}")

    # ---------------------------------------------------------------- supervisor
    def _arm(self, payload: bytes, now: float) -> tuple[int, int]:
        if len(payload) < 2:
            raise MalformedPacket("arming request without its flag")
        want = bool(payload[1])
        result = self.backend.arm(now, want)
        if isinstance(result, tuple):                 # (success, is_armed) from the emulator
            return int(bool(result[0])), int(bool(result[1]))
        armed = bool(self._supervisor_bits() >> SUPERVISOR_BIT_ARMED & 1)
        return int(armed == want), int(armed)

    def _recover(self, now: float) -> tuple[int, int]:
        recover = getattr(self.backend, "crash_recovery", None)
        if callable(recover):
            recover(now)
        recovered = not (self._supervisor_bits() >> SUPERVISOR_BIT_CRASHED & 1)
        return int(recovered), int(recovered)

    def _supervisor_info(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("supervisor query without a command byte")
        cmd = p.payload[0]
        bits = self._supervisor_bits()
        if cmd == c.SUPERVISOR_GET_STATE_BITFIELD:
            return [_ok(Port.SUPERVISOR, c.SUPERVISOR_INFO, c.SUPERVISOR_BITFIELD_REPLY.pack(
                cmd | c.SUPERVISOR_REPLY_FLAG, bits))]
        if cmd in c.SUPERVISOR_BIT_QUERIES:
            return [_ok(Port.SUPERVISOR, c.SUPERVISOR_INFO,
                        bytes((cmd | c.SUPERVISOR_REPLY_FLAG, bits >> (cmd - 1) & 1)))]
        return self._unsupported(f"supervisor query {cmd}")

    def _supervisor_command(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("supervisor command without a command byte")
        cmd, reply_cmd = p.payload[0], p.payload[0] | c.SUPERVISOR_REPLY_FLAG
        if cmd == c.SUPERVISOR_ARM:
            success, armed = self._arm(p.payload, now)
            return [_ok(Port.SUPERVISOR, c.SUPERVISOR_COMMAND, bytes((reply_cmd, success, armed)))]
        if cmd == c.SUPERVISOR_RECOVER:
            success, recovered = self._recover(now)
            return [_ok(Port.SUPERVISOR, c.SUPERVISOR_COMMAND,
                        bytes((reply_cmd, success, recovered)))]
        if cmd == c.SUPERVISOR_EMERGENCY_STOP:
            self.backend.emergency_stop(now)
            return []
        if cmd == c.SUPERVISOR_EMERGENCY_STOP_WATCHDOG:
            self.backend.emergency_stop_watchdog(now)
            return []
        return self._unsupported(f"supervisor command {cmd}")

    # ---------------------------------------------------------------- high-level commander
    def _high_level(self, p: Packet, now: float) -> list[bytes]:
        if not p.payload:
            raise MalformedPacket("high-level command without a command byte")
        cmd, data, b = p.payload[0], p.payload[1:], self.backend
        result: object = None
        try:
            if cmd == c.HL_STOP:
                c.unpack_exact(c.HL_STOP_REQUEST, data, "HL stop")
                result = b.hl_stop(now)
            elif cmd in (c.HL_TAKEOFF_2, c.HL_LAND_2):
                _, height, yaw, use_current_yaw, duration = c.unpack_exact(
                    c.HL_TAKEOFF_LAND_2, data, "HL takeoff/land")
                fn = b.hl_takeoff if cmd == c.HL_TAKEOFF_2 else b.hl_land
                result = fn(now, height, duration, None if use_current_yaw else yaw)
            elif cmd == c.HL_GO_TO_2:
                _, relative, _linear, x, y, z, yaw, duration = c.unpack_exact(
                    c.HL_GO_TO_2_REQUEST, data, "HL go_to")
                result = b.hl_go_to(now, x, y, z, yaw, duration, bool(relative))
            elif cmd == c.HL_GO_TO_V1:
                _, relative, x, y, z, yaw, duration = c.unpack_exact(
                    c.HL_GO_TO_V1_REQUEST, data, "HL go_to v1")
                result = b.hl_go_to(now, x, y, z, yaw, duration, bool(relative))
            elif cmd == c.HL_SET_GROUP_MASK:
                pass                                  # one drone, every group accepted
            else:
                result = Errno.ENOEXEC
                self.stats.unsupported += 1
        except MalformedPacket:
            raise
        except ValueError as exc:                     # non-finite values: the firmware's EINVAL
            self._refused(f"high-level command {cmd}: {exc}")
            result = Errno.EINVAL
        # the emulator answers with the firmware's errno (EBUSY while it may not fly)
        status = int(result) if isinstance(result, int) else Errno.OK
        if status:
            self._refused(f"high-level command {cmd}: errno {status}")
        echo = (p.payload[1:3] + b"\0\0")[:2]
        return [_ok(Port.HIGH_LEVEL, 0, bytes((cmd,)) + echo + bytes((status,)))]
