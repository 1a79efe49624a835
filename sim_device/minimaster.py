"""A minimal lockstep CANopen master over raw python-can, for tests and tools/bench/sim.py.

Not the daemon: it knows the pre-defined connection set and the codecs of
`dedc_hil.fieldbus.cia402`, nothing else. One cycle is SYNC, wait for every node's TPDO1,
send every node's RPDO1, which is the lockstep exchange of DESIGN.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import can

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import NmtCommand, State402


class MasterTimeout(RuntimeError):
    """Not every TPDO of a cycle arrived in time."""


@dataclass
class Sample:
    statusword: int
    position: int
    torque: int

    @property
    def state(self) -> State402 | None:
        return cia402.state_from_statusword(self.statusword)


@dataclass
class MiniMaster:
    bus: can.BusABC
    node_ids: tuple[int, ...] = (1, 2, 3)
    timeout_s: float = 1.0
    sync_counter: bool = False
    emcy: list[tuple[int, int, int, bytes]] = field(default_factory=list)  # node, code, reg, vendor
    heartbeats: list[tuple[int, int]] = field(default_factory=list)  # node, state
    other: list[can.Message] = field(default_factory=list)
    keep_other: bool = False

    def __post_init__(self) -> None:
        self._tpdo_ids = {cia402.tpdo1_id(n): n for n in self.node_ids}
        self._emcy_ids = {cia402.emcy_id(n): n for n in self.node_ids}
        self._hb_ids = {cia402.heartbeat_id(n): n for n in self.node_ids}
        self._sync = can.Message(arbitration_id=cia402.SYNC_ID, is_extended_id=False, data=b"")
        self._rpdo = {
            n: can.Message(arbitration_id=cia402.rpdo1_id(n), is_extended_id=False, data=bytes(4))
            for n in self.node_ids
        }
        self._counter = 0
        self.cycles = 0

    # -- frames -----------------------------------------------------------------------------

    def nmt(self, command: int, node: int = 0) -> None:
        data = cia402.encode_nmt(command, node)
        self.bus.send(can.Message(arbitration_id=cia402.NMT_ID, is_extended_id=False, data=data))

    def sync(self) -> None:
        if self.sync_counter:
            self._counter = cia402.next_sync_counter(self._counter)
            self._sync.data = bytes((self._counter,))
            self._sync.dlc = 1
        self.bus.send(self._sync)

    def rpdo(self, node: int, controlword: int, target_torque: int) -> None:
        msg = self._rpdo[node]
        msg.data = cia402.RPDO1_STRUCT.pack(controlword, target_torque)
        self.bus.send(msg)

    def collect(self, timeout_s: float | None = None) -> dict[int, Sample]:
        """Receive until every node's TPDO1 of this cycle is in; notes EMCY and heartbeats."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        samples: dict[int, Sample] = {}
        want = len(self.node_ids)
        while len(samples) < want:
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(set(self.node_ids) - set(samples))
                raise MasterTimeout(f"no TPDO1 from nodes {missing}")
            msg = self.bus.recv(left)
            if msg is None:
                continue
            self._note(msg, samples)
        return samples

    def _note(self, msg: can.Message, samples: dict[int, Sample]) -> None:
        cob = msg.arbitration_id
        node = self._tpdo_ids.get(cob)
        if node is not None and len(msg.data) == cia402.TPDO1_LEN:
            samples[node] = Sample(*cia402.TPDO1_STRUCT.unpack(msg.data))
            return
        node = self._emcy_ids.get(cob)
        if node is not None and len(msg.data) == 8:
            self.emcy.append((node, *cia402.decode_emcy(bytes(msg.data))))
            return
        node = self._hb_ids.get(cob)
        if node is not None and len(msg.data) == 1:
            self.heartbeats.append((node, msg.data[0]))
            return
        if self.keep_other:
            self.other.append(msg)

    def drain(self, duration_s: float = 0.0) -> None:
        """Read (and note) whatever arrives for a while."""
        end = time.monotonic() + duration_s
        scratch: dict[int, Sample] = {}
        while True:
            msg = self.bus.recv(max(0.0, end - time.monotonic()))
            if msg is None:
                return
            self._note(msg, scratch)

    def sdo_download(self, node: int, index: int, subindex: int, value: int, size: int) -> None:
        """Expedited SDO write of a ``size``-byte little-endian integer; raises on an abort."""
        command = 0x23 | (4 - size) << 2  # initiate download, expedited, size indicated
        body = value.to_bytes(size, "little", signed=value < 0).ljust(4, b"\x00")
        request = bytes((command,)) + index.to_bytes(2, "little") + bytes((subindex,)) + body
        self.bus.send(
            can.Message(arbitration_id=cia402.sdo_rx_id(node), is_extended_id=False, data=request)
        )
        deadline = time.monotonic() + self.timeout_s
        scratch: dict[int, Sample] = {}
        while time.monotonic() < deadline:
            msg = self.bus.recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                break
            if msg.arbitration_id != cia402.sdo_tx_id(node):
                self._note(msg, scratch)
                continue
            if msg.data[0] == 0x60:
                return
            code = int.from_bytes(msg.data[4:8], "little")
            raise RuntimeError(
                f"SDO write {index:#06x}:{subindex} to node {node}: abort {code:#010x}"
            )
        raise MasterTimeout(f"no SDO answer from node {node}")

    # -- cycles -----------------------------------------------------------------------------

    def cycle(self, commands: dict[int, tuple[int, int]] | None = None) -> dict[int, Sample]:
        """SYNC, the TPDOs of this sample, then the RPDOs that count for this period."""
        self.sync()
        samples = self.collect()
        for node, (cw, torque) in (commands or {}).items():
            self.rpdo(node, cw, torque)
        self.cycles += 1
        return samples

    def start_and_enable(self, max_cycles: int = 20) -> dict[int, Sample]:
        """Mode CST by SDO, NMT start all, then walk every drive to OPERATION ENABLED with target 0.

        Each cycle decides the controlwords from this cycle's TPDOs; it returns after the
        cycle whose TPDOs all show OPERATION ENABLED (its RPDOs, 0x0F and 0, are sent).
        """
        for node in self.node_ids:
            self.sdo_download(node, 0x6060, 0, int(cia402.OpMode.CYCLIC_SYNC_TORQUE), 1)
        self.nmt(NmtCommand.START)
        controlwords = {n: 0 for n in self.node_ids}
        for _ in range(max_cycles):
            self.sync()
            samples = self.collect()
            done = True
            for node, sample in samples.items():
                state = sample.state
                cw = cia402.next_controlword(state, State402.OPERATION_ENABLED)
                if state is State402.FAULT and controlwords[node] & 0x80:
                    cw = 0x00  # release bit 7 so the next reset is an edge
                if state is not State402.OPERATION_ENABLED:
                    done = False
                controlwords[node] = cw if cw is not None else controlwords[node]
                if state is State402.OPERATION_ENABLED:
                    controlwords[node] = int(cia402.Controlword.ENABLE_OPERATION)
            for node in self.node_ids:
                self.rpdo(node, controlwords[node], 0)
            self.cycles += 1
            if done:
                return samples
        raise MasterTimeout(f"drives not enabled after {max_cycles} cycles: {samples}")
