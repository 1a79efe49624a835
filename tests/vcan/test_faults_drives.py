"""Fault matrix, drive side, on vcan0: dedc-sim and `dedc-hil run` as two processes, lockstep.

Each case injects one fault for real (dedc-sim's fault plan, or a frame on the bus) and is
judged from the daemon's log and exit code, the emulator's truth recording and the MCAP:
when the fault was detected, when every drive applied 0 A (cycles from the fault's onset),
and that every RPDO1 the daemon sent carried a known controlword and a target within the
configured limit. Lockstep keeps the cycle numbers exact; the daemon waits the product's
0.2 s for a TPDO (a guest stall longer than that shows as an extra held value, reported).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from dedc_hil.config import from_mapping
from sim_device.config import FaultSpec
from sim_device.faults import FaultInjector, TpdoAction
from tests.vcan.test_faults_support import (
    Daemon,
    Sim,
    check_commands,
    daemon_config,
    fault_scenario,
    report,
    zero_current_from,
)

# The control checks of the daemon (off by default), as RELIABILITY.md recommends them.
CONTROL_CHECKS = {"max_following_error_rad": 0.25, "max_saturated_s": 0.25}


@pytest.fixture
def run_case(tmp_path):
    """Start a sim with a plan and a daemon against it; stop both at the end."""
    sims: list[Sim] = []

    def start(plan, *, duration_s=2.0, faults=None, cycle=None, checks=None, scenario=None):
        scenario = scenario or fault_scenario(tmp_path, duration_s=duration_s)
        sim = Sim(tmp_path, scenario, plan=plan, checks=checks)
        sims.append(sim)
        config = daemon_config(
            tmp_path,
            cycle={"lockstep_timeout_s": 0.2, **(cycle or {})},
            faults={**CONTROL_CHECKS, **(faults or {})},
        )
        daemon = Daemon(
            tmp_path, config, scenario, "--mode", "lockstep", "--duration", str(duration_s)
        )
        return sim, daemon

    yield start
    for sim in sims:
        sim.stop()


def _judge(case: str, sim: Sim, daemon: Daemon, onset: int, rc: int, **extra):
    """Common checks and the figures of one case; returns (log, truth, detected cycle)."""
    sim.stop()
    log = daemon.log()
    truth = sim.truth()
    cmds = check_commands(log)
    detected = int(log.cycles.seq[-1]) + 1  # the cycle in which the fault was raised
    zero = zero_current_from(truth, onset)
    assert zero is not None, f"current not 0 at the end of the truth recording ({case})"
    held = int(log.cycles.missed.any(axis=1).sum()) if log.cycles.missed is not None else 0
    report(
        case,
        exit=rc,
        onset_cycle=onset,
        detected_cycle=detected,
        detect_cycles=detected - onset,
        zero_current_cycle=zero,
        zero_current_cycles=zero - onset,
        rpdos_checked=cmds.rpdos,
        max_abs_per_mille=cmds.max_abs_per_mille,
        cycles_with_held_tpdo=held,
        wall_s=round(time.monotonic() - daemon.started, 1),
        **extra,
    )
    return log, truth, detected, zero


def test_silent_drive(run_case):
    onset = 300
    sim, daemon = run_case([{"kind": "silent", "nodes": [2], "from_cycle": onset}])
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    line = daemon.fault_line()
    assert (
        "FAULT: drive node 2: no TPDO1 for 4 cycles (limit 3): drive lost" in line
        or "FAULT: drive node 2: no heartbeat for" in line
    ), line
    log, truth, detected, zero = _judge("silent drive", sim, daemon, onset, rc)
    assert detected - onset <= 4
    # on_lost_drive: ramp over stop.ramp_s = 0.2 s = 200 cycles, then shutdown.
    assert zero - onset <= 4 + 200 + 3
    assert log.files[0].complete
    status_line = [ln for ln in daemon.stderr().splitlines() if "drives at the end" in ln]
    assert status_line and "node 2 not asked (lost)" in status_line[-1]


def _check_lost_drive_rule(missed: np.ndarray, node_col: int, detected: int) -> None:
    """The daemon's "no TPDO1 for 4 cycles" rule against its own log, exact under any load: no
    drive missed 4 in a row before ``detected`` (the fault cycle, not in the log), and the
    faulted one missed the 3 recorded cycles before it. A guest stall longer than the 0.2 s
    wait only adds misses, so the rule fires no later than the plan alone makes it."""
    for col in range(missed.shape[1]):
        run = 0
        for k, m in enumerate(missed[:, col]):
            run = run + 1 if m else 0
            assert run < 4, f"node column {col}: 4 TPDOs missing at cycle {k}, no fault raised"
    assert missed[detected - 3 : detected, node_col].all(), missed[detected - 3 : detected]


def _expected_drops(plan: list[dict], seed: int, node: int, n_cycles: int) -> np.ndarray:
    """The cycles whose TPDO dedc-sim drops: its own FaultInjector, same seed, same calls."""
    inj = FaultInjector((1, 2, 3), 0.001, seed)
    for spec in plan:
        inj.add(from_mapping(FaultSpec, spec, "fault"), now_cycle=0)
    return np.array(
        [inj.tpdo_action(node, k)[0] is TpdoAction.DROP for k in range(n_cycles)], dtype=bool
    )


def test_tpdo_drops_at_1_10_and_50_percent(run_case):
    """Node 2 loses 1 % of its TPDOs over cycles 100-399, 10 % over 400-699, 50 % from 700:
    every drop is held (counted, in `missed`), and the first run of four ends the run."""
    plan = [
        {"kind": "drop_tpdo", "nodes": [2], "probability": p, "from_cycle": a, "until_cycle": b}
        for p, a, b in ((0.01, 100, 400), (0.10, 400, 700))
    ] + [{"kind": "drop_tpdo", "nodes": [2], "probability": 0.5, "from_cycle": 700}]
    sim, daemon = run_case(plan)
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    assert "FAULT: drive node 2: no TPDO1 for 4 cycles (limit 3): drive lost" in daemon.fault_line()
    drops = _expected_drops(plan, 7, 2, 2000)
    run = 0
    predicted = None
    for k, d in enumerate(drops):
        run = run + 1 if d else 0
        if run == 4:
            predicted = k  # the fourth missing TPDO in a row is the fault
            break
    log, truth, detected, zero = _judge(
        "TPDO drops 1/10/50 %",
        sim,
        daemon,
        700,
        rc,
        drops_1pct=int(drops[100:400].sum()),
        drops_10pct=int(drops[400:700].sum()),
        drops_50pct_until_fault=int(drops[700 : predicted + 1].sum()),
        predicted_fault_cycle=predicted,
    )
    missed = log.cycles.missed[:, 1]
    seq = log.cycles.seq
    assert np.array_equal(seq, np.arange(len(seq)))  # every held cycle is recorded
    expected = drops[: len(seq)]
    assert np.all(missed[expected]), "a dropped TPDO was not seen as missing"
    extra = np.flatnonzero(missed & ~expected)
    _check_lost_drive_rule(log.cycles.missed, 1, detected)
    assert detected <= predicted, (detected, predicted)
    # Equal unless a stall made one of the run's four misses (then the fault came earlier).
    print(
        f"held without a drop (guest stalls > 0.2 s): {extra.tolist()}; "
        f"fault at {detected}, the plan alone at {predicted}"
    )
    assert zero - predicted <= 200 + 3  # ramp, then shutdown


def test_tpdo_delayed_past_the_deadline(run_case):
    """Node 1's TPDOs 0.3 s late against the daemon's 0.2 s wait. The daemon writes that wait
    as the drives' synchronous window (0x1007), so a late TPDO is not sent at all: cycles
    200-202 hold the last value (3, the limit) and every sample used is the one of its own
    cycle (checked against the truth); TPDO1 carries no sample number, and without the window
    a late frame would land in the next cycle's wait and pass as its sample. Late again from
    400 on: four empty waits in a row, a lost drive at 403."""
    plan = [
        {"kind": "delay_tpdo", "nodes": [1], "from_cycle": 200, "until_cycle": 203, "delay_s": 0.3},
        {"kind": "delay_tpdo", "nodes": [1], "from_cycle": 400, "delay_s": 0.3},
    ]
    sim, daemon = run_case(plan)
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    assert "FAULT: drive node 1: no TPDO1 for 4 cycles (limit 3): drive lost" in daemon.fault_line()
    counters = sim.status()["counters"]
    log, truth, detected, zero = _judge(
        "TPDO delayed past deadline",
        sim,
        daemon,
        400,
        rc,
        tpdo_outside_window=counters.get("tpdo_outside_window", 0),
        tpdo_delayed_sent=counters.get("tpdo_delayed", 0),
    )
    c = log.cycles
    held = (np.flatnonzero(c.missed[195:240, 0]) + 195).tolist()
    # Age of the sample the daemon used for node 1: which earlier truth position it matches
    # (the truth is unquantised; one count of the 2^20 encoder is 6e-6 rad).
    by_k = {int(k): j for j, k in enumerate(truth.seq)}
    ages = []
    for k in range(195, 240):
        if c.missed[k, 0]:
            continue
        age = [a for a in range(3) if abs(c.q[k, 0] - truth.q[by_k[k - a], 0]) < 1e-5]
        ages.append(age[0] if age else -1)
    print(f"delay 0.3 s, cycles 200-202: held {held}; age of the samples used: {set(ages)}")
    assert {200, 201, 202} <= set(held)
    assert set(ages) == {0}  # no late sample taken as fresh
    assert counters.get("tpdo_delayed", 0) == 0  # none sent outside the window ...
    assert counters.get("tpdo_outside_window", 0) >= 3 + 4  # ... all of them dropped there
    # From 400 on no TPDO of node 1 goes out: the fourth miss in a row is 403 at the latest,
    # earlier only if a guest stall made misses just before 400.
    _check_lost_drive_rule(c.missed, 0, detected)
    assert detected <= 403, detected
    print(
        f"lost drive at {detected} (403 without stalls): held in 203-399 "
        f"{(np.flatnonzero(c.missed[203:400, 0]) + 203).tolist()}"
    )
    assert zero - 400 <= 4 + 200 + 3  # on_lost_drive: ramp (0.2 s, 200 cycles)


def test_encoder_freeze_during_the_move(run_case):
    onset = 300
    sim, daemon = run_case([{"kind": "freeze_encoder", "nodes": [2], "from_cycle": onset}])
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    assert "FAULT: drive node 2: following error" in daemon.fault_line()
    log, truth, detected, zero = _judge("encoder freeze", sim, daemon, onset, rc)
    # The true link 2 moved on while the reading stood still; how far, before the stop:
    drift = float(np.abs(truth.q[truth.seq == detected, 1] - truth.q[truth.seq == onset, 1])[0])
    print(f"link 2 moved {drift:.3f} rad unseen between onset and detection")
    assert detected - onset < 400
    assert zero - detected <= 3  # quick stop: 0 A from the next command on


def test_encoder_jump_is_a_following_error(run_case):
    onset = 600
    plan = [{"kind": "glitch_encoder", "nodes": [3], "from_cycle": onset, "counts": 200_000}]
    sim, daemon = run_case(plan)
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    assert "FAULT: drive node 3: following error 1.1" in daemon.fault_line()
    log, truth, detected, zero = _judge("encoder jump", sim, daemon, onset, rc)
    assert detected == onset  # the first sample with the jump
    assert zero - onset <= 3


def test_drive_fault_with_emcy(run_case):
    onset = 300
    plan = [{"kind": "drive_fault", "nodes": [3], "from_cycle": onset, "fault": "overcurrent"}]
    sim, daemon = run_case(plan)
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    line = daemon.fault_line()
    assert "FAULT: drive node 3: EMCY 0x2310" in line, line
    log, truth, detected, zero = _judge("drive fault + EMCY", sim, daemon, onset, rc)
    assert detected - onset <= 2
    assert np.all(truth.i[truth.seq >= onset, 2] == 0.0)  # the faulted drive: 0 A at once
    assert zero - onset <= 3
    texts = [e.message for e in log.events]
    assert "stop: quick stop confirmed by every answering drive" in texts


def test_drive_resets_itself_mid_run(run_case):
    """Node 2 reboots by itself at cycle 500 (dedc-sim's `reset` fault: the NMT reset-node path,
    as after a power glitch): its boot-up message (INITIALISING) ends the run, as a drive that
    lost its configuration; the others are stopped."""
    onset = 500
    sim, daemon = run_case([{"kind": "reset", "nodes": [2], "from_cycle": onset}], duration_s=3.0)
    rc = daemon.wait()
    assert rc == 1, daemon.stderr()
    line = daemon.fault_line()
    assert "drive node 2:" in line and ("INITIALISING" in line or "left OPERATION" in line), line
    status = sim.status()["nodes"]
    log, truth, detected, zero = _judge("drive reset (boot-up)", sim, daemon, onset, rc)
    assert status["2"]["nmt"] == "PRE_OPERATIONAL"  # rebooted, not reconfigured by anyone
    assert detected - onset <= 1
    assert zero - onset <= 3
