"""Harness for the daemon's integration tests: dedc-sim's Emulator and the Daemon in one
process on a private python-can `virtual` channel. (No tests here; pytest collects none.)"""

from __future__ import annotations

import dataclasses
import itertools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can

from dedc_hil.config import Scenario, load_scenario
from dedc_hil.fieldbus import cia402
from dedc_hil.recorder.reader import LogData, read_log
from dedc_hil.runtime.daemon import Daemon
from dedc_hil.runtime.daemon_config import load_config, with_overrides
from dedc_hil.runtime.report import Report
from dedc_hil.runtime.runplan import prepare
from dedc_hil.runtime.sdnotify import Notifier
from sim_device.config import FaultSpec, default_config
from sim_device.emulator import Emulator

REPO = Path(__file__).resolve().parents[2]
HIL_FIG9C = REPO / "config" / "scenarios" / "hil_fig9c.yaml"
_channels = itertools.count()
# The drives' heartbeat consumer in these tests: the master's heartbeat is a python-can thread
# here, and a host loaded by a parallel test run can stall it past the product's 150 ms (a
# false "master lost"). test_master_heartbeat.py measures the product's value.
PATIENT_MASTER = {"master.consumer_time_ms": 5000}


def hil_scenario(duration_s: float | None = None, path: Path = HIL_FIG9C) -> Scenario:
    scenario = load_scenario(path)
    if duration_s is not None:
        scenario = dataclasses.replace(scenario, duration_s=duration_s)
    return scenario


def opens_once() -> Callable[..., can.BusABC]:
    """A bus opener whose interface is gone after the first open: every reopen fails."""
    opened = []

    def opener(**kwargs):
        if opened:
            raise can.CanInitializationError("interface gone")
        opened.append(1)
        return can.Bus(**kwargs)

    return opener


def fresh_channel() -> str:
    return f"dedc-test-{next(_channels)}"


@dataclass
class HilRun:
    report: Report
    emulator: dict  # Emulator.status() after the run
    log: LogData | None
    daemon: Daemon


def run_hil(
    tmp_path: Path,
    scenario: Scenario,
    *,
    mode: str = "lockstep",
    daemon: dict | None = None,  # dotted overrides, e.g. {"cycle.max_missed_tpdo": 5}
    faults: tuple[FaultSpec, ...] = (),
    sim: dict | None = None,  # SimConfig fields
    duration_s: float | None = None,
    notifier: Notifier | None = None,
    install_signals: bool = False,
    during: Callable[[Daemon, Emulator], None] | None = None,
    bus_opener: Callable[..., can.BusABC] = can.Bus,
    scenario_for_emulator: Scenario | None = None,
    scenario_file: Path | None = None,  # run from this file (reloadable on SIGHUP)
    out_name: str = "run.mcap",
    truth=None,  # a sim_device TruthSink for the emulator's /sim/truth
    before: Callable[[Emulator], None] | None = None,  # on the emulator, before the daemon
) -> HilRun:
    channel = fresh_channel()
    cfg = load_config(None)
    cfg = with_overrides(
        cfg,
        **{"cycle.mode": mode, "bus.interface": "virtual", "bus.channel": channel},
        **{**PATIENT_MASTER, **(daemon or {})},
    )
    if scenario_file is not None:
        plan = prepare(
            cfg, scenario_path=scenario_file, out=tmp_path / out_name, duration_s=duration_s
        )
    else:
        plan = prepare(cfg, scenario=scenario, out=tmp_path / out_name, duration_s=duration_s)
    base = default_config()
    sim_cfg = dataclasses.replace(
        base,
        interface="virtual",
        channel=channel,
        mode=mode,
        faults=dataclasses.replace(base.faults, plan=tuple(faults)),
        **(sim or {}),
    )
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    try:
        emulated = scenario_for_emulator or scenario
        with Emulator(sim_cfg, emulated, emulator_bus, mode=mode, truth=truth) as emu:
            if before is not None:
                before(emu)
            d = Daemon(
                plan,
                notifier=notifier if notifier is not None else Notifier(None),
                install_signals=install_signals,
                bus_opener=bus_opener,
            )
            helper, failed = None, []
            if during is not None:

                def helping():
                    # An assertion in this thread would only be a warning of pytest's, and a
                    # run waiting for what the helper no longer does would never end: the
                    # failure stops the run and is raised in the test's own thread below.
                    try:
                        during(d, emu)
                    except BaseException as exc:
                        failed.append(exc)
                        d.request_stop("test helper failed")

                helper = threading.Thread(target=helping, daemon=True)
                helper.start()
            report = d.run()
            if helper is not None:
                helper.join(5.0)
                if failed:
                    raise failed[0]
                assert not helper.is_alive(), "the test's helper thread did not end"
            status = emu.status()
    finally:
        emulator_bus.shutdown()
    data = read_log(report.log_paths) if report.log_paths else None
    return HilRun(report, status, data, d)


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0, step_s: float = 0.005):
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step_s)
    return False


def event_texts(data: LogData) -> list[str]:
    return [e.message for e in data.events]


class Bench:
    """One emulator on a virtual channel, a listener for every frame on it, daemons in turn
    (the emulator, its links and their positions outlive each daemon, as on a lab bench)."""

    def __init__(self, tmp_path, scenario, **sim):
        self.tmp_path = tmp_path
        self.channel = fresh_channel()
        self.frames: list[can.Message] = []
        self._emu_bus = can.Bus(interface="virtual", channel=self.channel)
        self._tap = can.Bus(interface="virtual", channel=self.channel)
        self._notifier = can.Notifier(self._tap, [self.frames.append])
        base = default_config()
        cfg = dataclasses.replace(base, interface="virtual", channel=self.channel, **sim)
        self.emulator = Emulator(cfg, scenario, self._emu_bus, mode="lockstep")
        self.emulator.start()
        self.runs = 0
    def daemon(self, scenario, duration_s: float | None = None, **overrides) -> Daemon:
        """A daemon for this bench (lockstep); ``overrides``: dotted config keys."""
        self.runs += 1
        cfg = with_overrides(
            load_config(None),
            **{"cycle.mode": "lockstep", "bus.interface": "virtual", "bus.channel": self.channel},
            **{**PATIENT_MASTER, **overrides},
        )
        out = self.tmp_path / f"run{self.runs}.mcap"
        plan = prepare(cfg, scenario=scenario, out=out, duration_s=duration_s)
        return Daemon(plan, notifier=Notifier(None), install_signals=False)

    def run(self, scenario, **overrides):
        report = self.daemon(scenario, **overrides).run()
        return report, read_log(report.log_paths)

    def close(self):
        self.emulator.stop()
        self._notifier.stop()
        self._tap.shutdown()
        self._emu_bus.shutdown()


def enabling_frames(frames: list[can.Message]) -> list[can.Message]:
    """Frames that would enable a drive: controlword 0x0F by RPDO1 or SDO, or NMT start."""
    out = []
    for m in frames:
        cid, data = m.arbitration_id, bytes(m.data)
        if 0x201 <= cid <= 0x27F and len(data) >= 2 and data[0] | data[1] << 8 == 0x0F:
            out.append(m)
        elif 0x601 <= cid <= 0x67F and data[1:4] == b"\x40\x60\x00" and data[4] == 0x0F:
            out.append(m)
        elif cid == 0 and data[:1] == bytes((int(cia402.NmtCommand.START),)):
            out.append(m)
    return out
