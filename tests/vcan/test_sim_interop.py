"""dedc-sim as its own process on a real SocketCAN vcan0, brought up by canopen's own master.

The same interoperability as tests/integration/test_sim_interop.py, across two processes:
`python -m sim_device --interface socketcan --channel vcan0` and, in this process,
`canopen.Network` with `BaseNode402` nodes loaded from config/drive.eds.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError

from dedc_hil.fieldbus.profile import load_profile
from tests.integration.test_sim_interop import bring_up_profile, enable_cst, torque_moves_them

ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "config" / "drive.eds"
SYNC_S = 0.01


# canopen sends SYNC and every RPDO from separate threads that drift apart under load; on
# the guest's one shared CPU the RPDO watchdog gets a generous 100 SYNCs for it.
CANOPEN_WATCHDOG = "{max_syncs_without_rpdo: 100, sync_timeout_s: 2.0}"


def start_sim(
    tmp_path: Path,
    mode: str = "lockstep",
    watchdog: str = CANOPEN_WATCHDOG,
    profile: str | None = None,
) -> subprocess.Popen:
    """dedc-sim with config/drive.eds, or emulating ``profile`` (its EDS, its units)."""
    cfg = tmp_path / "sim.yaml"
    text = f"mode: {mode}\nheartbeat_ms: 50\nwatchdog: {watchdog}\n"
    if profile is None:
        text += f"eds: {EDS}\n"
    else:
        text += f"drive: {{profile: {profile}}}\n"
    cfg.write_text(text)
    with open(tmp_path / "sim.log", "w") as log:  # the child keeps its own copy of the fd
        return subprocess.Popen(
            [sys.executable, "-m", "sim_device", "--config", str(cfg)]
            + ["--interface", "socketcan", "--channel", "vcan0"],
            cwd=ROOT,
            stderr=log,
        )


def stop_sim(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def wait(predicate, timeout_s=5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.fixture(params=["lockstep", "realtime"])
def rig(request, tmp_path):
    net = canopen.Network()
    net.connect(interface="socketcan", channel="vcan0")
    nodes, bootups = {}, []
    for node_id in (1, 2, 3):
        node = BaseNode402(node_id, str(EDS))
        net.add_node(node)
        node.nmt.add_heartbeat_callback(lambda state, n=node_id: bootups.append((n, state)))
        nodes[node_id] = node
    proc = start_sim(tmp_path, request.param)
    try:
        assert wait(lambda: {n for n, s in bootups if s == 0} == {1, 2, 3}, 60.0), (
            tmp_path / "sim.log"
        ).read_text()
        yield net, nodes, proc
    finally:
        net.sync.stop()
        for node in nodes.values():
            node.rpdo.stop()
        code = stop_sim(proc)
        net.disconnect()
        log = (tmp_path / "sim.log").read_text()
        assert code == 0, log
        assert "Traceback" not in log


def test_canopen_master_brings_the_drives_up_across_processes(rig):
    net, nodes, proc = rig
    for node in nodes.values():
        assert node.sdo[0x1000].raw == 0x00020192
        assert node.sdo[0x6075].raw == 2000
        assert node.sdo[0x608F][1].raw == 4096
        assert node.sdo[0x608F][2].raw == 1
    with pytest.raises(SdoAbortedError) as info:
        nodes[1].sdo.upload(0x2000, 0)
    assert info.value.code == 0x06020000
    # PDOs: read, then change TPDO1's mapping and save, then read back
    node = nodes[1]
    node.tpdo.read()
    node.rpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x6077]
    assert [v.index for v in node.rpdo[1].map] == [0x6040, 0x6071]
    tpdo = node.tpdo[1]
    tpdo.clear()
    for index in (0x6041, 0x6064, 0x6078):
        tpdo.add_variable(index)
    tpdo.trans_type = 1
    tpdo.enabled = True
    tpdo.save()
    node.tpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064, 0x6078]

    enable_cst(net, nodes, SYNC_S)
    torque_moves_them(nodes, 100, wait)
    assert wait(lambda: nodes[1].tpdo[1]["Current actual value"].raw == 100)
    assert nodes[3].tpdo[1]["Torque actual value"].raw == 300


@pytest.mark.parametrize("profile", ["rated_torque_mismatch", "geared_velocity", "fixed_mapping"])
def test_canopen_master_brings_up_each_new_profile_across_processes(tmp_path, profile):
    """The profiles besides config/drive.eds's (whose cases are above), across processes."""
    net = canopen.Network()
    net.connect(interface="socketcan", channel="vcan0")
    eds = load_profile(profile).eds
    nodes, bootups = {}, []
    for node_id in (1, 2, 3):
        node = net.add_node(BaseNode402(node_id, eds))
        node.nmt.add_heartbeat_callback(lambda state, n=node_id: bootups.append((n, state)))
        nodes[node_id] = node
    proc = start_sim(tmp_path, profile=profile)
    try:
        assert wait(lambda: {n for n, s in bootups if s == 0} == {1, 2, 3}, 60.0), (
            tmp_path / "sim.log"
        ).read_text()
        bring_up_profile(net, nodes, profile, SYNC_S, wait)
    finally:
        net.sync.stop()
        for node in nodes.values():
            node.rpdo.stop()
        code = stop_sim(proc)
        net.disconnect()
    log = (tmp_path / "sim.log").read_text()
    assert code == 0, log
    assert "Traceback" not in log
