"""The shell around `control.supervision`: what the drives said this cycle, turned into the
checks' inputs; what is only counted is logged (throttled), what must stop the run is raised
as a `Fault`.

Messages outside the TPDO (EMCY, NMT state changes from heartbeats, bad frames) are handled
here as they are taken from the cycle's I/O, each one an event in the log.
"""

from __future__ import annotations

import functools
import logging
import time

from dedc_hil.control import supervision
from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.cia402 import EmcyCode, NmtState
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO, DriveEvent
from dedc_hil.runtime.daemon_config import DaemonConfig
from dedc_hil.runtime.recording import Recording

log = logging.getLogger("dedc_hil.daemon")


class Fault(Exception):
    """A runtime fault: the reason (one line naming the drive) and the reaction to take."""

    def __init__(self, reason: str, reaction: str, lost: frozenset[int] = frozenset()):
        super().__init__(reason)
        self.reason = reason
        self.reaction = reaction
        self.lost = lost

    @classmethod
    def of(cls, trip: supervision.Trip) -> Fault:
        return cls(trip.reason, trip.reaction, trip.lost)


class DriveWatch:
    def __init__(
        self, cfg: DaemonConfig, io: CyclicIO, recording: Recording, label: str = ""
    ) -> None:
        self.cfg = cfg
        self.label = label  # "bus CHANNEL: " before each line where there are several buses
        self.io = io
        self.recording = recording
        d = cfg.drives
        self.limits = supervision.DriveLimits(
            max_missed_tpdo=cfg.cycle.max_missed_tpdo,
            on_lost_drive=cfg.faults.on_lost_drive,
            on_drive_fault=cfg.faults.on_drive_fault,
            heartbeat_timeout_ms=(
                d.heartbeat_timeout_ms if d.heartbeat_timeout_ms and d.heartbeat_ms else None
            ),
        )
        self._heartbeat_timeout_s = (self.limits.heartbeat_timeout_ms or 0) / 1000.0
        self._miss_throttle = rt.Throttle(1.0)
        self._emcy_seen: dict[int, int] = {}

    def check(self, seq: int, now_s: float | None = None) -> None:
        """Raise Fault for what the config says must stop the run; count and log the rest.
        ``now_s``: the cycle's time on CLOCK_MONOTONIC for the heartbeat ages (default: read
        the clock)."""
        events = self.io.take_events()
        for event in events:
            self._drive_event(event)
        now = None
        if self.limits.heartbeat_timeout_ms:
            now = time.monotonic() if now_s is None else now_s
        if not events and self._all_well(now):
            return
        max_missed = self.limits.max_missed_tpdo
        for t in self.io.tracks:
            if not t.fresh and t.counts is not None and t.missed_run <= max_missed:
                ok, suppressed = self._miss_throttle.allow()
                if ok:
                    more = f" ({suppressed} more not shown)" if suppressed else ""
                    msg = (
                        f"{self.label}drive node {t.node_id}: TPDO1 missing at cycle {seq}, "
                        f"holding the last value ({t.missed_run} of {max_missed} allowed; "
                        f"{t.missed_total} in total){more}"
                    )
                    self.recording.warn(msg)
        drives = []
        for t in self.io.tracks:
            age = None
            if now is not None:
                if t.last_heartbeat_s is None:
                    t.last_heartbeat_s = now  # monitoring starts with the first cycle
                age = now - t.last_heartbeat_s
            drives.append(self._status(t, age))
        trip = supervision.check_drives(self.limits, seq, drives)
        if trip is not None:
            raise Fault(self.label + trip.reason, trip.reaction, trip.lost)

    def _all_well(self, now: float | None) -> bool:
        """The steady state, in which the checks below find nothing to say: every drive's
        TPDO1 in, its statusword OPERATION ENABLED and no FAULT, its heartbeat within the
        timeout. One look per drive instead of a DriveStatus each (issue 14)."""
        timeout_s = self._heartbeat_timeout_s
        for t in self.io.tracks:
            sw = t.statusword
            if not t.fresh or sw is None:
                return False
            fault, enabled, _ = _decoded(sw)  # the words _status gives check_drives
            if fault or not enabled:
                return False
            if now is not None and (
                t.last_heartbeat_s is None or now - t.last_heartbeat_s > timeout_s
            ):
                return False
        return True

    def _status(self, t, heartbeat_age_s: float | None) -> supervision.DriveStatus:
        sw = t.statusword
        # the checks look at fresh words only
        fault, enabled, state = _decoded(sw) if sw is not None and t.fresh else _UNDECODED
        # tuple.__new__: the NamedTuple's own __new__ is a Python function (per drive per cycle)
        return _new(
            supervision.DriveStatus,
            (
                t.node_id,
                t.fresh,
                t.missed_run,
                sw,
                fault,
                enabled,
                state,
                heartbeat_age_s,
                self._emcy_seen.get(t.node_id) or 0,
            ),
        )

    def _drive_event(self, event: DriveEvent) -> None:
        n = event.node_id
        if event.kind == "emcy":
            self._emcy_seen[n] = event.code
            if event.code == EmcyCode.NO_ERROR:
                self.recording.event(LogLevel.INFO, f"{self.label}drive node {n}: EMCY error reset")
                return
            msg = (
                f"{self.label}drive node {n}: EMCY {event.code:#06x} register "
                f"{event.register:#04x} vendor {event.detail}"
            )
            log.error("%s", msg)
            self.recording.event(LogLevel.ERROR, msg)
            if self.cfg.faults.on_emcy != "log":
                raise Fault(msg, self.cfg.faults.on_emcy)
        elif event.kind == "nmt":
            msg = f"{self.label}drive node {n}: heartbeat reports NMT {nmt_name(event.code)}"
            if event.code != NmtState.OPERATIONAL:
                raise Fault(msg + ", not OPERATIONAL", self.cfg.faults.on_drive_fault)
            self.recording.event(LogLevel.INFO, msg)
        else:
            msg = f"{self.label}drive node {n}: bad frame: {event.detail}"
            self.recording.warn(msg)


_UNDECODED = (False, False, None)
_new = tuple.__new__


@functools.lru_cache(maxsize=256)
def _decoded(sw: int) -> tuple[bool, bool, str | None]:
    """(fault, enabled, state name) of a statusword; a drive repeats the same word every cycle,
    so decoding it once beats walking the CiA 402 state table per drive per cycle."""
    state = cia402.state_from_statusword(sw)
    return cia402.is_fault(sw), cia402.is_operation_enabled(sw), state.value if state else None


def nmt_name(state: int) -> str:
    try:
        return NmtState(state).name
    except ValueError:
        return f"{state:#04x}"
