"""Fault matrix, bus and process side, on vcan0: the bus goes down and up, a babbling node
floods it, the daemon is SIGKILLed (and restarted), the emulator is killed.

Where the fault stops the SYNCs (bus down, daemon killed) only the drives' own watchdogs can
cut the current, and lockstep physics stands still without SYNCs; those cases run realtime at
100 Hz (hil_rt_100hz, the rate the one-CPU guest sustains), so "cycles" are physics periods on
CLOCK_MONOTONIC, and the drives use the product's 0.5 s SYNC timeout. Deterministic results
(the flood's bit identity, the emulator's death) are checked in lockstep.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dedc_hil import simulate
from dedc_hil.config import load_scenario
from dedc_hil.fieldbus.bus import drive_rx_ids
from dedc_hil.runtime.daemon_config import RecordCfg
from tests.vcan.test_faults_support import (
    CHANNEL,
    SCENARIOS,
    Daemon,
    Sim,
    check_commands,
    count_frames,
    daemon_config,
    fault_scenario,
    realtime_k,
    report,
)

RT_SCENARIO = SCENARIOS / "hil_rt_100hz.yaml"  # current_limit_A 5.0 already
RT_PERIOD_S = 0.01
SYNC_TIMEOUT_S = 0.5  # config/sim.yaml's watchdog.sync_timeout_s
DOWN_S = 1.5  # how long vcan0 stays down
# Realtime in the guest: TPDOs may be held up to 0.5 s (stalls of tens of ms are common).
RT_CYCLE = {"max_missed_tpdo": 50, "tpdo_deadline_fraction": 0.9}
# The control checks of config/dedc-hil.yaml (0.5 rad, 0.5 s) trip in realtime here: under
# load the one-CPU guest skips up to half the 100 Hz cycles, the loop loses its phase margin
# and lags the 0.5 Hz sine by 0.6-0.9 rad (measured: faults at cycles 59 and 88 with a soak
# running in a second guest). These cases are about the bus and the processes, so the checks
# are off in them; the checks themselves are tested in lockstep (test_faults_drives.py).
RT_FAULTS = {"max_following_error_rad": None, "max_saturated_s": None}


def rt_scenario(tmp: Path) -> Path:
    """hil_rt_100hz following a sine (0.5 rad, 0.5 Hz) instead of the move and hold, so the
    drives carry a current when the fault strikes (at the hold they rest at 0 A)."""
    data = yaml.safe_load(RT_SCENARIO.read_text())
    data["trajectory"] = {"kind": "sine", "q0_rad": 0.0, "amplitude_rad": 0.5, "freq_hz": 0.5}
    path = tmp / "rt_sine.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


GAP_MS = os.environ.get("DEDC_FLOOD_GAP_MS", "0")  # ms between frames per cangen; 0 = full rate
RT_GAP_MS = os.environ.get("DEDC_FLOOD_RT_GAP_MS", "0")


def _flood(gap_ms: str = GAP_MS) -> list[subprocess.Popen]:
    """Two cangen processes: 11-bit id 0x7F0 (no drive's) and random 29-bit ids, random
    payloads, one frame per GAP_MS each (0: as fast as vcan0 takes them); -i: ignore ENOBUFS
    and go on."""
    cmds = (
        ["cangen", CHANNEL, "-g", gap_ms, "-I", "7F0", "-L", "8", "-D", "r", "-i"],
        ["cangen", CHANNEL, "-g", gap_ms, "-e", "-I", "r", "-L", "r", "-i"],
    )
    return [subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for c in cmds]


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
        p.wait()


def _ip_link(state: str) -> None:
    subprocess.run(["ip", "link", "set", CHANNEL, state], check=True)


def _wait_for_line(daemon: Daemon, text: str, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if text in daemon.stderr():
            return True
        if daemon.proc.poll() is not None:
            return text in daemon.stderr()
        time.sleep(0.05)
    return False


def _sim_outage(sim_log: str) -> tuple[int, int]:
    """The physics cycles at which dedc-sim found the bus down (first) and back (last).

    First and last: a frame that was queued before the link went down can still be read
    after it, and counts as the bus back for a moment."""
    downs = re.findall(r"bus down at cycle (\d+)", sim_log)
    backs = re.findall(r"bus back at cycle (\d+)", sim_log)
    assert downs and backs, sim_log
    return int(downs[0]), int(backs[-1])


@pytest.fixture
def sims(tmp_path):
    made: list[Sim] = []

    def make(*args, **kwargs) -> Sim:
        sim = Sim(tmp_path, *args, **kwargs)
        made.append(sim)
        return sim

    yield make
    for sim in made:
        sim.stop()
    if os.geteuid() == 0 and Path(f"/sys/class/net/{CHANNEL}").exists():
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=False)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root for ip link (the vcan-vm guest)")
def test_bus_down_then_up_is_reported_recovered_or_ends_per_config(tmp_path, sims):
    """`ip link set vcan0 down` for 1.5 s, then up. The daemon sees the bus off at its next
    frame and reopens with backoff; dedc-sim rides out the outage like a powered drive (its
    SYNC watchdog zeroes the current and faults the drives) and answers again when the link is
    back. Within bus.recover_timeout_s the daemon resets the drives, brings them up from FAULT
    and goes on cycling; with recover_timeout_s 0 it stops at once (exit 1, one line)."""
    scenario = rt_scenario(tmp_path)
    sim = sims(scenario, mode="realtime", watchdog={"sync_timeout_s": SYNC_TIMEOUT_S})
    config = daemon_config(
        tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS, bus={"recover_timeout_s": 20.0}
    )
    a = Daemon(tmp_path, config, scenario, "--mode", "realtime", "--duration", "0", name="a")
    assert count_frames(0x080, 150) == 150, a.stderr()
    # The link changes state somewhere inside each `ip` call (a process start in the guest
    # takes more than a second under load): it is down for DOWN_S from the end of the "down"
    # call, whatever that call took (reported). Counted from the call's start, a slow call
    # left less of the outage than the SYNC budget.
    t_down = time.monotonic()
    _ip_link("down")
    down_from = time.monotonic()
    ip_call_s = down_from - t_down
    seen = _wait_for_line(a, "CAN bus off (", 5.0)
    seen_s = time.monotonic() - t_down
    time.sleep(max(0.0, DOWN_S - (time.monotonic() - down_from)))
    _ip_link("up")
    t_up = time.monotonic()
    recovered = _wait_for_line(a, "CAN bus reopened, drives re-enabled", 30.0)
    recovered_s = time.monotonic() - t_up
    assert seen, a.stderr()
    assert recovered, a.stderr()
    assert count_frames(0x181, 100) == 100  # cycling again
    a.proc.send_signal(signal.SIGTERM)
    rc_a = a.wait(60)
    assert rc_a == 0, a.stderr()
    assert "internal error" not in a.stderr()
    assert sim.proc.poll() is None, sim.log_text()  # dedc-sim rode out the outage
    sim_status = sim.status()
    sim_rc = sim.stop()
    log_a = a.log()
    assert log_a.files[0].complete
    assert any(e.message.startswith("CAN bus reopened, drives re-enabled") for e in log_a.events)
    cmds_a = check_commands(log_a)
    # The drives' side, from the truth: 0 A within the SYNC budget of the link going down,
    # 0 A until it was up again, current again after the daemon re-enabled them. The outage
    # in the emulator's own cycles, as it logged it: a wall-clock instant outside the
    # emulator is only known to within an `ip` call.
    truth = sim.truth()
    k_down, k_up = _sim_outage(sim.log_text())
    on = np.any(truth.i != 0.0, axis=1)
    outage = (truth.seq >= k_down) & (truth.seq < k_up)
    still_on = truth.seq[outage & on]
    zero = int(still_on[-1]) + 1 if still_on.size else k_down  # 0 A from here to k_up
    assert zero < k_up, "current until the link was up again"
    again = truth.seq[(truth.seq >= k_up) & on]
    assert again.size, "no current after the recovery"
    # recover_timeout_s 0: the first failed frame is the fault.
    sim_b = sims(scenario, mode="realtime", name="sim-b")
    config0 = daemon_config(
        tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS, bus={"recover_timeout_s": 0.0}
    )
    b = Daemon(tmp_path, config0, scenario, "--mode", "realtime", "--duration", "0", name="b")
    assert count_frames(0x080, 150) == 150, b.stderr()
    t_down_b = time.monotonic()
    _ip_link("down")
    rc_b = b.wait(30)
    exit_s = time.monotonic() - t_down_b
    _ip_link("up")
    sim_b.stop()
    assert rc_b == 1, b.stderr()
    assert "FAULT: CAN bus off (" in b.fault_line()
    cmds_b = check_commands(b.log())
    report(
        "bus down/up",
        down_s=DOWN_S,
        ip_down_call_s=round(ip_call_s, 2),
        bus_off_seen_s=round(seen_s, 2),
        outage_cycles=k_up - k_down,
        zero_current_cycles=zero - k_down,
        sync_budget_cycles=round(SYNC_TIMEOUT_S / RT_PERIOD_S),
        recovered_after_up_s=round(recovered_s, 2),
        current_again_cycles_after_up=int(again[0]) - k_up,
        sim_bus_down_counted=sim_status["counters"].get("bus_down", 0),
        exit_after_sigterm=rc_a,
        sim_exit=sim_rc,
        exit_recover_0=rc_b,
        exit_after_s_recover_0=round(exit_s, 2),
        rpdos_checked=cmds_a.rpdos + cmds_b.rpdos,
        max_abs_per_mille=max(cmds_a.max_abs_per_mille, cmds_b.max_abs_per_mille),
    )
    assert zero - k_down <= SYNC_TIMEOUT_S / RT_PERIOD_S + 5
    assert sim_status["counters"].get("bus_down", 0) >= 1


@pytest.mark.skipif(shutil.which("cangen") is None, reason="cangen (can-utils) not installed")
def test_babbling_node_lockstep_stays_bit_identical_realtime_keeps_deadlines(tmp_path, sims):
    """A babbling node appears mid-run (after bring-up) and floods vcan0 at full rate. The
    kernel receive filters of the daemon and of dedc-sim keep every foreign frame out of both
    sockets (the daemon's /can and dedc-sim's counters show none); the flood is counted on the
    interface. The lockstep run stays bit-identical with `simulate`, the realtime run keeps
    its phase and counts every skipped cycle."""
    stats = Path(f"/sys/class/net/{CHANNEL}/statistics/rx_packets")
    ours = drive_rx_ids((1, 2, 3))
    # lockstep: patient waits, so nothing but the flood differs from a clean run
    scenario = fault_scenario(tmp_path, duration_s=1.0)
    sim = sims(scenario, name="lock")
    config = daemon_config(tmp_path, cycle={"lockstep_timeout_s": 3.0})
    d = Daemon(tmp_path, config, scenario, "--mode", "lockstep", "--duration", "1")
    assert count_frames(0x080, 50) == 50
    flood = _flood()
    try:
        rx0, t0 = int(stats.read_text()), time.monotonic()
        rc = d.wait(180)
        rx1, t1 = int(stats.read_text()), time.monotonic()
    finally:
        _stop(flood)
    assert rc == 0, d.stderr()
    lock_status = sim.status()
    sim.stop()
    log = d.log()
    trace = simulate.run(load_scenario(scenario), keep_trace=True)
    c = log.cycles
    held_lock = int(c.missed.any(axis=1).sum()) if c.missed is not None else 0
    identical = held_lock == 0 and len(c) == 1000 and np.array_equal(c.u, trace.cycle["u"])
    lock_cmds = check_commands(log)
    # realtime at 100 Hz for 5 s, first without a flood (this machine's own skips: the guest
    # shares two CPUs with whatever else runs), then with the flood from the 50th SYNC on
    sim_rt = sims(rt_scenario(tmp_path), mode="realtime", name="rt")
    config_rt = daemon_config(tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS)
    base = Daemon(
        tmp_path,
        config_rt,
        rt_scenario(tmp_path),
        "--mode",
        "realtime",
        "--duration",
        "5",
        name="rt-base",
    )
    assert base.wait(120) == 0, base.stderr()
    base_seq = base.log().cycles.seq
    base_skipped = int(np.sum(np.diff(base_seq) - 1))
    rt = Daemon(
        tmp_path,
        config_rt,
        rt_scenario(tmp_path),
        "--mode",
        "realtime",
        "--duration",
        "5",
        name="rt",
    )
    assert count_frames(0x080, 50) == 50
    flood = _flood(RT_GAP_MS)
    try:
        r0, rt0 = int(stats.read_text()), time.monotonic()
        rc_rt = rt.wait(120)
        r1, rt1 = int(stats.read_text()), time.monotonic()
    finally:
        _stop(flood)
    assert rc_rt == 0, rt.stderr()
    rt_status = sim_rt.status()
    rt_log = rt.log()
    rc_ = rt_log.cycles
    late = rc_.late_us
    skipped = int(np.sum(np.diff(rc_.seq) - 1))
    held = int(rc_.missed.any(axis=1).sum()) if rc_.missed is not None else 0
    rt_cmds = check_commands(rt_log)
    flood_rate = (rx1 - rx0) / (t1 - t0)

    def foreign(status):
        counters = status["counters"]
        return counters.get("unknown_id", 0) + counters.get("extended_id", 0)

    # What reached the daemon: /can holds every frame its socket delivered.
    reached = sum(
        1 for lg in (log, rt_log) for f in lg.can if f.direction == "rx" and f.can_id not in ours
    )
    report(
        "babbling node",
        cangen_gap_ms=GAP_MS,
        frames_per_s_on_vcan0=round(flood_rate),
        realtime_cangen_gap_ms=RT_GAP_MS,
        realtime_frames_per_s_on_vcan0=round((r1 - r0) / (rt1 - rt0)),
        lockstep_cycles=len(c),
        lockstep_held=held_lock,
        lockstep_bit_identical=identical,
        lockstep_wall_s=round(t1 - t0, 1),
        realtime_cycles=len(rc_),
        realtime_late_p50_us=round(float(np.percentile(late, 50))),
        realtime_late_p99_us=round(float(np.percentile(late, 99))),
        realtime_late_max_us=round(float(late.max())),
        realtime_skipped=skipped,
        realtime_skipped_without_flood=base_skipped,
        realtime_held=held,
        foreign_frames_counted_by_emulator=foreign(lock_status) + foreign(rt_status),
        rpdos_checked=lock_cmds.rpdos + rt_cmds.rpdos,
        max_abs_per_mille=max(lock_cmds.max_abs_per_mille, rt_cmds.max_abs_per_mille),
        foreign_frames_reaching_daemon=reached,
    )
    assert flood_rate > 1000  # a flood, not a trickle
    assert reached == 0  # filtered in the kernel, before the daemon's socket ...
    assert foreign(lock_status) + foreign(rt_status) == 0  # ... and before dedc-sim's
    assert lock_status["kernel_filter"]
    assert identical, (held_lock, len(c))
    # Deadlines: every skip is counted, the phase is kept (no cycle runs a period or more
    # behind its deadline after the skip logic), and the run completed. How many cycles the
    # one-CPU guest skips is reported against the run without a flood, not asserted: it is the
    # guest's (its one CPU also runs both cangens; the no-flood run alone skipped 118 and 232
    # of 500 on two occasions).
    assert len(rc_) + skipped == rc_.seq[-1] - rc_.seq[0] + 1
    assert np.all(late >= 0) and np.all(late < 10_000.0), late.max()


def test_sigkill_drives_stop_within_the_sync_budget_restart_recovers_from_fault(tmp_path, sims):
    scenario = rt_scenario(tmp_path)
    sim = sims(scenario, mode="realtime", watchdog={"sync_timeout_s": SYNC_TIMEOUT_S})
    # No master heartbeat: its 0x1016 consumer would quick-stop the drives first (that case
    # is test_master_loss.py); here the drives' SYNC timeout is under test.
    config = daemon_config(tmp_path, cycle=RT_CYCLE, faults=RT_FAULTS, master={"heartbeat_ms": 0})
    a = Daemon(tmp_path, config, scenario, "--mode", "realtime", "--duration", "0", name="a")
    assert count_frames(0x080, 200) == 200
    a.proc.kill()
    t_kill = time.time_ns()
    assert a.wait(10) == -signal.SIGKILL
    # until every drive faulted: a failure bound (the reaction time is the truth's, below)
    end = time.monotonic() + SYNC_TIMEOUT_S + 10.0
    while True:
        states = {n: v["state"] for n, v in sim.status()["nodes"].items()}
        if set(states.values()) == {"FAULT"} or time.monotonic() > end:
            break
        time.sleep(0.05)
    assert set(states.values()) == {"FAULT"}, states
    log_a = a.log()  # cut off by the kill: readable up to its last whole chunk
    assert not log_a.files[0].complete
    n = len(log_a.cycles)
    seq = log_a.cycles.seq
    cmds_a = check_commands(log_a)
    # Restart: the new daemon resets the drives (NMT) and brings them up from FAULT.
    b = Daemon(tmp_path, config, scenario, "--mode", "realtime", "--duration", "2", name="b")
    rc_b = b.wait(60)
    assert rc_b == 0, b.stderr()
    log_b = b.log()
    # Recovered: the 2 s ran to their end with exit 0 (a schedule that collapsed would have
    # faulted the drives on their SYNC watchdog), the log is complete and cycles were recorded.
    # How many of the 200 ran is the one-CPU guest's load (96 seen beside two other guests):
    # reported, not asserted.
    assert log_b.files[0].complete and len(log_b.cycles) > 0
    print(f"restart: {len(log_b.cycles)} of 200 cycles recorded (realtime, 100 Hz)")
    cmds_b = check_commands(log_b)
    sim.stop()
    truth = sim.truth()
    k_kill = realtime_k(truth, t_kill, RT_PERIOD_S)
    after = (truth.seq >= k_kill) & (truth.seq < k_kill + 200)
    on = np.any(truth.i[after] != 0.0, axis=1)
    zero = int(truth.seq[after][np.flatnonzero(~on)[0]])
    last_logged_s = (t_kill - int(log_a.cycles.log_time_ns[-1])) / 1e9
    report(
        "daemon SIGKILL",
        zero_current_cycles=zero - k_kill,
        sync_budget_cycles=round(SYNC_TIMEOUT_S / RT_PERIOD_S),
        cut_log_cycles=n,
        cut_log_contiguous=bool(np.all(np.diff(seq) >= 1)),
        log_lost_s_before_kill=round(last_logged_s, 2),
        restart_exit=rc_b,
        restart_cycles=len(log_b.cycles),
        rpdos_checked=cmds_a.rpdos + cmds_b.rpdos,
        max_abs_per_mille=max(cmds_a.max_abs_per_mille, cmds_b.max_abs_per_mille),
    )
    assert zero - k_kill <= SYNC_TIMEOUT_S / RT_PERIOD_S + 5
    assert last_logged_s < RecordCfg().chunk_span_s + 0.5  # one chunk, plus the writer's lag


def test_emulator_killed_is_detected_within_max_missed_cycles(tmp_path, sims):
    scenario = fault_scenario(tmp_path, duration_s=5.0)
    sim = sims(scenario)
    config = daemon_config(tmp_path, cycle={"lockstep_timeout_s": 0.2, "max_missed_tpdo": 3})
    d = Daemon(tmp_path, config, scenario, "--mode", "lockstep", "--duration", "5")
    assert count_frames(0x080, 300) == 300
    sim.proc.kill()
    t_kill = time.monotonic()
    rc = d.wait(30)
    took_s = time.monotonic() - t_kill
    assert rc == 1, d.stderr()
    line = d.fault_line()
    assert "no TPDO1 for 4 cycles (limit 3): drive lost" in line or "no heartbeat" in line, line
    log = d.log()
    c = log.cycles
    fresh = np.flatnonzero(~c.missed.any(axis=1)) if c.missed is not None else np.arange(len(c))
    last_good = int(c.seq[fresh[-1]])
    detected = int(c.seq[-1]) + 1
    cmds = check_commands(log)
    report(
        "emulator killed",
        exit=rc,
        detect_cycles=detected - last_good,
        detect_s=round(took_s, 2),
        rpdos_checked=cmds.rpdos,
        max_abs_per_mille=cmds.max_abs_per_mille,
    )
    assert detected - last_good <= 3 + 1
    assert log.files[0].complete
