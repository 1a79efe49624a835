"""The emulator's receive side: every frame dispatched by COB-ID from one table, the table
mirrored into the socket's acceptance filter, and the SYNC, NMT and master heartbeat frames
decoded by `dedc_hil.fieldbus.cia402` (a frame that does not decode is counted, not served).

The table is rebuilt when a node changes what it listens to (a PDO or the SYNC COB-ID
rewritten by SDO, a reset): `changed()` marks it, the next frame rebuilds it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import can

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import FrameError
from sim_device.receiver import is_socketcan
from sim_device.timing import Lockstep

if TYPE_CHECKING:
    from sim_device.emulator import Emulator
    from sim_device.node import DriveNode

log = logging.getLogger("sim_device")

Handler = Callable[[can.Message, float], None]


class FramesIn:
    def __init__(self, emu: Emulator):
        self.emu = emu
        self.kernel_filter: list[int] | None = None  # ids let through the socket's filter
        self._sync_counter: int | None = None
        self._sync_overflow = cia402.SYNC_COUNTER_MAX
        self._dispatch: dict[int, Handler] = {}
        self._dirty = True

    def changed(self) -> None:
        self._dirty = True

    def on_message(self, msg: can.Message, now: float) -> None:
        count = self.emu.count
        if msg.is_error_frame:
            count("error_frame", "CAN error frame received")
            return
        if msg.is_remote_frame:
            count("remote_frame", f"remote frame {msg.arbitration_id:#x} (not served)")
            return
        if msg.is_extended_id:
            count("extended_id", f"29-bit frame {msg.arbitration_id:#x}")
            return
        if self._dirty:
            self.rebuild()
        handler = self._dispatch.get(msg.arbitration_id)
        if handler is None:
            count("unknown_id", f"frame with unknown id {msg.arbitration_id:#05x}")
            return
        handler(msg, now)

    def rebuild(self) -> None:
        emu = self.emu
        table: dict[int, Handler] = {cia402.NMT_ID: self._on_nmt}
        for node in emu.nodes:
            table[node.sync_cob_id] = self._on_sync
            table[cia402.sdo_rx_id(node.node_id)] = self._sdo_handler(node)
            for i, rpdo in enumerate(node.rpdos):
                if rpdo.valid:
                    table[rpdo.cob_id] = self._rpdo_handler(node, i)
            if node.master_id and node.master_id not in emu.by_id:
                table[cia402.heartbeat_id(node.master_id)] = self._on_master_heartbeat
        self._dispatch = table
        self._dirty = False
        self._filter_in_kernel(table)
        self._sync_overflow = emu.nodes[0].sync_overflow  # 0x1019: where the counter wraps

    def _filter_in_kernel(self, ids) -> None:
        """Let only the frames of the dispatch table through the socket, like the acceptance
        filter of a real drive's CAN controller: a babbling node at full rate then costs the
        kernel, not this Python loop (which would fall behind and fault on the SYNC timeout).
        Error frames have their own filter and still arrive. Elsewhere (the virtual bus) the
        table lookup is the filter, and foreign frames are counted."""
        bus = self.emu.bus
        if not is_socketcan(bus):  # CAN_RAW_FILTER
            return
        wanted = sorted(ids)
        if wanted == self.kernel_filter:
            return
        bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in wanted])
        self.kernel_filter = wanted
        log.debug("kernel receive filter: %s", ", ".join(f"{i:#05x}" for i in wanted))

    def _on_nmt(self, msg: can.Message, now: float) -> None:
        emu = self.emu
        try:
            command, target = cia402.decode_nmt(msg.data)
        except FrameError:
            emu.count("nmt_wrong_dlc", f"NMT frame of {len(msg.data)} bytes")
            return
        if target == 0:
            for node in emu.nodes:
                node.on_nmt(command, now)
            return
        node = emu.by_id.get(target)
        if node is None:
            emu.count("nmt_other_node", f"NMT for node {target} (not emulated here)", warn=False)
            return
        node.on_nmt(command, now)

    def _sdo_handler(self, node: DriveNode) -> Handler:
        timing = self.emu.timing

        def on_sdo(msg: can.Message, now: float) -> None:
            timing.before_command(now)
            node.on_sdo(bytes(msg.data), msg.timestamp)

        return on_sdo

    def _rpdo_handler(self, node: DriveNode, i: int) -> Handler:
        timing = self.emu.timing
        if isinstance(timing, Lockstep):  # nothing to do before a command in lockstep
            return lambda msg, now: node.on_rpdo(msg.data, now, i)
        before = timing.before_command

        def on_rpdo(msg: can.Message, now: float) -> None:
            before(now)
            node.on_rpdo(msg.data, now, i)

        return on_rpdo

    def _on_master_heartbeat(self, msg: can.Message, now: float) -> None:
        emu = self.emu
        try:
            cia402.decode_heartbeat(msg.data)
        except FrameError:
            emu.count("heartbeat_wrong_dlc", f"master heartbeat of {len(msg.data)} bytes")
            return
        source = msg.arbitration_id - cia402.HEARTBEAT_BASE
        for node in emu.nodes:
            if node.master_id == source:
                node.on_master_heartbeat(now)

    def _on_sync(self, msg: can.Message, now: float) -> None:
        emu = self.emu
        data = msg.data
        if len(data) > 1:
            emu.count("sync_wrong_dlc", f"SYNC of {len(data)} bytes (not processed)")
            for node in emu.nodes:
                node.on_sync_length_error(len(data))
            return
        try:
            counter = cia402.decode_sync(data)
        except FrameError:
            emu.count("sync_bad_counter", f"SYNC counter {data[0]} outside 1..240")
            return
        if counter is not None:
            last = self._sync_counter
            if last is not None and counter != cia402.next_sync_counter(last, self._sync_overflow):
                emu.count("sync_counter_jump", f"SYNC counter {last} -> {counter}")
            self._sync_counter = counter
        emu.on_sync(now)
