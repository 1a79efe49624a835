"""Only the control thread is SCHED_FIFO on its pinned CPU: helper threads it starts after
``apply_realtime`` (bus pump, recorder writer, reload worker) run SCHED_OTHER on every CPU.

Read per thread with sched_getscheduler / sched_getaffinity on the native thread id. Needs the
right to SCHED_FIFO (root, or RLIMIT_RTPRIO): skipped where the kernel refuses it.
"""

from __future__ import annotations

import os
import threading

import canopen
import pytest

from dedc_hil.fieldbus.bringup import BusPump
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime import rt
from tests.unit.helpers import realtime_permitted

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")


def _policy(native_id: int) -> tuple[int, frozenset[int]]:
    return os.sched_getscheduler(native_id), frozenset(os.sched_getaffinity(native_id))


def _as_control_thread(body):
    """Run ``body`` in a thread that took SCHED_FIFO 10 on one CPU (not pytest's own thread)."""
    all_cpus = frozenset(os.sched_getaffinity(0))
    out: dict = {}

    def control():
        warnings = rt.apply_realtime(rt.RealtimeSettings(priority=10, cpus=(min(all_cpus),)))
        out["warnings"] = warnings
        if not warnings:
            out["control"] = _policy(threading.get_native_id())
            out.update(body())

    if not realtime_permitted()["fifo"]:  # asked of the kernel, not of rt
        pytest.skip("SCHED_FIFO not permitted here")
    t = threading.Thread(target=control)
    t.start()
    t.join(30)
    assert not out["warnings"], out["warnings"]  # permitted, so rt must have applied it
    assert out["control"] == (os.SCHED_FIFO, frozenset({min(all_cpus)}))
    return out, all_cpus


def _observe(start_thread) -> tuple[int, frozenset[int]]:
    """Start a thread through ``start_thread(target)``; the target reports its own policy."""
    seen = {}
    done = threading.Event()

    def target():
        seen["policy"] = _policy(threading.get_native_id())
        done.set()

    thread = start_thread(target)
    assert done.wait(10)
    thread.join(10)
    return seen["policy"]


def test_helper_thread_is_sched_other_on_every_cpu_while_a_plain_thread_inherits_fifo():
    def body():
        def plain(target):
            t = threading.Thread(target=target)
            t.start()
            return t

        def helper(target):
            t = rt.helper_thread(target, "test-helper")
            t.start()
            return t

        return {"plain": _observe(plain), "helper": _observe(helper)}

    out, all_cpus = _as_control_thread(body)
    # The inheritance this guards against is real (else the helper check could not fail) ...
    assert out["plain"] == out["control"]
    # ... and a helper thread is given back the ordinary policy and every CPU.
    assert out["helper"] == (os.SCHED_OTHER, all_cpus)


def test_bus_pump_started_by_the_control_thread_is_sched_other():
    def body():
        bus = FieldBus(BusSettings(interface="virtual", channel="rt-threads-test"))
        bus.open()
        pump = BusPump(bus, canopen.Network(), (1,)).start()
        try:
            return {"pump": _policy(pump._thread.native_id)}
        finally:
            pump.stop()
            bus.close()

    out, all_cpus = _as_control_thread(body)
    assert out["pump"] == (os.SCHED_OTHER, all_cpus)


def test_recorder_writer_started_by_the_control_thread_is_sched_other(tmp_path):
    def body():
        metadata = {"version": "test", "config": "", "scenario": "rt", "mode": "lockstep"}
        recorder = ThreadedRecorder(McapLog(tmp_path / "rt.mcap", metadata), 16)
        recorder.start()
        try:
            return {"writer": _policy(recorder._thread.native_id)}
        finally:
            recorder.finish(10)

    out, all_cpus = _as_control_thread(body)
    assert out["writer"] == (os.SCHED_OTHER, all_cpus)
