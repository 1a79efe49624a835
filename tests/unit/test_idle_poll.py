"""realtime.idle_poll's pollers: SCHED_IDLE, one per CPU, never outliving what started them."""

from __future__ import annotations

import os
import select
import subprocess
import sys

import pytest

from dedc_hil.runtime import idle_poll

pytestmark = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE") or not hasattr(os, "pidfd_open"), reason="Linux only"
)

GONE_TIMEOUT_S = 10.0  # SIGKILL is delivered at once; this is for a machine that stalls


def _wait_gone(pid: int) -> bool:
    """Whether ``pid`` exits within GONE_TIMEOUT_S (a pidfd turns readable when it does)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        return bool(select.select([fd], [], [], GONE_TIMEOUT_S)[0])
    finally:
        os.close(fd)


def test_one_sched_idle_poller_pinned_to_each_cpu_and_reaped_on_close():
    cpus = sorted(os.sched_getaffinity(0))
    with idle_poll.start_pollers(cpus)[0] as pollers:
        assert pollers.cpus == tuple(cpus)
        for cpu, pid in zip(pollers.cpus, pollers.pids, strict=True):
            assert os.sched_getscheduler(pid) == os.SCHED_IDLE
            assert os.sched_getaffinity(pid) == {cpu}
            # the starter's session, so its autogroup: a SCHED_IDLE task in a task group of
            # its own is weighed as a whole group and not preempted on a wake-up
            assert os.getsid(pid) == os.getsid(0)
            # a process group of its own: a terminal's ^C goes to the starter alone
            assert os.getpgid(pid) != os.getpgid(0)
        pids = pollers.pids
    assert pollers.pids == ()
    for pid in pids:  # reaped: no such process, not even a zombie
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_a_cpu_that_cannot_be_had_is_one_warning_and_the_others_poll():
    usable = min(os.sched_getaffinity(0))
    pollers, warnings = idle_poll.start_pollers([usable, 4095])
    with pollers:
        assert pollers.cpus == (usable,)
        assert len(warnings) == 1
        assert warnings[0].startswith("idle poll on CPU 4095 not started: ")
        assert "Invalid argument" in warnings[0]


def test_the_pollers_die_with_the_process_that_started_them():
    """A daemon killed with SIGKILL runs no exit path: the kernel's PR_SET_PDEATHSIG must end
    its pollers, or each crash would leave a core busy for good."""
    starter = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import os, sys, time\n"
            "from dedc_hil.runtime import idle_poll\n"
            "pollers, _ = idle_poll.start_pollers(sorted(os.sched_getaffinity(0)))\n"
            "print(*pollers.pids, flush=True)\n"
            "time.sleep(600)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        pids = [int(p) for p in starter.stdout.readline().split()]
        assert pids, "the starter printed no pollers"
        for pid in pids:
            assert os.sched_getscheduler(pid) == os.SCHED_IDLE
    finally:
        starter.kill()
        starter.wait()
    assert [pid for pid in pids if not _wait_gone(pid)] == []


def test_a_sched_other_control_thread_is_warned_and_a_sched_fifo_one_is_not():
    import threading

    seen = {}

    def control_thread():
        seen["other"] = idle_poll.scheduling_problems()
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # this thread only
        except PermissionError:
            return
        seen["fifo"] = idle_poll.scheduling_problems()

    thread = threading.Thread(target=control_thread)
    thread.start()
    thread.join()
    assert len(seen["other"]) == 1 and "set realtime.priority" in seen["other"][0]
    if "fifo" not in seen:
        pytest.skip("SCHED_FIFO not permitted here")
    assert seen["fifo"] == []

