"""Fault injection (config plan, control socket, signals) and truth recording."""

from __future__ import annotations

import json
import os
import stat
import time
import uuid
from dataclasses import replace

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from dedc_hil.config import ConfigError, from_mapping
from dedc_hil.fieldbus.cia402 import EmcyCode, NmtState, State402
from sim_device import control
from sim_device.config import Faults, FaultSpec, default_config
from sim_device.emulator import Emulator
from sim_device.fault_effects import FLOOD_BURST_MAX
from sim_device.minimaster import MasterTimeout, MiniMaster
from sim_device.truth import McapTruth
from tests.integration.test_sim_physics import Rig, make_scenario
from tests.unit.helpers import TABLE_II


def cfg_with(*specs, **changes):
    base = default_config()
    plan = tuple(from_mapping(FaultSpec, s, "fault") for s in specs)
    faults = replace(base.faults, plan=plan)
    return replace(base, faults=faults, **changes)


def run_cycles(rig: Rig, n: int, torque=100, timeout_s=2.0):
    """Cycle n times; a missing TPDO is recorded as None for that node."""
    m = rig.master
    m.start_and_enable()
    out = []
    cmd = {node: (0x0F, torque) for node in m.node_ids}
    for _ in range(n):
        m.sync()
        got = {}
        try:
            got = m.collect(timeout_s)
        except MasterTimeout:
            pass
        out.append(got)
        for node, (cw, tq) in cmd.items():
            m.rpdo(node, cw, tq)
        m.cycles += 1
    return out


def tpdos_of_one_sync(bus: can.BusABC, last: int = 3, timeout_s: float = 2.0) -> set[int]:
    """Nodes whose TPDO1 came for one SYNC. The emulator sends them in node order, so once
    the last node's is in, a missing one was dropped, not late (no timing guess needed)."""
    got: set[int] = set()
    end = time.monotonic() + timeout_s
    while last not in got and time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None and 0x181 <= msg.arbitration_id <= 0x183:
            got.add(msg.arbitration_id - 0x180)
    return got


def test_drop_tpdo_in_a_cycle_range():
    with Rig(make_scenario()) as rig:
        rig.master.start_and_enable()
        k_start = rig.emu.bank.k + 3
        rig.emu.submit(
            {
                "op": "inject",
                "fault": {
                    "kind": "drop_tpdo",
                    "nodes": [2],
                    "from_cycle": k_start,
                    "until_cycle": k_start + 4,
                },
            }
        )
        seen = []
        for _ in range(10):
            rig.master.sync()
            got = tpdos_of_one_sync(rig.master_bus)
            assert {1, 3} <= got
            seen.append(2 in got)
            for n in rig.master.node_ids:
                rig.master.rpdo(n, 0x0F, 0)
        assert seen == [True, True, False, False, False, False, True, True, True, True]
        assert rig.emu.counters["tpdo_dropped"] == 4


def test_drop_tpdo_with_probability_is_seeded_and_repeatable():
    spec = {"kind": "drop_tpdo", "nodes": [1], "probability": 0.3}

    def pattern(seed):
        cfg = cfg_with(spec)
        cfg = replace(cfg, faults=replace(cfg.faults, seed=seed))
        with Rig(make_scenario(), cfg=cfg) as rig:
            rig.emu.faults.clear()
            rig.master.start_and_enable()
            rig.emu.submit({"op": "inject", "fault": dict(spec, from_cycle=0)})
            rows = []
            for _ in range(60):
                rig.master.sync()
                got = tpdos_of_one_sync(rig.master_bus)
                assert {2, 3} <= got
                rows.append(1 in got)
                for n in rig.master.node_ids:
                    rig.master.rpdo(n, 0x0F, 0)
            return rows

    a, b, c = pattern(7), pattern(7), pattern(8)
    assert a == b
    assert a != c
    assert 5 <= a.count(False) <= 35


def test_delay_tpdo():
    spec = {"kind": "delay_tpdo", "nodes": [3], "delay_s": 0.03}
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        m = rig.master
        for node in m.node_ids:
            m.sdo_download(node, 0x6060, 0, 10, 1)
        m.nmt(0x01)
        m.sync()
        t0 = time.monotonic()
        arrivals = {}
        while len(arrivals) < 3 and time.monotonic() - t0 < 1.0:
            msg = rig.master_bus.recv(0.1)
            if msg is not None and 0x181 <= msg.arbitration_id <= 0x183:
                arrivals[msg.arbitration_id - 0x180] = time.monotonic() - t0
        assert arrivals[3] >= 0.03 > arrivals[1]
        assert rig.emu.counters["tpdo_delayed"] == 1


def test_freeze_and_glitch_encoder():
    specs = (
        {"kind": "freeze_encoder", "nodes": [1], "from_cycle": 30, "until_cycle": 60},
        {"kind": "glitch_encoder", "nodes": [2], "from_cycle": 40, "until_cycle": 41, "counts": 77},
    )
    with Rig(make_scenario(), cfg=cfg_with(*specs)) as rig:
        rows = run_cycles(rig, 80, torque=500)
    pos1 = [r[1].position for r in rows]
    pos2 = [r[2].position for r in rows]
    # rows[i] is the sample of cycle ks[i]; the freeze holds node 1 over cycles 30..59
    ks = list(range(rig.emu.bank.k - len(rows) + 1, rig.emu.bank.k + 1))
    frozen = [p for k, p in zip(ks, pos1, strict=True) if 30 <= k < 60]
    assert len(set(frozen)) == 1
    after = [p for k, p in zip(ks, pos1, strict=True) if k >= 60]
    assert after[0] > frozen[0]
    # the glitch: node 2 reads 77 counts more for exactly one sample
    i40 = ks.index(40)
    assert pos2[i40] - pos2[i40 - 1] > 70
    assert pos2[i40 + 1] - pos2[i40 - 1] < 40


def test_glitch_beyond_plausibility_is_an_encoder_fault():
    checks = replace(default_config().checks, encoder_max_step_counts=200)
    spec = {"kind": "glitch_encoder", "nodes": [3], "from_cycle": 25, "counts": 5000}
    with Rig(make_scenario(), cfg=cfg_with(spec, checks=checks)) as rig:
        rows = run_cycles(rig, 40)
        assert rows[-1][3].state is State402.FAULT
        assert rows[-1][1].state is State402.OPERATION_ENABLED
        assert (3, EmcyCode.INCREMENTAL_SENSOR_1) in {(n, c) for n, c, *_ in rig.master.emcy}


@pytest.mark.parametrize(
    "name,code",
    [
        ("overcurrent", 0x2310),
        ("following_error", 0x8611),
        ("encoder", 0x7305),
        ("generic", 0x1000),
    ],
)
def test_drive_fault_at_time_t(name, code):
    spec = {"kind": "drive_fault", "nodes": [2], "t_s": 0.03, "fault": name}  # cycle 30
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        rows = run_cycles(rig, 40)
        k_fault = 30
        ks = list(range(rig.emu.bank.k - len(rows) + 1, rig.emu.bank.k + 1))
        states = {k: r[2].state for k, r in zip(ks, rows, strict=True)}
        assert states[k_fault - 1] is State402.OPERATION_ENABLED
        assert states[k_fault] is State402.FAULT
        assert rows[-1][2].torque == 0 and rows[-1][1].torque == 100
        assert [(n, c) for n, c, *_ in rig.master.emcy] == [(2, code)]


def test_overcurrent_trip():
    checks = replace(default_config().checks, overcurrent_trip_syncs=5)
    links = [dict(TABLE_II[0], current_limit_A=0.5), *TABLE_II[1:]]
    with Rig(make_scenario(links=links), cfg=replace(default_config(), checks=checks)) as rig:
        rows = run_cycles(rig, 10, torque=600)  # 1.2 A asked, 0.5 A allowed on link 1
        assert rows[-1][1].state is State402.FAULT
        assert rows[-1][2].state is State402.OPERATION_ENABLED
        assert (1, EmcyCode.CONTINUOUS_OVER_CURRENT) in {(n, c) for n, c, *_ in rig.master.emcy}


def test_silent_node_sends_nothing():
    spec = {"kind": "silent", "nodes": [1], "from_cycle": 0}
    cfg = cfg_with(spec, heartbeat_ms=10)
    with Rig(make_scenario(), cfg=cfg) as rig:
        m = rig.master
        m.drain(0.2)
        assert {n for n, _ in m.heartbeats} == {2, 3}  # and no boot-up of node 1 either
        m.nmt(0x01)
        m.sync()
        assert tpdos_of_one_sync(rig.master_bus) == {2, 3}
        rig.emu.submit({"op": "clear"})
        m.heartbeats.clear()
        m.sync()
        m.collect(2.0)  # all three again
        end = time.monotonic() + 2.0
        while 1 not in {n for n, _ in m.heartbeats} and time.monotonic() < end:
            m.drain(0.02)
        assert 1 in {n for n, _ in m.heartbeats}


def test_wrong_dlc_tpdo():
    spec = {"kind": "wrong_dlc", "nodes": [2], "from_cycle": 0, "dlc": 5}
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        m = rig.master
        m.keep_other = True
        m.nmt(0x01)
        m.sync()
        with pytest.raises(MasterTimeout):
            m.collect(0.2)
        end = time.monotonic() + 5.0
        while not any(msg.arbitration_id == 0x182 for msg in m.other) and time.monotonic() < end:
            m.drain(0.02)
        bad = [msg for msg in m.other if msg.arbitration_id == 0x182]
        assert bad and all(len(msg.data) == 5 for msg in bad)


def test_flood_at_a_rate():
    spec = {"kind": "flood", "rate_hz": 1000, "can_id": 0x7F0, "from_cycle": 0}
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        counters = rig.emu.counters
        while rig.master_bus.recv(0.0) is not None:  # what came before the window
            pass
        t0, sent0 = time.monotonic(), counters["flood_sent"]
        n = 0
        while time.monotonic() - t0 < 1.0:
            msg = rig.master_bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x7F0:
                n += 1
        t1, sent1 = time.monotonic(), counters["flood_sent"]
        while (msg := rig.master_bus.recv(0.0)) is not None:  # sent in the window, still queued
            n += msg.arbitration_id == 0x7F0
        # and the drives still answer while it floods
        rig.master.nmt(0x01)
        rig.master.cycle()
    # nothing lost between the emulator and the master (a frame sent between the drain and
    # the first count, or after the last count, is received but not in the difference)
    assert 0 <= n - (sent1 - sent0) <= 2, (n, sent1 - sent0)
    # On its absolute schedule it falls behind by at most one burst (then catches up), and a
    # stall of this machine's (up to ~100 ms: 100 frames at 1 kHz) holds back what is due in
    # it: the frames sent in the window are its rate's, less what it is behind by at the end
    # (more by what it was behind at the start: at most a burst, caught up). A flood
    # 25 % slow is 250 frames off.
    off = (sent1 - sent0) - 1000 * (t1 - t0)
    assert abs(off) <= FLOOD_BURST_MAX + 100, (sent1 - sent0, t1 - t0)


def test_fault_spec_errors_are_one_line():
    with pytest.raises(ConfigError, match=r"^fault\.kind: expected one of"):
        from_mapping(FaultSpec, {"kind": "explode"}, "fault")
    with pytest.raises(ConfigError, match=r"^fault\.until_cycle: must be > from_cycle"):
        from_mapping(FaultSpec, {"kind": "silent", "from_cycle": 5, "until_cycle": 5}, "fault")
    with pytest.raises(ConfigError, match="delay_s"):
        from_mapping(FaultSpec, {"kind": "delay_tpdo"}, "fault")


# -- the control socket ---------------------------------------------------------------------


def test_control_socket_protocol(tmp_path):
    path = tmp_path / "sim.sock"
    channel = f"ctl-{uuid.uuid4()}"
    bus = can.Bus(interface="virtual", channel=channel)
    cfg = default_config()
    emu = Emulator(cfg, make_scenario(), bus)
    try:
        with emu, control.ControlServer(path, emu.submit):
            assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
            assert stat.S_ISSOCK(os.stat(path).st_mode)
            reply = control.request(
                path, {"op": "inject", "fault": {"kind": "silent", "nodes": [3], "until_cycle": 9}}
            )
            assert reply["ok"] and reply["id"] == 1 and reply["from_cycle"] == 0
            assert control.request(path, {"op": "list"})["faults"] == [
                {"id": 1, "kind": "silent", "nodes": [3], "from_cycle": 0, "until_cycle": 9}
            ]
            status = control.request(path, {"op": "status"})
            assert status["ok"] and set(status["nodes"]) == {"1", "2", "3"}
            assert status["nodes"]["1"]["state"] == "SWITCH ON DISABLED"
            bad = control.request(path, {"op": "inject", "fault": {"kind": "silent", "nodes": [9]}})
            assert not bad["ok"] and "not emulated" in bad["error"]
            bad = control.request(path, {"op": "inject", "fault": {"kind": "nope"}})
            assert not bad["ok"] and bad["error"].startswith("fault.kind:")
            assert not control.request(path, {"op": "dance"})["ok"]
            assert control.request(path, {"op": "clear"}) == {"ok": True, "removed": 1}
            # not JSON, and a line that is not an object
            import socket

            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
                s.connect(str(path))
                s.sendall(b"not json\n[1, 2]\n")
                lines = b""
                while lines.count(b"\n") < 2:
                    lines += s.recv(4096)
            first, second = (json.loads(x) for x in lines.splitlines()[:2])
            assert not first["ok"] and "not JSON" in first["error"]
            assert not second["ok"]
            assert control.request(path, {"op": "stop"}) == {"ok": True}
            emu._thread.join(2.0)
            assert not emu._thread.is_alive()
        assert not path.exists()
    finally:
        bus.shutdown()


def test_control_socket_refuses_to_replace_a_regular_file(tmp_path):
    path = tmp_path / "not-a-socket"
    path.write_text("keep me")
    with pytest.raises(OSError, match="not a socket"):
        control.ControlServer(path, lambda r: r).start()
    assert path.read_text() == "keep me"


# -- truth recording --------------------------------------------------------------------------


def test_truth_mcap_has_every_period(tmp_path):
    out = tmp_path / "truth.mcap"
    metadata = {"version": "test", "config": "{}", "scenario": "bus physics", "mode": "lockstep"}
    channel = f"truth-{uuid.uuid4()}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    master_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emu = Emulator(default_config(), make_scenario(), emu_bus, truth=McapTruth(out, metadata))
        with emu:
            m = MiniMaster(master_bus)
            m.start_and_enable()
            for _ in range(50):
                m.cycle({n: (0x0F, 200) for n in m.node_ids})
            k = emu.bank.k
    finally:
        emu_bus.shutdown()
        master_bus.shutdown()
    with open(out, "rb") as f:
        reader = make_reader(f)
        rows = [
            (json.loads(msg.data), msg.log_time)
            for schema, channel_, msg in reader.iter_messages(topics=["/sim/truth"])
        ]
    assert len(rows) == k
    assert [r["seq"] for r, _ in rows] == list(range(k))
    assert [t for _, t in rows] == [s * 1_000_000 for s in range(k)]
    assert set(rows[0][0]) == {"seq", "t", "q", "dq", "i", "d_in", "d_out"}
    assert rows[-1][0]["i"] == [0.4, 0.4, 0.4]
    assert np.all(np.diff([r["q"][0] for r, _ in rows[-40:]]) > 0)


def test_faults_config_validation():
    with pytest.raises(ConfigError, match=r"faults\.plan\[0\]\.nodes: node 7 is not emulated"):
        from_mapping(
            type(default_config()), {"faults": {"plan": [{"kind": "silent", "nodes": [7]}]}}
        )
    assert Faults().plan == ()


@pytest.mark.parametrize(("window_us", "sent"), [(10_000, False), (50_000, True), (0, True)])
def test_sync_window_0x1007_holds_back_a_tpdo_that_would_be_late(window_us, sent):
    """CiA 301: a synchronous TPDO that cannot go out within the window after its SYNC is
    not sent, so a master can never take it for a later cycle's sample (0 = no window)."""
    spec = {"kind": "delay_tpdo", "nodes": [3], "delay_s": 0.03}
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        m = rig.master
        for node in m.node_ids:
            m.sdo_download(node, 0x6060, 0, 10, 1)
        m.sdo_download(3, 0x1007, 0, window_us, 4)
        m.nmt(0x01)
        m.sync()
        seen = set()
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            msg = rig.master_bus.recv(0.05)
            if msg is not None and 0x181 <= msg.arbitration_id <= 0x183:
                seen.add(msg.arbitration_id - 0x180)
        counters = rig.emu.counters
    assert {1, 2} <= seen
    assert (3 in seen) is sent
    assert counters["tpdo_outside_window"] == (0 if sent else 1)
    assert counters["tpdo_delayed"] == (1 if sent else 0)


def test_reset_fault_reboots_the_node_at_its_cycle():
    spec = {"kind": "reset", "nodes": [2], "from_cycle": 30}
    with Rig(make_scenario(), cfg=cfg_with(spec)) as rig:
        rows = run_cycles(rig, 40, timeout_s=0.2)
        node2 = rig.emu.by_id[2]
        k_end = rig.emu.bank.k
        nmt, state = node2.nmt, node2.state
        others = {rig.emu.by_id[n].state for n in (1, 3)}
    ks = list(range(k_end - len(rows) + 1, k_end + 1))
    with_2 = [k for k, row in zip(ks, rows, strict=True) if 2 in row]
    assert max(with_2) == 29  # no TPDO from the cycle of the reset on
    assert others == {State402.OPERATION_ENABLED}  # the others go on
    assert nmt == NmtState.PRE_OPERATIONAL and state is State402.SWITCH_ON_DISABLED
