"""The safe stop, the same for a requested stop and for a fault reaction: currents to 0 along a
ramp through the controller's own limit and per-mille path (`controller.limit_command`), then
shutdown (disable) or quick stop, confirmed by the statusword of every drive that still
answers; then NMT pre-operational and the final statuswords read back by SDO.

Every cycle here still sends SYNC and RPDOs (the drives' watchdogs must not fire in the middle
of a ramp) and watches the statuswords of the drives that still answer. A drive that stops
answering during the stop (no TPDO1 for more than `cycle.max_missed_tpdo` cycles, the run's
own limit) is not waited for any more: in lockstep every cycle that waits for a silent drive
lasts `cycle.lockstep_timeout_s`, and a ramp of 200 such cycles would take 40 s.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from dedc_hil.control import controller as ctl
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bringup import Bringup, BringupError
from dedc_hil.fieldbus.bus import FieldBus
from dedc_hil.fieldbus.cia402 import Controlword, State402
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO, Sample
from dedc_hil.runtime.daemon_config import DaemonConfig
from dedc_hil.runtime.recording import Recording
from dedc_hil.runtime.sdnotify import WatchdogPetter

log = logging.getLogger("dedc_hil.daemon")


class SafeStop:
    def __init__(
        self,
        cfg: DaemonConfig,
        io: CyclicIO,
        petter: WatchdogPetter,
        recording: Recording,
        period_s: float,
        realtime: bool,
    ) -> None:
        self.cfg = cfg
        self.io = io
        self.node_ids = io.node_ids
        self.names = getattr(io, "names", io.node_ids)  # per column (MultiIO: with the bus)
        self.petter = petter
        self.recording = recording
        self.period_s = period_s
        self.period_ns = round(period_s * 1_000_000_000)
        self.realtime = realtime
        self.seq = 0  # lockstep: the cycle number of the stop's cycles, after the loop's
        self._answering: tuple[bool, ...] = ()  # per column: the drives the stop waits for
        # Why the stop did not end the drives safely (not confirmed, no drive answering, a
        # bus down): the daemon ends such a stop as a FAULT, exit 1, however it began, unless
        # every drive's statusword read back after it has the power stage off
        self.problems: list[str] = []
        # A drive fault during the stop (an EMCY, a statusword in FAULT): exit 1 whatever the
        # read-back says, since a drive that faults while it is being stopped is a runtime
        # fault of that drive (DESIGN.md's exit 1), even with its power stage off at the end
        self.drive_faults: list[str] = []
        self._faulted: set[int] = set()  # columns whose FAULT is in drive_faults
        self._left: set[int] = set()  # columns that left OPERATION ENABLED during the ramp

    def run(
        self,
        reaction: str,
        lost: frozenset[int],
        last_u_A: np.ndarray | None,
        params: ctl.ControllerParams | None,
        seq: int,
    ) -> None:
        """Ramp (reaction "ramp", from the last command ``last_u_A``), then the stop method;
        or the reaction itself ("disable", "quick_stop") at once. ``seq``: the last cycle;
        ``lost``: the columns (links) whose drives no longer answer."""
        self.seq = seq
        s = self.cfg.stop
        n = len(self.node_ids)
        self._answering = tuple(j not in lost for j in range(n))
        self.problems, self.drive_faults, self._faulted, self._left = [], [], set(), set()
        enable = int(Controlword.ENABLE_OPERATION)
        if reaction == "ramp" and last_u_A is not None and s.ramp_s > 0:
            steps = max(1, math.ceil(s.ramp_s / self.period_s - 1e-9))
            u0 = np.asarray(last_u_A, dtype=np.float64)
            msg = (
                f"stop: ramping currents {np.round(u0, 4).tolist()} A to 0 over {s.ramp_s} s "
                f"({steps} cycles)"
            )
            self.recording.info(msg)
            for j in range(1, steps + 1):
                sample = self._read()
                if sample is None:
                    return
                # This cycle's statuswords before this cycle's command: 0x0F to a drive in
                # QUICK STOP ACTIVE is CiA 402's transition 16, back to OPERATION ENABLED, so
                # one that left it (its own quick stop, a fault) gets quick stop and no
                # current from the cycle that shows it on, never 0x0F again
                self._watch_ramp(sample)
                _, _, target = ctl.limit_command(params, u0 * (1.0 - j / steps))
                words = [int(Controlword.QUICK_STOP) if k in self._left else enable
                         for k in range(n)]  # fmt: skip
                targets = target
                if self._left:
                    targets = [0 if k in self._left else t for k, t in enumerate(target)]
                self._write(words, targets)
            self.recording.event(LogLevel.INFO, "stop: ramp done, currents commanded 0")
        method = s.method if reaction == "ramp" else reaction
        zero = [0] * n
        if method == "quick_stop":
            self.recording.event(LogLevel.INFO, "stop: quick stop (controlword 0x02)")
            self._until(int(Controlword.QUICK_STOP), zero, _not_powered, "quick stop")
            self._until(int(Controlword.DISABLE_VOLTAGE), zero, _disabled, "disable voltage")
        else:
            self.recording.event(LogLevel.INFO, "stop: shutdown (controlword 0x06)")
            self._until(int(Controlword.SHUTDOWN), zero, _disabled, "shutdown")

    def _watch_ramp(self, sample: Sample) -> None:
        for j, (fresh, sw) in enumerate(zip(sample.fresh, sample.statusword, strict=True)):
            if j in self._left or not (fresh and self._answering[j]) or sw is None:
                continue
            if not cia402.is_operation_enabled(sw):
                self._left.add(j)
                msg = (
                    f"stop: drive node {self.names[j]} left OPERATION ENABLED during the ramp "
                    f"({_state_name(sw)}, statusword {sw:#06x}): quick stop, no current, "
                    "not enabled again"
                )
                log.warning("%s", msg)
                self.recording.event(LogLevel.WARNING, msg)

    def _read(self) -> Sample | None:
        """The read half of one stop cycle (SYNC out, TPDOs in; `_write` sends the cycle's
        RPDOs), or None where no bus is left to send on (the stop is over). A bus that is
        down is a problem of the stop, and its drives are not waited for."""
        if not self.io.active:
            self._buses_down()
            if not self.io.any_active:
                return None
        if not self.realtime:
            self.seq += 1
            self.recording.log_time_ns = self.seq * self.period_ns
        else:
            rt.sleep_until_ns(rt.monotonic_ns() + self.period_ns)
            self.recording.log_time_ns = time.time_ns()
        self.io.drain()
        self.io.sync()
        wait = self.cfg.cycle.lockstep_timeout_s if not self.realtime else self.period_s * 0.5
        sample = self.io.collect(time.monotonic() + wait, wait_for=self._answering)
        self._drop_silent()
        for event in self.io.take_events():
            if event.kind == "emcy" and event.code:
                self._drive_fault(f"stop: drive node {event.node_id}: EMCY {event.code:#06x} "
                                  f"register {event.register:#04x} during the stop")  # fmt: skip
        for j, (fresh, sw) in enumerate(zip(sample.fresh, sample.statusword, strict=True)):
            if fresh and j not in self._faulted and _in_fault(sw):
                self._faulted.add(j)
                self._drive_fault(
                    f"stop: drive node {self.names[j]} in {_state_name(sw)} during the stop "
                    f"(statusword {sw:#06x})"
                )
        return sample

    def _write(self, words, targets) -> None:
        self.io.command(words, targets)
        self.petter.poll()

    def _buses_down(self) -> None:
        for label, columns in self.io.buses_down():
            self._problem(
                f"stop: {label}the bus is down: the drives' own watchdogs (RPDO, heartbeat) "
                "stop them"
            )
            self._answering = tuple(a and j not in columns for j, a in enumerate(self._answering))

    def _drop_silent(self) -> None:
        """Stop waiting for the drives that no longer answer (see the module docstring)."""
        limit = self.cfg.cycle.max_missed_tpdo
        silent = [
            j
            for j, (a, t) in enumerate(zip(self._answering, self.io.tracks, strict=True))
            if a and t.missed_run > limit
        ]
        if not silent:
            return
        self._answering = tuple(a and j not in silent for j, a in enumerate(self._answering))
        msg = (
            f"stop: drive node(s) {[self.names[j] for j in silent]} gave no TPDO1 for more "
            f"than {limit} cycles: not waited for any more"
        )
        log.warning("%s", msg)
        self.recording.event(LogLevel.WARNING, msg)

    def _problem(self, msg: str) -> None:
        if msg in self.problems:
            return
        self.problems.append(msg)
        log.error("%s", msg)
        self.recording.event(LogLevel.ERROR, msg)

    def _drive_fault(self, msg: str) -> None:
        self.drive_faults.append(msg)
        log.error("%s", msg)
        self.recording.event(LogLevel.ERROR, msg)

    def _until(self, word, targets, done, what) -> None:
        n = len(self.node_ids)
        deadline = time.monotonic() + self.cfg.stop.timeout_s
        while True:
            sample = self._read()
            if sample is None:
                return
            self._write([word] * n, targets)
            answering = self._answering
            if not any(answering):
                # nothing confirmed, by nobody: not "confirmed by every answering drive"
                self._problem(f"stop: {what} not confirmed: no drive answers")
                return
            # The statusword of this SYNC predates the RPDO just sent: one more cycle shows it.
            waiting = [
                self.names[j]
                for j in range(n)
                if answering[j] and not (sample.fresh[j] and done(sample.statusword[j]))
            ]
            if not waiting:
                self.recording.event(
                    LogLevel.INFO, f"stop: {what} confirmed by every answering drive"
                )
                return
            if time.monotonic() > deadline:
                self._problem(
                    f"stop: {what} not confirmed within {self.cfg.stop.timeout_s} s by drive "
                    f"node(s) {waiting}"
                )
                return


def pre_operational(
    bringup: Bringup | None, bus: FieldBus, recording: Recording, label: str = ""
) -> None:
    if bringup is None or not bus.active:
        return
    bringup.pre_operational()
    recording.event(LogLevel.INFO, f"{label}NMT pre-operational sent to every drive")


def final_statuswords(
    bringup: Bringup | None,
    bus: FieldBus,
    node_ids: tuple[int, ...],
    recording: Recording,
    lost: frozenset[int] = frozenset(),
    label: str = "",  # "bus CHANNEL: " where there are several
) -> dict[int, int | None] | None:
    """Read back by SDO what each answering drive ended in (for the log and the tests);
    None when nothing could be asked."""
    if bringup is None or not bus.active:
        return None
    words: dict[int, int | None] = {}
    with bringup.pump():
        for n in node_ids:
            if n in lost:
                words[n] = None
                continue
            try:
                words[n] = bringup.statusword(n, "final statusword 0x6041")
                if _power_on(words[n]):
                    # still powered (a drive that stopped its PDOs, gone pre-operational
                    # in QUICK STOP ACTIVE, got no controlword since): disable voltage by
                    # SDO, CiA 402's transition 12 or 9, and read again
                    recording.event(
                        LogLevel.WARNING,
                        f"{label}drive node {n}: {_state_name(words[n])} after the stop: "
                        "disable voltage 0x6040 = 0x00 by SDO",
                    )
                    bringup.write(n, 0x6040, 0, int(Controlword.DISABLE_VOLTAGE), "0x6040 by SDO")
                    words[n] = bringup.statusword(n, "final statusword 0x6041")
            except BringupError as exc:
                log.warning("%s", exc)
                words[n] = None
    text = ", ".join(
        f"node {n} " + ("not asked (lost)" if n in lost else "no answer")
        if w is None
        else f"node {n} {w:#06x} {_state_name(w)}"
        for n, w in words.items()
    )
    recording.event(LogLevel.INFO, f"{label}drives at the end: {text}")
    log.info("%sdrives at the end: %s", label, text)
    return words


def powered(words: dict) -> list:
    """The drives of read-back statuswords whose power stage is on: a stop that leaves one
    so did not end it safely."""
    return [n for n, sw in words.items() if _power_on(sw)]


def _power_on(sw: int | None) -> bool:
    """OPERATION ENABLED or QUICK STOP ACTIVE: the power stage on."""
    return sw is not None and cia402.state_from_statusword(sw) in (
        State402.OPERATION_ENABLED,
        State402.QUICK_STOP_ACTIVE,
    )


def _in_fault(sw: int | None) -> bool:
    return sw is not None and cia402.state_from_statusword(sw) in (
        State402.FAULT_REACTION_ACTIVE,
        State402.FAULT,
    )


def _not_powered(sw: int | None) -> bool:
    return sw is not None and not cia402.is_operation_enabled(sw)


def _disabled(sw: int | None) -> bool:
    """Power stage off: any CiA 402 state but OPERATION ENABLED and QUICK STOP ACTIVE."""
    return sw is not None and cia402.state_from_statusword(sw) is not None and not _power_on(sw)


def _state_name(sw: int | None) -> str:
    if sw is None:
        return "?"
    state = cia402.state_from_statusword(sw)
    return state.value if state else "no CiA 402 state"
