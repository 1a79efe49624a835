"""Idle polling: the control thread's CPUs kept out of halt between cycles (``realtime.idle_poll``).

Why: on a KVM guest with no cpuidle driver (``/sys/devices/system/cpu/cpuidle/current_driver``
none, so ``/dev/cpu_dma_latency`` has no idle state to forbid), a vCPU with nothing to run
executes HLT and the host takes the core away. The cycle after ~0.9 ms asleep then pays a price
of 17-32 µs over the same cycle back to back (BENCHMARKS.md, Rounds 10 and 12). The kernel's
own cure is the boot option ``idle=poll``; this is the same cure from user space, for a daemon
that cannot choose its host's boot line: one process per CPU, SCHED_IDLE, pinned to its CPU,
looping. A task of the daemon's own task group (its cgroup, or its session's autogroup) woken on
that CPU preempts it at once; to other groups the daemon's group looks busy, as it would with
any busy process of its own. Its cost is every idle cycle of those CPUs: a busy-looking machine
and the power of a core each. So it is off by default, and pinning the control thread
(``realtime.cpus``) to one CPU keeps it to one core.

Why a Python loop and not a PAUSE loop in C: it needs nothing compiled, and it measured better
(Round 12, runs that had a stray busy process beside them: the price 13.0-13.5 µs against
14.8-17.8 µs for ``for (;;) pause``), likely
because it keeps the interpreter's own hot code warm in the core's caches.

A poller never outlives the daemon: it asks the kernel for SIGKILL when the thread that
started it ends (PR_SET_PDEATHSIG), and the daemon stops them in its exit path too.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
from dataclasses import dataclass, field

# Run with -I -S: no site, no user paths, nothing of dedc_hil imported. argv: CPU, parent PID.
POLLER_SOURCE = """\
import ctypes, os, sys
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
ctypes.CDLL(None).prctl(1, 9, 0, 0, 0)  # PR_SET_PDEATHSIG = SIGKILL
if os.getppid() != parent:  # the parent ended before the prctl
    sys.exit(0)
os.sched_setaffinity(0, {cpu})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
sys.stdout.write("up\\n")
sys.stdout.close()
while True:
    pass
"""

UP_TIMEOUT_S = 5.0  # a Python start-up takes ~20 ms here; a loaded machine many times that


@dataclass
class IdlePollers:
    """The running pollers; ``close`` stops and reaps them (idempotent)."""

    processes: dict[int, subprocess.Popen] = field(default_factory=dict)  # by CPU

    @property
    def cpus(self) -> tuple[int, ...]:
        return tuple(sorted(self.processes))

    @property
    def pids(self) -> tuple[int, ...]:
        return tuple(p.pid for _, p in sorted(self.processes.items()))

    def close(self) -> None:
        for proc in self.processes.values():
            if proc.poll() is None:
                proc.kill()
        for proc in self.processes.values():
            proc.wait()
        self.processes.clear()

    def __enter__(self) -> IdlePollers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_pollers(cpus) -> tuple[IdlePollers, list[str]]:
    """One SCHED_IDLE poller on each of ``cpus``, each up (pinned, SCHED_IDLE) before this
    returns; and one warning per CPU that got none. Never raises for a poller that fails: the
    daemon then runs as without the option, and says so."""
    pollers, warnings = IdlePollers(), []
    started = {}
    for cpu in sorted(set(cpus)):
        try:
            started[cpu] = subprocess.Popen(
                [sys.executable, "-I", "-S", "-c", POLLER_SOURCE, str(cpu), str(os.getpid())],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                # A process group of its own, so a terminal's ^C goes to the daemon, which
                # stops it; but not a session of its own: with autogroup scheduling
                # (/proc/sys/kernel/sched_autogroup_enabled) a new session is a new task
                # group, whose SCHED_IDLE poller the kernel weighs as a whole group against
                # the daemon's and does not preempt on a wake-up: the daemon's wake-ups were
                # then late by up to a tick (4 ms at 250 Hz; BENCHMARKS.md, Round 12).
                process_group=0,
            )
        except OSError as exc:
            warnings.append(f"idle poll on CPU {cpu} not started ({exc})")
    for cpu, proc in started.items():
        problem = _wait_up(proc)
        if problem is None:
            pollers.processes[cpu] = proc
        else:
            proc.kill()
            proc.wait()
            warnings.append(f"idle poll on CPU {cpu} not started: {problem}")
        proc.stderr.close()
    return pollers, warnings


def _wait_up(proc: subprocess.Popen) -> str | None:
    ready, _, _ = select.select([proc.stdout], [], [], UP_TIMEOUT_S)
    line = proc.stdout.readline() if ready else b""
    proc.stdout.close()
    if line == b"up\n":
        return None
    if not ready:
        return f"no answer within {UP_TIMEOUT_S:g} s"
    proc.wait()
    lines = proc.stderr.read().decode(errors="replace").strip().splitlines()
    return lines[-1] if lines else f"exit {proc.returncode}"


def scheduling_problems() -> list[str]:
    """A warning when the calling (control) thread is not SCHED_FIFO. A SCHED_OTHER thread
    shares its task group's CPU share with the pollers: the group is charged their time, so a
    busy task of another group (another session, another cgroup) runs first for a slice when
    the loop wakes. Measured in the in-process realtime demo beside a CPU-bound process of
    another session (BENCHMARKS.md, Round 12): 274 deadlines passed late in 60 s with the
    pollers against 55 without; with nothing else running, 24 against 32."""
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) == os.SCHED_FIFO:
        return []
    return [
        "realtime.idle_poll with the control thread SCHED_OTHER: its task group is charged "
        "the pollers' time, so a busy process elsewhere delays its wake-ups (five times the "
        "late cycles beside one, BENCHMARKS.md, Round 12); set realtime.priority"
    ]
