"""How the emulator's physics clock follows the bus: lockstep (one period per SYNC) or
realtime (CLOCK_MONOTONIC from the first SYNC in OPERATION ENABLED); DESIGN.md "Timing".

The emulator calls a `Timing` at the moments that matter (a SYNC, before a command, a
housekeeping tick); the timing advances the physics through ``emu.advance_one()``.
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim_device.emulator import Emulator

log = logging.getLogger("sim_device")

TICK_S = 0.01  # housekeeping at least this often (heartbeats, timeouts, control requests)
MAX_CATCH_UP_S = 10.0  # realtime: a stall longer than this skips physics time (logged)


class Timing(ABC):
    """How the physics clock follows the bus; the emulator calls these at the right moments."""

    name = ""

    def __init__(self, emu: Emulator):
        self.emu = emu

    def start(self, now: float) -> None:  # noqa: B027
        pass

    @abstractmethod
    def on_sync(self, now: float) -> None:
        """Before the sample of this SYNC is taken."""

    def before_command(self, now: float) -> None:  # noqa: B027
        """Before an RPDO (or an SDO write) changes what the drive applies."""

    def on_tick(self, now: float) -> None:  # noqa: B027
        pass

    def before_sync(self, now: float) -> None:  # noqa: B027
        """Before the drives see this SYNC (and re-arm their SYNC watchdogs)."""


class Lockstep(Timing):
    name = "lockstep"

    def __init__(self, emu: Emulator):
        super().__init__(emu)
        self._sampled = False

    def on_sync(self, now: float) -> None:
        if self._sampled:
            self.emu.advance_one()
        self._sampled = True


class Realtime(Timing):
    """Physics on CLOCK_MONOTONIC from the first SYNC that finds a drive OPERATION ENABLED.

    Until then the links stand still, as if held by their brakes (a CiA 402 drive releases its
    holding brake when it enables): a loaded link cannot run away while the master brings the
    drives up, and physics time 0 is the master's first cycle, as in lockstep.
    """

    name = "realtime"

    def start(self, now: float) -> None:
        self.t0: float | None = None
        self.t0_realtime_ns = 0

    def on_sync(self, now: float) -> None:
        if self.t0 is None:
            if not any(node.powered for node in self.emu.nodes):
                return
            self.t0 = now
            self.t0_realtime_ns = time.time_ns() - round((self.emu.clock() - now) * 1e9)
            log.info("realtime physics started at the first SYNC in OPERATION ENABLED")
        self.catch_up(now)

    def catch_up(self, now: float) -> None:
        """The physics up to ``now``. After a stall of the emulator (a loaded guest does not run
        it for tens of ms) that is several periods at once; a drive whose SYNC watchdog fell
        due inside them stops at that instant, as a powered drive would, not at the end."""
        if self.t0 is None or int((now - self.t0) / self.emu.period_s) <= self.emu.bank.k:
            return  # no period ends before now: nothing to advance
        nodes = self.emu.nodes
        overdue = sorted(
            (due, j)
            for j, node in enumerate(nodes)
            if (due := node.sync_watchdog_due()) is not None and due < now
        )
        for due, j in overdue:
            self._advance_to(due)
            nodes[j].check_sync_watchdog(due)
        self._advance_to(now)

    def _advance_to(self, now: float) -> None:
        emu = self.emu
        due = int((now - self.t0) / emu.period_s)
        n = due - emu.bank.k
        limit = int(MAX_CATCH_UP_S / emu.period_s)
        if n > limit:
            skipped = n - limit
            self.t0 += skipped * emu.period_s
            emu.count("realtime_stall", f"stalled: skipped {skipped} periods of physics")
            n = limit
        for _ in range(n):
            emu.advance_one()

    before_command = catch_up
    before_sync = catch_up
    on_tick = catch_up


TIMINGS = {"lockstep": Lockstep, "realtime": Realtime}
