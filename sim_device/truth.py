"""Where the emulator's ground truth goes: nowhere, a list (tests), or an MCAP `/sim/truth`.

A small interface like mcap's Writer: ``start()`` / ``write()`` / ``finish()``, and a context
manager. The MCAP sink writes through `dedc_hil.recorder.writer` (the project's one MCAP
writer) on its own thread, so a slow disk never holds up a SYNC.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from pathlib import Path

from dedc_hil.plant.links import TruthRecord

log = logging.getLogger("sim_device")


class TruthSink(ABC):
    def start(self) -> None:  # noqa: B027 - a no-op is the right default
        pass

    @abstractmethod
    def write(self, record: TruthRecord, log_time_ns: int) -> None: ...

    def finish(self) -> None:  # noqa: B027
        pass

    def raise_failure(self) -> None:  # noqa: B027
        """After finish(): raise the OSError that stopped the recording, if one did."""

    def __enter__(self) -> TruthSink:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.finish()


class NullTruth(TruthSink):
    def write(self, record: TruthRecord, log_time_ns: int) -> None:
        pass


class MemoryTruth(TruthSink):
    """Keeps every record; for tests."""

    def __init__(self) -> None:
        self.records: list[TruthRecord] = []
        self.log_times_ns: list[int] = []

    def write(self, record: TruthRecord, log_time_ns: int) -> None:
        self.records.append(record)
        self.log_times_ns.append(log_time_ns)


class McapTruth(TruthSink):
    """`/sim/truth` every period, with ``seq`` = the cycle index k."""

    def __init__(self, path: str | Path, metadata: dict[str, str]):
        from dedc_hil.recorder.writer import McapLog, ThreadedRecorder

        self.path = Path(path)
        self._recorder = ThreadedRecorder(McapLog(self.path, metadata))
        self._started = False

    def start(self) -> None:
        if self._started:  # dedc-sim opens the file before Emulator.run starts it again
            return
        self._recorder.start()
        self._started = True
        log.info("truth: recording /sim/truth to %s", self.path)

    def write(self, record: TruthRecord, log_time_ns: int) -> None:
        row = record.as_dict()
        row["seq"] = record.k
        self._recorder.write_truth(row, log_time_ns)

    def finish(self) -> None:
        if not self._started:
            return
        self._started = False
        if not self._recorder.finish(timeout_s=10.0):
            log.error("truth: the MCAP writer did not finish in time")
        if self._recorder.dropped:
            log.warning("truth: %d records dropped (queue full)", self._recorder.dropped)
        if self._recorder.failed is not None:
            log.error("truth: writing %s failed: %s", self.path, self._recorder.failed)

    def raise_failure(self) -> None:
        # the writer thread kept the error from the emulation (a slow or full disk must not
        # hold up a SYNC); the caller tells it once the run is over
        if isinstance(self._recorder.failed, OSError):
            raise self._recorder.failed
