"""A drive's object dictionary and PDO channels: canopen's LocalNode as the dictionary and SDO
server, and each PDO as the drive runs it (its config and the packer compiled from its
mapping by the generic codec of dedc_hil.fieldbus.pdo)."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import TYPE_CHECKING

from canopen import LocalNode, Network
from canopen.sdo import SdoAbortedError

from dedc_hil.fieldbus import cia402, pdo

if TYPE_CHECKING:
    from sim_device.node import DriveNode


@dataclass(frozen=True)
class PdoChannel:
    """One PDO as the drive runs it: its config and the packer compiled from its mapping."""

    cfg: pdo.PdoConfig
    struct: struct.Struct  # empty while the PDO is invalid (nothing goes through it)
    fast: bool  # DESIGN.md's TPDO1 / RPDO1 layout: packed without a dict

    @property
    def keys(self) -> tuple[int, ...]:
        return self.cfg.keys

    @property
    def cob_id(self) -> int:
        return self.cfg.cob_id

    @property
    def valid(self) -> bool:
        return self.cfg.valid

    @property
    def every(self) -> int:
        return self.cfg.trans_type or 1  # 0 (acyclic synchronous): every SYNC here


_EMPTY = struct.Struct("<")


def compile_pdo(od, cfg: pdo.PdoConfig) -> PdoChannel:
    if not cfg.valid:
        return PdoChannel(cfg, _EMPTY, False)
    fast_keys = cia402.TPDO1_KEYS if cfg.direction == "tx" else cia402.RPDO1_KEYS
    return PdoChannel(cfg, pdo.layout(od, cfg), cfg.keys == fast_keys)


class _SendOnly(Network):
    """A canopen Network that only sends, through the node; the emulator does the receiving.

    ``send_message`` is canopen's documented hook for a custom backend.
    """

    def __init__(self, node: DriveNode):
        super().__init__(bus=None)
        self._node = node

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self._node.send(can_id, bytes(data))

    def send_periodic(self, *args, **kwargs):  # pragma: no cover - nothing here may call it
        raise RuntimeError("the emulated drive schedules its own periodic frames")


class DriveDictionary(LocalNode):
    """canopen's LocalNode as the drive's object dictionary and SDO server, and no more.

    NMT and the heartbeat are the drive's own (they follow the emulator's clock and fault
    injection), so LocalNode's hook that would start a python-can periodic task on a write
    of 0x1017 is taken out.
    """

    def __init__(self, node: DriveNode, eds: str):
        super().__init__(node.node_id, eds)
        self._write_callbacks.remove(self.nmt.on_write)
        # SdoServer.abort() formats the index of the transfer in progress; before the first
        # one it is None and a malformed first request would raise instead of aborting.
        self.sdo._index, self.sdo._subindex = 0, 0
        self.associate_network(_SendOnly(node))

    def value(self, index: int, subindex: int = 0):
        """The current value of an object, decoded (callbacks, stored data, EDS default)."""
        obj = self._find_object(index, subindex)
        return obj.decode_raw(self.get_data(index, subindex))

    def stored(self, index: int, subindex: int = 0):
        """The stored value (or the EDS default), without the live read hooks."""
        obj = self._find_object(index, subindex)
        try:
            return obj.decode_raw(self.data_store[index][subindex])
        except KeyError:
            return obj.value if obj.value is not None else obj.default

    def has(self, index: int, subindex: int = 0) -> bool:
        """Whether the EDS has the object (CiA 301 / 402 make many optional)."""
        try:
            self._find_object(index, subindex)
        except SdoAbortedError:
            return False
        return True

    def held(self, index: int, subindex: int = 0, absent=None):
        """`stored`, or ``absent`` where the EDS lacks the object or gives it no value (vendors'
        files leave DefaultValue out: Kollmorgen's 0x1000 / 0x1005)."""
        if not self.has(index, subindex):
            return absent
        value = self.stored(index, subindex)
        return absent if value is None else value

    def store_present(self, index: int, subindex: int, value) -> None:
        """`store` where the EDS has the object; an optional one it lacks is left out."""
        if self.has(index, subindex):
            self.store(index, subindex, value)

    def fill(self, index: int, subindex: int, value) -> None:
        """Give an object the EDS has without a value this one, so a master reads something."""
        if self.has(index, subindex) and self.stored(index, subindex) is None:
            self.store(index, subindex, value)

    def fill_communication(self, node_id: int, n_pdos: int) -> None:
        """CiA 301's values where a vendor's EDS has an object without a DefaultValue: the
        device type, the SYNC COB-ID, each of the first ``n_pdos`` PDOs of the pre-defined
        set (valid, on every SYNC for a TPDO, on arrival for an RPDO, nothing mapped)."""
        self.fill(0x1000, 0, cia402.DEVICE_TYPE_SERVO_402)
        self.fill(0x1005, 0, cia402.SYNC_ID)
        for direction, base in (("tx", 0x180), ("rx", 0x200)):
            for number in range(n_pdos):
                comm = pdo.COMM_INDEX[direction] + number
                if not self.has(comm):
                    continue
                self.fill(comm, 1, base + 0x100 * number + node_id)
                self.fill(comm, 2, 1 if direction == "tx" else 255)
                self.fill(pdo.MAP_INDEX[direction] + number, 0, 0)

    def writable(self, index: int, subindex: int = 0) -> bool:
        return self._find_object(index, subindex).writable

    def store(self, index: int, subindex: int, value) -> None:
        """Set an object's stored value without the SDO write checks (boot values)."""
        obj = self._find_object(index, subindex)
        self.data_store.setdefault(index, {})[subindex] = obj.encode_raw(value)

    def reset_range(self, lo: int, hi: int) -> None:
        """Back to the EDS defaults for indices lo..hi (reset node / reset communication)."""
        for index in [i for i in self.data_store if lo <= i <= hi]:
            del self.data_store[index]
