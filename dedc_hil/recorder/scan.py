"""`LogScan`: one streaming pass over a log or a rotated set, in bounded memory.

The walker (`mcap_walk`) yields raw payloads chunk by chunk; here they are batched per
series topic and decoded to columns (`columns`), in this process or in N worker processes
(`LogScan(workers=N)`); events and CAN frames are decoded one chunk at a time.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from dedc_hil.recorder import schemas
from dedc_hil.recorder.columns import Cycles, Truth, can_frame_from_json, event_from_json
from dedc_hil.recorder.mcap_walk import FileStatus, FileWalk, MessageRun, SchemaInfo
from dedc_hil.recorder.paths import PathSpec, resolve_paths
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH
from dedc_hil.recorder.wire import decode_list

DEFAULT_BATCH = 65536
ALL_TOPICS = frozenset(spec.topic for spec in schemas.CHANNELS)


# Payloads are decoded a few thousand at a time whatever the batch: the texts then stay in
# the CPU cache (measured 9 us per cycle at 4096 rows, 12 us at 65536).
_DECODE_ROWS = 4096


class _Done:
    """A piece decoded in this process, with the interface of a Future."""

    def __init__(self, value: Any) -> None:
        self._value = value

    def result(self) -> Any:
        return self._value


_SERIES = {"cycles": Cycles, "truth": Truth}


def _decode_piece(kind: str, payloads: list[bytes], times: list[int], fields: Any) -> Any:
    """Worker-process entry point: one piece of one series topic to columns."""
    return _SERIES[kind].from_payloads(payloads, times, fields)


class _Batcher:
    """Collects the payloads of one series topic; yields columns of exactly `batch` rows.

    With a process pool, pieces are decoded in the workers while this process walks on;
    batches are yielded in order, at most `lag` batches behind the walk (bounded memory).
    """

    def __init__(
        self,
        kind: str,
        batch: int,
        fields: Iterable[str] | None,
        pool: Any = None,
        lag: int = 0,
    ) -> None:
        self._kind = kind
        self._cls = _SERIES[kind]
        self._batch = batch
        self._fields = None if fields is None else tuple(fields)
        self._pool = pool
        self._lag = lag
        self._raw: list[bytes] = []
        self._times: list[int] = []
        self._parts: list[Any] = []  # pieces (futures) of the batch being filled
        self._rows = 0
        self._ready: deque[list[Any]] = deque()  # whole batches still decoding

    def add(self, times: list[int], payloads: list[bytes]) -> Iterator[Any]:
        self._raw.extend(payloads)
        self._times.extend(times)
        while True:
            # Never decode across a batch boundary, so a batch is a plain concatenation.
            take = min(_DECODE_ROWS, self._batch - self._rows)
            if len(self._raw) < take:
                return
            self._decode(take)
            if self._rows == self._batch:
                self._close_batch()
                while len(self._ready) > self._lag:
                    yield self._emit(self._ready.popleft())

    def flush(self) -> Iterator[Any]:
        while self._raw:
            self._decode(min(_DECODE_ROWS, self._batch - self._rows, len(self._raw)))
            if self._rows == self._batch:
                self._close_batch()
        if self._parts:
            self._close_batch()
        while self._ready:
            yield self._emit(self._ready.popleft())

    def _decode(self, n: int) -> None:
        raw, times = self._raw[:n], self._times[:n]
        del self._raw[:n], self._times[:n]
        if self._pool is None:
            self._parts.append(_Done(self._cls.from_payloads(raw, times, self._fields)))
        else:
            piece = self._pool.submit(_decode_piece, self._kind, raw, times, self._fields)
            self._parts.append(piece)
        self._rows += n

    def _close_batch(self) -> None:
        self._ready.append(self._parts)
        self._parts, self._rows = [], 0

    def _emit(self, parts: list[Any]) -> Any:
        return self._cls.concatenate([p.result() for p in parts])


def _process_pool(workers: int) -> Any:
    """Worker processes for decoding. forkserver: the workers never inherit this process's
    threads (a caller's, or a live view's) and the locks they might hold."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    if context.get_start_method() == "forkserver":
        context.set_forkserver_preload([__name__])
    return ProcessPoolExecutor(max_workers=workers, mp_context=context)


class LogScan:
    """One streaming pass over a log or a rotated set, in bounded memory.

    `parts(topics)` yields `(topic, part)`: a `Cycles` or `Truth` batch of at most `batch`
    rows, or a list of `LogEvent` / `CanFrame` (one chunk's worth). While and after it runs,
    `metadata` (the `dedc_hil` record of the first file that has one), `schemas` and
    `message_encodings` (by topic, as the files declare them) and `files` (one `FileStatus`
    per file read so far) fill in. A truncated or damaged file ends its part of the pass
    quietly; only a file that is not MCAP at all raises.
    """

    def __init__(self, paths: PathSpec, *, batch: int = DEFAULT_BATCH, workers: int = 0) -> None:
        if batch <= 0:
            raise ValueError("batch must be positive")
        if workers < 0:
            raise ValueError("workers must be >= 0")
        self.paths = resolve_paths(paths)
        self.batch = batch
        self.workers = workers
        self.metadata: dict[str, str] = {}
        self.metadata_path: Path | None = None  # the file `metadata` came from
        self.schemas: dict[str, SchemaInfo] = {}
        self.message_encodings: dict[str, str] = {}
        self.files: list[FileStatus] = []

    @property
    def truncated(self) -> bool:
        return any(not status.complete for status in self.files)

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic over all files read so far (read or merely counted)."""
        total: dict[str, int] = {}
        for status in self.files:
            for topic, n in status.topic_counts.items():
                total[topic] = total.get(topic, 0) + n
        return total

    def runs(self, topics: Iterable[str] = ALL_TOPICS) -> Iterator[MessageRun]:
        """The raw messages, chunk by chunk: (topic, log times, JSON payloads)."""
        wanted = frozenset(topics)
        for path in self.paths:
            status = FileStatus(path=path)
            self.files.append(status)
            yield from FileWalk(self, path, wanted, status).runs()

    def parts(
        self,
        topics: Iterable[str] = ALL_TOPICS,
        *,
        cycle_fields: Iterable[str] | None = None,
        truth_fields: Iterable[str] | None = None,
    ) -> Iterator[tuple[str, Any]]:
        """See the class; `cycle_fields` / `truth_fields` decode only those columns (the
        others are None), which is what makes a pass that needs a few columns fast."""
        pool = _process_pool(self.workers) if self.workers else None
        lag = 2 * self.workers  # batches decoding while the walk goes on
        series = {
            CYCLE.topic: _Batcher("cycles", self.batch, cycle_fields, pool, lag),
            TRUTH.topic: _Batcher("truth", self.batch, truth_fields, pool, lag),
        }
        try:
            yield from self._parts(topics, series)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    def _parts(
        self, topics: Iterable[str], series: dict[str, _Batcher]
    ) -> Iterator[tuple[str, Any]]:
        for topic, times, payloads in self.runs(topics):
            if topic in series:
                for part in series[topic].add(times, payloads):
                    yield topic, part
            elif topic == EVENTS.topic:
                objs = decode_list(payloads)
                yield topic, [event_from_json(t, o) for t, o in zip(times, objs, strict=True)]
            elif topic == CAN.topic:
                objs = decode_list(payloads)
                yield topic, [can_frame_from_json(t, o) for t, o in zip(times, objs, strict=True)]
        for topic, batcher in series.items():
            for part in batcher.flush():
                yield topic, part
