"""Bus-off recovery: the bus is gone, so no SYNC goes out and the drives' watchdogs cut their
currents. Reopen with backoff, re-enable the drives, go on; give up (a Fault) after
bus.recover_timeout_s, or at once when that is 0.

Re-enabling walks a drive in FAULT through a fault reset. That is the outage's own doing only
for a communication fault (the drive's SYNC, RPDO or heartbeat watchdog: CiA 301's error codes
0x81xx and 0x82xx); any other fault (overcurrent, encoder, following error) happened while the
master could not hear it, its EMCY lost with the bus, and resetting it would drive the link on
as if nothing had happened. So such a drive ends the run, and every FAULT found is said.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from dedc_hil.fieldbus import cia402
from dedc_hil.fieldbus.bringup import Bringup, BringupError
from dedc_hil.fieldbus.bus import FieldBus
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.runtime import rt
from dedc_hil.runtime.cycle import CyclicIO
from dedc_hil.runtime.daemon_config import BusCfg
from dedc_hil.runtime.recording import Recording
from dedc_hil.runtime.report import Report
from dedc_hil.runtime.watch import Fault

log = logging.getLogger("dedc_hil.daemon")


def recover_bus(
    b: BusCfg,
    bus: FieldBus,
    bringup: Bringup,
    io: CyclicIO,
    node_ids: tuple[int, ...],
    recording: Recording,
    report: Report,
    stop_requested: threading.Event,
    clock: rt.CycleClock | None,
    on_reopen: Callable[[], None] | None = None,  # e.g. restart the master heartbeat
    label: str = "",  # "bus CHANNEL: " where there are several
    on_down: Callable[[], None] | None = None,  # e.g. stop the other buses' drives
) -> None:
    reason = bus.bus_off_reason
    msg = f"{label}CAN bus off ({reason}): drives are without commands; reopening with backoff"
    log.error("%s", msg)
    recording.event(LogLevel.ERROR, msg)
    if on_down is not None:
        on_down()
    if b.recover_timeout_s == 0:
        raise Fault(f"{label}CAN bus off ({reason})", "disable", frozenset(node_ids))
    give_up = time.monotonic() + b.recover_timeout_s
    last = ""
    while True:
        while not bus.try_reopen():
            if stop_requested.is_set():  # a SIGTERM while the bus is off: said as itself
                raise Fault(
                    f"{label}CAN bus off ({reason}): a stop was requested before it recovered",
                    "disable",
                    frozenset(node_ids),
                )
            if time.monotonic() > give_up:
                raise Fault(
                    f"{label}CAN bus off ({reason}): not recovered within {b.recover_timeout_s} s"
                    + (f" (last attempt: {last})" if last else ""),
                    "disable",
                    frozenset(node_ids),
                )
            time.sleep(min(0.05, max(0.001, bus.next_reopen_in_s)))
        if on_reopen is not None:
            on_reopen()
        # A socket opens on an interface that is down (`ip link set can0 down`); only a
        # send tells, so re-enabling is part of the recovery and is retried with it.
        try:
            with bringup.pump():
                # A drive whose heartbeat consumer timed out while the bus was off has left
                # OPERATIONAL (CiA 301 0x1029:01, 0 by default: PRE-OPERATIONAL): no PDOs
                # until an NMT start, which an OPERATIONAL drive ignores.
                bringup.start_and_wait_operational()
                reset = faults_after_outage(bringup, node_ids, label)
                words = bringup.enable()
            for line in reset:
                recording.warn(line)
            break
        except BringupError as exc:
            last = str(exc)
            if bus.active:
                if time.monotonic() > give_up:
                    raise Fault(f"{label}after bus-off: {exc}", "disable") from None
                log.warning("%safter bus-off: %s; retrying", label, exc)
                time.sleep(min(0.1, b.reopen_initial_s))
    io.reset_after_reopen()
    report.bus_recoveries += 1
    msg = f"{label}CAN bus reopened, drives re-enabled: " + ", ".join(
        f"node {n} sw {w:#06x}" for n, w in words.items()
    )
    recording.warn(msg)
    if clock is not None:
        # The cycles spent recovering are overruns of the grid, counted as such.
        clock.wait_next()


# CiA 301 table 21: 0x81xx communication (SYNC, heartbeat, CAN overrun, error passive,
# bus-off recovered), 0x82xx protocol (PDO length, RPDO timeout, SYNC length)
_OUTAGE_CODES = range(0x8100, 0x8300)


def faults_after_outage(
    bringup: Bringup, node_ids: tuple[int, ...], label: str = ""
) -> list[str]:
    """Before the re-enable walk (which resets a FAULT): a line for each drive found in FAULT
    with a communication code, for the caller to record from the control thread (this may
    run on a bus's own thread); one whose fault is not a communication fault, or whose code
    cannot be read, ends the run (a Fault, reaction disable) instead of being reset."""
    lines = []
    for n, code in faults_of(bringup, node_ids, "after bus-off").items():
        if code is None or code not in _OUTAGE_CODES:
            raise Fault(
                f"{label}after bus-off: drive node {n} in FAULT, {error_code_text(code)}: "
                "not a communication fault of the outage (0x81xx, 0x82xx), so not reset",
                "disable",
            )
        lines.append(
            f"{label}after bus-off: drive node {n} in FAULT, {error_code_text(code)} "
            "(communication: the outage's): fault reset"
        )
    return lines


def faults_of(bringup: Bringup, node_ids: tuple[int, ...], when: str) -> dict[int, int | None]:
    """The drives in FAULT, by statusword, with their error codes (None: unreadable)."""
    found: dict[int, int | None] = {}
    for n in node_ids:
        if cia402.is_fault(bringup.statusword(n, f"statusword 0x6041 {when}")):
            found[n] = _error_code(bringup, n)
    return found


def error_code_text(code: int | None) -> str:
    """A drive's error code as the lines about a FAULT say it (`faults_of`'s None included)."""
    return "its error code unreadable" if code is None else f"error code {code:#06x}"


def _error_code(bringup: Bringup, n: int) -> int | None:
    """0x603F (CiA 402's error code), else the newest entry of 0x1003 (CiA 301's pre-defined
    error field: the code in its low 16 bits); None where the drive has neither."""
    od = bringup.nodes[n].object_dictionary
    for index, sub, step in ((0x603F, 0, "error code 0x603F"), (0x1003, 1, "error field 0x1003")):
        if index not in od:
            continue
        try:
            return bringup.read(n, index, sub, step) & 0xFFFF
        except (BringupError, KeyError):  # KeyError: no such sub in the EDS
            continue
    return None
