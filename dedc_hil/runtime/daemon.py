"""`dedc-hil run`: the long-running service (imperative shell around the control core).

Lifecycle (dedc_hil.runtime.lifecycle): UNCONFIGURED -> CONFIGURED (bus open, drives reset,
booted and configured by SDO) -> ACTIVE (NMT start, CiA 402 enabled, cycling) -> STOPPING
(ramp to 0, disable, NMT pre-operational, log closed) -> FINISHED, or FAULT (the same safe
stop as the fault reaction, exit code 1).

One cycle is ros2_control's read -> update -> write:

    read    drain late frames, SYNC, TPDO1s until all are in (lockstep) or the deadline
            (realtime); hold a missing value (counted), EMCY / heartbeat / statusword checks
    update  counts -> rad exactly as `simulate.Measurer`, then `controller.step` (pure)
    write   RPDO1s (controlword, per-mille target torque), then the cycle record goes on the
            recorder's bounded queue: the control thread never touches the disk.

Everything that can be checked before the bus is opened is checked in `prepare()`, so a bad
config (exit 2) sends nothing.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

import can
import numpy as np
import yaml

from dedc_hil import __version__
from dedc_hil.compose import controller_params
from dedc_hil.config import ConfigError, DriveUnits, Scenario, load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import units
from dedc_hil.fieldbus import busload, cia402
from dedc_hil.fieldbus.bringup import (
    Bringup,
    BringupError,
    BringupSettings,
    DriveInfo,
    DriveMismatch,
    check_eds,
)
from dedc_hil.fieldbus.bus import BusOpenError, BusSettings, FieldBus
from dedc_hil.fieldbus.cia402 import Controlword, EmcyCode, NmtState, State402
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO, DriveEvent, Sample
from dedc_hil.runtime.daemon_config import (
    DaemonConfig,
    as_yaml,
    check_against_scenario,
    with_overrides,
)
from dedc_hil.runtime.lifecycle import Lifecycle, StateMachine
from dedc_hil.runtime.sdnotify import Notifier, WatchdogPetter

log = logging.getLogger("dedc_hil.daemon")

_NS_PER_S = 1_000_000_000
_MAX_EARLY_EVENTS = 256  # bring-up events kept until the log opens


class ExitCode(IntEnum):
    OK = 0
    FAULT = 1
    USAGE = 2


# -- the plan: everything validated before the bus is opened --------------------------


@dataclass(frozen=True)
class RunPlan:
    cfg: DaemonConfig
    scenario: Scenario  # as loaded; drive units may still come from the drives
    scenario_where: str  # file name (or "embedded ...") for error messages
    out_path: Path
    n_cycles: int | None  # None: until SIGTERM
    config_where: str = "config"


def prepare(
    cfg: DaemonConfig,
    *,
    scenario: Scenario | None = None,
    scenario_path: str | Path | None = None,
    out: str | Path | None = None,
    mode: str | None = None,
    interface: str | None = None,
    channel: str | None = None,
    duration_s: float | None = None,
    config_where: str = "config",
) -> RunPlan:
    """Validate the config, the scenario, the EDS and the output before anything else."""
    cfg = with_overrides(
        cfg,
        **{
            "cycle.mode": mode,
            "bus.interface": interface,
            "bus.channel": channel,
            "cycle.duration_s": duration_s,
        },
    )
    if cfg.cycle.duration_s is not None and cfg.cycle.duration_s < 0:
        raise ConfigError("--duration: must be >= 0 (0 = until SIGTERM)")
    if cfg.bus.interface not in can.interfaces.VALID_INTERFACES:
        raise ConfigError(
            f"{config_where}: bus.interface: unknown python-can interface {cfg.bus.interface!r}"
        )
    if scenario is None:
        path = Path(scenario_path) if scenario_path is not None else Path(cfg.scenario)
        scenario = load_scenario(path)
        where = str(path)
    else:
        where = f"embedded scenario {scenario.name}"
    check_against_scenario(cfg, scenario, config_where)
    check_eds(cfg.drives.eds, cfg.drives.device_type)
    if out is not None:
        out_path = Path(out)
        if not out_path.parent.is_dir():
            raise ConfigError(f"--out: folder {out_path.parent} does not exist")
    else:
        folder = Path(cfg.record.folder)
        if not folder.is_dir():
            raise ConfigError(f"{config_where}: record.folder: {folder} does not exist")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        # The name comes from the scenario file: "../x" or "/etc/x" must not steer the log
        # out of record.folder, so only a safe file name is made of it.
        safe = re.sub(r"[^A-Za-z0-9._-]", "_", scenario.name).lstrip(".") or "run"
        out_path = folder / f"{safe}_{stamp}.mcap"
    d = cfg.cycle.duration_s
    if d is None:
        n_cycles = scenario.n_cycles
    elif d == 0:
        n_cycles = None
    else:
        n_cycles = max(1, int(round(d / scenario.period_s)))
    return RunPlan(cfg, scenario, where, out_path, n_cycles, config_where)


def effective_scenario(plan: RunPlan, info: dict[int, DriveInfo]) -> Scenario:
    """The scenario with the drives' own units; a `drive` section that disagrees is refused.

    The drives are the authority on what their numbers mean: a lab's real drives must not be
    run with another drive's scaling, so every disagreement is a DriveMismatch (exit 2).
    """
    where = plan.scenario_where
    drives = [info[n] for n in plan.cfg.drives.node_ids]
    first = drives[0]
    for d in drives:
        if d.encoder_increments % d.motor_revolutions:
            raise DriveMismatch(
                f"{where}: drive: drive node {d.node_id} reports 0x608F = "
                f"{d.encoder_increments}/{d.motor_revolutions}: not a whole number of "
                "increments per revolution"
            )
    sd = plan.scenario.drive
    if sd is None:
        # One DriveUnits serves every link, so the drives must agree with each other.
        for d in drives[1:]:
            if d.counts_per_rev != first.counts_per_rev:
                raise DriveMismatch(
                    f"{where}: drive: drive node {first.node_id} reports 0x608F = "
                    f"{first.counts_per_rev:g}, drive node {d.node_id} {d.counts_per_rev:g} "
                    "increments per revolution; the scenario has one value for all links"
                )
            if d.rated_current_mA != first.rated_current_mA:
                raise DriveMismatch(
                    f"{where}: drive: drive node {first.node_id} reports 0x6075 = "
                    f"{first.rated_current_mA} mA, drive node {d.node_id} "
                    f"{d.rated_current_mA} mA; the scenario has one value for all links"
                )
        units_ = DriveUnits(
            encoder_counts_per_rev=int(first.counts_per_rev),
            rated_current_A=first.rated_current_mA / 1000.0,
        )
        return dataclasses.replace(plan.scenario, drive=units_)
    for d in drives:
        if sd.encoder_counts_per_rev != d.counts_per_rev:
            raise DriveMismatch(
                f"{where}: drive.encoder_counts_per_rev: {sd.encoder_counts_per_rev}, but drive "
                f"node {d.node_id} reports 0x608F = {d.encoder_increments}/"
                f"{d.motor_revolutions} increments per revolution"
            )
        if abs(sd.rated_current_A * 1000.0 - d.rated_current_mA) > 1e-6:
            raise DriveMismatch(
                f"{where}: drive.rated_current_A: {sd.rated_current_A} A, but drive node "
                f"{d.node_id} reports 0x6075 = {d.rated_current_mA} mA"
            )
        if sd.rated_torque_Nm is not None and (
            abs(sd.rated_torque_Nm * 1000.0 - d.rated_torque_mNm) > 1e-6
        ):
            raise DriveMismatch(
                f"{where}: drive.rated_torque_Nm: {sd.rated_torque_Nm} Nm, but drive node "
                f"{d.node_id} reports 0x6076 = {d.rated_torque_mNm} mNm"
            )
    return plan.scenario


def scenario_yaml(scenario: Scenario) -> str:
    """The effective scenario as YAML that `dedc_hil.config.load` reads back (for replay)."""
    return yaml.safe_dump(_plain(dataclasses.asdict(scenario)), sort_keys=False)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    return obj


# -- statistics --------------------------


class Stats:
    """Lateness or execution time in µs: count, max and percentiles of the last 2^16."""

    def __init__(self, keep: int = 1 << 16) -> None:
        self._ring = np.zeros(keep)
        self.count = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._ring[self.count % self._ring.size] = value
        self.count += 1
        if value > self.max:
            self.max = value

    def percentile(self, p: float) -> float:
        n = min(self.count, self._ring.size)
        return float(np.percentile(self._ring[:n], p)) if n else 0.0

    def summary(self) -> dict[str, float]:
        return {
            "p50": self.percentile(50),
            "p99": self.percentile(99),
            "max": self.max,
            "n": self.count,
        }


@dataclass
class Report:
    """What a run did; the CLI prints it and the tests read it."""

    exit_code: int = ExitCode.OK
    lifecycle: list[str] = field(default_factory=list)
    fault: str = ""
    cycles: int = 0  # control cycles run (one /cycle record each)
    last_seq: int = -1
    overruns: int = 0  # realtime: cycles skipped
    overrun_events: int = 0
    missed_tpdo: int = 0
    late_us: dict[str, float] = field(default_factory=dict)
    exec_us: dict[str, float] = field(default_factory=dict)
    bus: dict[str, int] = field(default_factory=dict)
    recorder_dropped: int = 0
    recorder_high_water: int = 0
    log_paths: list[str] = field(default_factory=list)
    final_statuswords: dict[int, int | None] = field(default_factory=dict)
    drives: dict[int, dict] = field(default_factory=dict)
    reloads: int = 0
    reloads_rejected: int = 0
    bus_recoveries: int = 0
    wall_s: float = 0.0  # the whole run, bring-up and stop included
    cycling_s: float = 0.0  # from the first SYNC to the end of the control loop
    last_output: ctl.CycleOutput | None = None


class _Fault(Exception):
    """A runtime fault: the reason (one line naming the drive) and the reaction to take."""

    def __init__(self, reason: str, reaction: str, lost: frozenset[int] = frozenset()):
        super().__init__(reason)
        self.reason = reason
        self.reaction = reaction
        self.lost = lost


# -- the daemon --------------------------

ReloadLoader = Callable[[], Scenario]


class Daemon:
    def __init__(
        self,
        plan: RunPlan,
        *,
        notifier: Notifier | None = None,
        bus_opener: Callable[..., can.BusABC] = can.Bus,
        install_signals: bool = True,
        reload_loader: ReloadLoader | None = None,
        metadata_extra: dict[str, str] | None = None,
        live: Any = None,  # an analysis.live.LiveView (started), fed from the recorder's puts
    ) -> None:
        self.plan = plan
        self._live = live
        self.cfg = plan.cfg
        self.notifier = notifier if notifier is not None else Notifier.from_env()
        self.petter = WatchdogPetter(self.notifier)
        self.lifecycle = StateMachine(on_change=self._on_lifecycle)
        self.report = Report()
        self.realtime = self.cfg.cycle.mode == "realtime"
        self.period_s = plan.scenario.period_s
        self.period_ns = round(self.period_s * _NS_PER_S)
        # How long after its SYNC a cycle takes TPDO1s; by default also the drives' 0x1007.
        c = self.cfg.cycle
        self.tpdo_wait_s = (
            c.tpdo_deadline_fraction * self.period_s if self.realtime else c.lockstep_timeout_s
        )
        self._install_signals = install_signals
        self._reload_loader = reload_loader
        self._metadata_extra = metadata_extra or {}
        self._stop_requested = threading.Event()
        self._stop_why = ""
        self._reload_requested = threading.Event()
        self._reload_result: tuple[ctl.ControllerParams | None, str] | None = None
        self._reload_lock = threading.Lock()
        self._early_events: list[tuple[int, str]] = []
        self.recorder: ThreadedRecorder | None = None
        self._log_time_ns = 0
        self._seq = 0
        self._last_u = None  # A of the last command
        self._late = Stats()
        self._exec = Stats()
        self._warn_throttle = rt.Throttle(1.0)
        self._miss_throttle = rt.Throttle(1.0)
        self.scenario: Scenario = plan.scenario
        self.params: ctl.ControllerParams | None = None
        b = self.cfg.bus
        self.bus = FieldBus(
            BusSettings(
                interface=b.interface,
                channel=b.channel,
                node_ids=self.cfg.drives.node_ids,
                bitrate=b.bitrate,
                reopen_initial_s=b.reopen_initial_s,
                reopen_max_s=b.reopen_max_s,
            ),
            opener=bus_opener,
            on_frame=self._on_frame if self.cfg.record.can else None,
        )
        self.node_ids = self.cfg.drives.node_ids
        self.io = CyclicIO(self.bus, self.node_ids)
        self.bringup: Bringup | None = None
        self._ready_sent = False
        self._emcy_seen: dict[int, int] = {}
        self._reloaded_scenario: Scenario | None = None

    # -- public ------------------------

    def request_stop(self, why: str = "stop requested") -> None:
        """Thread-safe (and signal-safe): the loop begins the safe stop at the next cycle."""
        self._stop_why = why
        self._stop_requested.set()

    def request_reload(self) -> None:
        self._reload_requested.set()

    def run(self) -> Report:
        started = time.monotonic()
        old_handlers = self._signals_on() if self._install_signals else {}
        try:
            self._run()
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            self.report.wall_s = time.monotonic() - started
            self.report.lifecycle = [s.value for s in self.lifecycle.history]
            self.report.bus = self.bus.counters.as_dict()
            self.report.late_us = self._late.summary() if self.realtime else {}
            self.report.exec_us = self._exec.summary()
            self.report.missed_tpdo = sum(t.missed_total for t in self.io.tracks)
        return self.report

    # -- the lifecycle ------------------------

    def _run(self) -> None:
        cfg = self.cfg
        _, warning = busload.check(
            busload.cycle_frame_dlcs(len(self.node_ids)), self.period_s, cfg.bus.bitrate
        )
        if warning:
            log.warning("%s", warning)
            self._early(LogLevel.WARNING, warning)
        try:
            self.bus.open()
        except BusOpenError as exc:
            self._fault_before_log(str(exc))
            return
        self._presence_check()
        try:
            self.bringup = Bringup(self.bus, self._bringup_settings())
            with self.bringup.pump():
                info = self.bringup.configure()
            self.report.drives = {n: dataclasses.asdict(d) for n, d in info.items()}
            self._early(LogLevel.INFO, "drives configured: " + _drive_summary(info))
            self.scenario = effective_scenario(self.plan, info)
            self.params = controller_params(self.scenario)
            self._check_max_current(info)
        except DriveMismatch:
            self._nmt_pre_operational()
            self.bus.close()
            raise
        except BringupError as exc:
            self._start_recorder()
            # Not configured: nothing was enabled, and a drive that failed may not answer SDO.
            self._fault_now(str(exc), reaction=None, read_back=False)
            return
        self._start_recorder()
        self.lifecycle.to(Lifecycle.CONFIGURED, f"{len(info)} drives configured by SDO")
        if self._stop_requested.is_set():
            self._finish_stop(self._stop_why, lost=frozenset(), skip_ramp=True)
            return
        try:
            with self.bringup.pump():
                words = self.bringup.activate()
        except BringupError as exc:
            self._fault_now(str(exc), reaction="disable")
            return
        self._event(
            LogLevel.INFO,
            "drives OPERATION ENABLED: "
            + ", ".join(f"node {n} sw {w:#06x}" for n, w in words.items()),
        )
        self.lifecycle.to(Lifecycle.ACTIVE, "drives enabled")
        warnings = rt.apply_realtime(
            rt.RealtimeSettings(
                cfg.realtime.priority,
                cfg.realtime.lock_memory,
                cfg.realtime.cpus,
                cfg.realtime.timer_slack_ns,
            )
        )
        for w in warnings:
            log.warning("%s", w)
            self._event(LogLevel.WARNING, w)
        loop_started = time.monotonic()
        try:
            self._loop()
        except _Fault as fault:
            self.report.cycling_s = time.monotonic() - loop_started
            self._fault_now(fault.reason, reaction=fault.reaction, lost=fault.lost)
            return
        except Exception as exc:  # noqa: BLE001 - a bug must still end in a safe stop
            self.report.cycling_s = time.monotonic() - loop_started
            log.exception("internal error in the control loop")
            self._fault_now(f"internal error: {type(exc).__name__}: {exc}", reaction="disable")
            return
        self.report.cycling_s = time.monotonic() - loop_started
        self._finish_stop(self._stop_why or "run complete", lost=frozenset())

    def _presence_check(self) -> None:
        """Listen before talking: heartbeats (or any frame) tell which drives are there.

        A configured node that says nothing while others are heard is a wrong node id, a
        config error found before a single frame is sent. If nobody is heard (heartbeats off
        until configured), the NMT reset and its boot-up timeout decide instead.
        """
        listen_s = self.cfg.drives.presence_check_s
        if listen_s <= 0:
            return
        heard: set[int] = set()
        end = time.monotonic() + listen_s
        while (left := end - time.monotonic()) > 0 and len(heard) < len(self.node_ids):
            msg = self.bus.recv(left)
            if msg is not None:
                heard.add(msg.arbitration_id & 0x7F)
        missing = [n for n in self.node_ids if n not in heard]
        if not missing:
            return
        if not heard:
            log.warning(
                "no drive heard within %.2f s (heartbeats off?); going on with NMT reset", listen_s
            )
            return
        self.bus.close()
        raise ConfigError(
            f"{self.plan.config_where}: drives.node_ids: node "
            f"{', '.join(map(str, missing))} not on the bus (heard node "
            f"{', '.join(map(str, sorted(heard)))} within {listen_s} s); nothing was sent"
        )

    def _bringup_settings(self) -> BringupSettings:
        d = self.cfg.drives
        return BringupSettings(
            node_ids=d.node_ids,
            eds_path=d.eds,
            device_type=d.device_type,
            heartbeat_ms=d.heartbeat_ms,
            rpdo_transmission_type=(
                d.rpdo_transmission_type
                if d.rpdo_transmission_type is not None
                else (255 if self.realtime else 1)
            ),
            sync_window_us=(
                d.sync_window_us
                if d.sync_window_us is not None
                else max(1, round(self.tpdo_wait_s * 1e6))
            ),
            boot_timeout_s=d.boot_timeout_s,
            sdo_timeout_s=d.sdo_timeout_s,
            sdo_retries=d.sdo_retries,
            nmt_timeout_s=d.nmt_timeout_s,
            state_timeout_s=d.state_timeout_s,
            config_where=self.plan.config_where,
        )

    def _check_max_current(self, info: dict[int, DriveInfo]) -> None:
        """Warn when a drive clips below the controller's limit: the DE would then be fed a
        current that was not applied."""
        n_max = self.params.per_mille_max
        for j, n in enumerate(self.node_ids):
            drive_max = info[n].max_current_per_mille
            if drive_max is not None and drive_max < n_max[j]:
                self._early(
                    LogLevel.WARNING,
                    f"drive node {n}: 0x6073 max current {drive_max} per mille is below the "
                    f"controller's limit ({n_max[j]} per mille): larger commands are clipped "
                    "by the drive",
                )

    # -- the cycle loop ------------------------

    def _loop(self) -> None:
        p = self.params
        cpr = self.scenario.drive.encoder_counts_per_rev
        unwrap = units.PositionUnwrapper(len(self.node_ids))
        state: ctl.ControllerState | None = None
        y_last = None
        clock = rt.CycleClock(self.period_ns) if self.realtime else None
        n_cycles = self.plan.n_cycles
        max_missed = self.cfg.cycle.max_missed_tpdo
        status_every_s = self.cfg.cycle.status_interval_s
        next_status_s = time.monotonic() + status_every_s
        enable_words = [int(Controlword.ENABLE_OPERATION)] * len(self.node_ids)
        sat_run = np.zeros(len(self.node_ids), dtype=np.int64)  # cycles at the limit in a row
        seq = 0
        log.info(
            "cycling: %s, period %.6f s, %s",
            self.cfg.cycle.mode,
            self.period_s,
            "until SIGTERM" if n_cycles is None else f"{n_cycles} cycles",
        )
        while True:
            if self._stop_requested.is_set():
                return
            if self._reload_requested.is_set():
                self._start_reload()
            p = self._take_reload(p)
            if clock is not None:
                tick = clock.wait_next()
                self._log_time_ns = time.time_ns()  # the SYNC's time, before anything else
                seq = tick.seq
                if tick.skipped:
                    self._overrun(tick, n_cycles)
            else:
                self._log_time_ns = seq * self.period_ns
            if n_cycles is not None and seq >= n_cycles:
                return
            if not self.bus.active:
                self._recover_bus(clock)
                continue
            self._seq = seq

            # read
            self.io.drain()
            self.io.sync()
            if self.realtime:
                deadline_s = tick.deadline_ns / _NS_PER_S + self.tpdo_wait_s
            else:
                deadline_s = time.monotonic() + self.tpdo_wait_s
            sample = self.io.collect(deadline_s)
            self._check_drives(sample, max_missed, seq)
            if sample.counts is None:
                # Nothing to hold yet (a drive never answered): keep the drives fed with 0.
                self.io.command(enable_words, [0] * len(self.node_ids))
                if not self.realtime:
                    seq += 1
                continue

            # update
            y = units.counts_to_rad(unwrap.update(sample.counts), cpr)
            if state is None:
                state = ctl.initial_state(p, y)
            if state.k != seq:
                state = ctl.catch_up(p, state, seq, y_last)
            state, out = ctl.step(p, state, y)
            y_last = y
            self._check_control(out, seq, sat_run)

            # write
            self.io.command(enable_words, out.target_torque)
            self._last_u = out.u

            # record
            record = out.as_record(seq, self.period_s)
            if not sample.complete:
                record["missed"] = [not f for f in sample.fresh]
            if self.realtime:
                done_ns = rt.monotonic_ns()
                late_us = tick.late_ns / 1000.0
                exec_us = (done_ns - tick.woke_ns) / 1000.0
                record["late_us"] = late_us
                record["exec_us"] = exec_us
                self._late.add(late_us)
                self._exec.add(exec_us)
            self.recorder.put_cycle(record, self._log_time_ns)
            self.report.cycles += 1
            self.report.last_seq = seq
            self.report.last_output = out

            # health
            if sample.complete:
                self.petter.cycle_ok()
                if not self._ready_sent:
                    self._ready_sent = True
                    self.notifier.ready(self._status_text(sample))
                    log.info("first good cycle: READY")
            self.petter.poll()
            now_s = time.monotonic()
            if now_s >= next_status_s:
                next_status_s = now_s + status_every_s
                self._status(sample)
            if not self.realtime:
                seq += 1

    def _check_control(self, out: ctl.CycleOutput, seq: int, sat_run: np.ndarray) -> None:
        """Loss of control that no drive reports: raise _Fault before the command goes out.

        A drive's statusword stays OPERATION ENABLED when its encoder jumps or freezes; only
        the controller sees it, as a following error (jump; freeze during a move) or as a
        current pinned at the limit (freeze at standstill, where the DE integrates the motion
        it cannot see). The command of this cycle was computed from that measurement, so it is
        not sent: the fault reaction's zero-current commands are the next frames.
        """
        f = self.cfg.faults
        if f.max_following_error_rad is not None and self.scenario.controller.pd is not None:
            err = np.abs(out.q - out.q_ref)
            j = int(np.argmax(err))
            if err[j] > f.max_following_error_rad:
                raise _Fault(
                    f"drive node {self.node_ids[j]}: following error {err[j]:.4f} rad at cycle "
                    f"{seq} (q {out.q[j]:.4f} rad, q_ref {out.q_ref[j]:.4f} rad; limit "
                    f"{f.max_following_error_rad} rad)",
                    f.on_control_fault,
                )
        if f.max_saturated_s is not None:
            sat_run[:] = np.where(out.saturated, sat_run + 1, 0)
            limit = max(1, math.ceil(f.max_saturated_s / self.period_s - 1e-9))
            j = int(np.argmax(sat_run))
            if sat_run[j] > limit:
                raise _Fault(
                    f"drive node {self.node_ids[j]}: current at the limit ({out.u[j]:.4g} A) for "
                    f"{sat_run[j]} cycles at cycle {seq} (limit {f.max_saturated_s} s = {limit} "
                    "cycles): control lost",
                    f.on_control_fault,
                )

    def _check_drives(self, sample: Sample, max_missed: int, seq: int) -> None:
        """Raise _Fault for what the config says must stop the run; count and log the rest."""
        for event in self.io.take_events():
            self._drive_event(event)
        lost = frozenset(t.node_id for t in self.io.tracks if t.missed_run > max_missed)
        for t in self.io.tracks:
            if not t.fresh and t.counts is not None and t.missed_run <= max_missed:
                ok, suppressed = self._miss_throttle.allow()
                if ok:
                    more = f" ({suppressed} more not shown)" if suppressed else ""
                    msg = (
                        f"drive node {t.node_id}: TPDO1 missing at cycle {seq}, holding the "
                        f"last value ({t.missed_run} of {max_missed} allowed; "
                        f"{t.missed_total} in total){more}"
                    )
                    log.warning("%s", msg)
                    self._event(LogLevel.WARNING, msg)
        for t in self.io.tracks:
            if t.missed_run > max_missed:
                raise _Fault(
                    f"drive node {t.node_id}: no TPDO1 for {t.missed_run} cycles "
                    f"(limit {max_missed}): drive lost",
                    self.cfg.faults.on_lost_drive,
                    lost,
                )
        for t in self.io.tracks:
            sw = t.statusword
            if sw is None or not t.fresh:
                continue
            if cia402.is_fault(sw):
                raise _Fault(
                    f"drive node {t.node_id}: statusword {sw:#06x} reports FAULT"
                    + self._last_emcy_text(t.node_id),
                    self.cfg.faults.on_drive_fault,
                    lost,
                )
            if not cia402.is_operation_enabled(sw):
                state = cia402.state_from_statusword(sw)
                raise _Fault(
                    f"drive node {t.node_id}: left OPERATION ENABLED: statusword {sw:#06x} "
                    f"({state.value if state else 'no CiA 402 state'})",
                    self.cfg.faults.on_drive_fault,
                    lost,
                )
        timeout_ms = self.cfg.drives.heartbeat_timeout_ms
        if timeout_ms and self.cfg.drives.heartbeat_ms:
            now = time.monotonic()
            for t in self.io.tracks:
                if t.last_heartbeat_s is None:
                    t.last_heartbeat_s = now  # monitoring starts with the first cycle
                elif now - t.last_heartbeat_s > timeout_ms / 1000.0:
                    raise _Fault(
                        f"drive node {t.node_id}: no heartbeat for "
                        f"{now - t.last_heartbeat_s:.2f} s (limit {timeout_ms} ms)",
                        self.cfg.faults.on_lost_drive,
                        lost | {t.node_id},
                    )

    def _drive_event(self, event: DriveEvent) -> None:
        n = event.node_id
        if event.kind == "emcy":
            self._emcy_seen[n] = event.code
            if event.code == EmcyCode.NO_ERROR:
                self._event(LogLevel.INFO, f"drive node {n}: EMCY error reset")
                return
            msg = (
                f"drive node {n}: EMCY {event.code:#06x} register {event.register:#04x} "
                f"vendor {event.detail}"
            )
            log.error("%s", msg)
            self._event(LogLevel.ERROR, msg)
            if self.cfg.faults.on_emcy != "log":
                raise _Fault(msg, self.cfg.faults.on_emcy)
        elif event.kind == "nmt":
            msg = f"drive node {n}: heartbeat reports NMT {_nmt_name(event.code)}"
            if event.code != NmtState.OPERATIONAL:
                raise _Fault(msg + ", not OPERATIONAL", self.cfg.faults.on_drive_fault)
            self._event(LogLevel.INFO, msg)
        else:
            msg = f"drive node {n}: bad frame: {event.detail}"
            log.warning("%s", msg)
            self._event(LogLevel.WARNING, msg)

    def _last_emcy_text(self, node_id: int) -> str:
        code = self._emcy_seen.get(node_id)
        return f" (last EMCY {code:#06x})" if code else ""

    def _overrun(self, tick: rt.Tick, n_cycles: int | None) -> None:
        skipped = tick.skipped
        if n_cycles is not None:  # a wake-up after the run's end skips no cycle of the run
            skipped = min(skipped, n_cycles - (tick.seq - tick.skipped))
        self.report.overruns += skipped
        self.report.overrun_events += 1
        ok, suppressed = self._warn_throttle.allow()
        if ok:
            more = f"; {suppressed} more overruns not shown" if suppressed else ""
            msg = (
                f"overrun: woke {tick.late_ns / 1e3:.0f} us after cycle "
                f"{tick.seq - tick.skipped}'s deadline, skipped {skipped} cycle(s) "
                f"(total {self.report.overruns}){more}"
            )
            log.warning("%s", msg)
            self._event(LogLevel.WARNING, msg)

    # -- bus-off ------------------------------------------------------------------------

    def _recover_bus(self, clock: rt.CycleClock | None) -> None:
        """The bus is gone: no SYNC, so the drives' watchdogs cut their currents. Reopen with
        backoff, re-enable the drives, go on; give up (fault) after recover_timeout_s."""
        b = self.cfg.bus
        reason = self.bus.bus_off_reason
        msg = f"CAN bus off ({reason}): drives are without commands; reopening with backoff"
        log.error("%s", msg)
        self._event(LogLevel.ERROR, msg)
        if b.recover_timeout_s == 0:
            raise _Fault(f"CAN bus off ({reason})", "disable", frozenset(self.node_ids))
        give_up = time.monotonic() + b.recover_timeout_s
        last = ""
        while True:
            while not self.bus.try_reopen():
                if time.monotonic() > give_up or self._stop_requested.is_set():
                    raise _Fault(
                        f"CAN bus off ({reason}): not recovered within {b.recover_timeout_s} s"
                        + (f" (last attempt: {last})" if last else ""),
                        "disable",
                        frozenset(self.node_ids),
                    )
                time.sleep(min(0.05, max(0.001, self.bus.next_reopen_in_s)))
            # A socket opens on an interface that is down (`ip link set can0 down`); only a
            # send tells, so re-enabling is part of the recovery and is retried with it.
            try:
                with self.bringup.pump():
                    words = self.bringup.enable()
                break
            except BringupError as exc:
                last = str(exc)
                if self.bus.active:
                    if time.monotonic() > give_up:
                        raise _Fault(f"after bus-off: {exc}", "disable") from None
                    log.warning("after bus-off: %s; retrying", exc)
                    time.sleep(min(0.1, b.reopen_initial_s))
        self.io.reset_after_reopen()
        self.report.bus_recoveries += 1
        msg = "CAN bus reopened, drives re-enabled: " + ", ".join(
            f"node {n} sw {w:#06x}" for n, w in words.items()
        )
        log.warning("%s", msg)
        self._event(LogLevel.WARNING, msg)
        if clock is not None:
            # The cycles spent recovering are overruns of the grid, counted as such.
            clock.wait_next()

    # -- stopping and faults ------------------------

    def _fault_before_log(self, reason: str) -> None:
        log.error("%s", reason)
        self.report.fault = reason
        self.report.exit_code = ExitCode.FAULT
        self._early(LogLevel.ERROR, reason)
        self.lifecycle.to(Lifecycle.FAULT, reason)
        self._start_recorder()
        self._close_recorder()

    def _fault_now(
        self, reason: str, reaction: str | None, lost=frozenset(), read_back: bool = True
    ) -> None:
        log.error("FAULT: %s", reason)
        self.report.fault = reason
        self.report.exit_code = ExitCode.FAULT
        self._event(LogLevel.ERROR, f"FAULT: {reason}")
        self.lifecycle.to(Lifecycle.FAULT, reason)
        self.notifier.stopping(f"fault: {reason}")
        try:
            if reaction is not None and self.bus.active:
                self._safe_stop(reaction, lost)
            self._nmt_pre_operational()
            if read_back:
                self._final_statuswords(lost)
        finally:
            self._close_recorder()
            self.bus.close()

    def _finish_stop(self, why: str, lost: frozenset[int], skip_ramp: bool = False) -> None:
        was_active = self.lifecycle.state is Lifecycle.ACTIVE
        self.lifecycle.to(Lifecycle.STOPPING, why)
        self.notifier.stopping(f"stopping: {why}")
        self._event(LogLevel.INFO, f"stopping: {why}")
        try:
            if self.bus.active and was_active:
                self._safe_stop("ramp" if not skip_ramp else self.cfg.stop.method, lost)
            self._nmt_pre_operational()
            self._final_statuswords()
            self.lifecycle.to(Lifecycle.FINISHED, why)
        except _Fault as fault:
            self._fault_now(fault.reason, reaction=None)
            return
        finally:
            if self.lifecycle.state is Lifecycle.FINISHED:
                self._close_recorder()
                self.bus.close()

    def _safe_stop(self, reaction: str, lost: frozenset[int]) -> None:
        """Currents to 0 through the limit and per-mille path, then disable or quick stop.

        Every cycle here still sends SYNC and RPDOs (the drives' watchdogs must not fire in
        the middle of a ramp) and watches the statuswords of the drives that still answer.
        """
        s = self.cfg.stop
        n = len(self.node_ids)
        answering = tuple(nid not in lost for nid in self.node_ids)
        enable = int(Controlword.ENABLE_OPERATION)
        if reaction == "ramp" and self._last_u is not None and s.ramp_s > 0:
            steps = max(1, math.ceil(s.ramp_s / self.period_s - 1e-9))
            u0 = np.asarray(self._last_u, dtype=np.float64)
            msg = (
                f"stop: ramping currents {np.round(u0, 4).tolist()} A to 0 over {s.ramp_s} s "
                f"({steps} cycles)"
            )
            log.info("%s", msg)
            self._event(LogLevel.INFO, msg)
            for j in range(1, steps + 1):
                target = self._per_mille(u0 * (1.0 - j / steps))
                self._stop_cycle([enable] * n, target, answering)
            self._event(LogLevel.INFO, "stop: ramp done, currents commanded 0")
        method = s.method if reaction == "ramp" else reaction
        zero = [0] * n
        if method == "quick_stop":
            self._event(LogLevel.INFO, "stop: quick stop (controlword 0x02)")
            self._stop_until(
                int(Controlword.QUICK_STOP), zero, answering, _not_powered, "quick stop"
            )
            self._stop_until(
                int(Controlword.DISABLE_VOLTAGE),
                zero,
                answering,
                _disabled,
                "disable voltage",
            )
        else:
            self._event(LogLevel.INFO, "stop: shutdown (controlword 0x06)")
            self._stop_until(int(Controlword.SHUTDOWN), zero, answering, _disabled, "shutdown")

    def _per_mille(self, u_A: np.ndarray) -> np.ndarray:
        p = self.params
        u = np.clip(u_A, -p.current_limit_A, p.current_limit_A)
        n_max = p.per_mille_max
        return np.clip(units.current_to_per_mille(u, p.rated_current_A), -n_max, n_max)

    def _stop_cycle(self, words, targets, answering) -> Sample:
        if not self.realtime:
            self._seq += 1
            self._log_time_ns = self._seq * self.period_ns
        else:
            rt.sleep_until_ns(rt.monotonic_ns() + self.period_ns)
            self._log_time_ns = time.time_ns()
        self.io.drain()
        self.io.sync()
        wait = self.cfg.cycle.lockstep_timeout_s if not self.realtime else self.period_s * 0.5
        sample = self.io.collect(time.monotonic() + wait, wait_for=answering)
        for event in self.io.take_events():
            if event.kind == "emcy" and event.code:
                self._event(
                    LogLevel.WARNING,
                    f"drive node {event.node_id}: EMCY {event.code:#06x} during the stop",
                )
        self.io.command(words, targets)
        self.petter.poll()
        return sample

    def _stop_until(self, word, targets, answering, done, what) -> None:
        n = len(self.node_ids)
        deadline = time.monotonic() + self.cfg.stop.timeout_s
        while True:
            sample = self._stop_cycle([word] * n, targets, answering)
            # The statusword of this SYNC predates the RPDO just sent: one more cycle shows it.
            waiting = [
                self.node_ids[j]
                for j in range(n)
                if answering[j] and not (sample.fresh[j] and done(sample.statusword[j]))
            ]
            if not waiting:
                self._event(LogLevel.INFO, f"stop: {what} confirmed by every answering drive")
                return
            if time.monotonic() > deadline:
                msg = (
                    f"stop: {what} not confirmed within {self.cfg.stop.timeout_s} s by drive "
                    f"node(s) {waiting}"
                )
                log.error("%s", msg)
                self._event(LogLevel.ERROR, msg)
                return

    def _nmt_pre_operational(self) -> None:
        if self.bringup is None or not self.bus.active:
            return
        self.bringup.pre_operational()
        self._event(LogLevel.INFO, "NMT pre-operational sent to every drive")

    def _final_statuswords(self, lost: frozenset[int] = frozenset()) -> None:
        """Read back by SDO what each answering drive ended in (for the log and the tests)."""
        if self.bringup is None or not self.bus.active:
            return
        words: dict[int, int | None] = {}
        with self.bringup.pump():
            for n in self.node_ids:
                if n in lost:
                    words[n] = None
                    continue
                try:
                    words[n] = self.bringup.statusword(n, "final statusword 0x6041")
                except BringupError as exc:
                    log.warning("%s", exc)
                    words[n] = None
        self.report.final_statuswords = words
        text = ", ".join(
            f"node {n} " + ("not asked (lost)" if n in lost else "no answer")
            if w is None
            else f"node {n} {w:#06x} {_state_name(w)}"
            for n, w in words.items()
        )
        self._event(LogLevel.INFO, f"drives at the end: {text}")
        log.info("drives at the end: %s", text)

    # -- reload (SIGHUP) ------------------------

    def _start_reload(self) -> None:
        """Read and validate off the control thread (it must never wait on the disk)."""
        self._reload_requested.clear()
        self.notifier.reloading()
        self._event(LogLevel.INFO, "SIGHUP: reloading gains and limits")
        threading.Thread(target=self._reload_worker, name="dedc-hil-reload", daemon=True).start()

    def _reload_worker(self) -> None:
        try:
            new = self._reload_loader() if self._reload_loader else self._load_for_reload()
            params = self._validate_reload(new)
            result = (params, f"reloaded gains and limits from {self.plan.scenario_where}")
        except ConfigError as exc:
            result = (None, f"reload rejected, old config kept: {exc}")
        except Exception as exc:  # noqa: BLE001 - a reload must never take the loop down
            result = (None, f"reload rejected, old config kept: {type(exc).__name__}: {exc}")
        with self._reload_lock:
            self._reload_result = result

    def _load_for_reload(self) -> Scenario:
        where = self.plan.scenario_where
        if where.startswith("embedded"):
            raise ConfigError(f"{where}: has no file to reload")
        return load_scenario(where)

    def _validate_reload(self, new: Scenario) -> ctl.ControllerParams:
        """Only gains and limits may change while the drives are running."""
        old = self.scenario
        if new.drive is None:
            new = dataclasses.replace(new, drive=old.drive)
        allowed = dataclasses.replace(
            new.controller,
            pd=_old_gains(new.controller.pd, old.controller.pd),
            consensus=_old_gains(new.controller.consensus, old.controller.consensus),
            current_limit_A=old.controller.current_limit_A,
        )
        masked = dataclasses.replace(new, controller=allowed, description=old.description)
        if masked != old:
            diff = [
                f.name
                for f in dataclasses.fields(Scenario)
                if getattr(masked, f.name) != getattr(old, f.name)
            ]
            raise ConfigError(
                f"{self.plan.scenario_where}: {', '.join(diff)}: only controller gains "
                "(pd, consensus kp/kv) and current_limit_A may change on reload"
            )
        params = controller_params(new)
        self._reloaded_scenario = new
        return params

    def _take_reload(self, p: ctl.ControllerParams) -> ctl.ControllerParams:
        with self._reload_lock:
            result, self._reload_result = self._reload_result, None
        if result is None:
            return p
        params, text = result
        if params is None:
            self.report.reloads_rejected += 1
            log.error("%s", text)
            self._event(LogLevel.ERROR, text)
            self.notifier.reloaded(text)
            return p
        self.report.reloads += 1
        self.params = params
        self.scenario = self._reloaded_scenario
        log.info("%s", text)
        self._event(LogLevel.INFO, text)
        self.notifier.reloaded(text)
        return params

    # -- recording and events ------------------------

    def _start_recorder(self) -> None:
        if self.recorder is not None:
            return
        r = self.cfg.record
        metadata = {
            "version": __version__,
            "config": scenario_yaml(self.scenario),
            "scenario": self.scenario.name,
            "mode": self.cfg.cycle.mode,
            "daemon_config": as_yaml(self.cfg),
            "drives": json.dumps(self.report.drives, sort_keys=True),
            **self._metadata_extra,
        }
        mcap_log = McapLog(
            self.plan.out_path,
            metadata,
            chunk_size=r.chunk_kib * 1024,
            chunk_span_s=r.chunk_span_s,
            rotate_bytes=None if r.rotate_mib is None else int(r.rotate_mib * 1024 * 1024),
            rotate_s=r.rotate_s,
        )
        self.recorder = ThreadedRecorder(mcap_log, r.queue_size, on_failure=self._log_failed)
        self.recorder.start()
        if self._live is not None:
            self.recorder = self._live.tee(self.recorder)  # same records, also to Foxglove
        for level, text in self._early_events:
            self.recorder.put_event(level, text, 0)
        self._early_events.clear()

    def _close_recorder(self) -> None:
        if self.recorder is None:
            return
        rec = self.recorder
        if rec.dropped:
            msg = f"recorder dropped {rec.dropped} records (queue high water {rec.high_water})"
            log.warning("%s", msg)
        ok = rec.finish(timeout_s=10.0)
        if not ok:
            log.error("recorder did not finish within 10 s; the log may lack its summary")
        self.report.recorder_dropped = rec.dropped
        self.report.recorder_high_water = rec.high_water
        self.report.log_paths = [str(p) for p in rec.log.paths]

    def _log_failed(self, exc: BaseException) -> None:
        log.error("MCAP log failed (%s); control goes on, records are dropped", exc)

    def _on_frame(self, msg: can.Message, direction: str) -> None:
        if self.recorder is None:
            return
        ext = bool(msg.is_extended_id) or msg.arbitration_id > 0x7FF
        self.recorder.put_can(
            float(msg.timestamp or 0.0),
            int(msg.arbitration_id) & 0x1FFFFFFF,
            bytes(msg.data),
            self._log_time_ns,
            ext=ext,
            direction=direction,
            error=bool(msg.is_error_frame),
        )

    def _early(self, level: int, text: str) -> None:
        if self.recorder is not None:
            self._event(level, text)
        elif len(self._early_events) < _MAX_EARLY_EVENTS:
            self._early_events.append((int(level), text))

    def _event(self, level: int, text: str) -> None:
        if self.recorder is None:
            self._early(level, text)
            return
        self.recorder.put_event(int(level), text, self._log_time_ns)

    def _on_lifecycle(self, old: Lifecycle, new: Lifecycle, why: str) -> None:
        self._early(LogLevel.INFO, f"lifecycle {old.value} -> {new.value}: {why}")
        if new is not Lifecycle.ACTIVE:
            self.notifier.status(f"{new.value}: {why}")

    def _status_text(self, sample: Sample | None) -> str:
        states = []
        for t in self.io.tracks:
            sw = t.statusword
            states.append(f"{t.node_id}:{_short_state(sw)}")
        return (
            f"{self.lifecycle.state.value}: cycle {self._seq}, overruns {self.report.overruns}, "
            f"missed TPDO {sum(t.missed_total for t in self.io.tracks)}, drives " + " ".join(states)
        )

    def _status(self, sample: Sample) -> None:
        text = self._status_text(sample)
        self.notifier.status(text)
        log.info("%s", text)

    # -- signals ------------------------

    def _signals_on(self) -> dict:
        if threading.current_thread() is not threading.main_thread():
            return {}
        old = {}

        def stop(signum, _frame):
            self.request_stop(f"signal {signal.Signals(signum).name}")

        def hup(_signum, _frame):
            self.request_reload()

        for sig, handler in ((signal.SIGTERM, stop), (signal.SIGINT, stop), (signal.SIGHUP, hup)):
            old[sig] = signal.signal(sig, handler)
        return old


# -- small helpers --------------------------


def _not_powered(sw: int | None) -> bool:
    return sw is not None and not cia402.is_operation_enabled(sw)


def _disabled(sw: int | None) -> bool:
    """Power stage off: any state but OPERATION ENABLED and QUICK STOP ACTIVE."""
    if sw is None:
        return False
    state = cia402.state_from_statusword(sw)
    return state not in (State402.OPERATION_ENABLED, State402.QUICK_STOP_ACTIVE, None)


def _state_name(sw: int | None) -> str:
    if sw is None:
        return "?"
    state = cia402.state_from_statusword(sw)
    return state.value if state else "no CiA 402 state"


_SHORT = {
    State402.NOT_READY_TO_SWITCH_ON: "NRTSO",
    State402.SWITCH_ON_DISABLED: "SOD",
    State402.READY_TO_SWITCH_ON: "RTSO",
    State402.SWITCHED_ON: "SO",
    State402.OPERATION_ENABLED: "OE",
    State402.QUICK_STOP_ACTIVE: "QSA",
    State402.FAULT_REACTION_ACTIVE: "FRA",
    State402.FAULT: "FAULT",
}


def _short_state(sw: int | None) -> str:
    if sw is None:
        return "?"
    state = cia402.state_from_statusword(sw)
    return _SHORT.get(state, f"{sw:#06x}")


def _nmt_name(state: int) -> str:
    try:
        return NmtState(state).name
    except ValueError:
        return f"{state:#04x}"


def _drive_summary(info: dict[int, DriveInfo]) -> str:
    return "; ".join(
        f"node {d.node_id}: 0x6075 {d.rated_current_mA} mA, 0x6076 {d.rated_torque_mNm} mNm, "
        f"0x608F {d.encoder_increments}/{d.motor_revolutions}, 0x6073 {d.max_current_per_mille}"
        for d in info.values()
    )


def _old_gains(new, old):
    """``new`` with the gains of ``old``: what is left to compare once gains may differ."""
    if new is None or old is None or type(new) is not type(old):
        return new
    names = {"kp", "kd", "kv"}
    kept = {f.name: getattr(old, f.name) for f in dataclasses.fields(old) if f.name in names}
    return dataclasses.replace(new, **kept)
