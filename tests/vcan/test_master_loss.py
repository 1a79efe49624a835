"""Loss of the master on vcan0: `dedc-hil run` SIGKILLed mid-run, dedc-sim as a second process
with its own watchdogs off (no RPDO-count watchdog, no SYNC timeout): only the drives' heartbeat
consumer 0x1016, which the daemon wrote at bring-up, can stop them, by 0x6007 (quick stop).

The bound: the consumer time (master.consumer_time_ms, by default 3 x heartbeat_ms = 150 ms)
after the last heartbeat frame the daemon's kernel sent, plus one 10 ms period for the truth
recording to show the current at 0. Measured from kernel frame timestamps (CLOCK_REALTIME) and
the emulator's truth recording mapped onto the same clock.
"""

from __future__ import annotations

import time

import can
import numpy as np
import pytest
import yaml

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import EmcyCode
from tests.vcan.test_faults_support import (
    CHANNEL,
    SCENARIOS,
    Daemon,
    Sim,
    _ids_filter,
    daemon_config,
    realtime_k,
    report,
)

RT_SCENARIO = SCENARIOS / "hil_rt_100hz.yaml"
PERIOD_S = 0.01
HEARTBEAT_MS = 50
CONSUMER_MS = 3 * HEARTBEAT_MS  # config/dedc-hil.yaml: consumer_time_ms null = 3 x heartbeat
# Realtime in the one-CPU guest: no control checks and patient TPDO holding (as test_faults_bus)
RT_CYCLE = {"max_missed_tpdo": 50, "tpdo_deadline_fraction": 0.9}
RT_FAULTS = {"max_following_error_rad": None, "max_saturated_s": None}
NO_OWN_WATCHDOG = {"max_syncs_without_rpdo": 0, "sync_timeout_s": 0.0}


@pytest.fixture
def sim(tmp_path):
    s = Sim(tmp_path, _sine(tmp_path), mode="realtime", watchdog=NO_OWN_WATCHDOG)
    yield s
    s.stop()


def _sine(tmp):
    """hil_rt_100hz following a sine, so the drives carry a current when the master dies."""
    data = yaml.safe_load(RT_SCENARIO.read_text())
    data["trajectory"] = {"kind": "sine", "q0_rad": 0.0, "amplitude_rad": 0.5, "freq_hz": 0.5}
    path = tmp / "rt_sine.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_sigkill_of_the_daemon_quick_stops_the_drives_through_0x1016(tmp_path, sim):
    # The product's consumer time (3 x heartbeat), not the harness's patient one.
    master = {"consumer_time_ms": None}
    config = daemon_config(tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS, master=master)
    scenario = _sine(tmp_path)
    heartbeat_ns: list[int] = []
    emcy: dict[int, int] = {}  # node -> kernel time (ns) of its EMCY 0x8130
    with can.Bus(
        interface="socketcan",
        channel=CHANNEL,
        can_filters=_ids_filter(0x080, 0x77F, 0x081, 0x082, 0x083),
    ) as bus:
        d = Daemon(tmp_path, config, scenario, "--mode", "realtime", "--duration", "0")
        syncs = 0
        timeout_s = 60.0  # the first frame comes after start-up and bring-up
        while syncs < 200:
            msg = bus.recv(timeout_s)
            assert msg is not None, d.stderr()
            timeout_s = 5.0
            syncs += msg.arbitration_id == 0x080
            if msg.arbitration_id == 0x77F:
                heartbeat_ns.append(round(msg.timestamp * 1e9))
        d.proc.kill()
        assert d.wait(10) == -9
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(emcy) < 3:
            msg = bus.recv(0.2)
            if msg is None:
                continue
            if msg.arbitration_id == 0x77F:
                heartbeat_ns.append(round(msg.timestamp * 1e9))  # still queued at the kill
            elif 0x081 <= msg.arbitration_id <= 0x083:
                code = cia402.decode_emcy(bytes(msg.data))[0]
                if code == EmcyCode.HEARTBEAT:
                    emcy.setdefault(msg.arbitration_id - 0x80, round(msg.timestamp * 1e9))
    assert len(heartbeat_ns) > 10 and sorted(emcy) == [1, 2, 3], (emcy, sim.log_text()[-2000:])
    gaps_ms = np.diff(heartbeat_ns) / 1e6
    last_hb = heartbeat_ns[-1]
    emcy_ms = {n: (t - last_hb) / 1e6 for n, t in emcy.items()}
    states = {n: v["state"] for n, v in sim.status()["nodes"].items()}
    assert set(states.values()) == {"QUICK STOP ACTIVE"}, states  # 0x605A = 6: stay there
    assert all(v["applied_per_mille"] == 0 for v in sim.status()["nodes"].values())
    sim.stop()
    truth = sim.truth()
    k_hb = realtime_k(truth, last_hb, PERIOD_S)
    after = truth.seq >= k_hb
    on = np.any(truth.i[after] != 0.0, axis=1)
    assert on[0], "the drives carried no current when the heartbeat stopped"
    k_zero = int(truth.seq[after][np.flatnonzero(~on)[0]])
    assert not np.any(on[np.flatnonzero(~on)[0] :])  # and it stays 0
    zero_ms = (k_zero - k_hb) * PERIOD_S * 1000.0
    report(
        "daemon SIGKILL, heartbeat consumer",
        heartbeat_period_ms=round(float(np.median(gaps_ms)), 1),
        consumer_ms=CONSUMER_MS,
        emcy_8130_after_last_heartbeat_ms={n: round(v, 1) for n, v in sorted(emcy_ms.items())},
        current_zero_after_last_heartbeat_ms=round(zero_ms, 1),
        states=sorted(set(states.values())),
    )
    assert np.median(gaps_ms) == pytest.approx(HEARTBEAT_MS, abs=5.0)
    # Not before the consumer time (one heartbeat late is no loss), and soon after it.
    assert all(CONSUMER_MS <= ms <= CONSUMER_MS + 50.0 for ms in emcy_ms.values()), emcy_ms
    assert zero_ms <= CONSUMER_MS + 50.0 + 1000.0 * PERIOD_S, zero_ms
