"""The daemon as CANopen master: its heartbeat, the drives' consumer 0x1016 and abort
connection option 0x6007 written at bring-up, and the drives' quick stop when the heartbeat
stops (in-process, virtual bus; the SIGKILL case on vcan0 is tests/vcan/test_master_loss.py)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import EmcyCode, State402
from dedc_hil.recorder.reader import read_log
from dedc_hil.runtime.lifecycle import Lifecycle
from sim_device.config import Watchdog
from tests.integration.test_daemon_support import Bench, hil_scenario, wait_for

HEARTBEAT_ID = 0x77F
CONSUMER_MS = 150  # 3 x master.heartbeat_ms (50 ms), the default
PRODUCT = {"master.consumer_time_ms": None}  # not the harness's patient value


@pytest.fixture
def bench(tmp_path):
    # The emulator's own watchdogs off: only 0x1016 can stop the drives here.
    b = Bench(tmp_path, hil_scenario(), watchdog=_no_watchdog())
    yield b
    b.close()


def _no_watchdog():
    return Watchdog(max_syncs_without_rpdo=0, sync_timeout_s=0.0)


def _heartbeats(frames) -> list[float]:
    return [m.timestamp for m in frames if m.arbitration_id == HEARTBEAT_ID]


def test_heartbeat_consumer_and_abort_option_are_configured_and_the_heartbeat_runs(bench):
    d = bench.daemon(hil_scenario(), duration_s=0, **PRODUCT)
    runner = threading.Thread(target=d.run, daemon=True)
    runner.start()
    assert wait_for(lambda: d.lifecycle.state is Lifecycle.ACTIVE and d.report.cycles > 100)
    for node in bench.emulator.nodes:
        assert node.od.stored(0x1016, 1) == 127 << 16 | CONSUMER_MS
        assert node.od.stored(0x6007) == 3  # quick stop command
    n0 = len(_heartbeats(bench.frames))
    assert wait_for(lambda: len(_heartbeats(bench.frames)) >= n0 + 6)
    d.request_stop("test over")
    runner.join(10)
    stamps = _heartbeats(bench.frames)
    assert all(bytes(m.data) == b"\x05" for m in bench.frames if m.arbitration_id == HEARTBEAT_ID)
    gaps_ms = np.diff(stamps) * 1000.0
    assert np.median(gaps_ms) == pytest.approx(50.0, abs=10.0)
    texts = [e.message for e in read_log(d.report.log_paths).events]
    assert any(
        t == "master heartbeat 0x77F every 50 ms; without it for 150 ms the drives act by "
        "0x6007 (quick_stop)"
        for t in texts
    )


def test_drives_quick_stop_within_the_consumer_time_when_the_heartbeat_stops(bench):
    """The heartbeat stops while everything else goes on (SYNCs, RPDOs with torque): only the
    drives' consumers can notice. Each drive quick-stops (current 0, QUICK STOP ACTIVE as 0x605A
    = 6 says) and sends EMCY 0x8130 within the consumer time of the last heartbeat frame."""
    d = bench.daemon(hil_scenario(), duration_s=0, **PRODUCT)
    runner = threading.Thread(target=d.run, daemon=True)
    runner.start()
    assert wait_for(lambda: d.lifecycle.state is Lifecycle.ACTIVE and d.report.cycles > 100)
    d.units[0].heartbeat.stop()  # the one bus's master heartbeat
    assert wait_for(lambda: d.lifecycle.state is not Lifecycle.ACTIVE, timeout_s=5.0)
    runner.join(10)
    last_hb = _heartbeats(bench.frames)[-1]
    emcy = [
        (m.timestamp, m.arbitration_id - 0x80)
        for m in bench.frames
        if 0x81 <= m.arbitration_id <= 0x83
        and cia402.decode_emcy(bytes(m.data))[0] == EmcyCode.HEARTBEAT
    ]
    assert sorted(n for _, n in emcy) == [1, 2, 3], emcy
    delays_ms = [(t - last_hb) * 1000.0 for t, _ in emcy]
    # After the consumer time, and soon after it: the emulator wakes at the deadline (a few ms
    # here when idle; 50 ms allows for a host loaded by a parallel test run, as on vcan0).
    assert all(CONSUMER_MS < ms < CONSUMER_MS + 50.0 for ms in delays_ms), delays_ms
    for node in bench.emulator.nodes:
        assert node.applied_per_mille() == 0
    # The daemon saw its drives leave OPERATION ENABLED and stopped with a fault.
    assert (d.report.fault or "").startswith("drive node 1: EMCY 0x8130"), d.report.fault
    for node in bench.emulator.nodes:
        assert node.state in (State402.QUICK_STOP_ACTIVE, State402.SWITCH_ON_DISABLED)
    print(f"\nheartbeat stopped: EMCY 0x8130 after {[round(x, 1) for x in delays_ms]} ms")


def test_no_heartbeat_when_off(bench):
    report, _ = bench.run(hil_scenario(duration_s=0.2), **{"master.heartbeat_ms": 0})
    assert report.exit_code == 0, report.fault
    assert _heartbeats(bench.frames) == []
    for node in bench.emulator.nodes:
        assert node.od.stored(0x6007) == 1  # the EDS default: not written
