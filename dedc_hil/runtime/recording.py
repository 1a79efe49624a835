"""The run's recording: the MCAP log (records are handed to the recorder's thread, which encodes
and writes them, so the control thread never makes JSON nor touches the disk), raw frames on
/can, and events on /events.

The log opens only once the drives are configured (its metadata holds what they reported), but
bring-up already has things to say: events before the log are kept, up to a bound, and written
first. Every record carries the log time of the cycle it belongs to (`log_time_ns`, kept here
and moved by the loop and the safe stop).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from dedc_hil.config.outputs import output_errors
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime.daemon_config import RecordCfg
from dedc_hil.runtime.report import Report

log = logging.getLogger("dedc_hil.daemon")

MAX_EARLY_EVENTS = 256  # bring-up events kept until the log opens


class Recording:
    def __init__(
        self, cfg: RecordCfg, out_path: Path, live: Any = None, keep_existing: bool = False
    ) -> None:
        self.cfg = cfg
        self.out_path = out_path
        self._keep_existing = keep_existing
        self._live = live  # a recorder.live.LiveView (started), fed from the same write_* calls
        self.recorder: ThreadedRecorder | None = None
        self.writer: ThreadedRecorder | None = None
        self.log_time_ns = 0  # the time stamp of what is recorded now
        self._early_events: list[tuple[int, str]] = []

    def start(self, metadata: dict[str, str]) -> None:
        if self.recorder is not None:
            return
        r = self.cfg
        mcap_log = McapLog(
            self.out_path,
            metadata,
            chunk_size=r.chunk_kib * 1024,
            chunk_span_s=r.chunk_span_s,
            rotate_bytes=None if r.rotate_mib is None else int(r.rotate_mib * 1024 * 1024),
            rotate_s=r.rotate_s,
            keep_existing=self._keep_existing,
        )
        recorder = ThreadedRecorder(mcap_log, r.queue_size, on_failure=_log_failed)
        # `prepare` proved the folder; one changed since (or a full disk) is the same bad
        # output, one line and exit 2 (ConfigError), and leaves no recorder to close
        with output_errors(self.out_path, "MCAP log"):
            recorder.start()
        self.recorder = recorder
        self.writer = self.recorder  # the file's own writer thread, also behind a live tee
        if self._live is not None:
            self.recorder = self._live.tee(self.recorder)  # same records, also to Foxglove
        for level, text in self._early_events:
            self.recorder.write_event(level, text, 0)
        self._early_events.clear()

    def close(self, report: Report) -> None:
        if self.recorder is None:
            return
        rec = self.recorder
        if rec.dropped:
            msg = f"recorder dropped {rec.dropped} records (queue high water {rec.high_water})"
            log.warning("%s", msg)
        ok = rec.finish(timeout_s=10.0)
        if not ok:
            log.error("recorder did not finish within 10 s; the log may lack its summary")
        report.recorder_dropped = rec.dropped
        report.recorder_high_water = rec.high_water
        report.log_paths = [str(p) for p in rec.log.paths]

    def cycle(
        self,
        seq: int,
        t_s: float,
        out: Any,
        missed: list[bool] | None = None,
        late_us: float | None = None,
        exec_us: float | None = None,
    ) -> None:
        """One /cycle record: the numbers are handed over by reference (`out`, a CycleOutput,
        must not change); the recorder's thread makes the JSON."""
        self.recorder.write_cycle_of(
            seq, t_s, out, self.log_time_ns, missed=missed, late_us=late_us, exec_us=exec_us
        )

    def warn(self, text: str) -> None:
        """A warning for the journal and for /events (kept until the log opens)."""
        log.warning("%s", text)
        self.event(LogLevel.WARNING, text)

    def info(self, text: str) -> None:
        """An info line for the journal and for /events (kept until the log opens)."""
        log.info("%s", text)
        self.event(LogLevel.INFO, text)

    def early(self, level: int, text: str) -> None:
        """An event that may come before the log opens (kept until it does)."""
        if self.recorder is not None:
            self.event(level, text)
        elif len(self._early_events) < MAX_EARLY_EVENTS:
            self._early_events.append((int(level), text))

    def event(self, level: int, text: str) -> None:
        if self.recorder is None:
            self.early(level, text)
            return
        self.recorder.write_event(int(level), text, self.log_time_ns)

    def on_frame(self, msg: can.Message, direction: str, bus: str | None = None) -> None:
        """FieldBus's frame hook; ``bus``: the channel, bound per bus with several buses."""
        if self.recorder is None:
            return
        ext = bool(msg.is_extended_id) or msg.arbitration_id > 0x7FF
        # A received frame has the kernel's (SO_TIMESTAMP: the wall clock) or python-can's
        # time.time(); a sent one none: stamped now, on the same clock, so one log's frames
        # are on one time line (canplayer -I waited ~56 years between the two before)
        self.recorder.write_can(
            float(msg.timestamp or time.time()),
            int(msg.arbitration_id) & 0x1FFFFFFF,
            bytes(msg.data),
            self.log_time_ns,
            ext=ext,
            direction=direction,
            error=bool(msg.is_error_frame),
            bus=bus,
        )


def _log_failed(exc: BaseException) -> None:
    log.error("MCAP log failed (%s); control goes on, records are dropped", exc)


@contextlib.contextmanager
def warnings_of(logger_name: str) -> Iterator[list[str]]:
    """The WARNING (and worse) lines ``logger_name`` and its children get meanwhile, from any
    thread (bring-up runs a thread per bus): for /events, which only the control thread
    writes, where the journal has them already. Bring-up's modules log and do not know the
    recording, and a lab reads the log, not only the journal."""
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    handler = Keep(logging.WARNING)
    logger = logging.getLogger(logger_name)
    logger.addHandler(handler)
    try:
        yield lines
    finally:
        logger.removeHandler(handler)
