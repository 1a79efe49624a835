"""The bus goes away the way `ip link set can0 down` takes it (in-process, virtual bus): a new
socket still opens, but every send fails with ENETDOWN until the link is up again. The vcan
version is tests/vcan/test_faults_bus.py; this one runs everywhere and pins the recovery."""

from __future__ import annotations

import errno
import threading

import can
from can.interfaces.virtual import VirtualBus

from dedc_hil.config import ExitCode
from dedc_hil.fieldbus.cia402 import NmtState
from sim_device.config import Watchdog
from tests.integration.test_daemon_support import event_texts, hil_scenario, run_hil, wait_for

LINK_UP = threading.Event()
LINK_UP.set()


class _LinkDownBus(VirtualBus):
    """Sends fail with ENETDOWN while LINK_UP is clear, as SocketCAN on a downed interface."""

    def send(self, msg, timeout=None):
        if not LINK_UP.is_set():
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        super().send(msg, timeout)


def _opener(**kwargs):
    kwargs.pop("interface")
    return _LinkDownBus(**kwargs)


def _run_with_link_down(tmp_path, inject, duration_s=0.4, recover_timeout_s=5.0, **kwargs):
    """run_hil on the bus whose sends fail while LINK_UP is clear (``inject`` clears it), the
    link up again at the end whatever happened."""
    try:
        return run_hil(
            tmp_path,
            hil_scenario(duration_s=duration_s),
            during=inject,
            bus_opener=_opener,
            daemon={"bus.recover_timeout_s": recover_timeout_s, "bus.reopen_initial_s": 0.05},
            **kwargs,
        )
    finally:
        LINK_UP.set()


def test_drives_that_left_operational_while_the_link_was_down_are_started_again(tmp_path):
    """A drive whose heartbeat consumer times out while the link is down leaves OPERATIONAL
    (CiA 301 0x1029:01 = 0, the default: PRE-OPERATIONAL, no PDOs); here an NMT enter
    pre-operational from another node while the daemon's link is down does the same. The
    recovery starts the drives (NMT start) before the CiA 402 walk, and the run goes on."""

    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 100)
        LINK_UP.clear()
        assert wait_for(lambda: not daemon.bus.active)
        with can.Bus(interface="virtual", channel=daemon.cfg.bus.channel) as other:
            other.send(can.Message(arbitration_id=0x000, data=b"\x80\x00", is_extended_id=False))
            assert wait_for(lambda: all(n.nmt is NmtState.PRE_OPERATIONAL for n in emu.nodes))
        LINK_UP.set()

    r = _run_with_link_down(tmp_path, inject).report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.bus_recoveries == 1
    assert r.missed_tpdo == 0  # every cycle after the recovery had its TPDOs: OPERATIONAL
    assert r.cycles == 400


def test_link_down_for_half_a_second_then_up_recovers(tmp_path):
    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 100)
        LINK_UP.clear()
        threading.Timer(0.5, LINK_UP.set).start()

    # 0.5 s without SYNC: the drives' own watchdog has faulted them meanwhile
    run = _run_with_link_down(tmp_path, inject, sim={"watchdog": Watchdog(sync_timeout_s=0.2)})
    r = run.report
    assert r.exit_code == ExitCode.OK, r.fault
    assert r.bus_recoveries == 1
    assert r.bus["reopen_attempts"] >= 2  # a reopen that "works" on a downed link is retried
    texts = event_texts(run.log)
    assert any(t.startswith("CAN bus off (send failed") for t in texts)
    assert any(t.startswith("CAN bus reopened, drives re-enabled") for t in texts)
    assert run.log.cycles.seq[-1] == 399
    # each FAULT the re-enable resets is said, with its code: the SYNC watchdog's
    for n in (1, 2, 3):
        assert (
            f"after bus-off: drive node {n} in FAULT, error code 0x8100 (communication: the "
            "outage's): fault reset"
        ) in texts, texts


def test_a_drive_that_faulted_on_its_own_while_the_link_was_down_ends_the_run(tmp_path):
    """Node 2 faults by itself (overcurrent, 0x2310) while the link is down, its EMCY lost
    with the bus: the recovery does not reset it and drive the link on, it ends the run
    naming the drive and its code (before, from a review of the stop on 2026-12-24: reset
    silently, 'drives re-enabled', exit 0)."""

    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 100)
        LINK_UP.clear()
        assert wait_for(lambda: not daemon.bus.active)
        emu.nodes[1].raise_named_fault("overcurrent")
        LINK_UP.set()

    run = _run_with_link_down(tmp_path, inject, sim={"watchdog": Watchdog(sync_timeout_s=0)})
    r = run.report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault == (
        "after bus-off: drive node 2 in FAULT, error code 0x2310: not a communication fault "
        "of the outage (0x81xx, 0x82xx), so not reset"
    )
    assert r.bus_recoveries == 0
    assert r.final_statuswords[2] == 0x0208  # left in FAULT for its owner to look at


def test_link_that_stays_down_is_a_fault_naming_the_last_attempt(tmp_path):
    def inject(daemon, emu):
        assert wait_for(lambda: daemon.report.cycles > 100)
        LINK_UP.clear()

    r = _run_with_link_down(tmp_path, inject, duration_s=2.0, recover_timeout_s=0.5).report
    assert r.exit_code == ExitCode.FAULT
    assert r.fault.startswith("CAN bus off (send failed: "), r.fault
    assert "not recovered within 0.5 s (last attempt: drive node 1: " in r.fault, r.fault
    assert "internal error" not in r.fault
