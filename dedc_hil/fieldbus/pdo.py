"""PDO communication and mapping parameters as data, and the rules for changing them by SDO.

A drive keeps one `PdoConfig` per PDO, mirrored from its object dictionary (0x1400/0x1600 for
RPDO1, 0x1800/0x1A00 for TPDO1, one more per PDO after them). `apply_write` is the SDO write
rule of CiA 301 7.5.2.35-38, as CANopenNode implements it: the mapping can change only while
the PDO is invalid (bit 31 of the COB-ID) and its entry count is 0; the COB-ID can change only
while the PDO is invalid; every mapped object must exist, be mappable in that direction and be
byte-aligned, and the whole must fit 8 bytes. A rejected write raises `SdoAbortedError` with
the code a master expects, and leaves the config as it was.

A valid PDO is packed and unpacked with one precompiled `struct.Struct` (`Codec`), by the
drive (the emulator) and by the daemon's cycle alike, built from the same mapping entries.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, replace
from typing import Literal

from canopen import objectdictionary as odict
from canopen.sdo import SdoAbortedError

from dedc_hil.fieldbus.cia402 import PDO_INVALID, PDO_NO_RTR, FrameError, SdoAbort

Direction = Literal["tx", "rx"]

RTR_NOT_ALLOWED = 1 << 30
EXTENDED_FRAME = 1 << 29
MAX_ENTRIES = 8
MAX_BITS = 64

COMM_INDEX = {"tx": 0x1800, "rx": 0x1400}
MAP_INDEX = {"tx": 0x1A00, "rx": 0x1600}

# Transmission types this drive supports: TPDO on every n-th SYNC (0 is treated as 1:
# "acyclic synchronous" here sends on every SYNC); RPDO synchronous, or event-driven.
TX_TRANS_TYPES = frozenset(range(0, 241))
RX_TRANS_TYPES = frozenset(range(0, 241)) | {254, 255}

_FORMAT = {
    odict.INTEGER8: "b",
    odict.INTEGER16: "h",
    odict.INTEGER32: "i",
    odict.UNSIGNED8: "B",
    odict.UNSIGNED16: "H",
    odict.UNSIGNED32: "I",
}
_BITS = {"b": 8, "B": 8, "h": 16, "H": 16, "i": 32, "I": 32}


@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bits: int

    @classmethod
    def from_u32(cls, value: int) -> PdoEntry:
        return cls(value >> 16, (value >> 8) & 0xFF, value & 0xFF)

    def to_u32(self) -> int:
        return self.index << 16 | self.subindex << 8 | self.bits


@dataclass(frozen=True)
class PdoConfig:
    """One PDO as its communication and mapping objects hold it."""

    direction: Direction
    cob_raw: int  # 0x1x00 sub1, with the valid and RTR bits
    trans_type: int
    count: int  # mapping sub0
    raw_entries: tuple[int, ...]  # mapping sub1..8

    @property
    def valid(self) -> bool:
        return not self.cob_raw & PDO_INVALID

    @property
    def cob_id(self) -> int:
        return self.cob_raw & 0x7FF

    @property
    def entries(self) -> tuple[PdoEntry, ...]:
        return tuple(PdoEntry.from_u32(v) for v in self.raw_entries[: self.count])

    @property
    def keys(self) -> tuple[int, ...]:
        """The mapped objects' indices, in frame order."""
        return tuple(e.index for e in self.entries)


def entry_format(od: odict.ObjectDictionary, entry: PdoEntry, direction: Direction) -> str:
    """The struct code of one mapped object; NOT_MAPPABLE unless it can go in this PDO."""
    try:
        obj = od[entry.index]
        if not isinstance(obj, odict.ODVariable):
            obj = obj[entry.subindex]
        elif entry.subindex != 0:
            raise KeyError(entry.subindex)
    except KeyError:
        raise SdoAbortedError(SdoAbort.NOT_MAPPABLE) from None
    fmt = _FORMAT.get(obj.data_type)
    ok_direction = obj.readable if direction == "tx" else obj.writable
    if not (obj.pdo_mappable and ok_direction) or fmt is None or _BITS[fmt] != entry.bits:
        raise SdoAbortedError(SdoAbort.NOT_MAPPABLE)
    return fmt


def layout(od: odict.ObjectDictionary, cfg: PdoConfig) -> struct.Struct:
    """The packer of a PDO's mapped objects (raises the abort a bad mapping deserves)."""
    fmts = [entry_format(od, e, cfg.direction) for e in cfg.entries]
    if sum(_BITS[f] for f in fmts) > MAX_BITS:
        raise SdoAbortedError(SdoAbort.MAPPING_TOO_LONG)
    return struct.Struct("<" + "".join(fmts))


# The struct code of each object type a profile names (little endian in the frame).
TYPE_FORMAT = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i"}
TYPE_OF_FORMAT = {v: k for k, v in TYPE_FORMAT.items()}


@dataclass(frozen=True)
class Codec:
    """One PDO of one node: its COB-ID, the objects in frame order, their packer."""

    cob_id: int
    keys: tuple[int, ...]
    struct: struct.Struct

    @property
    def size(self) -> int:
        return self.struct.size

    def unpack(self, data: bytes) -> tuple[int, ...]:
        if len(data) != self.struct.size:
            raise FrameError(
                f"PDO {self.cob_id:#05x} carries {self.struct.size} bytes, got {len(data)}"
            )
        return self.struct.unpack(data)

    def pack(self, values: dict[int, int]) -> bytes:
        return self.pack_values([values[k] for k in self.keys])

    def pack_values(self, values: list[int] | tuple[int, ...]) -> bytes:
        """`pack` of the values in frame order (as `keys`)."""
        try:
            return self.struct.pack(*values)
        except struct.error as exc:
            raise FrameError(f"PDO {self.cob_id:#05x}: {exc}") from None


def apply_write(
    od: odict.ObjectDictionary, cfg: PdoConfig, index: int, subindex: int, value: int
) -> PdoConfig:
    """The config after an SDO write of ``value`` to ``index:subindex`` of this PDO's
    communication or mapping object (any PDO number: the caller picks the PDO), or an abort."""
    block = index & ~0x1FF  # 0x1400/0x1600/0x1800/0x1A00: the first PDO's of each kind
    if block == COMM_INDEX[cfg.direction]:
        if subindex == 1:
            if value & EXTENDED_FRAME or (value & 0x7FF) == 0:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)  # 11-bit ids only
            # An RPDO's bit 30 is reserved; a TPDO's is this drive's, fixed: whether it takes
            # RTRs is not a setting here (as on drives that cannot change it).
            fixed = cfg.cob_raw & PDO_NO_RTR if cfg.direction == "tx" else 0
            if value & PDO_NO_RTR != fixed:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            becomes_valid = not value & PDO_INVALID
            if cfg.valid and becomes_valid and (value & 0x7FF) != cfg.cob_id:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)  # invalidate first
            new = replace(cfg, cob_raw=value)
            if becomes_valid:
                layout(od, new)
            return new
        if subindex == 2:
            allowed = TX_TRANS_TYPES if cfg.direction == "tx" else RX_TRANS_TYPES
            if value not in allowed:
                raise SdoAbortedError(SdoAbort.VALUE_INVALID)
            return replace(cfg, trans_type=value)
        # inhibit time, event timer, SYNC start value: stored, without effect here (they
        # only matter for the event-driven transmission types this drive does not offer).
        return cfg
    if block == MAP_INDEX[cfg.direction]:
        if cfg.valid:
            raise SdoAbortedError(SdoAbort.UNSUPPORTED_ACCESS)
        if subindex == 0:
            if value > MAX_ENTRIES:
                raise SdoAbortedError(SdoAbort.MAPPING_TOO_LONG)
            new = replace(cfg, count=value)
            layout(od, new)
            return new
        if cfg.count != 0:
            raise SdoAbortedError(SdoAbort.UNSUPPORTED_ACCESS)
        if value != 0:
            entry_format(od, PdoEntry.from_u32(value), cfg.direction)
        entries = list(cfg.raw_entries)
        entries[subindex - 1] = value
        return replace(cfg, raw_entries=tuple(entries))
    return cfg
