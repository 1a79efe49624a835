"""Kernel-timed SYNC (`cycle.sync: kernel`) on vcan0: the SocketCAN broadcast manager sends the
SYNC, the loop is woken by it, and a loop that stops servicing the bus stops the SYNCs.

- the BCM task sends exactly its count of SYNCs when nobody re-arms it, then nothing; a
  serviced clock re-arms it; stop() and closing the bus delete it (no SYNC after either);
- a daemon stopped dead (SIGSTOP) mid-run: the kernel sends at most kernel_sync_periods + 1
  SYNCs after its last RPDO (the SYNC of the cycle it stopped in, then the count), then none,
  and the emulator's drives fault on their SYNC timeout (EMCY 0x8100);
- a daemon run with kernel SYNC ends normally, and every SYNC on the bus while it cycled was
  the kernel's: the log's cycles and overruns account for them.
"""

from __future__ import annotations

import signal

import can
import numpy as np
import pytest

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bus import BusSettings, FieldBus
from dedc_hil.fieldbus.cia402 import EmcyCode
from dedc_hil.recorder.reader import read_log
from dedc_hil.runtime.cycle import CyclicIO
from dedc_hil.runtime.kernelsync import KernelSyncClock
from tests.vcan.test_faults_support import (
    CHANNEL,
    SCENARIOS,
    Daemon,
    Sim,
    _ids_filter,
    daemon_config,
    report,
)

PERIOD_NS = 10_000_000  # 100 Hz: what the one-CPU guest keeps up with in realtime
RT_SCENARIO = SCENARIOS / "hil_rt_100hz.yaml"
RT_CYCLE = {"max_missed_tpdo": 50, "tpdo_deadline_fraction": 0.9, "sync": "kernel"}
RT_FAULTS = {"max_following_error_rad": None, "max_saturated_s": None}


def _monitor() -> can.BusABC:
    ids = (0x080, 0x081, 0x082, 0x083, 0x201, 0x202, 0x203)
    return can.Bus(interface="socketcan", channel=CHANNEL, can_filters=_ids_filter(*ids))


def _syncs_until_silent(mon: can.BusABC, quiet_s: float, limit: int = 10_000) -> int:
    """SYNC frames until none came for ``quiet_s``."""
    n = 0
    while n < limit:
        msg = mon.recv(quiet_s)
        if msg is None:
            return n
        n += msg.arbitration_id == cia402.SYNC_ID
    return n


@pytest.fixture
def clock():
    bus = FieldBus(BusSettings(channel=CHANNEL, sync_rx=True))
    bus.open()
    io = CyclicIO(bus, (1, 2, 3))
    yield KernelSyncClock(bus, io, PERIOD_NS, count=10)
    bus.close()


def test_bcm_task_sends_its_count_unserviced_then_stops_and_is_deleted(clock):
    with _monitor() as mon:
        clock.start()
        # Nobody services it: count SYNCs (the first on arming), then silence.
        assert _syncs_until_silent(mon, quiet_s=0.5) == 10
        # Servicing finds it lapsed, restarts it, and ticks on its SYNCs (cycle numbers from
        # the SYNC times: consecutive SYNCs are consecutive cycles).
        ticks = [clock.wait_next() for _ in range(12)]
        assert clock.restarts == 1
        assert all(b.seq - a.seq == 1 + b.skipped for a, b in zip(ticks, ticks[1:], strict=False))
        assert all(t.sync_wall_ns is not None for t in ticks)
        # Re-armed every count/4 periods: 12 serviced, so still running past 10.
        got = 0
        while got < 3:  # the SYNCs while it was serviced, then three more
            msg = mon.recv(1.0)
            assert msg is not None, "the re-armed task stopped"
            got += msg.arbitration_id == cia402.SYNC_ID
        clock.stop()
        _syncs_until_silent(mon, quiet_s=0.01)  # what was on its way
        assert _syncs_until_silent(mon, quiet_s=0.3) == 0
        # Closing the bus deletes a running task too (python-can stops its periodic tasks).
        clock.start()
        msg = mon.recv(1.0)
        assert msg is not None and msg.arbitration_id == cia402.SYNC_ID
        clock.bus.close()
        _syncs_until_silent(mon, quiet_s=0.01)
        assert _syncs_until_silent(mon, quiet_s=0.3) == 0


COUNT = 8


def test_a_stalled_daemon_leaves_at_most_count_syncs_and_the_drives_stop(tmp_path):
    # An RPDO watchdog longer than the task's count: the kernel stops the SYNCs before it
    # could fire, so the drives stop on their SYNC timeout (the shipped 0.5 s). (With the
    # shipped 10-SYNC RPDO watchdog a starved guest faults them already at start-up.)
    sim = Sim(
        tmp_path,
        RT_SCENARIO,
        mode="realtime",
        watchdog={"max_syncs_without_rpdo": 30, "sync_timeout_s": 0.5},
    )
    try:
        cycle = {**RT_CYCLE, "kernel_sync_periods": COUNT}
        config = daemon_config(tmp_path, cycle=cycle, faults=RT_FAULTS)
        with _monitor() as mon:
            d = Daemon(tmp_path, config, RT_SCENARIO, "--mode", "realtime", "--duration", "0")
            try:
                syncs, timeout_s = 0, 60.0  # the first SYNC comes after bring-up
                after_rpdo, last_rpdo, emcy = 0, None, {}
                while syncs < 100:
                    msg = mon.recv(timeout_s)
                    assert msg is not None, d.stderr()
                    timeout_s = 5.0
                    syncs += msg.arbitration_id == cia402.SYNC_ID
                    if 0x201 <= msg.arbitration_id <= 0x203:
                        after_rpdo, last_rpdo = 0, msg.timestamp
                d.proc.send_signal(signal.SIGSTOP)
                # The daemon is stopped dead; the kernel's task goes on for what is armed.
                while True:
                    msg = mon.recv(1.0)
                    if msg is None:
                        break
                    if msg.arbitration_id == cia402.SYNC_ID:
                        after_rpdo += 1
                    elif 0x201 <= msg.arbitration_id <= 0x203:
                        after_rpdo, last_rpdo = 0, msg.timestamp
                    elif cia402.decode_emcy(bytes(msg.data))[0] == EmcyCode.COMMUNICATION:
                        emcy.setdefault(msg.arbitration_id - 0x80, msg.timestamp)
            finally:
                d.proc.kill()
                d.wait(10)
        states = {n: v["state"] for n, v in sim.status()["nodes"].items()}
        report(
            "daemon SIGSTOP, kernel SYNC",
            syncs_after_last_rpdo=after_rpdo,
            armed=COUNT,
            emcy_8100_after_last_rpdo_ms={
                n: round((t - last_rpdo) * 1e3, 1) for n, t in sorted(emcy.items())
            },
            states=sorted(set(states.values())),
        )
        assert last_rpdo is not None
        # kernel_sync_periods bounds the SYNCs the loop never serviced; the loop re-arms when
        # a SYNC opens its cycle, before that cycle's RPDOs, so stopped between the two it
        # leaves that SYNC and the count re-armed at it without commands: COUNT + 1 (9 seen
        # in CI, 2026-12-24).
        assert 1 <= after_rpdo <= COUNT + 1, after_rpdo
        assert sorted(emcy) == [1, 2, 3], (emcy, sim.log_text()[-2000:])
        assert "OPERATION ENABLED" not in states.values(), states
    finally:
        sim.stop()


def test_daemon_with_kernel_sync_runs_and_accounts_for_every_sync(tmp_path):
    # The kernel goes on sending while the guest starves the loop (stalls of 100 ms are common
    # under load): with the shipped RPDO watchdog (10 SYNCs) such a stall faults the drives,
    # which is the test above. Here the accounting is tested: 0.5 s of SYNCs without an RPDO.
    sim = Sim(tmp_path, RT_SCENARIO, mode="realtime", watchdog={"max_syncs_without_rpdo": 50})
    try:
        config = daemon_config(tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS, record={"can": False})
        d = Daemon(tmp_path, config, RT_SCENARIO, "--mode", "realtime", "--duration", "3")
        assert d.wait(120) == 0, d.stderr()
        assert "SYNC by the kernel (SocketCAN BCM)" in d.stderr()
        c = read_log(d.out).cycles
        n_cycles = 300
        skipped = int(np.sum(np.diff(c.seq) - 1))
        line = [ln for ln in d.stderr().splitlines() if "dedc-hil run:" in ln][-1]
        overruns = int(line.split("overruns ")[1].split(";")[0])
        late = c.late_us
        report(
            "daemon kernel SYNC, 3 s at 100 Hz",
            cycles=len(c.seq),
            overruns=overruns,
            late_us_p50=round(float(np.percentile(late, 50)), 1),
            late_us_p99=round(float(np.percentile(late, 99)), 1),
        )
        assert len(c.seq) > n_cycles // 2
        assert np.all(np.diff(c.seq) >= 1) and np.all(late >= 0)
        # Every SYNC the kernel sent while the loop ran is a cycle or a counted overrun.
        counted = skipped + (n_cycles - 1 - int(c.seq[-1]))
        assert counted <= overruns <= counted + int(c.seq[0]), (overruns, counted, int(c.seq[0]))
        # The log time is the SYNC's kernel receive time: a period per cycle number. Not a
        # fixed grid: the BCM sets each expiry from the time its timer ran (bcm.c
        # bcm_tx_set_expiry), so its timer latency adds to every period.
        period_ms = np.diff(c.log_time_ns) / 1e6 / np.diff(c.seq)
        report("kernel SYNC period", median_ms=round(float(np.median(period_ms)), 3))
        assert 9.5 < np.median(period_ms) < 10.5
    finally:
        sim.stop()
