"""The control requests of the emulator (control socket, signals, tests): the ops and their
replies, run on the emulator's own thread between frames (sim_device.control only carries
them). A bad request gets ``{"ok": false, "error": ...}`` and changes nothing."""

from __future__ import annotations

import threading
from collections import deque
from typing import TYPE_CHECKING

from dedc_hil.config import ConfigError, from_mapping
from dedc_hil.fieldbus.cia402 import NmtState
from sim_device.config import FaultSpec

if TYPE_CHECKING:
    from sim_device.emulator import Emulator


class ControlRequests:
    def __init__(self, emu: Emulator):
        self.emu = emu
        self._queue: deque = deque()

    def submit(self, request: dict, timeout_s: float = 5.0) -> dict:
        """Run a control request on the emulator thread and wait for the reply."""
        emu = self.emu
        if not emu.running:
            return self.handle(request)
        if threading.get_ident() == emu.loop_thread_id:
            return self.handle(request)
        done = threading.Event()
        holder: dict = {}
        self._queue.append((request, done, holder))
        if not done.wait(timeout_s):
            return {"ok": False, "error": "emulator did not answer in time"}
        return holder["reply"]

    def submit_nowait(self, request: dict) -> None:
        """From a signal handler: queue and return."""
        self._queue.append((request, None, None))

    def serve_pending(self) -> None:
        while self._queue:
            request, done, holder = self._queue.popleft()
            reply = self.handle(request)
            if holder is not None:
                holder["reply"] = reply
            if done is not None:
                done.set()

    def fail_pending(self) -> None:
        while self._queue:
            _, done, holder = self._queue.popleft()
            if holder is not None:
                holder["reply"] = {"ok": False, "error": "emulator stopped"}
            if done is not None:
                done.set()

    def handle(self, request: dict) -> dict:
        emu = self.emu
        op = request.get("op")
        try:
            if op == "inject":
                spec = from_mapping(FaultSpec, request.get("fault"), "fault")
                fault = emu.faults.add(spec, now_cycle=emu.bank.k)
                return {"ok": True, "id": fault.id, "from_cycle": fault.start}
            if op == "inject_many":  # SIGUSR1: the config's specs, already validated
                ids = []
                for spec in request.get("faults", ()):
                    if not isinstance(spec, FaultSpec):
                        spec = from_mapping(FaultSpec, spec, "fault")
                    ids.append(emu.faults.add(spec, now_cycle=emu.bank.k).id)
                return {"ok": True, "ids": ids}
            if op == "clear":
                return {"ok": True, "removed": emu.faults.clear(request.get("id"))}
            if op == "list":
                return {"ok": True, "faults": emu.faults.listing()}
            if op == "status":
                return {"ok": True, **status(emu)}
            if op == "stop":
                emu.request_stop()
                return {"ok": True}
        except (ConfigError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": False, "error": f"unknown op {op!r} (inject, clear, list, status, stop)"}


def status(emu: Emulator) -> dict:
    """The reply to ``status``: physics cycle, SYNCs, each node's state, the counters."""
    return {
        "mode": emu.mode,
        "k": emu.bank.k,
        "syncs": emu.sync_count,
        "nodes": {
            str(n.node_id): {
                "nmt": NmtState(n.nmt).name,
                "state": n.state.value,
                "statusword": n.statusword,
                "error_code": int(n.error_code),
                "applied_per_mille": n.applied_per_mille(),
                "silent": n.silent,
            }
            for n in emu.nodes
        },
        "counters": dict(emu.counters),
        "kernel_filter": emu.frames_in.kernel_filter,  # None: every frame reaches the loop
    }
