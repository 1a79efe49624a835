"""What an active fault plan does to the emulator's traffic, between the plan and the bus.

`FaultInjector` (sim_device.faults) decides what is active at cycle k; this applies it:
encoder offsets, silent nodes, drive faults and resets due at a sample, TPDOs dropped,
delayed or cut short, delayed frames sent when due, floods of foreign frames. The emulator
calls in only while a plan is active (or has just stopped being), so a run without faults
pays one attribute test per sample.
"""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
import numpy as np

from dedc_hil.fieldbus.cia402 import NmtCommand
from sim_device.faults import TpdoAction

if TYPE_CHECKING:
    from sim_device.emulator import Emulator
    from sim_device.node import DriveNode

FLOOD_BURST_MAX = 64  # foreign frames per housekeeping pass, so a flood never starves receive


@dataclass
class _Delayed:
    due: float
    seq: int
    node_id: int
    can_id: int
    data: bytes

    def __lt__(self, other: _Delayed) -> bool:
        return (self.due, self.seq) < (other.due, other.seq)


class FaultEffects:
    def __init__(self, emu: Emulator):
        self.emu = emu
        self.faults = emu.faults
        self._delayed: list[_Delayed] = []
        self._seq = itertools.count()
        self._flood_next: dict[int, float] = {}
        self.were_active = self.faults.active

    def apply_silence(self, k: int) -> None:
        active = self.faults.active
        for node in self.emu.nodes:
            node.silent = active and self.faults.silent(node.node_id, k)

    def before_sample(self, k: int, now: float) -> None:
        """Line the bank and the nodes up with the plan at sample k."""
        faults, emu = self.faults, self.emu
        bank = emu.bank
        if faults.active:
            faults.expire(k)
            bank.encoder_offset_counts = faults.encoder_offsets(k, bank.n_links)
            self.apply_silence(k)
            for node_id, spec in faults.events_due(k):
                if spec.kind == "reset":  # reboots by itself: a power glitch, a watchdog
                    emu.by_id[node_id].on_nmt(NmtCommand.RESET_NODE, now)
                else:
                    emu.by_id[node_id].raise_named_fault(spec.fault)
        elif self.were_active:
            bank.encoder_offset_counts = np.zeros(bank.n_links, dtype=np.int64)
            self.apply_silence(k)
        self.were_active = faults.active

    def tpdo(
        self, node: DriveNode, cob_id: int, payload: bytes, k: int, now: float
    ) -> bytes | None:
        """The TPDO (``cob_id``) to send now after the plan's action on it; None if dropped
        or delayed."""
        counters = self.emu.counters
        action, arg = self.faults.tpdo_action(node.node_id, k)
        if action is TpdoAction.DROP:
            counters["tpdo_dropped"] += 1
            return None
        if action is TpdoAction.DELAY:
            window = node.sync_window_s
            if window is not None and arg > window:
                # 0x1007: a synchronous TPDO that cannot go out inside the window is not
                # sent, so a late sample can never pass as the next one's.
                counters["tpdo_outside_window"] += 1
                return None
            counters["tpdo_delayed"] += 1
            item = _Delayed(now + arg, next(self._seq), node.node_id, cob_id, payload)
            heapq.heappush(self._delayed, item)
            self.emu.wake_by(item.due)
            return None
        if action is TpdoAction.WRONG_DLC:
            counters["tpdo_wrong_dlc_sent"] += 1
            payload = (payload + bytes(8))[:arg]
        return payload

    def on_tick(self, k: int) -> None:
        if self.faults.active or self.were_active:
            self.apply_silence(k)  # windows open and close between SYNCs too
            self.were_active = self.faults.active

    def send_due(self, now: float) -> float | None:
        """Send the delayed frames whose time has come; when the next one is due."""
        delayed = self._delayed
        while delayed and delayed[0].due <= now:
            item = heapq.heappop(delayed)
            if not self.emu.by_id[item.node_id].silent:
                self.emu.send_frame(
                    can.Message(arbitration_id=item.can_id, is_extended_id=False, data=item.data)
                )
        return delayed[0].due if delayed else None

    def flood(self, now: float) -> float | None:
        floods = self.faults.floods(self.emu.bank.k)
        active_ids = {f.id for f in floods}
        for fid in [fid for fid in self._flood_next if fid not in active_ids]:
            del self._flood_next[fid]
        wake = None
        for f in floods:
            due = self._flood_next.setdefault(f.id, now)
            gap = 1.0 / f.spec.rate_hz
            sent = 0
            while due <= now and sent < FLOOD_BURST_MAX:
                msg = can.Message(
                    arbitration_id=f.spec.can_id, is_extended_id=False, data=b"\xa5" * 8
                )
                self.emu.send_frame(msg)
                self.emu.counters["flood_sent"] += 1
                due += gap
                sent += 1
            if due < now - 1.0:
                due = now  # cannot keep up: do not build a backlog
            self._flood_next[f.id] = due
            wake = due if wake is None else min(wake, due)
        return wake
