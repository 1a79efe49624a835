"""Cycle clock on fake and real clocks, absolute sleep, throttle, realtime settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dedc_hil.runtime import rt
from dedc_hil.runtime.rt import (
    CycleClock,
    RealtimeSettings,
    Throttle,
    Tick,
    apply_realtime,
    monotonic_ns,
    sleep_until_ns,
)
from tests.unit.helpers import calling_thread_scheduling, realtime_permitted

PERIOD_NS = 1_000_000


class FakeTime:
    """A clock that only moves when slept on (plus whatever 'work' the test adds)."""

    def __init__(self, t_ns: int = 5_000_000_000) -> None:
        self.t_ns = t_ns
        self.wake_delay_ns = 0  # how long after its deadline each sleep returns
        self.sleeps: list[int] = []

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until(self, deadline_ns: int) -> None:
        """As clock_nanosleep(TIMER_ABSTIME): a deadline not ahead returns at once."""
        self.sleeps.append(deadline_ns)
        if deadline_ns > self.t_ns:
            self.t_ns = deadline_ns + self.wake_delay_ns


def _clock(fake: FakeTime) -> CycleClock:
    return CycleClock(PERIOD_NS, fake.t_ns, now_ns=fake.now_ns, sleep_until=fake.sleep_until)


def test_no_overrun_runs_on_the_grid_and_measures_lateness():
    fake = FakeTime()
    start_ns = fake.t_ns
    clock = _clock(fake)
    fake.wake_delay_ns = 20_000
    ticks = [clock.wait_next() for _ in range(3)]
    assert [t.seq for t in ticks] == [0, 1, 2]
    # cycle 0 is due at start, which is "now": its sleep returns at once, not late
    assert ticks[0] == Tick(0, start_ns, start_ns, 0, 0)
    assert ticks[1] == Tick(1, start_ns + PERIOD_NS, start_ns + PERIOD_NS + 20_000, 20_000, 0)
    assert ticks[2].deadline_ns == start_ns + 2 * PERIOD_NS
    assert ticks[2].late_ns == 20_000
    assert fake.sleeps == [start_ns, start_ns + PERIOD_NS, start_ns + 2 * PERIOD_NS]
    assert (clock.overruns, clock.overrun_events) == (0, 0)


def test_work_does_not_shift_the_grid():
    fake = FakeTime()
    start_ns = fake.t_ns
    clock = _clock(fake)
    for seq in range(10):
        tick = clock.wait_next()
        assert tick.deadline_ns == start_ns + seq * PERIOD_NS
        fake.t_ns += 700_000  # the cycle's work: 70 % of the period
    assert clock.overruns == 0


def test_late_by_less_than_a_period_is_not_an_overrun():
    fake = FakeTime()
    clock = _clock(fake)
    clock.wait_next()
    fake.t_ns += PERIOD_NS + 999_999  # work ends 1 ns before the next-but-one deadline
    tick = clock.wait_next()
    assert (tick.seq, tick.skipped, tick.late_ns) == (1, 0, 999_999)
    assert clock.overruns == 0


def test_stall_of_three_and_a_half_periods_skips_three_keeping_phase():
    fake = FakeTime()
    start_ns = fake.t_ns
    clock = _clock(fake)
    assert clock.wait_next().seq == 0
    fake.wake_delay_ns = 3 * PERIOD_NS + PERIOD_NS // 2  # the sleep for cycle 1 wakes 3.5 late
    tick = clock.wait_next()
    assert tick.skipped == 3  # cycles 1, 2, 3 dropped
    assert tick.seq == 4
    assert tick.deadline_ns == start_ns + 4 * PERIOD_NS  # on the grid
    assert tick.late_ns == PERIOD_NS // 2
    assert (clock.overruns, clock.overrun_events) == (3, 1)

    fake.wake_delay_ns = 0
    after = [clock.wait_next() for _ in range(3)]
    assert [t.seq for t in after] == [5, 6, 7]
    assert all(t.deadline_ns == start_ns + t.seq * PERIOD_NS for t in after)
    assert all(t.skipped == 0 and t.late_ns == 0 for t in after)

    fake.t_ns += 2 * PERIOD_NS  # a long cycle: its work overruns two deadlines
    tick = clock.wait_next()
    assert (tick.seq, tick.skipped, tick.late_ns) == (9, 1, 0)
    assert (clock.overruns, clock.overrun_events) == (4, 2)


def test_default_start_is_now_and_period_must_be_positive():
    fake = FakeTime()
    clock = CycleClock(PERIOD_NS, now_ns=fake.now_ns, sleep_until=fake.sleep_until)
    assert clock.start_ns == fake.t_ns
    assert clock.next_deadline_ns == fake.t_ns
    with pytest.raises(ValueError):
        CycleClock(0)


def test_sleep_until_ns_returns_at_or_after_the_deadline():
    for delay_ns in (0, 50_000, 1_000_000, 5_000_000):
        deadline_ns = monotonic_ns() + delay_ns
        sleep_until_ns(deadline_ns)
        assert time.monotonic_ns() >= deadline_ns
    sleep_until_ns(monotonic_ns() - 10**9)  # a deadline in the past returns at once
    sleep_until_ns(0)


def test_sleep_until_ns_uses_libc_here():
    assert rt._LIBC is not None  # Linux with glibc: the absolute-deadline path is the one tested


def test_fallback_sleep_also_reaches_the_deadline():
    deadline_ns = monotonic_ns() + 2_000_000
    rt._sleep_until_fallback(deadline_ns)
    assert monotonic_ns() >= deadline_ns


def _percentile(sorted_values: list[int], fraction: float) -> int:
    return sorted_values[min(len(sorted_values) - 1, int(fraction * len(sorted_values)))]


def test_real_clock_1khz_stays_on_the_grid():
    clock = CycleClock(PERIOD_NS, monotonic_ns() + PERIOD_NS)
    ticks = [clock.wait_next() for _ in range(200)]
    assert all(t.deadline_ns == clock.start_ns + t.seq * PERIOD_NS for t in ticks)
    assert all(t.woke_ns >= t.deadline_ns for t in ticks)
    assert ticks[-1].seq == 199 + clock.overruns
    assert [t.seq for t in ticks] == sorted({t.seq for t in ticks})
    late_us = sorted(t.late_ns // 1000 for t in ticks)
    print(
        f"\n1 kHz x 200 on the real clock: late p50 {_percentile(late_us, 0.5)} us, "
        f"p99 {_percentile(late_us, 0.99)} us, max {late_us[-1]} us; "
        f"{clock.overruns} cycles skipped in {clock.overrun_events} overruns"
    )


def test_throttle_lets_one_through_per_interval_and_counts_the_rest():
    now = [10.0]
    throttle = Throttle(1.0, now_s=lambda: now[0])
    assert throttle.allow() == (True, 0)
    now[0] = 10.25
    assert throttle.allow() == (False, 1)
    now[0] = 10.5
    assert throttle.allow() == (False, 2)
    assert throttle.allow() == (False, 3)
    now[0] = 11.0
    assert throttle.allow() == (True, 3)
    now[0] = 11.5
    assert throttle.allow() == (False, 1)
    now[0] = 20.0
    assert throttle.allow() == (True, 1)
    now[0] = 21.0
    assert throttle.allow() == (True, 0)


def test_apply_realtime_with_nothing_asked_does_nothing():
    policy = os.sched_getscheduler(0)
    affinity = os.sched_getaffinity(0)
    assert apply_realtime(RealtimeSettings()) == []
    assert os.sched_getscheduler(0) == policy
    assert os.sched_getaffinity(0) == affinity


@pytest.mark.parametrize("cpus", [(9999,), (), (-1,)])
def test_impossible_cpu_set_is_a_warning_not_an_exception(cpus):
    affinity = os.sched_getaffinity(0)
    warnings = apply_realtime(RealtimeSettings(cpus=cpus))
    assert len(warnings) == 1
    assert "CPU affinity" in warnings[0] and "not applied" in warnings[0]
    assert os.sched_getaffinity(0) == affinity


def test_out_of_range_priority_is_a_warning_not_an_exception():
    policy = os.sched_getscheduler(0)
    warnings = apply_realtime(RealtimeSettings(priority=1000))
    assert len(warnings) == 1
    assert "priority 1000 not applied" in warnings[0] and "1..99" in warnings[0]
    assert os.sched_getscheduler(0) == policy


_CHILD = """
import json, os, sys
from dedc_hil.runtime.rt import RealtimeSettings, apply_realtime
warnings = apply_realtime(RealtimeSettings(priority=1, lock_memory=True, cpus=(0,)))
locked_kb = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmLck:")][0]
print(json.dumps({"warnings": warnings, "fifo": os.sched_getscheduler(0) == os.SCHED_FIFO,
                  "locked_kb": locked_kb, "cpus": sorted(os.sched_getaffinity(0))}))
"""


def test_apply_realtime_for_real_in_a_child_process():
    """Done in a child so the test runner itself never becomes SCHED_FIFO or memory-locked;
    what is permitted depends on the machine (asked of the kernel directly, helpers'
    `realtime_permitted`): each knob is applied where permitted and warned about where not."""
    done = subprocess.run(
        [sys.executable, "-c", _CHILD],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    result = json.loads(done.stdout)
    warnings = result["warnings"]
    permitted = realtime_permitted()
    applied = {
        "fifo": result["fifo"],
        "mlockall": result["locked_kb"] > 0,
        "affinity": result["cpus"] == [0],
    }
    warned = {
        "fifo": any("SCHED_FIFO" in w for w in warnings),
        "mlockall": any("mlockall" in w for w in warnings),
        "affinity": any("CPU affinity" in w for w in warnings),
    }
    for knob, ok in permitted.items():
        assert (applied[knob], warned[knob]) == (ok, not ok), (knob, permitted, result)
    print(f"\nrealtime in a child: {result}; permitted: {permitted}")


def test_timer_slack_is_applied_to_the_calling_thread():
    import threading

    seen = {}

    def worker():
        seen["warnings"] = rt.apply_realtime(rt.RealtimeSettings(timer_slack_ns=1000))
        seen["slack"] = calling_thread_scheduling()["slack_ns"]

    thread = threading.Thread(target=worker)  # a thread of its own: pytest's keeps its slack
    thread.start()
    thread.join()
    assert seen["warnings"] == []
    assert seen["slack"] == 1000


def test_interpreter_for_cycling_tunes_and_restores_the_interpreter():
    import gc

    before = sys.getswitchinterval()
    assert gc.get_freeze_count() == 0
    made_before = [[k] for k in range(100)]  # lists are tracked by the collector
    with rt.interpreter_for_cycling(switch_interval_s=200e-6):
        assert sys.getswitchinterval() == pytest.approx(200e-6)
        assert gc.get_freeze_count() >= len(made_before)  # the start-up heap is frozen
    assert sys.getswitchinterval() == before
    assert gc.get_freeze_count() == 0
    with rt.interpreter_for_cycling():  # by default CPython's interval stays
        assert sys.getswitchinterval() == before
    with pytest.raises(ZeroDivisionError), rt.interpreter_for_cycling(switch_interval_s=1e-4):
        1 / 0  # noqa: B018 - a loop that raises still gets its interpreter back
    assert sys.getswitchinterval() == before and gc.get_freeze_count() == 0
