"""Keeping the drives safe: missing TPDOs held then fatal, a silent drive, a drive fault with
its EMCY, bus-off and reopen, ENOBUFS, error frames, SIGTERM mid-run."""

from __future__ import annotations

import errno
import os
import signal

import can
import numpy as np
from can.interfaces.virtual import VirtualBus

from dedc_hil.config import ExitCode
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import CAN_ERR_BUSOFF, CAN_ERR_CRTL
from dedc_hil.fieldbus.cia402 import State402
from sim_device.config import FaultSpec
from tests.integration.test_daemon_support import (
    event_texts,
    hil_scenario,
    opens_once,
    run_hil,
    wait_for,
)


def _state(sw):
    return None if sw is None else cia402.state_from_statusword(sw)


def test_missing_tpdos_are_held_up_to_the_limit(tmp_path):
    drop = FaultSpec(kind="drop_tpdo", nodes=(2,), from_cycle=100, until_cycle=103)
    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), faults=(drop,))
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.missed_tpdo == 3
    c = run.log.cycles
    assert np.array_equal(c.seq, np.arange(300))  # held cycles are recorded too
    held = np.flatnonzero(c.missed.any(axis=1))
    assert held.tolist() == [100, 101, 102]
    assert c.missed[100].tolist() == [False, True, False]
    # The held position is the last one received.
    assert np.all(c.q[100:103, 1] == c.q[99, 1])
    assert any("drive node 2: TPDO1 missing at cycle 100" in t for t in event_texts(run.log))


def test_one_cycle_more_than_the_limit_is_a_fault(tmp_path):
    drop = FaultSpec(kind="drop_tpdo", nodes=(2,), from_cycle=100, until_cycle=104)
    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), faults=(drop,))
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault == "drive node 2: no TPDO1 for 4 cycles (limit 3): drive lost"
    assert r.lifecycle[-1] == "fault"


def test_a_drive_that_stops_answering_stops_all_three(tmp_path, caplog):
    silent = FaultSpec(kind="silent", nodes=(2,), from_cycle=150)
    run = run_hil(tmp_path, hil_scenario(duration_s=0.5), faults=(silent,))
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault == "drive node 2: no TPDO1 for 4 cycles (limit 3): drive lost"
    assert "FAULT: drive node 2: no TPDO1 for 4 cycles (limit 3): drive lost" in caplog.text
    texts = event_texts(run.log)
    # The others ramp down (on_lost_drive: ramp) and are disabled; node 2 cannot confirm.
    assert any(t.startswith("stop: ramping currents") for t in texts)
    assert r.final_statuswords[1] is not None and r.final_statuswords[3] is not None
    assert _state(r.final_statuswords[1]) is State402.READY_TO_SWITCH_ON
    assert _state(r.final_statuswords[3]) is State402.READY_TO_SWITCH_ON
    assert r.final_statuswords[2] is None  # lost: not asked
    for node in run.emulator["nodes"].values():
        assert node["applied_per_mille"] == 0
    assert run.log.files[0].complete
    assert run.log.cycles.seq[-1] == 152  # 150..152 held and recorded, 153 is the fault


def test_drive_fault_with_emcy_quick_stops_the_others(tmp_path):
    fault = FaultSpec(kind="drive_fault", nodes=(3,), from_cycle=120, fault="overcurrent")
    run = run_hil(tmp_path, hil_scenario(duration_s=0.4), faults=(fault,))
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 3: EMCY 0x2310"), r.fault
    texts = event_texts(run.log)
    assert "stop: quick stop confirmed by every answering drive" in texts
    assert _state(r.final_statuswords[3]) is State402.FAULT
    for n in (1, 2):
        assert _state(r.final_statuswords[n]) is State402.SWITCH_ON_DISABLED


def test_statusword_fault_without_emcy_reaction(tmp_path):
    """With EMCYs only logged, the FAULT in the statusword is what stops the run."""
    fault = FaultSpec(kind="drive_fault", nodes=(1,), from_cycle=50)
    run = run_hil(
        tmp_path,
        hil_scenario(duration_s=0.3),
        faults=(fault,),
        daemon={"faults.on_emcy": "log", "faults.on_drive_fault": "disable"},
    )
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("drive node 1: statusword 0x")
    assert "reports FAULT (last EMCY 0x1000)" in r.fault
    assert "stop: shutdown confirmed by every answering drive" in event_texts(run.log)


def test_bus_off_reopens_and_the_run_goes_on(tmp_path):
    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 200)
        with can.Bus(interface="virtual", channel=daemon.cfg.bus.channel) as other:
            other.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=b""))

    run = run_hil(tmp_path, hil_scenario(duration_s=0.6), during=inject)
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.bus["bus_off"] == 1
    assert r.bus["error_frames"] == 1
    assert r.bus["reopened"] == 1
    assert r.bus_recoveries == 1
    texts = event_texts(run.log)
    assert any(t.startswith("CAN bus off (bus-off error frame)") for t in texts)
    assert any(t.startswith("CAN bus reopened, drives re-enabled") for t in texts)
    assert run.log.cycles.seq[-1] == 599


def test_bus_that_never_comes_back_is_a_fault(tmp_path):
    opener = opens_once()

    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 100)
        daemon.bus.mark_bus_off("test: interface removed")

    run = run_hil(
        tmp_path,
        hil_scenario(duration_s=2.0),
        during=inject,
        bus_opener=opener,
        daemon={"bus.recover_timeout_s": 0.5, "bus.reopen_initial_s": 0.05},
    )
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault == "CAN bus off (test: interface removed): not recovered within 0.5 s"
    assert r.bus["reopen_attempts"] >= 2  # 0.05, 0.1, 0.2 ... backoff
    assert run.log.files[0].complete


class _TxQueueFull(VirtualBus):
    """A virtual bus whose transmit queue is full for every 25th RPDO (ENOBUFS)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.rpdo_sends = 0

    def send(self, msg, timeout=None):
        if 0x201 <= msg.arbitration_id <= 0x27F:
            self.rpdo_sends += 1
            if self.rpdo_sends % 25 == 0:
                raise can.CanOperationError(
                    "Failed to transmit: No buffer space available", errno.ENOBUFS
                )
        super().send(msg, timeout)


def test_enobufs_is_counted_never_a_crash(tmp_path):
    def opener(**kwargs):
        kwargs.pop("interface")
        return _TxQueueFull(**kwargs)

    run = run_hil(tmp_path, hil_scenario(duration_s=0.3), bus_opener=opener)
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    # 300 cycles + ~200 ramp + a few stop cycles, 3 RPDOs each: one in 25 lost.
    assert r.bus["tx_enobufs"] >= 300 * 3 // 25
    assert r.bus["bus_off"] == 0


def test_error_frames_are_counted(tmp_path):
    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 50)
        with can.Bus(interface="virtual", channel=daemon.cfg.bus.channel) as other:
            for _ in range(5):  # controller problem: rx error passive
                other.send(
                    can.Message(
                        is_error_frame=True,
                        arbitration_id=CAN_ERR_CRTL,
                        data=b"\x00\x10" + bytes(6),
                    )
                )

    run = run_hil(
        tmp_path, hil_scenario(duration_s=0.3), during=inject, daemon={"record.can": True}
    )
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.bus["error_frames"] == 5
    assert r.bus["error_passive"] == 5
    assert r.bus["bus_off"] == 0
    errors = [f for f in run.log.can if f.error]
    assert len(errors) == 5
    # /can holds the frames both ways: SYNC out, TPDOs in.
    assert any(f.can_id == 0x080 and f.direction == "tx" for f in run.log.can)
    assert any(f.can_id == 0x181 and f.direction == "rx" for f in run.log.can)


def test_sigterm_mid_run_ramps_disables_and_exits_0(tmp_path):
    def terminate(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 400)
        os.kill(os.getpid(), signal.SIGTERM)

    signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    before = {sig: signal.getsignal(sig) for sig in signals}
    run = run_hil(tmp_path, hil_scenario(), duration_s=0, install_signals=True, during=terminate)
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.lifecycle[-2:] == ["stopping", "finished"]
    texts = event_texts(run.log)
    assert "stopping: signal SIGTERM" in texts
    assert any(t.startswith("stop: ramping currents") for t in texts)
    assert "stop: shutdown confirmed by every answering drive" in texts
    for sw in r.final_statuswords.values():
        assert _state(sw) is State402.READY_TO_SWITCH_ON
    assert run.log.files[0].complete
    c = run.log.cycles
    assert np.array_equal(c.seq, np.arange(len(c.seq)))
    # the daemon's handlers are gone again: each signal's own, as before the run
    assert {sig: signal.getsignal(sig) for sig in signals} == before
