"""The command watchdog: current never stays on when the master is gone.

Lockstep on the `virtual` bus with the minimal master. Each way of going away ends in quick
stop, current 0, FAULT and an EMCY with the CiA 301 code: RPDOs stop while SYNCs go on (a
SYNC producer outliving the controller), everything stops (no SYNC), the master's heartbeat
stops, NMT leaves OPERATIONAL.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import replace

import can
import numpy as np
import pytest

from dedc_hil.fieldbus.cia402 import EmcyCode, NmtCommand, NmtState, State402
from sim_device.config import default_config
from sim_device.emcy import Reason
from sim_device.emulator import Emulator
from sim_device.minimaster import MasterTimeout, MiniMaster
from sim_device.truth import TruthSink
from tests.integration.test_sim_physics import make_scenario

N_SYNCS = 5


@pytest.fixture
def rig():
    rigs = []

    def make(**watchdog):
        base = default_config()
        wd = replace(base.watchdog, max_syncs_without_rpdo=N_SYNCS, **watchdog)
        cfg = replace(base, watchdog=wd, heartbeat_ms=0)
        channel = f"wd-{uuid.uuid4()}"
        emu_bus = can.Bus(interface="virtual", channel=channel)
        master_bus = can.Bus(interface="virtual", channel=channel)
        emu = Emulator(cfg, make_scenario(), emu_bus)
        emu.start()
        master = MiniMaster(master_bus, cfg.node_ids)
        rigs.append((emu, emu_bus, master_bus))
        return emu, master

    yield make
    for emu, a, b in rigs:
        emu.stop()
        a.shutdown()
        b.shutdown()


def enabled_and_pushing(master: MiniMaster, torque=300, cycles=20):
    master.start_and_enable()
    cmd = {n: (0x0F, torque) for n in master.node_ids}
    for _ in range(cycles):
        rows = master.cycle(cmd)
    assert all(r.state is State402.OPERATION_ENABLED and r.torque == torque for r in rows.values())
    return cmd


def test_rpdos_stop_current_is_zero_within_the_configured_syncs(rig):
    emu, master = rig()
    enabled_and_pushing(master)
    # the controller dies, the SYNC goes on
    history = [master.cycle() for _ in range(N_SYNCS + 2)]
    # torque actual of TPDO k reports the current applied over [t_{k-1}, t_k)
    for node in master.node_ids:
        torques = [h[node].torque for h in history]
        states = [h[node].state for h in history]
        first_zero = torques.index(0)
        assert first_zero <= N_SYNCS  # 0 within N SYNCs after the last RPDO
        assert all(t == 0 for t in torques[first_zero:])
        assert states[-1] is State402.FAULT
        assert emu.by_id[node].applied_per_mille() == 0
    codes = {(node, code) for node, code, _, _ in master.emcy}
    assert codes == {(n, EmcyCode.RPDO_TIMEOUT) for n in master.node_ids}
    node, code, register, vendor = master.emcy[0]
    assert register & 0x11 == 0x11  # generic + communication
    assert vendor[0] == Reason.RPDO_TIMEOUT


def test_rpdo_watchdog_counts_exactly(rig):
    emu, master = rig()
    cmd = enabled_and_pushing(master)
    for _ in range(N_SYNCS):  # the first SYNC ends a period that had its RPDO: N-1 missed
        master.cycle()
    assert emu.by_id[1].state is State402.OPERATION_ENABLED
    for node, (cw, torque) in cmd.items():  # a late RPDO re-arms it
        master.rpdo(node, cw, torque)
    for _ in range(N_SYNCS):
        master.cycle()
    assert emu.by_id[1].state is State402.OPERATION_ENABLED
    master.cycle()  # the N-th period in a row without one trips it
    assert emu.by_id[1].state is State402.FAULT


def test_master_silent_sync_timeout_drops_the_current(rig):
    emu, master = rig(sync_timeout_s=0.3)
    enabled_and_pushing(master)
    t0 = time.monotonic()
    master.drain(1.0)  # nothing from the master at all
    assert all(n.state is State402.FAULT for n in emu.nodes)
    assert all(n.applied_per_mille() == 0 for n in emu.nodes)
    assert {code for _, code, _, _ in master.emcy} == {EmcyCode.COMMUNICATION}
    assert {v[0] for *_, v in master.emcy} == {Reason.SYNC_TIMEOUT}
    assert time.monotonic() - t0 < 3.0


# CiA 301 0x1029:01, a communication error's effect on the NMT state: 0 (the default)
# PRE-OPERATIONAL, 1 none, 2 STOPPED
AFTER_COMMUNICATION_ERROR = {
    None: NmtState.PRE_OPERATIONAL,
    0: NmtState.PRE_OPERATIONAL,
    1: NmtState.OPERATIONAL,
    2: NmtState.STOPPED,
}


@pytest.mark.parametrize("behaviour", sorted(AFTER_COMMUNICATION_ERROR, key=str))
def test_master_heartbeat_lost(rig, behaviour):
    emu, master = rig(master_heartbeat_timeout_ms=400, master_node_id=0x7F, sync_timeout_s=0.0)
    if behaviour is not None:
        for n in master.node_ids:
            master.sdo_download(n, 0x1029, 1, behaviour, 1)
    cmd = enabled_and_pushing(master)
    heartbeat = can.Message(arbitration_id=0x77F, is_extended_id=False, data=b"\x05")
    for _ in range(5):
        master.bus.send(heartbeat)
        master.cycle(cmd)
        time.sleep(0.02)
    assert all(n.state is State402.OPERATION_ENABLED for n in emu.nodes)
    # SYNCs and RPDOs go on, the heartbeat does not: until every drive faults (a failure
    # bound, not the reaction time: tests/vcan/test_master_loss.py measures that)
    end = time.monotonic() + 5.0
    while time.monotonic() < end and not all(n.state is State402.FAULT for n in emu.nodes):
        try:
            master.cycle(cmd)
        except MasterTimeout:  # no TPDO1: they left OPERATIONAL (below)
            break
        time.sleep(0.005)
    assert all(n.state is State402.FAULT for n in emu.nodes)
    while time.monotonic() < end and len(master.emcy) < len(emu.nodes):  # their EMCYs
        master.drain(0.02)
    assert {code for _, code, _, _ in master.emcy} == {EmcyCode.HEARTBEAT}
    assert {n.nmt for n in emu.nodes} == {AFTER_COMMUNICATION_ERROR[behaviour]}


def test_nmt_leaving_operational_with_the_power_on_faults_the_drive(rig):
    emu, master = rig()
    enabled_and_pushing(master)
    master.nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 2)
    master.drain(0.1)
    assert emu.by_id[2].state is State402.FAULT and emu.by_id[2].applied_per_mille() == 0
    assert emu.by_id[1].state is State402.OPERATION_ENABLED
    assert (2, EmcyCode.COMMUNICATION) in {(n, c) for n, c, _, _ in master.emcy}


def test_fault_reset_after_the_master_returns(rig):
    emu, master = rig()
    enabled_and_pushing(master)
    for _ in range(N_SYNCS + 2):
        master.cycle()
    assert emu.by_id[1].state is State402.FAULT
    master.emcy.clear()
    samples = master.start_and_enable()  # 0x00, then the 0 -> 1 edge of 0x80, then 6, 7, F
    assert all(s.state is State402.OPERATION_ENABLED for s in samples.values())
    assert {code for _, code, _, _ in master.emcy} == {EmcyCode.NO_ERROR}  # error reset EMCY
    assert all(n.error_code == 0 and n.error_register == 0 for n in emu.nodes)


def test_disabled_drives_do_not_time_out(rig):
    emu, master = rig(sync_timeout_s=0.05)
    master.nmt(NmtCommand.START)
    master.drain(0.2)
    for _ in range(3 * N_SYNCS):
        master.cycle()
    assert all(n.state is State402.SWITCH_ON_DISABLED for n in emu.nodes)
    assert master.emcy == []


@pytest.mark.parametrize(
    ("option", "state"),
    [(3, State402.QUICK_STOP_ACTIVE), (2, State402.SWITCH_ON_DISABLED), (1, State402.FAULT)],
)
def test_master_heartbeat_lost_acts_by_0x6007(rig, option, state):
    """CiA 402 abort connection option: 3 quick stop (0x605A = 6 in the EDS: stay in QUICK
    STOP ACTIVE), 2 disable voltage, 1 fault; the current is 0 and EMCY 0x8130 goes out."""
    emu, master = rig(master_heartbeat_timeout_ms=100, master_node_id=0x7F, sync_timeout_s=0.0)
    for n in master.node_ids:
        master.sdo_download(n, 0x6007, 0, option, 2)
    cmd = enabled_and_pushing(master)
    heartbeat = can.Message(arbitration_id=0x77F, is_extended_id=False, data=b"\x05")
    master.bus.send(heartbeat)
    master.cycle(cmd)
    # Then silence, as from a dead master: a master that went on sending "enable operation"
    # would take a quick-stopped drive back to OPERATION ENABLED (CiA 402 transition 16, which
    # 0x605A = 6 allows), and a poll under load could miss the state in between.
    # A failure bound, not the reaction time (tests/vcan/test_master_loss.py measures that).
    end = time.monotonic() + 5.0
    while time.monotonic() < end and not all(n.state is state for n in emu.nodes):
        time.sleep(0.005)
    states = [(n.state, n.applied_per_mille()) for n in emu.nodes]
    assert all(s is state and i == 0 for s, i in states), states
    master.drain(0.1)
    assert {code for _, code, _, _ in master.emcy} == {EmcyCode.HEARTBEAT}, master.emcy


class _Currents(TruthSink):
    def __init__(self) -> None:
        self.rows: list[tuple[int, np.ndarray]] = []

    def write(self, record, log_time_ns: int) -> None:
        self.rows.append((record.k, record.i.copy()))


def test_a_stalled_emulator_stops_the_current_at_the_watchdog_deadline():
    """Realtime: after the last SYNC the emulator's thread does not run for 0.8 s (a loaded
    guest stalls it), past its 0.3 s SYNC watchdog. On waking it catches the physics up in
    one go; the drives apply their current up to the watchdog's deadline, 300 periods of
    1 ms after that SYNC, and not through the whole gap."""
    timeout_s, stall_s = 0.3, 0.8
    stalled = [0.0]

    def clock() -> float:
        return time.monotonic() + stalled[0]

    base = default_config()
    cfg = replace(base, watchdog=replace(base.watchdog, sync_timeout_s=timeout_s), heartbeat_ms=0)
    channel = f"wd-{uuid.uuid4()}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    sink = _Currents()
    emu = Emulator(cfg, make_scenario(), emu_bus, mode="realtime", truth=sink, clock=clock)
    emu.start()
    try:
        master = MiniMaster(master_bus, cfg.node_ids)
        enabled_and_pushing(master)
        k_sync = emu.bank.k  # the last SYNC's period, or a later one if the thread ran on
        stalled[0] = stall_s  # the thread's next clock read finds 0.8 s gone
        deadline = time.monotonic() + 10.0
        while len(master.emcy) < len(cfg.node_ids) and time.monotonic() < deadline:
            master.drain(0.05)
        assert {code for _, code, _, _ in master.emcy} == {EmcyCode.COMMUNICATION}, master.emcy
    finally:
        emu.stop()
        emu_bus.shutdown()
        master_bus.shutdown()
    period_s = emu.period_s
    on = [k for k, i in list(sink.rows) if k >= k_sync and np.any(i != 0.0)]
    assert sink.rows[-1][0] - k_sync >= stall_s / period_s - 1  # the gap was caught up
    # The deadline falls in period k_sync + 300 (+1 if the SYNC came late in its period).
    assert len(on) <= round(timeout_s / period_s) + 1, (len(on), k_sync)
    assert len(on) >= round(timeout_s / period_s) - 2, (len(on), k_sync)
