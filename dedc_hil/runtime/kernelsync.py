"""Realtime cycles timed by the kernel: the SYNC is a SocketCAN broadcast manager task and the
loop is woken by the SYNC frames themselves (`cycle.sync: kernel`).

Why: with the Python timer every stall of the interpreter (the GIL held by another thread, a
garbage collection, a page fault) delays the SYNC, and the drives see that as jitter. The BCM's
hrtimer sends the SYNC whatever the process does; the loop reads each SYNC (its own, looped
back to the daemon's raw socket, which accepts 0x080 in this mode) with its kernel receive
time, and the cycle's timing is taken from that: lateness = now - the SYNC's receive time,
the cycle number from the SYNC times (a SYNC the loop never serviced is a skipped cycle,
counted as an overrun as with the Python timer).

Safety budget: the task is armed for ``count`` SYNCs (BCM count mode, ival1 = period,
ival2 = 0) and re-armed every count/4 periods while the loop cycles (one syscall), when a SYNC
opens a cycle. A loop that stops servicing the bus therefore leaves at most ``count`` SYNCs
it never serviced, ``count + 1`` after its last commands when it stops inside a cycle (21 ms
at 1 kHz by default, 210 ms at 100 Hz); the drives' own watchdogs (dedc-sim: a fault
after 10 SYNCs without an RPDO, 0.5 s SYNC timeout; the master heartbeat consumer, 150 ms by
default, which the kernel's heartbeat task keeps fed while the process lives) stop them in any
case. The task is deleted (TX_DELETE) on every way out of the loop and with the bus
(python-can stops a bus's periodic tasks at shutdown); a dead process closes its BCM socket,
which ends the task too.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import can

from dedc_hil.fieldbus.bus import SYNC_FRAME, FieldBus
from dedc_hil.fieldbus.rawcan import KernelSync
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO

log = logging.getLogger("dedc_hil.daemon")


class KernelSyncClock:
    """`rt.CycleClock`'s interface (``wait_next`` -> `rt.Tick`) over BCM-sent SYNC frames."""

    def __init__(
        self,
        bus: FieldBus,
        io: CyclicIO,
        period_ns: int,
        count: int,
        *,
        now_ns: Callable[[], int] = rt.monotonic_ns,
        wall_ns: Callable[[], int] = time.time_ns,
        sleep_until: Callable[[int], None] = rt.sleep_until_ns,  # the pacer's, while bus off
    ) -> None:
        self.bus = bus
        self.io = io
        self.period_ns = period_ns
        self.count = count
        self._now_ns = now_ns
        self._wall_ns = wall_ns
        self._sleep_until = sleep_until
        self._task: KernelSync | None = None
        self._on: can.BusABC | None = None
        self._pacer: rt.CycleClock | None = None  # while the bus is off: no SYNC to wait for
        self._last_wall_ns: int | None = None  # the last serviced SYNC's receive time
        self._last_mono_ns = 0
        self._seq = -1
        self._armed_seq = 0  # the cycle number at the last (re-)arm
        self.restarts = 0  # the task found lapsed (a stall > count periods) and restarted

    def start(self) -> None:
        """Arm the task on the bus's current python-can bus (again after a reopen)."""
        self.stop()
        self._task = KernelSync(self.bus.raw, SYNC_FRAME, self.period_ns / 1e9, self.count)
        self._on = self.bus.raw
        self._armed_seq = self._seq

    def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.stop()

    @property
    def running(self) -> bool:
        return self._task is not None

    def wait_next(self) -> rt.Tick:
        while True:
            if not self.bus.active:  # recovery paces itself on the Python timer meanwhile
                self.stop()
                if self._pacer is None:
                    self._pacer = rt.CycleClock(
                        self.period_ns, now_ns=self._now_ns, sleep_until=self._sleep_until
                    )
                return self._pacer.wait_next()
            self._pacer = None
            if self._task is None or self.bus.raw is not self._on:
                self.start()
            # Due one period after the last; three more and the task has lapsed (or was never
            # seen: a first SYNC gets the whole count).
            wait_ns = (3 if self._last_wall_ns is not None else self.count) * self.period_ns
            if self._last_wall_ns is None:
                self._last_mono_ns = self._now_ns()
            deadline_s = (self._last_mono_ns + self.period_ns + wait_ns) / 1e9
            sync_wall_ns = self.io.wait_sync(deadline_s)
            if sync_wall_ns is not None:
                return self._tick(sync_wall_ns)
            if not self.bus.active:
                continue
            self.restarts += 1
            log.warning(
                "kernel SYNC: none for %d periods (the loop stalled longer than the task's %d "
                "SYNCs, or the kernel did not send): task restarted",
                round((self._now_ns() - self._last_mono_ns) / self.period_ns),
                self.count,
            )
            self.start()
            self._last_mono_ns = self._now_ns()

    def _tick(self, sync_wall_ns: int) -> rt.Tick:
        now_ns = self._now_ns()
        wall_ns = self._wall_ns()
        if wall_ns - sync_wall_ns >= self.period_ns:
            # Behind by a period or more (the loop stalled; the SYNCs and their TPDOs queued
            # up): running that backlog would only send late commands. Skip to the latest.
            sync_wall_ns = self.io.catch_up()
        late_ns = max(0, wall_ns - sync_wall_ns)
        sync_mono_ns = now_ns - late_ns
        if self._last_wall_ns is None:
            n = 1
        else:
            n = max(1, round((sync_wall_ns - self._last_wall_ns) / self.period_ns))
        self._seq += n
        self._last_wall_ns = sync_wall_ns
        self._last_mono_ns = sync_mono_ns
        # Re-armed by SYNC periods gone, not cycles serviced: skipped cycles used up the count
        # too. Every quarter of it, so a stall of up to 3/4 of the count does not lapse it.
        if self._seq - self._armed_seq >= max(1, self.count // 4):
            self._armed_seq = self._seq
            try:
                self._task.rearm()
            except OSError as exc:
                self.bus.mark_bus_off(f"kernel SYNC re-arm failed: {exc}")
        return rt.Tick(self._seq, sync_mono_ns, now_ns, late_ns, n - 1, sync_wall_ns)
