"""dedc-sim on vcan0 against the minimal master: physics through the bus, and the watchdog.

The emulator runs as its own process (`python -m sim_device --interface socketcan`), the
master in this one; lockstep, so the physics check is exact whatever the guest's timing.
"""

from __future__ import annotations

import math
import time

import can
import numpy as np
import pytest

from dedc_hil.control import units
from dedc_hil.fieldbus.cia402 import EmcyCode, State402
from dedc_hil.resources import table_ii_plant
from sim_device.minimaster import MiniMaster
from tests.vcan.test_sim_interop import start_sim, stop_sim

# dedc-sim without a scenario runs these links (config/sim.yaml: plant null).
TABLE_II = [(link.K, link.J, link.B) for link in table_ii_plant().links]
N_SYNCS = 5


@pytest.fixture
def sim(tmp_path):
    """Start dedc-sim with a watchdog config; returns a MiniMaster once all have booted."""
    bus = can.Bus(interface="socketcan", channel="vcan0")
    procs = []

    def start(watchdog="{max_syncs_without_rpdo: 5, sync_timeout_s: 1.0}"):
        proc = start_sim(tmp_path, "lockstep", watchdog)
        procs.append(proc)
        want = {0x701, 0x702, 0x703}
        end = time.monotonic() + 60
        while want and time.monotonic() < end:
            msg = bus.recv(0.2)
            if msg is not None and msg.arbitration_id in want and bytes(msg.data) == b"\x00":
                want.discard(msg.arbitration_id)
        assert not want, (tmp_path / "sim.log").read_text()
        return MiniMaster(bus, (1, 2, 3), timeout_s=5.0)

    yield start
    try:
        for proc in procs:
            assert stop_sim(proc) == 0, (tmp_path / "sim.log").read_text()  # SIGTERM: clean
    finally:
        bus.shutdown()


def test_current_step_across_processes_matches_the_closed_form(sim):
    m = sim()
    m.start_and_enable()
    targets = {1: 250, 2: -400, 3: 120}
    cmd = {n: (0x0F, targets[n]) for n in (1, 2, 3)}
    for n, (cw, tq) in cmd.items():
        m.rpdo(n, cw, tq)
    rows = [m.cycle(cmd) for _ in range(400)]
    t = np.arange(1, 401) * 0.001
    for j, node in enumerate((1, 2, 3)):
        K, J, B = TABLE_II[j]
        i = float(units.per_mille_to_current(targets[node], 2.0))
        a, p = K * i / B, B / J
        exact = a * (t - (1 - np.exp(-p * t)) / p) * 4096 / (2 * math.pi)
        counts = np.array([r[node].position for r in rows])
        assert np.max(np.abs(counts - exact)) <= 0.5 + 1e-6  # within quantisation
        assert np.array_equal(counts, np.rint(exact).astype(np.int64))
        assert {r[node].torque for r in rows} == {targets[node]}


def test_watchdog_zero_current_within_n_syncs_when_rpdos_stop(sim):
    m = sim()
    m.start_and_enable()
    cmd = {n: (0x0F, 300) for n in (1, 2, 3)}
    for _ in range(10):
        m.cycle(cmd)
    history = [m.cycle() for _ in range(N_SYNCS + 3)]  # SYNC goes on, the RPDOs stop
    for node in (1, 2, 3):
        torques = [h[node].torque for h in history]
        assert 0 in torques[: N_SYNCS + 1], torques
        first = torques.index(0)
        assert all(t == 0 for t in torques[first:])
        assert history[-1][node].state is State402.FAULT
    assert {(n, c) for n, c, *_ in m.emcy} == {(n, EmcyCode.RPDO_TIMEOUT) for n in (1, 2, 3)}


def test_watchdog_master_gone_entirely(sim):
    m = sim("{max_syncs_without_rpdo: 5, sync_timeout_s: 0.2}")
    m.start_and_enable()
    for _ in range(10):
        m.cycle({n: (0x0F, 300) for n in (1, 2, 3)})
    m.drain(1.5)  # nothing from the master: no SYNC, no RPDO
    assert {(n, c) for n, c, *_ in m.emcy} == {(n, EmcyCode.COMMUNICATION) for n in (1, 2, 3)}
    # the master is back: the drives report FAULT with the current at 0
    rows = m.cycle()
    assert all(r.state is State402.FAULT and r.torque == 0 for r in rows.values())
