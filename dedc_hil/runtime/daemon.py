"""`dedc-hil run`: the long-running service (imperative shell around the control core).

Lifecycle (dedc_hil.runtime.lifecycle): UNCONFIGURED -> CONFIGURED (bus open, drives reset,
booted and configured by SDO) -> ACTIVE (NMT start, CiA 402 enabled, cycling) -> STOPPING
(ramp to 0, disable, NMT pre-operational, log closed) -> FINISHED, or FAULT (the same safe
stop as the fault reaction, exit code 1).

One cycle is ros2_control's read -> update -> write, then record and health:

    read    drain late frames, SYNC, TPDO1s until all are in (lockstep) or the deadline
            (realtime); hold a missing value (counted), EMCY / heartbeat / statusword checks
    update  `control.stepper` (counts -> rad, catch-up, `controller.step`, all pure), then the
            control checks of `control.supervision`
    write   RPDO1s (controlword, per-mille target torque)
    record  the cycle's numbers handed to the recorder's thread (no JSON, no dict here): the
            control thread never encodes nor touches the disk
    health  the watchdog, READY after the first good cycle, the status line

The other jobs have modules of their own: the run plan (`runplan`, everything checked before
the bus is opened, so a bad config, exit 2, sends nothing), the report (`report`), the
recording and its early events (`recording`), the drive checks' shell (`watch`), bus-off
recovery (`recovery`), the safe stop (`safestop`) and SIGHUP reload (`reload`); the buses
(`buses`: one FieldBus, CyclicIO, bring-up, heartbeat and drive watch per bus, one cycle).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import numpy as np

from dedc_hil import __version__
from dedc_hil.compose import control_limits, controller_params
from dedc_hil.config import ConfigError, ExitCode, Scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import start, stepper, supervision
from dedc_hil.fieldbus import busload, cia402
from dedc_hil.fieldbus.bringup import (
    Bringup,
    BringupError,
    DriveMismatch,
)
from dedc_hil.fieldbus.bus import BusOpenError
from dedc_hil.fieldbus.cia402 import Controlword, State402
from dedc_hil.fieldbus.profile import frame_dlcs
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime import buses, rt, tuning
from dedc_hil.runtime.cycle import Sample
from dedc_hil.runtime.daemon_config import as_yaml, control_checks_off, kernel_sync_problem
from dedc_hil.runtime.kernelsync import KernelSyncClock
from dedc_hil.runtime.lifecycle import Lifecycle, StateMachine
from dedc_hil.runtime.recording import Recording, warnings_of
from dedc_hil.runtime.recovery import error_code_text, faults_of
from dedc_hil.runtime.reload import Reloader, ReloadLoader
from dedc_hil.runtime.report import Report, Stats
from dedc_hil.runtime.runplan import RunPlan, effective_scenario, scenario_yaml
from dedc_hil.runtime.safestop import SafeStop, final_statuswords, powered, pre_operational
from dedc_hil.runtime.sdnotify import Notifier, WatchdogPetter
from dedc_hil.runtime.startup import (
    StartRefused,
    bringup_settings,
    check_max_current,
    check_start,
    drive_summary,
    measured_positions,
    presence_check,
)
from dedc_hil.runtime.watch import Fault

log = logging.getLogger("dedc_hil.daemon")

_NS_PER_S = 1_000_000_000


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
        live: Any = None,  # a recorder.live.LiveView (started), fed from the same write_* calls
    ) -> None:
        self.plan = plan
        self.cfg = plan.cfg
        self.notifier = notifier if notifier is not None else Notifier.from_env()
        self.petter = WatchdogPetter(self.notifier)
        self.report = Report()
        self.recording = Recording(self.cfg.record, plan.out_path, live, plan.keep_existing)
        self.lifecycle = StateMachine(on_change=self._on_lifecycle)
        self.realtime = self.cfg.cycle.mode == "realtime"
        self.kernel_sync = self.realtime and self.cfg.cycle.sync == "kernel"
        self.sync_clock: KernelSyncClock | None = None  # while a kernel SYNC task may run
        self.period_s = plan.scenario.period_s
        self.period_ns = round(self.period_s * _NS_PER_S)
        # How long after its SYNC a cycle takes TPDO1s; by default also the drives' 0x1007.
        c = self.cfg.cycle
        self.tpdo_wait_s = (
            c.tpdo_deadline_fraction * self.period_s if self.realtime else c.lockstep_timeout_s
        )
        self._install_signals = install_signals
        self._metadata_extra = metadata_extra or {}
        self._stop_requested = threading.Event()
        self._stop_why = ""
        self._seq = 0
        self._last_out: ctl.CycleOutput | None = None  # the last command's cycle
        self._late = Stats()
        self._exec = Stats()
        self._warn_throttle = rt.Throttle(1.0)
        self.scenario: Scenario = plan.scenario
        self.params: ctl.ControllerParams | None = None
        # One FieldBus, CyclicIO, bring-up, heartbeat and drive watch per bus (`buses`).
        self.units = buses.make_units(
            plan.buses,
            plan.profiles,
            self.recording,
            bus_opener,
            self.recording.on_frame if self.cfg.record.can else None,
            sync_rx=self.kernel_sync,
        )
        self.io = buses.MultiIO(self.units)
        self.watch = buses.MachineWatch(self.units)
        self.node_ids = self.io.node_ids
        self.stopper = SafeStop(
            self.cfg, self.io, self.petter, self.recording, self.period_s, self.realtime
        )
        self.reloader = Reloader(
            plan.scenario_where,
            lambda: self.scenario,
            self.notifier,
            self.recording,
            self.report,
            reload_loader,
        )
        self._ready_sent = False
        self._while_cycling = contextlib.ExitStack()  # tuning's undos, interpreter_for_cycling

    @property
    def bus(self):
        """The first bus's FieldBus (with one bus: the bus)."""
        return self.units[0].bus

    @property
    def recorder(self):
        """The recorder once the log is open (None before)."""
        return self.recording.recorder

    # -- public ------------------------

    def request_stop(self, why: str = "stop requested") -> None:
        """Thread-safe (and signal-safe): the loop begins the safe stop at the next cycle."""
        self._stop_why = why
        self._stop_requested.set()

    def request_reload(self) -> None:
        self.reloader.request()

    def run(self) -> Report:
        started = time.monotonic()
        self._missed_by_loop = 0  # set when the loop ends
        old_handlers = self._signals_on() if self._install_signals else {}
        try:
            self._run()
        finally:
            self._while_cycling.close()  # the interpreter's settings back (rt)
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
            self.report.wall_s = time.monotonic() - started
            self.report.lifecycle = [s.value for s in self.lifecycle.history]
            self.report.bus, self.report.bus_by_channel = buses.counters(self.units)
            self.report.late_us = self._late.summary() if self.realtime else {}
            self.report.exec_us = self._exec.summary()
            self.report.missed_tpdo = self._missed_by_loop
        return self.report

    # -- the lifecycle ------------------------

    def _run(self) -> None:
        cfg = self.cfg
        for u in self.units:
            _, warning = busload.check(
                frame_dlcs(u.node_ids, u.profiles), self.period_s, u.cfg.bus.bitrate
            )
            if warning:
                log.warning("%s%s", u.label, warning)
                self.recording.early(LogLevel.WARNING, u.label + warning)
        checks_off = control_checks_off(self.cfg)
        if checks_off:
            log.warning("%s", checks_off)
            self.recording.early(LogLevel.WARNING, checks_off)
        problem = kernel_sync_problem(self.cfg)
        if problem is not None:  # refused by `prepare` (exit 2); a plan made otherwise
            self._fault_before_log(problem)
            return
        try:
            for u in self.units:
                u.bus.open()
        except BusOpenError as exc:
            self._close_buses()
            self._fault_before_log(str(exc))
            return
        for i, u in enumerate(self.units):
            key = "drives.node_ids" if self.cfg.buses is None else f"buses[{i}].node_ids"
            presence_check(u.bus, u.cfg.drives, self.plan.config_where, key, u.label)
        units = self.units
        try:
            where = self.plan.config_where
            for u in units:
                settings = bringup_settings(
                    u.cfg, self.realtime, self.tpdo_wait_s, where, u.profiles, self.period_s
                )
                u.bringup = Bringup(u.bus, settings)
            with warnings_of("dedc_hil.fieldbus") as said:
                infos = buses.each_bus(units, _configure)
            for text in said:  # the journal has them: /events too
                self.recording.early(LogLevel.WARNING, text)
            self.report.drives = {
                name: dataclasses.asdict(d)
                for name, d in zip(self.io.names, buses.drive_infos(units, infos), strict=True)
            }
            summary = " | ".join(
                u.label + drive_summary(i) for u, i in zip(units, infos, strict=True)
            )
            self.recording.early(LogLevel.INFO, "drives configured: " + summary)
            per_link = buses.drive_infos(units, infos)
            names = buses.drive_names(units)
            self.scenario = effective_scenario(self.plan, per_link, names)
            self.params = controller_params(self.scenario)
            check_max_current(self.params, names, per_link, self.recording)
            if self.scenario.start.require_q0:
                cpr = np.array([d.counts_per_link_rev for d in self.scenario.drive_units()])
                y0 = np.concatenate(buses.each_bus(units, lambda u: _positions(u, cpr[u.first :])))
                check_start(self.scenario, self.node_ids, y0, self.plan.scenario_where)
        except (DriveMismatch, StartRefused):
            self._pre_operational()
            self._close_buses()
            raise
        except BringupError as exc:
            self._start_recorder()
            # Not configured: nothing was enabled, and a drive that failed may not answer SDO.
            self._fault_now(str(exc), reaction=None, read_back=False)
            return
        try:
            self._start_recorder()
        except ConfigError:  # a log folder that changed since `prepare`: exit 2, as a mismatch
            self._pre_operational()
            self._close_buses()
            raise
        self.lifecycle.to(Lifecycle.CONFIGURED, f"{len(self.node_ids)} drives configured by SDO")
        if self._stop_requested.is_set():
            self._finish_stop(self._stop_why, lost=frozenset(), skip_ramp=True)
            return
        self._start_heartbeat()
        # The realtime knobs before the enable, not after: mlockall of a few hundred MB can take
        # over a second (measured under user-mode Linux), and enabled drives waiting that long
        # for their first SYNC fault on their SYNC watchdog. After the heartbeat's start, which
        # must not inherit the control thread's SCHED_FIFO and CPU (python-can starts its thread).
        lines, warnings = tuning.tune_for_cycling(cfg.realtime, self._while_cycling)
        for line in lines:  # in the journal too: they explain the machine's state
            self.recording.info(line)
        for w in warnings:
            self.recording.warn(w)
        if self.realtime:  # before the enable too: its full collection takes a while
            self._while_cycling.enter_context(rt.interpreter_for_cycling())
        if self._stop_requested.is_set():  # a SIGTERM meanwhile: nothing enabled for it
            self._finish_stop(self._stop_why, lost=frozenset(), skip_ramp=True)
            return
        try:
            found, words = zip(*buses.each_bus(self.units, _activate), strict=True)
        except BringupError as exc:
            self._fault_now(str(exc), reaction="disable")
            return
        for u, faults in zip(self.units, found, strict=True):
            for n, code in faults.items():  # reset by _activate's CiA 402 walk: said
                self.recording.warn(
                    f"{u.label}drive node {n} was in FAULT at the start, "
                    f"{error_code_text(code)}: fault reset by the CiA 402 walk"
                )
        self.recording.event(
            LogLevel.INFO,
            "drives OPERATION ENABLED: "
            + "; ".join(
                u.label + ", ".join(f"node {n} sw {w:#06x}" for n, w in ws.items())
                for u, ws in zip(self.units, words, strict=True)
            ),
        )
        self.lifecycle.to(Lifecycle.ACTIVE, "drives enabled")
        loop_started = time.monotonic()
        try:
            try:
                self._loop()
            finally:  # before any safe stop: its SYNCs are the loop's again
                # the held TPDOs of the cycles /cycle recorded, not of the stop's after them
                self._missed_by_loop = sum(t.missed_total for t in self.io.tracks)
                self._stop_kernel_sync()
                if self.recording.writer is not None:  # its records no longer wait for a sleep
                    self.recording.writer.yield_to(None)
        except Fault as fault:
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

    # -- the cycle loop ------------------------

    def _loop(self) -> None:
        p = self.params
        # Encoder counts per link revolution of each link (its drive's profile units).
        cpr = tuple(float(d.counts_per_link_rev) for d in self.scenario.drive_units())
        along = stepper.Along()
        f = self.cfg.faults
        limits = control_limits(
            self.scenario,
            self.io.names,  # node ids; "CHANNEL:node" with several buses
            f.on_control_fault,
            f.max_following_error_rad,
            f.max_saturated_s,
        )
        sat_run = supervision.no_saturation(len(self.node_ids))
        clock = self._cycle_clock()
        writer = self.recording.writer
        if isinstance(clock, rt.CycleClock) and writer is not None:
            # One process, one GIL: the writer thread encodes while this thread sleeps (rt).
            writer.yield_to(lambda: clock.next_deadline_ns)  # until the loop ends (run)
        n_cycles = self.plan.n_cycles
        status_every_s = self.cfg.cycle.status_interval_s
        next_status_s = time.monotonic() + status_every_s
        enable_words = [int(Controlword.ENABLE_OPERATION)] * len(self.node_ids)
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
            reloaded = self.reloader.poll()
            if reloaded is not None:
                self.params, self.scenario = reloaded
                p = self.params
            if clock is not None:
                tick = clock.wait_next()
                # the SYNC's time, before all else
                self.recording.log_time_ns = tick.sync_wall_ns or time.time_ns()
                seq = tick.seq
                if tick.skipped:
                    self._overrun(tick, n_cycles)
            else:
                self.recording.log_time_ns = seq * self.period_ns
            if n_cycles is not None and seq >= n_cycles:
                return
            if not self.io.active:
                buses.recover(
                    self.units,
                    self.recording,
                    self.report,
                    self._stop_requested,
                    clock,
                    ramp_others=lambda lost: self._safe_stop("ramp", lost),
                )
                continue
            self._seq = seq

            # read (a kernel-timed SYNC has opened the cycle already)
            if self.sync_clock is None:
                self.io.drain()
                self.io.sync()
            if self.realtime:
                deadline_s = tick.deadline_ns / _NS_PER_S + self.tpdo_wait_s
            else:
                deadline_s = time.monotonic() + self.tpdo_wait_s
            sample = self.io.collect(deadline_s)
            # One clock read after the wait for the TPDOs, for every check of the cycle's time
            # below (heartbeat ages, the watchdog's health, the status timer). Not the
            # wake-up's: a lockstep cycle may wait lockstep_timeout_s here, and a watchdog
            # judged by the time before that wait would be petted through a stall.
            now_s = time.monotonic()
            self.watch.check(seq, now_s)
            if sample.counts is None:
                # Nothing to hold yet (a drive never answered): keep the drives fed with 0.
                self.io.command(enable_words, [0] * len(self.node_ids))
                if not self.realtime:
                    seq += 1
                continue

            # update; a control check that trips stops the run before this command goes out
            # (the fault reaction's zero-current commands are the next frames)
            first = along.core is None
            along, out = stepper.step_counts(p, along, seq, sample.counts, cpr, sample.velocity)
            if first:  # where the reference started, for the journal, /events and replay
                self.recording.info(start.describe_core(p, out.q, along.core))
            sat_run, trip = supervision.check_control(limits, sat_run, seq, out)
            if trip is not None:
                raise Fault.of(trip)

            # write
            self.io.command(enable_words, out.values("target_torque"))
            self._last_out = out

            # record
            self._record(seq, sample, out, tick if self.realtime else None)

            # health
            if sample.complete:
                self.petter.cycle_ok(now_s)
                if not self._ready_sent:
                    self._ready_sent = True
                    self.notifier.ready(self._status_text())
                    log.info("first good cycle: READY")
            self.petter.poll(now_s)
            if now_s >= next_status_s:
                next_status_s = now_s + status_every_s
                self._status()
            if not self.realtime:
                seq += 1

    def _cycle_clock(self) -> rt.CycleClock | KernelSyncClock | None:
        """What times the realtime cycles: the Python timer, or the kernel's SYNC frames."""
        if not self.realtime:
            return None
        if not self.kernel_sync:
            return rt.CycleClock(self.period_ns)
        c = self.cfg.cycle
        self.sync_clock = KernelSyncClock(
            self.units[0].bus, self.units[0].io, self.period_ns, c.kernel_sync_periods
        )
        try:
            self.sync_clock.start()
        except (can.CanError, OSError, NotImplementedError) as exc:
            self.sync_clock = None
            raise Fault(f"kernel SYNC task not started: {exc}", reaction="disable") from None
        line = (
            f"SYNC by the kernel (SocketCAN BCM) every {self.period_s * 1e3:g} ms, at most "
            f"{c.kernel_sync_periods} unserviced"
        )
        self.recording.info(line)
        return self.sync_clock

    def _stop_kernel_sync(self) -> None:
        clock, self.sync_clock = self.sync_clock, None
        if clock is not None:
            clock.stop()

    def _record(self, seq: int, sample: Sample, out: ctl.CycleOutput, tick) -> None:
        # The numbers only: the recorder's thread builds and encodes the /cycle JSON.
        missed = None if sample.complete else [not f for f in sample.fresh]
        late_us = exec_us = None
        if tick is not None:
            done_ns = rt.monotonic_ns()
            late_us = tick.late_ns / 1000.0
            exec_us = (done_ns - tick.woke_ns) / 1000.0
            self._late.add(late_us)
            self._exec.add(exec_us)
        self.recording.cycle(seq, seq * self.period_s, out, missed, late_us, exec_us)
        self.report.cycles += 1
        self.report.last_seq = seq
        self.report.last_output = out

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
            self.recording.warn(msg)

    def _start_heartbeat(self) -> None:
        """The master's heartbeat from before NMT start on: the drives' consumers (0x1016,
        written at bring-up) arm with its first frame and stop them if it stops."""
        m = self.cfg.master
        if not m.heartbeat_ms:
            return
        for u in self.units:
            u.heartbeat.start()
        self.recording.event(
            LogLevel.INFO,
            f"master heartbeat 0x{0x700 + m.node_id:03X} every {m.heartbeat_ms} ms; without it "
            f"for {m.consumer_ms} ms the drives act by 0x6007 ({m.abort_connection})",
        )

    # -- stopping and faults ------------------------

    def _fault_before_log(self, reason: str) -> None:
        log.error("%s", reason)
        self.report.fault = reason
        self.report.exit_code = ExitCode.FAULT
        self.recording.early(LogLevel.ERROR, reason)
        self.lifecycle.to(Lifecycle.FAULT, reason)
        self._start_recorder()
        self.recording.close(self.report)

    def _fault_now(
        self, reason: str, reaction: str | None, lost=frozenset(), read_back: bool = True
    ) -> None:
        log.error("FAULT: %s", reason)
        self.report.fault = reason
        self.report.exit_code = ExitCode.FAULT
        self.recording.event(LogLevel.ERROR, f"FAULT: {reason}")
        self.lifecycle.to(Lifecycle.FAULT, reason)
        self.notifier.stopping(f"fault: {reason}")
        try:
            if reaction is not None and self.io.any_active:
                self._safe_stop(reaction, lost)
            self._pre_operational()
            if read_back:
                self._final_statuswords(lost)
        finally:
            self.recording.close(self.report)
            self._close_buses()

    def _finish_stop(self, why: str, lost: frozenset[int], skip_ramp: bool = False) -> None:
        was_active = self.lifecycle.state is Lifecycle.ACTIVE
        self.lifecycle.to(Lifecycle.STOPPING, why)
        self.notifier.stopping(f"stopping: {why}")
        self.recording.event(LogLevel.INFO, f"stopping: {why}")
        try:
            # With a bus down too: the stop then says so, and the run ends as a FAULT
            stopped = was_active
            if stopped:
                self._safe_stop("ramp" if not skip_ramp else self.cfg.stop.method, lost)
            self._pre_operational()
            self._final_statuswords()
            problem = self._stop_problem() if stopped else None
            if problem is not None:  # the drives were not ended safely: not a clean finish
                self._fault_now(problem, reaction=None, read_back=False)
                return
            self.lifecycle.to(Lifecycle.FINISHED, why)
        except Fault as fault:
            self._fault_now(fault.reason, reaction=None)
            return
        finally:
            if self.lifecycle.state is Lifecycle.FINISHED:
                self.recording.close(self.report)
                self._close_buses()

    def _stop_problem(self) -> str | None:
        """Why the stop did not end the drives safely, or None: a drive whose read-back
        statusword still has the power stage on; a drive fault during the stop; else, unless
        every drive was read back off, the stop's own problems (not confirmed, no drive
        answering, a bus down)."""
        words = self.report.final_statuswords
        on = powered(words)
        if on:
            return f"stop: drive node(s) {on} still powered at the end (statusword read back)"
        if self.stopper.drive_faults:
            return self.stopper.drive_faults[0]
        if len(words) == len(self.io.names) and None not in words.values():
            return None  # every drive read back with its power stage off: ended safely
        return self.stopper.problems[0] if self.stopper.problems else None

    def _safe_stop(self, reaction: str, lost: frozenset[int]) -> None:
        last_u = None if self._last_out is None else self._last_out.u  # A of the last command
        self.stopper.run(reaction, lost, last_u, self.params, self._seq)
        self._seq = self.stopper.seq

    def _final_statuswords(self, lost: frozenset[int] = frozenset()) -> None:
        """``lost``: columns. The report's keys are the drives' names (`MultiIO.names`)."""
        for u in self.units:
            words = final_statuswords(
                u.bringup, u.bus, u.node_ids, self.recording, u.node_of(lost), u.label
            )
            if words is not None:
                names = self.io.names[u.first : u.first + len(u.node_ids)]
                self.report.final_statuswords.update(zip(names, words.values(), strict=True))

    def _pre_operational(self) -> None:
        for u in self.units:
            pre_operational(u.bringup, u.bus, self.recording, u.label)

    def _close_buses(self) -> None:
        for u in self.units:
            u.bus.close()

    # -- recording and status ------------------------

    def _start_recorder(self) -> None:
        self.recording.start(
            {
                "version": __version__,
                "config": scenario_yaml(self.scenario),
                "scenario": self.scenario.name,
                "mode": self.cfg.cycle.mode,
                "daemon_config": as_yaml(self.cfg),
                "drives": json.dumps(self.report.drives, sort_keys=True),
                **buses.metadata(self.cfg, self.units),
                **self._metadata_extra,
            }
        )

    def _on_lifecycle(self, old: Lifecycle, new: Lifecycle, why: str) -> None:
        self.recording.early(LogLevel.INFO, f"lifecycle {old.value} -> {new.value}: {why}")
        if new is not Lifecycle.ACTIVE:
            self.notifier.status(f"{new.value}: {why}")

    def _status_text(self) -> str:
        states = [
            f"{n}:{_short_state(t.statusword)}"
            for n, t in zip(self.io.names, self.io.tracks, strict=True)
        ]
        return (
            f"{self.lifecycle.state.value}: cycle {self._seq}, overruns {self.report.overruns}, "
            f"missed TPDO {sum(t.missed_total for t in self.io.tracks)}, drives " + " ".join(states)
        )

    def _status(self) -> None:
        text = self._status_text()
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


def _configure(u: buses.BusUnit) -> dict:
    with u.bringup.pump():
        return u.bringup.configure()


def _activate(u: buses.BusUnit) -> tuple[dict[int, int | None], dict]:
    """The drives found in FAULT (with their codes), then NMT start and the CiA 402 walk."""
    with u.bringup.pump():
        return faults_of(u.bringup, u.node_ids, "at the start"), u.bringup.activate()


def _positions(u: buses.BusUnit, cpr: np.ndarray) -> np.ndarray:
    with u.bringup.pump():
        return measured_positions(u.bringup, u.node_ids, cpr[: len(u.node_ids)])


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
