"""The config's realtime knobs applied for a run, each undone when the run ends.

One place for what the daemon asks of the kernel before it enables the drives: idle pollers
(``idle_poll``), the CPU latency QoS request (``cpu_latency``), and the calling thread's
scheduling, affinity, timer slack and the memory lock (``rt``). The daemon is a process of its
own, but the demo, the tests and the benchmarks run it in their own thread and go on after it,
so what is changed is given back (``rt.calling_thread_kept``).
"""

from __future__ import annotations

import contextlib
import os

from dedc_hil.runtime import cpu_latency, idle_poll, rt


def tune_for_cycling(realtime, stack: contextlib.ExitStack) -> tuple[list[str], list[str]]:
    """Apply ``realtime`` (a RealtimeCfg) to this process and its calling thread, registering
    every undo on ``stack``. Returns (lines that explain the machine's state, for the journal
    and /events; one warning per knob the kernel refused). Never raises for a refusal."""
    lines: list[str] = []
    warnings: list[str] = []
    cpus = realtime.cpus or os.sched_getaffinity(0)  # the control thread's
    if realtime.idle_poll:  # before the knobs: no poller inherits SCHED_FIFO
        pollers, refused = idle_poll.start_pollers(cpus)
        stack.enter_context(pollers)
        warnings += refused
        if pollers.cpus:  # it explains CPUs shown 100 % busy
            lines.append(f"idle poll on CPUs {list(pollers.cpus)}")
    latency_lines, refused = _cpu_latency(realtime, cpus, stack)
    lines += latency_lines
    warnings += refused
    stack.enter_context(rt.calling_thread_kept())
    warnings += rt.apply_realtime(
        rt.RealtimeSettings(
            realtime.priority, realtime.lock_memory, realtime.cpus, realtime.timer_slack_ns
        )
    )
    if realtime.idle_poll:
        warnings += idle_poll.scheduling_problems()
    return lines, warnings


def _cpu_latency(realtime, cpus, stack: contextlib.ExitStack) -> tuple[list[str], list[str]]:
    """(lines, warnings) of the latency request where one is asked for. Where none is and the
    run asks for SCHED_FIFO: a hint naming the idle state its wake-ups may pay for (none where
    no CPU of the control thread has a state that costs anything to leave). sysfs is read
    only where a line says what it holds."""
    if realtime.cpu_latency_us is not None:
        held, refused = cpu_latency.hold(realtime.cpu_latency_us)
        if held is None:
            return [], [refused]
        stack.enter_context(held)
        deepest = cpu_latency.deepest_idle_state(cpus)
        return [cpu_latency.describe(held, cpu_latency.cpuidle_driver(), deepest)], []
    if realtime.priority is None:
        return [], []
    deepest = cpu_latency.deepest_idle_state(cpus)
    if deepest is None or deepest.exit_us == 0:
        return [], []
    return [cpu_latency.hint(deepest, cpu_latency.cpuidle_driver())], []
