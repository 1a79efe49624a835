"""Physics through the bus: per-mille current out, encoder counts back, against closed forms.

Lockstep on the `virtual` bus with the minimal master (SYNC, TPDOs, RPDOs per cycle). The
command of the RPDO sent after TPDO k is applied over [t_k, t_k+1); the TPDO of SYNC k+m
then reports q(m T) of the closed-form step response, quantised to the nearest count.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import replace

import can
import numpy as np
import pytest

from dedc_hil.config import Scenario, from_mapping
from dedc_hil.control import units
from dedc_hil.plant.links import LinkBank
from sim_device.config import default_config
from sim_device.emulator import Emulator
from sim_device.minimaster import MiniMaster
from sim_device.truth import MemoryTruth
from tests.unit.helpers import TABLE_II

CPR = 4096
I_RATED = 2.0


def make_scenario(links=TABLE_II, **extra) -> Scenario:
    data = {
        "name": "bus physics",
        "period_s": 0.001,
        "duration_s": 1.0,
        "plant": {"links": list(links)},
        "controller": {
            "desired_model": {"K": 0.0259, "J": 0.0005, "B": 0.001},
            "current_limit_A": 10.0,
            "open_loop": {"current_A": 0.0},
        },
        "trajectory": {"kind": "hold"},
        "drive": {"encoder_counts_per_rev": CPR, "rated_current_A": I_RATED},
    }
    data.update(extra)
    return from_mapping(Scenario, data)


class Rig:
    def __init__(self, scenario: Scenario, cfg=None, mode="lockstep"):
        self.cfg = cfg or default_config()
        channel = f"phys-{uuid.uuid4()}"
        self.emu_bus = can.Bus(interface="virtual", channel=channel)
        self.master_bus = can.Bus(interface="virtual", channel=channel)
        self.truth = MemoryTruth()
        self.emu = Emulator(self.cfg, scenario, self.emu_bus, truth=self.truth, mode=mode)
        self.master = MiniMaster(self.master_bus, self.cfg.node_ids)

    def __enter__(self):
        self.emu.start()
        return self

    def __exit__(self, *exc):
        self.emu.stop()
        self.emu_bus.shutdown()
        self.master_bus.shutdown()


def closed_form(K, J, B, i, t):
    a, p = K * i / B, B / J
    return a * (np.asarray(t) - (1.0 - np.exp(-p * np.asarray(t))) / p)


def step_run(targets: dict[int, int], n_cycles: int, scenario=None):
    """Enable, then hold per-mille targets; returns (k of the step, samples per cycle)."""
    with Rig(scenario or make_scenario()) as rig:
        m = rig.master
        m.start_and_enable()
        k_step = m.cycles - 1  # the sample the step command follows
        cmd = {n: (0x0F, targets.get(n, 0)) for n in m.node_ids}
        for n, (cw, tq) in cmd.items():
            m.rpdo(n, cw, tq)
        rows = [m.cycle(cmd) for _ in range(n_cycles)]
        return k_step, rows, rig


def test_current_step_through_the_bus_matches_the_closed_form_within_one_count():
    targets = {1: 250, 2: -400, 3: 120}  # 0.1 % of 2 A: 0.5 A, -0.8 A, 0.24 A
    k_step, rows, rig = step_run(targets, 600)
    assert k_step > 0
    for j, node in enumerate((1, 2, 3)):
        link = TABLE_II[j]
        i = float(units.per_mille_to_current(targets[node], I_RATED))
        counts = np.array([r[node].position for r in rows])
        t = np.arange(1, len(rows) + 1) * 0.001  # sample k_step + m is m periods into the step
        exact = closed_form(link["K"], link["J"], link["B"], i, t) * CPR / (2 * math.pi)
        assert np.max(np.abs(counts - exact)) <= 0.5 + 1e-6
        assert np.array_equal(counts, np.rint(exact).astype(np.int64))
        assert abs(counts[-1]) > 50  # it moved
        assert {r[node].torque for r in rows} == {targets[node]}  # torque actual, 0.1 % rated
        assert all(r[node].statusword & 0x6F == 0x27 for r in rows)


def test_emulator_physics_is_bit_identical_to_linkbank_with_the_same_commands():
    targets = {1: 333, 2: -77, 3: 1000}
    k_step, rows, rig = step_run(targets, 300)
    records = rig.truth.records
    bank = LinkBank(make_scenario())
    n = np.array([targets[1], targets[2], targets[3]])
    expected = []
    for k in range(len(records)):
        pm = n if k >= k_step else np.zeros(3, dtype=np.int64)
        expected.append(bank.apply(units.per_mille_to_current(pm, I_RATED)))
    for got, want in zip(records, expected, strict=True):
        assert got.k == want.k
        for name in ("q", "dq", "i", "d_in", "d_out"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), (got.k, name)
    assert rig.truth.log_times_ns[:3] == [0, 1_000_000, 2_000_000]  # nominal t_k in lockstep


def test_lockstep_runs_are_deterministic():
    a = step_run({1: 100, 2: 200, 3: -300}, 200)
    b = step_run({1: 100, 2: 200, 3: -300}, 200)
    assert a[0] == b[0]
    assert [[(s.statusword, s.position, s.torque) for s in r.values()] for r in a[1]] == [
        [(s.statusword, s.position, s.torque) for s in r.values()] for r in b[1]
    ]


def test_gravity_load_through_the_bus_is_linkbanks_and_the_drive_holds_it():
    links = [dict(link) for link in TABLE_II]
    links[2].update(mass_kg=0.279, lever_m=0.05)  # the heaviest load of the paper's experiment
    sc = make_scenario(links=links)
    hold_pm = round(1000 * 0.279 * 9.80665 * 0.05 / links[2]["K"] / I_RATED)  # m g l / K
    plan = [hold_pm] * 300 + [0] * 300
    with Rig(sc) as rig:
        m = rig.master
        m.start_and_enable()
        k0 = m.cycles - 1
        seen = []
        for pm in plan:
            m.rpdo(3, 0x0F, pm)
            seen.append(m.cycle({1: (0x0F, 0), 2: (0x0F, 0), 3: (0x0F, pm)})[3].position)
    # the same commands straight into a LinkBank give the same readings, count for count
    bank = LinkBank(sc)
    currents = [0] * k0 + plan
    expected = []
    for k, pm in enumerate(currents):
        bank.apply(units.per_mille_to_current(np.array([0, 0, pm]), I_RATED))
        if k >= k0:
            expected.append(int(bank.measure().counts[2]))
    assert seen == expected
    held = seen[299] - seen[0]
    fall = seen[-1] - seen[300]
    assert fall < -100  # 0.3 s unpowered under 0.279 kg: the lever drops well over 100 counts
    assert abs(held) < abs(fall) / 2  # held up (it only coasts on what it gained while enabling)


def test_position_wraps_at_int32_through_the_bus():
    cpr = 1 << 22
    q0 = (2**31 - 3000) * 2 * math.pi / cpr
    links = [dict(TABLE_II[0], q0_rad=q0)] * 3
    sc = make_scenario(links=links, drive={"encoder_counts_per_rev": cpr, "rated_current_A": 2.0})
    with Rig(sc) as rig:
        m = rig.master
        m.start_and_enable()
        rows = [m.cycle({n: (0x0F, 1000) for n in m.node_ids}) for _ in range(200)]
    counts = [r[1].position for r in rows]
    unwrap = units.PositionUnwrapper(1)
    unwrapped = [int(unwrap.update(np.array([c]))[0]) for c in counts]
    assert counts[0] > 2**31 - 4000 and counts[-1] < 0  # the register wrapped
    assert all(b >= a for a, b in zip(unwrapped, unwrapped[1:], strict=False))  # monotonic
    assert unwrapped[-1] > 2**31


def test_max_current_clips_and_sets_internal_limit():
    links = [dict(link, current_limit_A=0.5) for link in TABLE_II]
    with Rig(make_scenario(links=links)) as rig:
        m = rig.master
        m.start_and_enable()
        m.cycle({n: (0x0F, 900) for n in m.node_ids})
        row = m.cycle({n: (0x0F, 900) for n in m.node_ids})
        assert rig.emu.by_id[1].max_current == 250  # 0x6073 from the link's 0.5 A
    assert row[1].torque == 250
    assert row[1].statusword & 0x0800  # internal limit active


def test_realtime_mode_follows_the_clock():
    cfg = replace(default_config(), mode="realtime")
    with Rig(make_scenario(), cfg=cfg, mode="realtime") as rig:
        m = rig.master
        time.sleep(0.3)
        assert rig.emu.bank.k == 0  # held until the first SYNC in OPERATION ENABLED ...
        m.start_and_enable()
        t0, k0 = time.monotonic(), rig.emu.bank.k
        assert k0 < 200  # ... which was the walk's last, not the emulator's start
        syncs = 0
        while time.monotonic() - t0 < 1.0:  # SYNCs as fast as the drives answer them
            m.cycle({n: (0x0F, 0) for n in m.node_ids})
            syncs += 1
        t1, k1 = time.monotonic(), rig.emu.bank.k
    # 1 ms periods, whatever the SYNC rate: one per elapsed ms. Each end may lag by the
    # emulator's 10 ms tick and a stall of this machine's (tens of ms): 60 periods in all,
    # whatever the window; over 1 s a clock 6 % off is past it.
    assert abs((k1 - k0) - (t1 - t0) / 0.001) < 60, (k1 - k0, t1 - t0, syncs)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_sync_counter_is_checked(mode):
    cfg = replace(default_config(), mode=mode)
    with Rig(make_scenario(), cfg=cfg, mode=mode) as rig:
        m = rig.master
        m.sync_counter = True
        m.start_and_enable()
        for _ in range(250):  # wraps 240 -> 1
            m.cycle()
        assert rig.emu.counters["sync_counter_jump"] == 0
        m._counter += 3  # skip three
        m.cycle()
        assert rig.emu.counters["sync_counter_jump"] == 1


def test_tpdo_transmission_type_n_sends_on_every_nth_sync():
    with Rig(make_scenario()) as rig:
        m = rig.master
        m.sdo_download(2, 0x1800, 2, 3, 1)  # node 2: every 3rd SYNC
        m.nmt(0x01)
        counts = {1: 0, 2: 0, 3: 0}

        def read(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                msg = rig.master_bus.recv(0.01)
                if msg is not None and 0x181 <= msg.arbitration_id <= 0x183:
                    counts[msg.arbitration_id - 0x180] += 1

        for _ in range(9):
            m.sync()
            read(0.02)
        read(0.3)
    assert counts == {1: 9, 2: 3, 3: 9}


def test_a_controlword_quick_stop_ends_as_0x605a_says(tmp_path):
    """0x605A 5..8 stay in QUICK STOP ACTIVE (the shipped EDS: 6); 1..4, CiA 402's default 2
    among them, stop and go on to SWITCH ON DISABLED (transition 12), as the abort connection
    does; before, a controlword 0x02 left every drive in QUICK STOP ACTIVE, where 0x0F would
    have enabled it again (a review of the emulator against the standard)."""
    import dataclasses
    import re

    from tests.integration.test_drive_profiles import DRIVE_EDS

    eds = re.sub(r"(\[605A\]\n(?:[^\n]+\n)*?DefaultValue=)6", r"\g<1>2", DRIVE_EDS)
    eds = re.sub(r"(\[605A\]\n(?:[^\n]+\n)*?AccessType=)ro", r"\g<1>rw", eds)
    assert eds != DRIVE_EDS
    (tmp_path / "qs2.eds").write_text(eds)
    for path, ends in ((None, "QUICK STOP ACTIVE"), (tmp_path / "qs2.eds", "SWITCH ON DISABLED")):
        cfg = default_config() if path is None else dataclasses.replace(
            default_config(), eds=str(path)
        )
        with Rig(make_scenario(), cfg) as rig:
            m = rig.master
            m.start_and_enable()
            rows = [m.cycle({1: (0x02, 0), 2: (0x0F, 0), 3: (0x0F, 0)}) for _ in range(3)]
            assert rows[-1][1].state.value == ends, (path, rows[-1][1])
            assert rows[-1][2].state.value == "OPERATION ENABLED"
