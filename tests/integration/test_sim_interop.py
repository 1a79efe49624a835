"""A stock CANopen master (the `canopen` package, not project code) brings the emulator up.

In-process on python-can's `virtual` bus. The master loads the same EDS, sends NMT start,
reads identity and drive objects by SDO, reads and reconfigures the PDOs, walks the CiA 402
state machine to OPERATION ENABLED with canopen's BaseNode402 and sees the position move when
it commands torque. The same against a separate process on vcan0: tests/vcan/.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import replace

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError

from dedc_hil.config import DriveUnits
from dedc_hil.fieldbus.cia402 import PDO_INVALID, PDO_NO_RTR, SdoAbort
from dedc_hil.fieldbus.profile import DEFAULT_EDS, load_profile, resolve_units
from sim_device.config import build_scenario, default_config
from sim_device.emulator import Emulator

SYNC_S = 0.005


@pytest.fixture(params=["lockstep", "realtime"])
def rig(request):
    # canopen's master sends SYNC and each RPDO from separate threads, which drift apart by
    # tens of ms under load: the RPDO watchdog counts 100 SYNCs (0.5 s) here, not 10.
    base = default_config()
    watchdog = replace(base.watchdog, max_syncs_without_rpdo=100)
    cfg = replace(base, heartbeat_ms=50, mode=request.param, watchdog=watchdog)
    channel = f"interop-{uuid.uuid4()}"
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    nodes = {}
    for node_id in cfg.node_ids:
        node = BaseNode402(node_id, DEFAULT_EDS)
        net.add_node(node)
        nodes[node_id] = node
    emu_bus = can.Bus(interface="virtual", channel=channel)
    emu = Emulator(cfg, build_scenario(cfg), emu_bus)
    emu.start()
    try:
        yield net, nodes, emu
    finally:
        net.sync.stop()
        for node in nodes.values():
            node.rpdo.stop()
        emu.stop()
        net.disconnect()
        emu_bus.shutdown()


def _wait(predicate, timeout_s=2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_canopen_master_brings_every_drive_up_and_moves_it(rig):
    net, nodes, emu = rig
    # identity and drive objects by SDO, in PRE-OPERATIONAL
    for node_id, node in nodes.items():
        assert node.sdo[0x1000].raw == 0x00020192
        assert node.sdo[0x6075].raw == 2000  # mA
        assert node.sdo[0x608F][1].raw == 4096
        assert node.sdo[0x608F][2].raw == 1
        assert node.sdo[0x1018][4].raw == node_id  # serial number = node id
        assert node.sdo[0x6502].raw & 0x200  # CST supported
        assert node.sdo[0x1008].raw == "dedc-sim CiA 402 drive"  # segmented upload
        assert node.sdo[0x6076].raw == round(1000 * emu.scenario.plant.links[node_id - 1].K * 2.0)
    # PDOs: read the configuration, then change TPDO1 and save it (the master's own sequence)
    node = nodes[1]
    node.tpdo.read()
    node.rpdo.read()
    tpdo = node.tpdo[1]
    assert [v.index for v in tpdo.map] == [0x6041, 0x6064, 0x6077]
    assert [v.index for v in node.rpdo[1].map] == [0x6040, 0x6071]
    assert tpdo.cob_id == 0x181 and tpdo.enabled and tpdo.trans_type == 1
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x6064)
    tpdo.add_variable(0x6078)  # current actual instead of torque actual
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    node.tpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x6078]

    enable_cst(net, nodes, SYNC_S)
    torque_moves_them(nodes, 50, _wait)  # 5 % .. 15 % of rated
    assert _wait(lambda: nodes[1].tpdo[1]["Current actual value"].raw == 50)
    assert nodes[2].tpdo[1]["Torque actual value"].raw == 100  # default mapping on node 2
    # quick stop: current 0 at once
    nodes[2].state = "QUICK STOP ACTIVE"
    assert _wait(lambda: emu.by_id[2].applied_per_mille() == 0)
    assert emu.by_id[1].applied_per_mille() == 50  # the other nodes are independent


def test_sdo_aborts_with_the_cia301_codes(rig):
    net, nodes, emu = rig
    node = nodes[2]
    cases = [
        (lambda: node.sdo.upload(0x2345, 0), SdoAbort.OBJECT_MISSING),
        (lambda: node.sdo.upload(0x1018, 9), SdoAbort.SUBINDEX_MISSING),
        (lambda: node.sdo.download(0x1000, 0, b"\x00\x00\x00\x00"), SdoAbort.READ_ONLY),
        (lambda: node.sdo.download(0x6075, 0, b"\x01\x00\x00\x00"), SdoAbort.READ_ONLY),
        (lambda: node.sdo.download(0x6040, 0, b"\x06\x00\x00\x00"), SdoAbort.LENGTH_MISMATCH),
        (lambda: node.sdo.download(0x6060, 0, b"\x08"), SdoAbort.VALUE_INVALID),  # CSP
        (lambda: node.sdo.download(0x1A00, 0, b"\x00"), SdoAbort.UNSUPPORTED_ACCESS),  # valid
        (lambda: node.sdo.download(0x1800, 2, b"\xfe"), SdoAbort.VALUE_INVALID),  # event type
        (lambda: node.sdo.download(0x6007, 0, b"\x00\x00"), SdoAbort.VALUE_INVALID),
    ]
    for call, code in cases:
        with pytest.raises(SdoAbortedError) as info:
            call()
        assert info.value.code == code, hex(info.value.code)
    # remapping rules: invalidate, count 0, entries, count, validate
    node.sdo[0x1800][1].raw = 0x80000182
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x1A00][1].raw = 0x60410010  # count is still 3
    assert info.value.code == SdoAbort.UNSUPPORTED_ACCESS
    node.sdo[0x1A00][0].raw = 0
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x1A00][1].raw = 0x10000020  # 0x1000 is not mappable
    assert info.value.code == SdoAbort.NOT_MAPPABLE
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x1A00][1].raw = 0x60410020  # wrong length for a u16
    assert info.value.code == SdoAbort.NOT_MAPPABLE
    for sub, entry in enumerate([0x60640020, 0x60640020, 0x60410010], start=1):
        node.sdo[0x1A00][sub].raw = entry
    with pytest.raises(SdoAbortedError) as info:
        node.sdo[0x1A00][0].raw = 3  # 80 bits
    assert info.value.code == SdoAbort.MAPPING_TOO_LONG
    node.sdo[0x1A00][0].raw = 2
    with pytest.raises(SdoAbortedError) as info:  # this drive's TPDOs take RTRs: fixed
        node.sdo[0x1800][1].raw = PDO_NO_RTR | 0x182
    assert info.value.code == SdoAbort.VALUE_INVALID
    with pytest.raises(SdoAbortedError) as info:  # reserved in an RPDO (CiA 301)
        node.sdo[0x1400][1].raw = PDO_INVALID | PDO_NO_RTR | 0x202
    assert info.value.code == SdoAbort.VALUE_INVALID
    node.sdo[0x1800][1].raw = 0x182
    assert emu.by_id[2].tpdos[0].keys == (0x6064, 0x6064)
    # the node is still fine after all that
    assert node.sdo[0x1000].raw == 0x00020192


def test_nmt_states_heartbeat_and_resets(rig):
    net, nodes, emu = rig
    node = nodes[3]
    seen = []
    node.nmt.add_heartbeat_callback(seen.append)
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == "PRE-OPERATIONAL"
    node.nmt.state = "OPERATIONAL"
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == "OPERATIONAL"
    node.nmt.state = "STOPPED"
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == "STOPPED"
    node.sdo.RESPONSE_TIMEOUT = 0.2
    node.sdo.MAX_RETRIES = 1  # canopen: 1 = one try (0 would retry for ever)
    with pytest.raises(canopen.SdoCommunicationError):
        node.sdo.upload(0x1000, 0)  # no SDO in STOPPED
    # reset communication: boot-up, PRE-OPERATIONAL, communication objects back to the EDS
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo[0x1017].raw = 20
    node.sdo[0x6073].raw = 1234
    node.nmt.state = "RESET COMMUNICATION"
    assert _wait(lambda: 0 in seen)  # the boot-up message
    seen.clear()
    assert node.sdo[0x1017].raw == 50  # the config's heartbeat, not the 20 written
    assert node.sdo[0x6073].raw == 1234  # application objects survive a reset of comms
    node.nmt.state = "RESET"
    assert _wait(lambda: 0 in seen)
    assert node.sdo[0x6073].raw == 32767
    assert emu.by_id[3].nmt.name == "PRE_OPERATIONAL"
    # an NMT command for a node not on this bus changes nothing here
    net.send_message(0, bytes([0x01, 42]))
    assert _wait(lambda: emu.counters["nmt_other_node"] == 1)
    assert all(n.nmt.name == "PRE_OPERATIONAL" for n in emu.nodes)


def test_emcy_reaches_the_canopen_consumer_and_fault_reset_recovers(rig):
    net, nodes, emu = rig
    node = nodes[1]
    node.nmt.state = "OPERATIONAL"
    node.setup_402_state_machine()
    net.sync.start(SYNC_S)
    node.rpdo[1].start(SYNC_S)
    node.sdo[0x6060].raw = 10
    node.state = "OPERATION ENABLED"
    reply = emu.submit(
        {"op": "inject", "fault": {"kind": "drive_fault", "nodes": [1], "fault": "overcurrent"}}
    )
    assert reply["ok"], reply
    # canopen's EmcyConsumer.wait() only sees EMCYs that arrive while it waits, and in
    # lockstep the fault fires at the next SYNC, often before submit() has returned: look in
    # the consumer's log instead.
    assert _wait(lambda: any(e.code == 0x2310 for e in node.emcy.log))
    emcy = next(e for e in node.emcy.log if e.code == 0x2310)
    assert emcy.register & 0x03 == 0x03  # generic + current
    assert _wait(lambda: node.state == "FAULT")
    assert node.sdo[0x603F].raw == 0x2310 and node.sdo[0x1001].raw & 0x02
    assert node.sdo[0x1003][0].raw == 1 and node.sdo[0x1003][1].raw == 0x2310
    node.reset_from_fault()
    assert _wait(lambda: node.state == "OPERATION ENABLED")
    assert node.sdo[0x1001].raw == 0 and node.emcy.active == []  # the reset EMCY (0x0000)


PROFILES = ["cst_default", "rated_torque_mismatch", "geared_velocity", "fixed_mapping"]


def bring_up_profile(net, nodes, profile: str, sync_s: float, wait=_wait) -> None:
    """canopen's BaseNode402 nodes (loaded from the profile's own EDS) against drives that
    emulate ``profile``: the PDOs they boot with are the profile's (read back by SDO), the
    unit objects are there, and torque moves them; on the geared drive TPDO2's 0x606C
    follows the motor's velocity. Shared with tests/vcan/test_sim_interop.py."""
    prof = load_profile(profile)
    units = resolve_units(DriveUnits(profile=profile), "test")
    for n, node in nodes.items():
        assert node.sdo[0x6075].raw == round(units.rated_current_A * 1000)
        node.tpdo.read()
        node.rpdo.read()
        for spec in prof.tpdo:
            assert [v.index for v in node.tpdo[spec.number].map] == [m.index for m in spec.map]
            assert node.tpdo[spec.number].cob_id == 0x80 + 0x100 * spec.number + n
            # the geared drive takes no RTR, fixed (its EDS): canopen's own remap keeps that
            assert node.tpdo[spec.number].rtr_allowed is (profile != "geared_velocity")
        assert [v.index for v in node.rpdo[1].map] == [0x6040, 0x6071]
    if profile == "geared_velocity":
        node = nodes[1]
        node.tpdo[1].save()  # canopen: invalidate, remap, validate, with bit 30 as read
        assert node.sdo[0x1800][1].raw == PDO_NO_RTR | 0x181
        with pytest.raises(SdoAbortedError) as info:  # what a master that clears it gets
            node.sdo[0x1800][1].raw = PDO_INVALID | 0x181
        assert info.value.code == SdoAbort.VALUE_INVALID  # 0x06090030
    if profile == "fixed_mapping":
        node = nodes[1]
        with pytest.raises(SdoAbortedError) as info:  # the mapping is read-only, as its EDS says
            node.sdo[0x1A00][0].raw = 0
        assert info.value.code == SdoAbort.READ_ONLY  # 0x06010002
        node.tpdo[1].save()  # canopen's workaround for a fixed map: writes only what it may
        node.tpdo[1].read()
        assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064]
        assert node.sdo[0x1800][1].raw == 0x181  # valid again
    if profile == "geared_velocity":
        assert 0x608F not in nodes[1].object_dictionary
        assert (nodes[1].sdo[0x6091][1].raw, nodes[1].sdo[0x6091][2].raw) == (5, 1)
    if profile == "rated_torque_mismatch":
        assert nodes[1].sdo[0x6076].raw == 120  # mN·m, not K_t x 0x6075
    enable_cst(net, nodes, sync_s)
    torque_moves_them(nodes, 50, wait)
    if prof.velocity_measured:
        assert wait(lambda: nodes[3].tpdo[2]["Velocity actual value"].raw > 100)


@pytest.mark.parametrize("profile", PROFILES)
def test_canopen_master_brings_up_each_emulated_profile(profile):
    base = default_config()
    cfg = replace(base, watchdog=replace(base.watchdog, max_syncs_without_rpdo=100))
    scenario = replace(build_scenario(cfg), drive=DriveUnits(profile=profile))
    channel = f"interop-{uuid.uuid4()}"
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    eds = load_profile(profile).eds
    nodes = {n: net.add_node(BaseNode402(n, eds)) for n in cfg.node_ids}
    emu_bus = can.Bus(interface="virtual", channel=channel)
    emu = Emulator(cfg, scenario, emu_bus)
    emu.start()
    try:
        bring_up_profile(net, nodes, profile, SYNC_S)
    finally:
        net.sync.stop()
        for node in nodes.values():
            node.rpdo.stop()
        emu.stop()
        net.disconnect()
        emu_bus.shutdown()


def enable_cst(net, nodes, sync_s: float) -> None:
    """canopen's own way through CiA 402 to OPERATION ENABLED in cyclic synchronous torque:
    NMT OPERATIONAL, its 402 state machine, SYNC and RPDO1 every ``sync_s``. Shared with
    tests/vcan/test_sim_interop.py."""
    for node in nodes.values():
        node.nmt.state = "OPERATIONAL"
        node.setup_402_state_machine()
    net.sync.start(sync_s)
    for node in nodes.values():
        node.rpdo[1].start(sync_s)
    for node in nodes.values():
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert node.statusword & 0x6F == 0x27


def torque_moves_them(nodes, per_mille_per_node: int, wait) -> None:
    """Node n commanded ``n * per_mille_per_node`` of rated torque: every link turns."""
    start = {n: node.tpdo[1]["Position actual value"].raw for n, node in nodes.items()}
    for n, node in nodes.items():
        node.rpdo[1]["Target torque"].raw = per_mille_per_node * n
    assert wait(
        lambda: all(
            node.tpdo[1]["Position actual value"].raw - start[n] > 20 for n, node in nodes.items()
        )
    )
