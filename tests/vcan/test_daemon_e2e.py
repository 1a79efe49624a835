"""End to end on a real SocketCAN vcan0: `dedc-sim` and `dedc-hil run` as two processes.

Run here with ``../shared/vcan-vm/run ".venv/bin/python -m pytest tests/vcan/test_daemon_e2e.py"``
(one CPU for everything in the guest). Deterministic checks run in lockstep.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from dedc_hil import simulate
from dedc_hil.config import load_scenario
from dedc_hil.fieldbus import cia402
from dedc_hil.recorder.reader import read_log
from tests.vcan.test_faults_support import (
    CHANNEL,
    PATIENT_SYNC_TIMEOUT_S,
    REPO,
    SCENARIOS,
    Daemon,
    Sim,
    _ids_filter,
    count_frames,
    daemon_config,
)

HIL_FIG9C = SCENARIOS / "hil_fig9c.yaml"
# The guest freezes now and then for longer than the product's 0.2 s lockstep wait: the daemon
# waits up to 3 s, the emulated drives tolerate PATIENT_SYNC_TIMEOUT_S (5 s) without SYNC.
PATIENT_CYCLE = {"lockstep_timeout_s": 3.0}
PATIENT_SIM = {"sync_timeout_s": PATIENT_SYNC_TIMEOUT_S}
# The product's SYNC timeout of the drives (config/sim.yaml), for the realtime test.
PRODUCT_SIM = {
    "sync_timeout_s": yaml.safe_load((REPO / "config" / "sim.yaml").read_text())["watchdog"][
        "sync_timeout_s"
    ]
}
# daemon_config records /can for the fault matrix; these tests judge /cycle and the events,
# and the 100 Hz one measures timing on one CPU: no /can, as in config/dedc-hil.yaml.
NO_CAN = {"can": False}
NO_HEARTBEAT = {"heartbeat_ms": 0}  # the drives' own watchdogs alone (no 0x1016 written)


def _cycle_payloads(path: Path) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=["/cycle"])]


@pytest.fixture
def sims(tmp_path):
    """test_faults_support's Sim on vcan0, stopped at the end of the test whatever happens."""
    made: list[Sim] = []

    def make(scenario: Path = HIL_FIG9C, **kwargs) -> Sim:
        sim = Sim(tmp_path, scenario, **kwargs)
        made.append(sim)
        return sim

    yield make
    for sim in made:
        sim.stop()


def test_lockstep_two_processes_bit_identical_and_repeatable(tmp_path, sims):
    """Lockstep waits for the drives instead of holding a value. The guest can freeze for
    longer than the product's 0.2 s wait, so here the daemon waits up to 3 s and the emulated
    drives tolerate 5 s without SYNC; a held TPDO would show in `missed` and break the match."""
    scenario = load_scenario(HIL_FIG9C)
    config = daemon_config(tmp_path, cycle=PATIENT_CYCLE, record=NO_CAN)
    trace = simulate.run(scenario, keep_trace=True)
    payloads = []
    for name in ("a", "b"):
        sim = sims(watchdog=PATIENT_SIM, name=f"sim_{name}")
        daemon = Daemon(
            tmp_path,
            config,
            HIL_FIG9C,
            *("--mode", "lockstep", "--duration", "5"),
            name=f"run_{name}",
        )
        assert daemon.wait(180) == 0, daemon.stderr()
        wall = time.monotonic() - daemon.started
        sim.stop()
        log = read_log(daemon.out)
        c = log.cycles
        assert log.files[0].complete
        assert len(c.seq) == scenario.n_cycles == 5000
        assert np.array_equal(c.seq, np.arange(5000))  # one /cycle per cycle, no gaps
        assert c.missed is None  # no value was ever held
        print(f"\nvcan lockstep run {name}: 5000 cycles, {wall:.1f} s wall incl. start-up")
        assert np.array_equal(c.u, trace.cycle["u"])  # quantisation and all
        payloads.append(_cycle_payloads(daemon.out))
    assert payloads[0] == payloads[1]  # byte-identical /cycle of two runs


def test_sigterm_mid_run_ramps_disables_finishes_exit_0(tmp_path, sims):
    sim = sims(watchdog=PATIENT_SIM)
    config = daemon_config(tmp_path, cycle=PATIENT_CYCLE, record=NO_CAN)
    daemon = Daemon(tmp_path, config, HIL_FIG9C, "--duration", "0", name="term")
    assert count_frames(0x080, 1000) == 1000
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.wait(30) == 0, daemon.stderr()
    status = sim.status()
    for node in status["nodes"].values():
        assert node["state"] == "READY TO SWITCH ON"
        assert node["applied_per_mille"] == 0
        assert node["nmt"] == "PRE_OPERATIONAL"
    log = read_log(daemon.out)
    assert log.files[0].complete
    texts = [e.message for e in log.events]
    assert "stopping: signal SIGTERM" in texts
    assert any(t.startswith("stop: ramping currents") for t in texts)
    assert "stop: shutdown confirmed by every answering drive" in texts
    assert np.array_equal(log.cycles.seq, np.arange(len(log.cycles.seq)))


def test_sigkill_mid_run_watchdog_zeroes_currents_and_log_reads(tmp_path, sims):
    sim = sims(watchdog=PATIENT_SIM)  # the SYNC-count watchdog, not the timeout, acts
    max_syncs = 10  # config/sim.yaml watchdog.max_syncs_without_rpdo
    # No master heartbeat: the drives' 0x1016 consumer would quick-stop them first (that is
    # tests/vcan/test_master_loss.py); here the emulator's own RPDO watchdog is under test.
    config = daemon_config(tmp_path, cycle=PATIENT_CYCLE, record=NO_CAN, master=NO_HEARTBEAT)
    daemon = Daemon(tmp_path, config, HIL_FIG9C, "--duration", "0", name="kill")
    with can.Bus(
        interface="socketcan",
        channel=CHANNEL,
        can_filters=_ids_filter(0x080, 0x081, 0x082, 0x083, 0x181, 0x182, 0x183),
    ) as bus:
        syncs = 0
        # The first frame comes after the daemon's start-up and bring-up: as patient as
        # count_frames. From then on it cycles, and each next frame is due within 5 s.
        timeout_s = 60.0
        while syncs < 1500:
            msg = bus.recv(timeout_s)
            assert msg is not None, daemon.stderr()
            syncs += msg.arbitration_id == 0x080
            timeout_s = 5.0
        daemon.proc.kill()
        daemon.wait(10)
        # Be the SYNC master the daemon was: the drives get SYNCs but no RPDOs any more.
        while bus.recv(0.05) is not None:
            pass
        faulted_after = None
        emcy = set()
        for k in range(1, 3 * max_syncs):
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            tpdo: dict[int, tuple[int, int, int]] = {}
            end = time.monotonic() + 2.0
            while len(tpdo) < 3 and time.monotonic() < end:
                msg = bus.recv(0.2)
                if msg is None:
                    continue
                if 0x181 <= msg.arbitration_id <= 0x183:
                    tpdo[msg.arbitration_id] = cia402.decode_tpdo1(bytes(msg.data))
                elif 0x081 <= msg.arbitration_id <= 0x083:
                    emcy.add(cia402.decode_emcy(bytes(msg.data))[0])
            if len(tpdo) == 3 and all(cia402.is_fault(sw) for sw, _, _ in tpdo.values()):
                assert all(torque == 0 for _, _, torque in tpdo.values())
                faulted_after = k
                break
    assert faulted_after is not None and faulted_after <= max_syncs + 1, (tpdo, emcy, sim.status())
    assert cia402.EmcyCode.RPDO_TIMEOUT in emcy  # the SYNC-count watchdog, not a timeout
    for node in sim.status()["nodes"].values():
        assert node["applied_per_mille"] == 0
    log = read_log(daemon.out)  # cut off by the kill: no summary, readable up to its last chunk
    assert not log.files[0].complete
    n = len(log.cycles.seq)
    assert n > 0 and np.array_equal(log.cycles.seq, np.arange(n))
    # Chunks close every record.chunk_span_s (0.1 s, 100 lockstep cycles): the kill loses the
    # open chunk and what the writer had not yet written; 1 s = 1000 cycles bounds both in the
    # one-CPU guest.
    assert n >= syncs - 1000, (n, syncs)
    print(
        f"\nSIGKILL after {syncs} SYNCs: the log holds {n} cycles; drives faulted after "
        f"{faulted_after} SYNCs without RPDO"
    )


def test_a_drive_that_stops_answering(tmp_path, sims):
    sim = sims(watchdog=PATIENT_SIM)
    config = daemon_config(tmp_path, cycle={"lockstep_timeout_s": 1.0}, record=NO_CAN)
    daemon = Daemon(tmp_path, config, HIL_FIG9C, "--duration", "0", name="lost")
    assert count_frames(0x080, 500) == 500
    sim.inject(kind="silent", nodes=[2])
    assert daemon.wait(30) == 1, daemon.stderr()
    err = daemon.stderr()
    # Whichever watch sees it first: four cycles without TPDO1, or a second without heartbeat.
    fault = [ln for ln in err.splitlines() if "FAULT: drive node 2: " in ln]
    assert fault, err
    assert (
        "no TPDO1 for 4 cycles (limit 3): drive lost" in fault[0] or "no heartbeat for" in fault[0]
    ), fault[0]
    status = sim.status()
    for n in ("1", "3"):
        assert status["nodes"][n]["state"] == "READY TO SWITCH ON"
    for node in status["nodes"].values():
        assert node["applied_per_mille"] == 0
    assert read_log(daemon.out).files[0].complete


def test_realtime_100hz_keeps_phase_and_counts_overruns(tmp_path, sims):
    """Realtime on vcan0 for 10 s at the rate the guest sustains. Its one CPU is shared by the
    daemon, dedc-sim and the MCAP writer (and the host by other guests): stalls of tens of ms
    are common, so a TPDO may be held up to 0.5 s here (the product default is 3 cycles)."""
    scenario = SCENARIOS / "hil_rt_100hz.yaml"
    sims(scenario, mode="realtime", watchdog=PRODUCT_SIM)
    config = daemon_config(
        tmp_path,
        cycle={"max_missed_tpdo": 50, "tpdo_deadline_fraction": 0.9},
        # A timing test: under load the guest skips up to half the cycles and the loop lags the
        # move by more than config/dedc-hil.yaml's 0.5 rad (tests/vcan/test_faults_bus.py
        # RT_FAULTS), so its control checks are off here; the following error is reported.
        faults={"max_following_error_rad": None, "max_saturated_s": None},
        record=NO_CAN,
    )
    daemon = Daemon(
        tmp_path, config, scenario, *("--mode", "realtime", "--duration", "10"), name="rt"
    )
    assert daemon.wait(90) == 0, daemon.stderr()
    log = read_log(daemon.out)
    c = log.cycles
    period_us = 10_000.0
    n_cycles = 1000
    skipped = int(np.sum(np.diff(c.seq) - 1))
    late, ex = c.late_us, c.exec_us
    held = int(c.missed.any(axis=1).sum()) if c.missed is not None else 0
    line = [ln for ln in daemon.stderr().splitlines() if "dedc-hil run:" in ln][-1]
    overruns = int(line.split("overruns ")[1].split(";")[0])
    print(
        f"\nvcan 100 Hz: {len(c.seq)} cycles, late p50 {np.percentile(late, 50):.0f} us, "
        f"p99 {np.percentile(late, 99):.0f} us, max {late.max():.0f} us; exec p50 "
        f"{np.percentile(ex, 50):.0f} us, p99 {np.percentile(ex, 99):.0f} us; overruns "
        f"{overruns} cycles; {held} cycles with a held TPDO; largest following error "
        f"{np.abs(c.q - c.q_ref).max():.3f} rad"
    )
    assert len(c.seq) + skipped == c.seq[-1] - c.seq[0] + 1
    # The run covered its cycles, all counted: the log's gaps, the cycles after its last
    # record (a run stopped early would fail here), and at most the cycles before its first
    # (overruns, or the wait for the first TPDOs, which is not one).
    counted = skipped + (n_cycles - 1 - int(c.seq[-1]))
    assert counted <= overruns <= counted + int(c.seq[0]), (overruns, counted, int(c.seq[0]))
    assert np.all(late >= 0) and np.all(late < period_us)  # skipping keeps it within a period
    t_us = (c.log_time_ns - c.log_time_ns[0]) / 1000.0
    residual = t_us - (c.seq - c.seq[0]) * period_us - (late - late[0])
    assert np.percentile(np.abs(residual), 99) < 2000.0  # phase on an independent clock
    assert len(c.seq) > n_cycles // 2


BAD = {
    "node id out of range": ({"drives": {"node_ids": [1, 2, 200]}}, (), "must be <= 127"),
    "period of 0": ({}, ("--scenario", "PERIOD0"), "period_s: must be > 0, got 0"),
    "missing log folder": ({"record": {"folder": "/nonexistent/logs"}}, (), "record.folder"),
    "wrong EDS": (
        {"drives": {"eds": "LACKS6071"}},
        (),
        "cst_default.yaml: 0x6071: RPDO1: missing from the EDS",
    ),
}


def test_bad_config_one_line_exit_2_nothing_on_vcan0(tmp_path):
    base = yaml.safe_load((REPO / "config" / "dedc-hil.yaml").read_text())
    eds_text = (REPO / "config" / "drive.eds").read_text()
    start = eds_text.index("[6071]")
    lacking = tmp_path / "lacking.eds"
    lacking.write_text(eds_text[:start] + eds_text[eds_text.index("\n[", start + 1) + 1 :])
    period0 = tmp_path / "period0.yaml"
    period0.write_text(HIL_FIG9C.read_text().replace("period_s: 0.001", "period_s: 0"))
    with can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False) as bus:
        for case, (sections, extra, expect) in BAD.items():
            cfg = yaml.safe_load(yaml.safe_dump(base))
            cfg["scenario"] = str(HIL_FIG9C)
            cfg["drives"]["eds"] = str(REPO / "config" / "drive.eds")
            for section, values in sections.items():
                cfg[section].update(values)
            if cfg["drives"]["eds"] == "LACKS6071":
                cfg["drives"]["eds"] = str(lacking)
            path = tmp_path / f"{case.replace(' ', '_')}.yaml"
            path.write_text(yaml.safe_dump(cfg))
            args = [a if a != "PERIOD0" else str(period0) for a in extra]
            cmd = [sys.executable, "-m", "dedc_hil.cli", "run", "--config", str(path), *args]
            if case != "missing log folder":
                cmd += ["--out", str(tmp_path / "never.mcap")]
            done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
            lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
            assert done.returncode == 2, (case, done.stderr)
            assert len(lines) == 1 and expect in lines[0], (case, lines)
        assert bus.recv(0.2) is None  # nothing on vcan0 from any of them
    assert not (tmp_path / "never.mcap").exists()
