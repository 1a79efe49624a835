"""One interface for everything records go to: `RecordSink`.

The MCAP file writer (`writer.McapLog`, in the caller's thread), the threaded recorder
(`writer.ThreadedRecorder`, a bounded queue in front of a writer thread) and the live view
(`live.LiveView`, Foxglove over WebSocket) take the same calls: `write_cycle`,
`write_truth`, `write_event`, `write_can`, each returning True if the record was taken and
False if it was dropped (a full queue, a view nobody watches, a topic the sink does not
carry). As in python-can's `BusABC`, the public methods live here once; each sink only
implements `_offer(spec, encode, args, log_time_ns)`, where `encode(*args)` returns the
payload bytes.
A sink decides when to call it: the file writer at once, in the caller's thread (so a bad
record raises where it was made), the recorder and the live view later, in their own threads
(so the control thread never pays for it; a bad record is dropped there, counted and
reported). `Tee` feeds several sinks from one call.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any

from dedc_hil.recorder.encoding import (
    encode_can,
    encode_cycle,
    encode_cycle_of,
    encode_event,
    encode_truth,
)
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH, ChannelSpec, LogLevel

Encoder = Callable[..., bytes]


class RecordSink(ABC):
    """Where records go; see the module docstring. Records must not change after a write."""

    def write_cycle(self, record: dict[str, Any], log_time_ns: int) -> bool:
        return self._offer(CYCLE, encode_cycle, (record,), log_time_ns)

    def write_cycle_of(
        self,
        seq: int,
        t_s: float,
        links: Any,
        log_time_ns: int,
        *,
        missed: Any = None,
        late_us: float | None = None,
        exec_us: float | None = None,
    ) -> bool:
        """A /cycle record from the numbers (`encoding.encode_cycle_of`): no dict, no lists,
        no JSON in the caller's thread when the sink encodes later (the recorder, the live
        view). `links` (a `CycleOutput`) is kept by reference: its arrays must not change."""
        args = (seq, t_s, links, missed, late_us, exec_us)
        return self._offer(CYCLE, encode_cycle_of, args, log_time_ns)

    def write_truth(self, record: dict[str, Any], log_time_ns: int) -> bool:
        return self._offer(TRUTH, encode_truth, (record,), log_time_ns)

    def write_event(
        self,
        level: int,
        message: str,
        log_time_ns: int,
        name: str = "dedc_hil",
        file: str = "",
        line: int = 0,
    ) -> bool:
        # The level is checked here, in the caller's thread, whenever the sink encodes.
        args = (int(LogLevel(level)), message, log_time_ns, name, file, line)
        return self._offer(EVENTS, encode_event, args, log_time_ns)

    def write_can(
        self,
        t_s: float,
        can_id: int,
        data: bytes,
        log_time_ns: int,
        *,
        ext: bool = False,
        direction: str = "rx",
        error: bool = False,
        bus: str | None = None,
    ) -> bool:
        """``bus``: the frame's channel, given only by a daemon with several buses."""
        # Positional: a tuple is the cheapest thing to build per frame (a run logs thousands
        # of frames a second).
        args = (t_s, can_id, data, ext, direction, error, bus)
        return self._offer(CAN, encode_can, args, log_time_ns)

    @abstractmethod
    def _offer(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> bool:
        """Take one record of topic `spec` (payload `encode(*args)`); False if dropped."""


class Tee(RecordSink):
    """Feeds `primary` and then each of `others` from the same calls.

    Returns what `primary` returned; anything else (`dropped`, `finish`, ...) is `primary`'s.
    """

    def __init__(self, primary: RecordSink, *others: RecordSink) -> None:
        self._primary = primary
        self._others = others

    def _offer(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> bool:
        taken = self._primary._offer(spec, encode, args, log_time_ns)
        for sink in self._others:
            sink._offer(spec, encode, args, log_time_ns)
        return taken

    def __getattr__(self, name: str) -> Any:
        return getattr(self._primary, name)
