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
from sim_device.control import request

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "config" / "scenarios"
HIL_FIG9C = SCENARIOS / "hil_fig9c.yaml"
CHANNEL = "vcan0"


def _ids_filter(*ids: int) -> list[dict]:
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]


class Sim:
    """dedc-sim as a process on vcan0, with its control socket."""

    def __init__(self, tmp: Path, scenario: Path, mode: str = "lockstep", watchdog=None):
        self.control = tmp / f"sim-{time.monotonic_ns()}.sock"
        self.stderr = open(tmp / "sim.log", "ab")  # noqa: SIM115 - closed in stop()
        cfg = yaml.safe_load((REPO / "config" / "sim.yaml").read_text())
        cfg["eds"] = str(REPO / "config" / "drive.eds")
        cfg["watchdog"].update(watchdog or {})
        sim_yaml = tmp / f"sim-{time.monotonic_ns()}.yaml"
        sim_yaml.write_text(yaml.safe_dump(cfg))
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sim_device",
                "--config",
                str(sim_yaml),
                "--scenario",
                str(scenario),
                "--mode",
                mode,
                "--interface",
                "socketcan",
                "--channel",
                CHANNEL,
                "--control-socket",
                str(self.control),
            ],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=self.stderr,
        )
        # Booted when every node has sent a heartbeat (the daemon listens first anyway).
        with can.Bus(
            interface="socketcan", channel=CHANNEL, can_filters=_ids_filter(0x701, 0x702, 0x703)
        ) as bus:
            seen: set[int] = set()
            end = time.monotonic() + 20
            while len(seen) < 3 and time.monotonic() < end:
                msg = bus.recv(0.5)
                if msg is not None:
                    seen.add(msg.arbitration_id)
        assert len(seen) == 3, "dedc-sim did not come up"

    def status(self) -> dict:
        return request(self.control, {"op": "status"})

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.stderr.close()


def _daemon(tmp: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dedc_hil.cli",
            "run",
            "--interface",
            "socketcan",
            "--channel",
            CHANNEL,
            "--out",
            str(out),
            *args,
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=open(tmp / f"{out.stem}.stderr", "wb"),  # noqa: SIM115
    )


def _patient_config(tmp: Path, **cycle) -> Path:
    """config/dedc-hil.yaml with a longer lockstep wait: the guest freezes now and then for
    longer than the product's 0.2 s (the emulator then gets a SYNC timeout of 5 s to match)."""
    base = yaml.safe_load((REPO / "config" / "dedc-hil.yaml").read_text())
    base["drives"]["eds"] = str(REPO / "config" / "drive.eds")
    base["cycle"].update({"lockstep_timeout_s": 3.0, **cycle})
    path = tmp / f"patient-{time.monotonic_ns()}.yaml"
    path.write_text(yaml.safe_dump(base))
    return path


PATIENT_SIM = {"sync_timeout_s": 5.0}


def _stderr(tmp: Path, out: Path) -> str:
    return (tmp / f"{out.stem}.stderr").read_text()


def _count_syncs(until: int, timeout_s: float = 60.0) -> int:
    with can.Bus(interface="socketcan", channel=CHANNEL, can_filters=_ids_filter(0x080)) as bus:
        n = 0
        end = time.monotonic() + timeout_s
        while n < until and time.monotonic() < end:
            if bus.recv(0.5) is not None:
                n += 1
    return n


def _cycle_payloads(path: Path) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=["/cycle"])]


@pytest.fixture
def sim_factory(tmp_path):
    sims = []

    def make(scenario=HIL_FIG9C, mode="lockstep", watchdog=None):
        sim = Sim(tmp_path, scenario, mode, watchdog)
        sims.append(sim)
        return sim

    yield make
    for sim in sims:
        sim.stop()


def test_lockstep_two_processes_bit_identical_and_repeatable(tmp_path, sim_factory):
    """Lockstep waits for the drives instead of holding a value. The guest can freeze for
    longer than the product's 0.2 s wait, so here the daemon waits up to 3 s and the emulated
    drives tolerate 5 s without SYNC; a held TPDO would show in `missed` and break the match."""
    scenario = load_scenario(HIL_FIG9C)
    config = _patient_config(tmp_path)
    trace = simulate.run(scenario, keep_trace=True)
    payloads = []
    for name in ("a", "b"):
        sim = sim_factory(watchdog=PATIENT_SIM)
        out = tmp_path / f"run_{name}.mcap"
        started = time.monotonic()
        proc = _daemon(
            tmp_path,
            out,
            "--config",
            str(config),
            "--scenario",
            str(HIL_FIG9C),
            "--mode",
            "lockstep",
            "--duration",
            "5",
        )
        assert proc.wait(180) == 0, _stderr(tmp_path, out)
        wall = time.monotonic() - started
        sim.stop()
        log = read_log(out)
        c = log.cycles
        assert log.files[0].complete
        assert len(c.seq) == scenario.n_cycles == 5000
        assert np.array_equal(c.seq, np.arange(5000))  # one /cycle per cycle, no gaps
        assert c.missed is None  # no value was ever held
        print(f"\nvcan lockstep run {name}: 5000 cycles, {wall:.1f} s wall incl. start-up")
        assert np.array_equal(c.u, trace.cycle["u"])  # quantisation and all
        payloads.append(_cycle_payloads(out))
    assert payloads[0] == payloads[1]  # byte-identical /cycle of two runs


def test_sigterm_mid_run_ramps_disables_finishes_exit_0(tmp_path, sim_factory):
    sim = sim_factory(watchdog=PATIENT_SIM)
    out = tmp_path / "term.mcap"
    config = _patient_config(tmp_path)
    proc = _daemon(
        tmp_path, out, "--config", str(config), "--scenario", str(HIL_FIG9C), "--duration", "0"
    )
    assert _count_syncs(1000) == 1000
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0, _stderr(tmp_path, out)
    status = sim.status()
    for node in status["nodes"].values():
        assert node["state"] == "READY TO SWITCH ON"
        assert node["applied_per_mille"] == 0
        assert node["nmt"] == "PRE_OPERATIONAL"
    log = read_log(out)
    assert log.files[0].complete
    texts = [e.message for e in log.events]
    assert "stopping: signal SIGTERM" in texts
    assert any(t.startswith("stop: ramping currents") for t in texts)
    assert "stop: shutdown confirmed by every answering drive" in texts
    assert np.array_equal(log.cycles.seq, np.arange(len(log.cycles.seq)))


def test_sigkill_mid_run_watchdog_zeroes_currents_and_log_reads(tmp_path, sim_factory):
    sim = sim_factory(watchdog=PATIENT_SIM)  # the SYNC-count watchdog, not the timeout, acts
    max_syncs = 10  # config/sim.yaml watchdog.max_syncs_without_rpdo
    out = tmp_path / "kill.mcap"
    config = _patient_config(tmp_path)
    proc = _daemon(
        tmp_path, out, "--config", str(config), "--scenario", str(HIL_FIG9C), "--duration", "0"
    )
    with can.Bus(
        interface="socketcan",
        channel=CHANNEL,
        can_filters=_ids_filter(0x080, 0x081, 0x082, 0x083, 0x181, 0x182, 0x183),
    ) as bus:
        syncs = 0
        while syncs < 1500:
            msg = bus.recv(5.0)
            assert msg is not None, _stderr(tmp_path, out)
            syncs += msg.arbitration_id == 0x080
        proc.kill()
        proc.wait(10)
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
    log = read_log(out)  # cut off by the kill: no summary, readable up to its last chunk
    assert not log.files[0].complete
    n = len(log.cycles.seq)
    assert n > 0 and np.array_equal(log.cycles.seq, np.arange(n))
    assert n >= syncs - 1500, (n, syncs)  # chunks of 0.5 s of log time: ~1 s lost at most
    print(
        f"\nSIGKILL after {syncs} SYNCs: the log holds {n} cycles; drives faulted after "
        f"{faulted_after} SYNCs without RPDO"
    )


def test_a_drive_that_stops_answering(tmp_path, sim_factory):
    sim = sim_factory(watchdog=PATIENT_SIM)
    out = tmp_path / "lost.mcap"
    config = _patient_config(tmp_path, lockstep_timeout_s=1.0)
    proc = _daemon(
        tmp_path, out, "--config", str(config), "--scenario", str(HIL_FIG9C), "--duration", "0"
    )
    assert _count_syncs(500) == 500
    reply = request(sim.control, {"op": "inject", "fault": {"kind": "silent", "nodes": [2]}})
    assert reply["ok"], reply
    assert proc.wait(30) == 1
    err = _stderr(tmp_path, out)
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
    assert read_log(out).files[0].complete


def test_realtime_100hz_keeps_phase_and_counts_overruns(tmp_path, sim_factory):
    """Realtime on vcan0 for 10 s at the rate the guest sustains. Its one CPU is shared by the
    daemon, dedc-sim and the MCAP writer (and the host by other guests): stalls of tens of ms
    are common, so a TPDO may be held up to 0.5 s here (the product default is 3 cycles)."""
    scenario = SCENARIOS / "hil_rt_100hz.yaml"
    sim_factory(scenario, mode="realtime")
    config = tmp_path / "rt.yaml"
    base = yaml.safe_load((REPO / "config" / "dedc-hil.yaml").read_text())
    base["drives"]["eds"] = str(REPO / "config" / "drive.eds")
    base["cycle"]["max_missed_tpdo"] = 50
    base["cycle"]["tpdo_deadline_fraction"] = 0.9
    # A timing test: under load the guest skips up to half the cycles and the loop lags the
    # move by more than config/dedc-hil.yaml's 0.5 rad (tests/vcan/test_faults_bus.py
    # RT_FAULTS), so its control checks are off here; the following error is reported.
    base["faults"].update({"max_following_error_rad": None, "max_saturated_s": None})
    config.write_text(yaml.safe_dump(base))
    out = tmp_path / "rt.mcap"
    proc = _daemon(
        tmp_path,
        out,
        *("--config", str(config), "--scenario", str(scenario)),
        *("--mode", "realtime", "--duration", "10"),
    )
    assert proc.wait(90) == 0, _stderr(tmp_path, out)
    log = read_log(out)
    c = log.cycles
    period_us = 10_000.0
    n_cycles = 1000
    skipped = int(np.sum(np.diff(c.seq) - 1))
    late, ex = c.late_us, c.exec_us
    held = int(c.missed.any(axis=1).sum()) if c.missed is not None else 0
    line = [ln for ln in _stderr(tmp_path, out).splitlines() if "dedc-hil run:" in ln][-1]
    overruns = int(line.split("overruns ")[1].split(";")[0])
    print(
        f"\nvcan 100 Hz: {len(c.seq)} cycles, late p50 {np.percentile(late, 50):.0f} us, "
        f"p99 {np.percentile(late, 99):.0f} us, max {late.max():.0f} us; exec p50 "
        f"{np.percentile(ex, 50):.0f} us, p99 {np.percentile(ex, 99):.0f} us; overruns "
        f"{overruns} cycles; {held} cycles with a held TPDO; largest following error "
        f"{np.abs(c.q - c.q_ref).max():.3f} rad"
    )
    assert c.seq[-1] >= n_cycles - 10
    assert len(c.seq) + skipped == c.seq[-1] - c.seq[0] + 1
    assert skipped <= overruns <= skipped + (n_cycles - c.seq[-1])  # all counted
    assert np.all(late >= 0) and np.all(late < period_us)  # skipping keeps it within a period
    t_us = (c.log_time_ns - c.log_time_ns[0]) / 1000.0
    residual = t_us - (c.seq - c.seq[0]) * period_us - (late - late[0])
    assert np.percentile(np.abs(residual), 99) < 2000.0  # phase on an independent clock
    assert len(c.seq) > n_cycles // 2


BAD = {
    "node id out of range": ({"drives": {"node_ids": [1, 2, 200]}}, (), "must be <= 127"),
    "period of 0": ({}, ("--scenario", "PERIOD0"), "period_s: must be > 0, got 0"),
    "missing log folder": ({"record": {"folder": "/nonexistent/logs"}}, (), "record.folder"),
    "wrong EDS": ({"drives": {"eds": "LACKS6071"}}, (), "lacks 0x6071 target torque"),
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
