"""Cycle timing on CLOCK_MONOTONIC, the realtime knobs (SCHED_FIFO, mlockall, affinity) and the
interpreter's (a frozen start-up heap) while a realtime loop runs.

Why absolute deadlines: sleeping "one period" after each cycle adds the cycle's own run time
and the wake-up latency to every period, so the SYNC grid drifts. Sleeping to
``start + seq * period`` keeps the grid; lateness is measured, and overruns are counted and
reported (ros2_control style), never hidden.

Why ctypes for clock_nanosleep: ``time.sleep`` takes a relative duration, so a signal that
interrupts it loses the absolute deadline. ctypes releases the GIL during the call, so the
recorder thread keeps running while the control thread sleeps.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from dedc_hil.threads import helper_thread, reset_calling_thread

__all__ = ["helper_thread", "reset_calling_thread"]  # for the runtime's own helper threads

_NS_PER_S = 1_000_000_000
_TIMER_ABSTIME = 1


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC in ns, named explicitly: the same clock ``sleep_until_ns`` sleeps on."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class _Timespec(ctypes.Structure):
    # time_t and long are both C long on the 64-bit Linux targets (x86_64, aarch64).
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.clock_nanosleep.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.POINTER(_Timespec),
            ctypes.POINTER(_Timespec),
        ]
        libc.clock_nanosleep.restype = ctypes.c_int
        libc.mlockall.argtypes = [ctypes.c_int]
        libc.mlockall.restype = ctypes.c_int
        libc.munlockall.argtypes = []
        libc.munlockall.restype = ctypes.c_int
    except (OSError, AttributeError):
        return None
    return libc


_LIBC = _load_libc()


def _sleep_until_fallback(deadline_ns: int) -> None:
    """Relative sleeps of the remainder until the deadline has passed (no libc)."""
    while (remaining_ns := deadline_ns - monotonic_ns()) > 0:
        time.sleep(remaining_ns / _NS_PER_S)


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until CLOCK_MONOTONIC reaches ``deadline_ns`` (absolute).

    EINTR (a signal, e.g. SIGTERM being handled) retries to the same absolute deadline, so a
    signal never shifts the grid; the Python handler itself runs between the retries.
    """
    # No clock read first: an absolute sleep to a deadline already past returns at once,
    # for the cost of the read it saves (a syscall inside some VMs).
    if _LIBC is None:
        _sleep_until_fallback(deadline_ns)
        return
    request = _Timespec(deadline_ns // _NS_PER_S, deadline_ns % _NS_PER_S)
    while True:
        # clock_nanosleep returns the error number itself; it does not set errno.
        err = _LIBC.clock_nanosleep(time.CLOCK_MONOTONIC, _TIMER_ABSTIME, request, None)
        if err == 0:
            return
        if err != errno.EINTR:
            raise OSError(err, f"clock_nanosleep: {os.strerror(err)}")


@dataclass(frozen=True)
class Tick:
    """One cycle's timing. ``skipped`` = cycles dropped just before this one (0 normally)."""

    seq: int
    deadline_ns: int
    woke_ns: int
    late_ns: int
    skipped: int
    # Kernel-timed SYNC: the SYNC frame's kernel receive time (CLOCK_REALTIME ns), the
    # cycle's log time; None with the Python timer (the log time is read at the wake-up).
    sync_wall_ns: int | None = None


class CycleClock:
    """Absolute deadlines start_ns + seq*period_ns. On overrun (woke after the NEXT deadline),
    skip the missed cycles keeping the phase (seq jumps, deadlines stay on the grid), count them.

    A cycle that is late by less than one period still runs (late_ns says by how much); once
    the next deadline has also passed, running the backlog back to back would only make every
    following cycle late too, so the clock jumps to the latest deadline already passed.
    ``now_ns`` and ``sleep_until`` are injectable so tests drive it with a fake clock.
    """

    def __init__(
        self,
        period_ns: int,
        start_ns: int | None = None,
        *,
        now_ns: Callable[[], int] = monotonic_ns,
        sleep_until: Callable[[int], None] = sleep_until_ns,
    ) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self._now_ns = now_ns
        self._sleep_until = sleep_until
        # Default start is "now": cycle 0 is due at once.
        self.start_ns = now_ns() if start_ns is None else int(start_ns)
        self._next_seq = 0
        self.overruns = 0  # total cycles skipped
        self.overrun_events = 0  # how many times skipping happened

    def deadline_of(self, seq: int) -> int:
        return self.start_ns + seq * self.period_ns

    @property
    def next_deadline_ns(self) -> int:
        return self.deadline_of(self._next_seq)

    def wait_next(self) -> Tick:
        """Sleep to the next deadline (if still ahead) and return that cycle's Tick."""
        seq = self._next_seq
        deadline_ns = self.deadline_of(seq)
        self._sleep_until(deadline_ns)  # returns at once when the deadline has passed
        woke_ns = self._now_ns()  # the wake-up's one clock read
        skipped = max(0, (woke_ns - deadline_ns) // self.period_ns)
        if skipped:
            seq += skipped
            deadline_ns = self.deadline_of(seq)
            self.overruns += skipped
            self.overrun_events += 1
        self._next_seq = seq + 1
        return Tick(seq, deadline_ns, woke_ns, woke_ns - deadline_ns, skipped)


class Throttle:
    """Lets a message through at most once per interval; counts the suppressed ones (for 'warn
    at most once a second').

    Why: at 1 kHz a persistent fault would write a thousand identical lines a second and the
    logging itself would cause the overruns it reports.
    """

    def __init__(self, interval_s: float = 1.0, now_s: Callable[[], float] = time.monotonic):
        self.interval_s = interval_s
        self._now_s = now_s
        self._last_allowed_s: float | None = None
        self._suppressed = 0

    def allow(self) -> tuple[bool, int]:
        """(let it through?, how many were suppressed since the last one let through).

        When let through, the count is of the calls suppressed before it (then reset to 0);
        when suppressed, it is the running count including this call.
        """
        now_s = self._now_s()
        if self._last_allowed_s is None or now_s - self._last_allowed_s >= self.interval_s:
            suppressed, self._suppressed = self._suppressed, 0
            self._last_allowed_s = now_s
            return True, suppressed
        self._suppressed += 1
        return False, self._suppressed


@dataclass(frozen=True)
class RealtimeSettings:
    """What to ask of the kernel; None / False leaves that knob alone."""

    priority: int | None = None  # SCHED_FIFO priority, 1..99
    lock_memory: bool = False  # mlockall(MCL_CURRENT | MCL_FUTURE): no page faults mid-cycle
    cpus: tuple[int, ...] | None = None  # CPU affinity of the calling thread
    # Timer slack of the calling thread (prctl PR_SET_TIMERSLACK). SCHED_OTHER threads get the
    # kernel's default 50 us, which clock_nanosleep adds to every wake-up: measured here, 1 ns
    # took the median lateness at 1 kHz from about 100 us to about 44 us.
    timer_slack_ns: int | None = None


def _mcl_flags() -> int:
    # MCL_CURRENT | MCL_FUTURE: 1 | 2 on x86 and arm; powerpc, sparc and alpha use 0x2000 | 0x4000.
    if platform.machine().startswith(("ppc", "powerpc", "sparc", "alpha")):
        return 0x2000 | 0x4000
    return 1 | 2


def _why(exc: OSError) -> str:
    return os.strerror(exc.errno) if exc.errno else str(exc)


def _apply_priority(priority: int) -> str | None:
    if not hasattr(os, "sched_setscheduler"):
        return f"SCHED_FIFO priority {priority} not applied: no sched_setscheduler here"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        return (
            f"SCHED_FIFO priority {priority} not applied ({_why(exc)}): needs CAP_SYS_NICE or "
            f"RLIMIT_RTPRIO >= {priority} (LimitRTPRIO= in the unit); running SCHED_OTHER"
        )
    except (OSError, OverflowError) as exc:
        low = os.sched_get_priority_min(os.SCHED_FIFO)
        high = os.sched_get_priority_max(os.SCHED_FIFO)
        why = _why(exc) if isinstance(exc, OSError) else str(exc)
        return (
            f"SCHED_FIFO priority {priority} not applied ({why}); the valid range is "
            f"{low}..{high}; running SCHED_OTHER"
        )
    return None


def _apply_lock_memory() -> str | None:
    if _LIBC is None:
        return "mlockall not applied: libc not loadable via ctypes"
    if _LIBC.mlockall(_mcl_flags()) == 0:
        return None
    err = ctypes.get_errno()
    return (
        f"mlockall not applied ({os.strerror(err)}): needs CAP_IPC_LOCK or a large enough "
        "RLIMIT_MEMLOCK (LimitMEMLOCK=infinity in the unit); page faults may cause late cycles"
    )


def _apply_cpus(cpus: tuple[int, ...]) -> str | None:
    if not hasattr(os, "sched_setaffinity"):
        return f"CPU affinity {list(cpus)} not applied: no sched_setaffinity here"
    try:
        os.sched_setaffinity(0, cpus)
    except (OSError, ValueError, OverflowError) as exc:
        why = _why(exc) if isinstance(exc, OSError) else str(exc)
        usable = sorted(os.sched_getaffinity(0))
        return f"CPU affinity {list(cpus)} not applied ({why}); usable CPUs are {usable}"
    return None


PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30


def _apply_timer_slack(slack_ns: int) -> str | None:
    if _LIBC is None:
        return "timer slack not set: libc not loadable via ctypes"
    if _LIBC.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0:
        return None
    err = ctypes.get_errno()
    return f"timer slack {slack_ns} ns not set ({os.strerror(err)}); wake-ups may be later"


def apply_realtime(settings: RealtimeSettings) -> list[str]:
    """Apply the settings; return one clear warning per knob the kernel refused. Never raises
    for permission or range problems: a daemon without RT rights still runs, just with more
    jitter, and says so.

    Scheduling policy, affinity and timer slack apply to the CALLING THREAD (Linux pid 0) and
    are inherited by threads it starts afterwards: start every helper thread with
    ``helper_thread`` (dedc_hil.threads), which gives them back. mlockall is process-wide.
    """
    results = []
    if settings.priority is not None:
        results.append(_apply_priority(settings.priority))
    if settings.lock_memory:
        results.append(_apply_lock_memory())
    if settings.cpus is not None:
        results.append(_apply_cpus(tuple(settings.cpus)))
    if settings.timer_slack_ns is not None:
        results.append(_apply_timer_slack(settings.timer_slack_ns))
    return [warning for warning in results if warning is not None]


def _memory_locked_kib() -> int | None:
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


@contextlib.contextmanager
def calling_thread_kept() -> Iterator[None]:
    """The calling thread's scheduling policy and priority, CPU affinity and timer slack as
    they were before the block, after it; and no memory lock left where the process held none.

    ``apply_realtime`` changes the thread that calls it. A daemon process ends after its run,
    but an in-process caller (the demo, the tests, the benchmarks) goes on in that thread: as a
    SCHED_FIFO thread pinned to one CPU, it would starve its own helpers or be starved on
    that CPU. Going back is always permitted (sched(7): leaving SCHED_FIFO needs no right);
    a setting that cannot be given back is left, never raised for."""
    policy = param = cpus = slack = None
    with contextlib.suppress(OSError, AttributeError):
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    with contextlib.suppress(OSError, AttributeError):
        cpus = os.sched_getaffinity(0)
    if _LIBC is not None:
        slack = _LIBC.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    locked_kib = _memory_locked_kib()
    try:
        yield
    finally:
        if policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)
        if cpus is not None:
            with contextlib.suppress(OSError, ValueError):
                os.sched_setaffinity(0, cpus)
        if slack is not None and slack > 0:
            _LIBC.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack), 0, 0, 0)
        if locked_kib == 0 and _LIBC is not None:
            _LIBC.munlockall()


# -- the interpreter while the loop is timed --------------------------------------------------


@contextlib.contextmanager
def interpreter_for_cycling(switch_interval_s: float | None = None) -> Iterator[None]:
    """The interpreter tuned for a timed loop, and restored after it (tests run many daemons
    in one process).

    - `gc.freeze()` after a full collection: everything built at start-up (config, bring-up,
      numpy's and python-can's modules) moves to the permanent generation, so the collections
      the loop's own allocations trigger scan only what the loop made, not the whole heap;
    - the GIL switch interval, when given (process-wide). By default CPython's 5 ms is left:
      100 µs, which bounds how long a woken control thread waits for a thread holding the GIL,
      measured worse in the in-process demo (more forced hand-offs in the middle of a cycle;
      BENCHMARKS.md, issue 14).
    """
    old_interval = sys.getswitchinterval()
    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
        sys.setswitchinterval(old_interval)
