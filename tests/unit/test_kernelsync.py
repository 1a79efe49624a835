"""KernelSyncClock's bookkeeping with a fake BCM task and fake SYNC frames: cycle numbers from
the SYNC times, a backlog skipped to its latest SYNC, the count re-armed by periods gone (not
cycles serviced), a lapsed task restarted, the task stopped when the bus goes off."""

from __future__ import annotations

import pytest

from dedc_hil.runtime import kernelsync
from dedc_hil.runtime.kernelsync import KernelSyncClock

PERIOD_NS = 1_000_000


class FakeTask:
    made: list[FakeTask] = []

    def __init__(self, raw, msg, period_s, count):
        self.count = count
        self.rearms = 0
        self.stopped = False
        FakeTask.made.append(self)

    def rearm(self):
        self.rearms += 1

    def stop(self):
        self.stopped = True


class FakeBus:
    def __init__(self):
        self.raw = object()
        self.active = True


class FakeIO:
    """wait_sync hands out queued SYNC times; catch_up takes the rest of the queue."""

    def __init__(self):
        self.queue: list[int] = []

    def wait_sync(self, deadline_s):
        return self.queue.pop(0) if self.queue else None

    def catch_up(self):
        latest = self.queue[-1] if self.queue else None
        self.queue.clear()
        return latest


@pytest.fixture
def clock(monkeypatch):
    FakeTask.made = []
    monkeypatch.setattr(kernelsync, "KernelSync", FakeTask)
    now = {"mono": 0, "wall": 10**18, "slept_to": []}
    io = FakeIO()

    def sleep_until(deadline_ns):
        now["slept_to"].append(deadline_ns)
        now["mono"] = max(now["mono"], deadline_ns)

    c = KernelSyncClock(
        FakeBus(),
        io,
        PERIOD_NS,
        8,
        now_ns=lambda: now["mono"],
        wall_ns=lambda: now["wall"],
        sleep_until=sleep_until,
    )
    return c, io, now


def _sync_at(io, now, k, late_ns=100_000):
    """SYNC k sent at wall 1e18 + k periods, read late_ns after."""
    io.queue.append(10**18 + k * PERIOD_NS)
    now["wall"] = 10**18 + k * PERIOD_NS + late_ns
    now["mono"] = k * PERIOD_NS + late_ns


def test_cycle_numbers_and_lateness_from_the_sync_times(clock):
    c, io, now = clock
    ticks = []
    for k in (0, 1, 2, 4):  # SYNC 3 never read: the kernel's timer lost it (counted)
        _sync_at(io, now, k)
        ticks.append(c.wait_next())
    assert [t.seq for t in ticks] == [0, 1, 2, 4]
    assert [t.skipped for t in ticks] == [0, 0, 0, 1]
    assert all(t.late_ns == 100_000 for t in ticks)
    assert ticks[-1].sync_wall_ns == 10**18 + 4 * PERIOD_NS
    assert ticks[-1].deadline_ns == 4 * PERIOD_NS  # the SYNC on the monotonic clock


def test_a_backlog_is_skipped_to_its_latest_sync(clock):
    c, io, now = clock
    _sync_at(io, now, 0)
    c.wait_next()
    io.queue += [10**18 + k * PERIOD_NS for k in (1, 2, 3)]  # a stall: three queued
    now["wall"] = 10**18 + 3 * PERIOD_NS + 50_000
    now["mono"] = 3 * PERIOD_NS + 50_000
    t = c.wait_next()
    assert (t.seq, t.skipped, t.late_ns) == (3, 2, 50_000)
    assert io.queue == []


def test_rearmed_by_periods_gone_and_restarted_when_lapsed(clock):
    c, io, now = clock
    for k in range(0, 9, 3):  # every third SYNC serviced: 2 of 3 skipped
        _sync_at(io, now, k)
        c.wait_next()
    task = FakeTask.made[-1]
    # count 8: re-armed once 2 periods are gone: at seq 3 and 6 (by cycles serviced: once)
    assert task.rearms == 2
    # Nothing comes (the task lapsed): restarted, then its SYNC is taken.
    io.queue.clear()
    calls = {"n": 0}

    def wait_sync(deadline_s):
        calls["n"] += 1
        if calls["n"] == 1:
            return None
        return 10**18 + 20 * PERIOD_NS

    io.wait_sync = wait_sync
    now["wall"] = 10**18 + 20 * PERIOD_NS + 10_000
    t = c.wait_next()
    assert c.restarts == 1 and task.stopped and FakeTask.made[-1] is not task
    assert (t.seq, t.skipped) == (20, 13)


def test_the_task_stops_while_the_bus_is_off(clock):
    c, io, now = clock
    _sync_at(io, now, 0)
    c.wait_next()
    task = FakeTask.made[-1]
    c.bus.active = False
    c.bus.raw = None
    now["mono"] += PERIOD_NS
    c._pacer = None
    # paced by the Python timer meanwhile: its first cycle due at once, then one a period
    start_ns = now["mono"]
    ticks = [c.wait_next() for _ in range(3)]
    assert task.stopped and not c.running
    assert [t.deadline_ns - start_ns for t in ticks] == [0, PERIOD_NS, 2 * PERIOD_NS]
    assert now["slept_to"][-3:] == [t.deadline_ns for t in ticks]
    assert [t.skipped for t in ticks] == [0, 0, 0]
