"""The log and param tables of contents (TOC v2) the simulated Crazyflie serves.

The param TOC is built from `lander_hil.firmware.params.PARAMS` (the one param table), the log TOC
from the firmware emulator's `LOG_VARIABLES`.  Both carry the firmware's chained CRC-32; they are
cflib's cache keys, so log and param must differ (crtp.md §0.5) and change with the content.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Iterable, Mapping

from lander_hil.firmware.params import PARAM_TYPES, ParamSpec

#: Log type code (the byte in a log TOC item and the low nibble in a block op) per firmware
#: type, with its `struct` format.  cflib 0.1.34 accepts only codes 1..8, without flags.
LOG_TYPES: dict[str, tuple[int, str]] = {
    "uint8": (1, "<B"), "uint16": (2, "<H"), "uint32": (3, "<I"),
    "int8": (4, "<b"), "int16": (5, "<h"), "int32": (6, "<i"),
    "float": (7, "<f"), "fp16": (8, "<e"),
}
LOG_FORMAT_BY_CODE: dict[int, str] = {code: fmt for code, fmt in LOG_TYPES.values()}
#: Param TOC flag for a read-only parameter (cflib refuses to write it).
PARAM_READ_ONLY_FLAG = 0x40
#: Group + name + two NULs must fit the 30-byte item after cmd, id and type (firmware asserts).
MAX_TOC_NAME_BYTES = 26


class TocError(ValueError):
    """A variable table the firmware could not have: bad name, length or type."""


@dataclass(frozen=True, slots=True)
class TocEntry:
    ident: int
    group: str
    name: str
    type_byte: int
    fmt: str                         # struct format of the value on the wire

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    def item_payload(self, cmd: int) -> bytes:
        """The TOC item answer: cmd, id, type, group NUL name NUL (exactly one trailing NUL)."""
        return (struct.pack("<BHB", cmd, self.ident, self.type_byte)
                + self.group.encode("ascii") + b"\0" + self.name.encode("ascii") + b"\0")


@dataclass(frozen=True)
class Toc:
    entries: tuple[TocEntry, ...]
    crc: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_name", {e.full_name: e for e in self.entries})

    def __len__(self) -> int:
        return len(self.entries)

    def by_id(self, ident: int) -> TocEntry | None:
        return self.entries[ident] if 0 <= ident < len(self.entries) else None

    def by_name(self, full_name: str) -> TocEntry | None:
        return self._by_name.get(full_name)  # type: ignore[attr-defined]


def _split(full_name: str) -> tuple[str, str]:
    group, dot, name = full_name.partition(".")
    if not dot or not group or not name or "." in name:
        raise TocError(f"TOC name {full_name!r} is not 'group.name'")
    try:
        size = len(group.encode("ascii")) + len(name.encode("ascii")) + 2
    except UnicodeEncodeError:
        raise TocError(f"TOC name {full_name!r} is not ASCII") from None
    if size > MAX_TOC_NAME_BYTES:
        raise TocError(f"TOC name {full_name!r} is {size} bytes with its NULs; "
                       f"the firmware allows {MAX_TOC_NAME_BYTES}")
    return group, name


def firmware_crc(entries: Iterable[TocEntry], seed: int) -> int:
    """The firmware's chained CRC-32: per entry, over [previous crc LE, type byte, name bytes].

    `seed` separates TOC kinds so the log and param CRCs cannot collide on equal content.
    """
    crc = seed
    for e in entries:
        crc = zlib.crc32(struct.pack("<IB", crc, e.type_byte) + e.full_name.encode("ascii"))
    return crc & 0xFFFFFFFF


PARAM_CRC_SEED, LOG_CRC_SEED = 0x50415241, 0x4C4F4721      # "PARA", "LOG!"


def build_param_toc(specs: Iterable[ParamSpec]) -> Toc:
    """The param TOC: every known parameter, its firmware type byte, read-only flag set."""
    entries = []
    for i, spec in enumerate(specs):
        group, name = _split(spec.full_name)
        code, fmt, _, _ = PARAM_TYPES[spec.type]
        type_byte = code | (PARAM_READ_ONLY_FLAG if spec.read_only else 0)
        entries.append(TocEntry(i, group, name, type_byte, fmt))
    if not entries:
        raise TocError("a param TOC needs at least one parameter: cflib never reports "
                       "'fully connected' without one")
    entries_t = tuple(entries)
    return Toc(entries_t, firmware_crc(entries_t, PARAM_CRC_SEED))


def build_log_toc(variables: Mapping[str, str]) -> Toc:
    """The log TOC from `name -> firmware type` (e.g. 'stateEstimate.x' -> 'float')."""
    entries = []
    for i, (full_name, type_name) in enumerate(variables.items()):
        group, name = _split(full_name)
        try:
            code, fmt = LOG_TYPES[type_name.lower()]
        except KeyError:
            raise TocError(f"log variable {full_name!r} has type {type_name!r}; "
                           f"known types: {', '.join(LOG_TYPES)}") from None
        entries.append(TocEntry(i, group, name, code, fmt))
    entries_t = tuple(entries)
    return Toc(entries_t, firmware_crc(entries_t, LOG_CRC_SEED))


def pack_value(fmt: str, value: float) -> bytes:
    """Encode a value in a wire type as the firmware's cast would: ints truncate and saturate."""
    if fmt in ("<f", "<e", "<d"):
        v = float(value)
        if fmt == "<e" and math.isfinite(v):
            v = max(-65504.0, min(65504.0, v))
        return struct.pack(fmt, v)
    v = float(value)
    iv = 0 if not math.isfinite(v) else int(v)
    size = struct.calcsize(fmt)
    if fmt[1].isupper():
        lo, hi = 0, 2 ** (8 * size) - 1
    else:
        lo, hi = -(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1
    return struct.pack(fmt, max(lo, min(hi, iv)))
