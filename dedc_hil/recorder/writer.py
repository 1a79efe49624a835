"""MCAP log writer: `McapLog` (synchronous) and `ThreadedRecorder` (bounded hand-off + thread).

Both are `sink.RecordSink`s (`write_cycle`, `write_truth`, `write_event`, `write_can`);
payloads are compact JSON from `encoding` (encoded in the caller's thread by `McapLog`, in
the writer thread by `ThreadedRecorder`).

Sizes, measured by tests/unit/test_recorder.py::test_cycle_message_size_and_default_chunking
(3 links, full-precision random floats, no realtime fields): a /cycle payload is ~670 bytes,
~700 with the MCAP message record around it; zstd shrinks a chunk to ~43 %, so a log takes
~320 bytes per cycle on disk (~1.2 GB per hour at 1 kHz). mcap measures `chunk_size` before
compression; the default 768 KiB holds ~1100 cycles, and `chunk_span_s` (default 1 s of log
time) closes the chunk at 1000 cycles at 1 kHz, or earlier when /can and /sim/truth share it.
A crash loses at most the chunk being built (~1 s), because every finished chunk goes
straight to the OS (not fsync'ed: a power cut can lose more).
"""

from __future__ import annotations

import errno
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import IO, Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from dedc_hil.recorder import schemas
from dedc_hil.recorder.schemas import CHANNELS, ChannelSpec, LogLevel
from dedc_hil.recorder.sink import Encoder, RecordSink
from dedc_hil.threads import helper_thread

DEFAULT_CHUNK_SIZE = 768 * 1024
DEFAULT_CHUNK_SPAN_S = 1.0
DEFAULT_QUEUE_SIZE = 4096
# Records per wake-up of the writer thread: 8 ms at 1 kHz, and ~8 x 40 µs of writer work that
# fits the control thread's sleep after the cycle that woke it (64 did not: measured in
# BENCHMARKS.md, issue 14).
DEFAULT_BATCH = 8
DEFAULT_FLUSH_S = 0.05  # the longest a record waits for the writer thread to wake
# With a timed loop to yield to (`ThreadedRecorder.yield_to`): no record is started this close
# to its next deadline. One record (encode + MCAP) holds the GIL ~40-50 µs on this machine, so
# the loop wakes to a free GIL instead of waiting for the rest of a batch.
DEFAULT_YIELD_MARGIN_NS = 100_000
_NS_PER_S = 1_000_000_000
_U32 = 1 << 32

Opener = Callable[[Path], IO[bytes]]


class RecorderState(Enum):
    NEW = "new"
    RECORDING = "recording"
    FINISHED = "finished"
    FAILED = "failed"


# -- file plumbing ----------------------------------------------------------------------------


def _open_for_write(path: Path) -> IO[bytes]:
    return open(path, "wb")


def _open_new(path: Path) -> IO[bytes]:
    """Only a file that does not exist yet (O_EXCL): FileExistsError otherwise."""
    return open(path, "xb")


MAX_NAME_TRIES = 100  # <stem>-2 ... : runs that start in the same second into one folder


class _WriteThroughStream:
    """Passes each write to the OS immediately and counts bytes itself.

    mcap writes a whole chunk per call, so flushing here costs a few syscalls per chunk and
    means every finished chunk survives a crash of this process. Counting (instead of
    asking the stream for tell()) lets the opener return pipes or test doubles.
    """

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self.bytes_written = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._raw.write(view)
            if n is None:  # a non-blocking raw stream that would block
                raise BlockingIOError(errno.EAGAIN, "log stream would block")
            # Raw streams may write partially; buffered ones return len or raise.
            view = view[n:]
        self._raw.flush()
        self.bytes_written += len(data)
        return len(data)

    def tell(self) -> int:
        return self.bytes_written

    def flush(self) -> None:
        self._raw.flush()

    def close(self) -> None:
        self._raw.close()


# -- synchronous writer -------------------------------------------------------------------------


class McapLog(RecordSink):
    """A dedc-hil MCAP log, written in the caller's thread.

    Like `mcap.writer.Writer`: construct, `start()`, write, `finish()`; or use it as a
    context manager. `metadata` must hold string values for at least version, config
    (YAML text), scenario and mode; it is written as the `dedc_hil` metadata record of
    every file.

    With `rotate_bytes` and/or `rotate_s` set, the log is a set of complete files
    `<stem>_0000.mcap`, `<stem>_0001.mcap`, ...; a new file starts at the first message
    after the current one holds `rotate_bytes` on disk (so files overshoot by up to one
    chunk plus summary) or spans `rotate_s` of log time.

    An OSError from the file (ENOSPC, EROFS, ...) is raised to the caller after the log
    moves to FAILED; the file stays readable up to its last finished chunk.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: dict[str, str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        chunk_span_s: float | None = DEFAULT_CHUNK_SPAN_S,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        opener: Opener | None = None,
        keep_existing: bool = False,
    ) -> None:
        missing = [key for key in schemas.METADATA_KEYS if key not in metadata]
        if missing:
            raise ValueError(f"metadata lacks {missing}")
        bad = [k for k, v in metadata.items() if not (isinstance(k, str) and isinstance(v, str))]
        if bad:
            raise TypeError(f"metadata keys and values must be str: {bad}")
        if rotate_bytes is not None and rotate_bytes <= 0:
            raise ValueError("rotate_bytes must be positive")
        if rotate_s is not None and rotate_s <= 0:
            raise ValueError("rotate_s must be positive")
        self._path = Path(path)
        # One id per log, in every file of a rotated set: the readers refuse to take the files
        # of two runs for one log (a glob over a folder of them)
        self._metadata = {**metadata, "run_id": metadata.get("run_id") or uuid.uuid4().hex}
        self._chunk_size = chunk_size
        self._chunk_span_ns = None if chunk_span_s is None else round(chunk_span_s * _NS_PER_S)
        self._rotate_bytes = rotate_bytes
        self._rotate_ns = None if rotate_s is None else round(rotate_s * _NS_PER_S)
        # keep_existing: a file already there (another run's, started in the same second
        # under the same name) is never written over; this log takes <stem>-2, -3, ... instead
        self._keep_existing = keep_existing
        self._opener = opener or (_open_new if keep_existing else _open_for_write)
        self.state = RecorderState.NEW
        self.failed: BaseException | None = None
        self.paths: list[Path] = []
        self.message_counts: dict[str, int] = {spec.topic: 0 for spec in CHANNELS}
        self._writer: Writer | None = None
        self._sink: _WriteThroughStream | None = None
        self._channel_ids: dict[str, int] = {}
        self._file_t0_ns: int | None = None
        self._chunk_t0_ns: int | None = None

    @property
    def rotating(self) -> bool:
        return self._rotate_bytes is not None or self._rotate_ns is not None

    def file_path(self, index: int) -> Path:
        if not self.rotating:
            return self._path
        suffix = self._path.suffix or ".mcap"
        return self._path.with_name(f"{self._path.stem}_{index:04d}{suffix}")

    # lifecycle

    def start(self) -> None:
        if self.state is not RecorderState.NEW:
            raise RuntimeError(f"start() on a {self.state.value} log")
        self._guarded(self._open_file)
        self.state = RecorderState.RECORDING

    def finish(self) -> None:
        """Write the summary and close the file; a no-op once finished or failed."""
        if self.state is not RecorderState.RECORDING:
            return
        self._guarded(self._close_file)
        self.state = RecorderState.FINISHED

    def abort(self) -> None:
        """Close without a summary (the reader recovers such files); never raises OSError."""
        if self.state is RecorderState.RECORDING:
            self.state = RecorderState.FAILED
        self._drop_file()

    def __enter__(self) -> McapLog:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        # Finish even when the caller raised: a complete file is the most useful record of it.
        self.finish()

    # writing

    def _offer(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> bool:
        self.write_message(spec, encode(*args), log_time_ns)
        return True

    def write_message(self, spec: ChannelSpec, data: bytes, log_time_ns: int) -> None:
        """Write an already encoded payload; the one path every write goes through."""
        if self.state is not RecorderState.RECORDING:
            raise RuntimeError(f"write on a {self.state.value} log")
        self._guarded(self._write, spec, data, int(log_time_ns))

    # internals

    def _guarded(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except OSError as exc:
            self.failed = exc
            self.state = RecorderState.FAILED
            self._drop_file()
            raise

    def _write(self, spec: ChannelSpec, data: bytes, log_time_ns: int) -> None:
        self._maybe_rotate(log_time_ns)
        writer, sink = self._writer, self._sink
        assert writer is not None and sink is not None
        if self._file_t0_ns is None:
            self._file_t0_ns = log_time_ns
        if self._chunk_t0_ns is None:
            self._chunk_t0_ns = log_time_ns
        elif (
            self._chunk_span_ns is not None
            and log_time_ns - self._chunk_t0_ns >= self._chunk_span_ns
        ):
            writer.flush()  # closes the chunk in progress
            self._chunk_t0_ns = log_time_ns
        count = self.message_counts[spec.topic]
        before = sink.bytes_written
        writer.add_message(
            channel_id=self._channel_ids[spec.topic],
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns,
            sequence=count % _U32,
        )
        self.message_counts[spec.topic] = count + 1
        if sink.bytes_written != before:  # mcap closed the chunk on size
            self._chunk_t0_ns = None

    def _maybe_rotate(self, log_time_ns: int) -> None:
        if not self.rotating or self._file_t0_ns is None:
            return
        assert self._sink is not None
        full = self._rotate_bytes is not None and self._sink.bytes_written >= self._rotate_bytes
        old = self._rotate_ns is not None and log_time_ns - self._file_t0_ns >= self._rotate_ns
        if full or old:
            self._close_file()
            self._open_file()

    def _open_file(self) -> None:
        path = self.file_path(len(self.paths))
        if self._keep_existing and not self.paths:
            raw, path = self._open_free_name()
        else:
            raw = self._opener(path)
        self._sink = _WriteThroughStream(raw)
        self.paths.append(path)
        writer = Writer(self._sink, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
        self._writer = writer
        writer.start(profile="", library=f"dedc_hil; {LIBRARY_IDENTIFIER}")
        writer.add_metadata(schemas.METADATA_NAME, self._metadata)
        self._channel_ids = {}
        for spec in CHANNELS:
            schema_id = writer.register_schema(
                name=spec.schema_name, encoding=schemas.SCHEMA_ENCODING, data=spec.schema_bytes
            )
            self._channel_ids[spec.topic] = writer.register_channel(
                topic=spec.topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=schema_id
            )
        self._file_t0_ns = None
        self._chunk_t0_ns = None

    def _open_free_name(self) -> tuple[IO[bytes], Path]:
        """The log's first file under its name, or <stem>-N where that is taken: as a plain
        file or as a rotated set (<stem>_0000), since the stem names either to the readers."""
        base = self._path
        for n in range(1, MAX_NAME_TRIES + 1):
            if n > 1:
                self._path = base.with_name(f"{base.stem}-{n}{base.suffix}")
            path = self.file_path(0)
            other = self._path  # the plain file of a rotated set's stem, or the reverse
            if not self.rotating:
                other = self._path.with_name(f"{self._path.stem}_0000{self._path.suffix}")
            if other.exists():
                continue
            try:
                return self._opener(path), path
            except FileExistsError:
                continue
        raise FileExistsError(f"{self.file_path(0)}: {MAX_NAME_TRIES} names taken")

    def _close_file(self) -> None:
        writer, sink = self._writer, self._sink
        assert writer is not None and sink is not None
        writer.finish()
        self._writer = self._sink = None
        sink.close()

    def _drop_file(self) -> None:
        sink, self._writer, self._sink = self._sink, None, None
        if sink is not None:
            try:
                sink.close()
            except OSError:
                pass  # the stream already failed; closing it is best effort


# -- threaded recorder ----------------------------------------------------------------------------


class ThreadedRecorder(RecordSink):
    """Hands records from the control thread to a writer thread that encodes and writes them.

    `write_*` never block and do almost nothing: one `deque.append` of the record's arguments
    (atomic under the GIL, no lock, no encoding, no syscall); the record, arrays included, is
    kept by reference and must not change afterwards. The writer thread wakes when `batch`
    records are waiting (the producer sets an Event once per batch, so a 1 kHz loop costs one
    futex wake-up per batch, not per record) or after `flush_s` (so events and a slow loop still
    reach the file); it then encodes (the same bytes as `McapLog`) and writes one batch. (It
    does not `sleep(0)` between records to hand the GIL over: measured, that made a SCHED_FIFO
    control thread's cycles slower, BENCHMARKS.md, issue 14.) At `queue_size` records waiting, a
    record is dropped and counted; the writer reports drops as an /events WARNING before the
    next record it writes. A record that does not encode (NaN, a wrong field) is dropped there,
    counted, and named in an /events ERROR. An OSError from the disk (or any other error in the
    writer thread) does not propagate: the recorder stops writing, sets `failed`, calls
    `on_failure(exc)` from the writer thread, and counts every later record as dropped. Records
    already in the chunk being built when the disk failed are lost with it; the reader recovers
    everything up to the last finished chunk.

    `start()` opens the first file in the caller's thread, so a bad output path raises there.
    `finish()` writes everything still waiting, then the summary, and closes the file.
    """

    def __init__(
        self,
        log: McapLog,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        *,
        on_failure: Callable[[BaseException], None] | None = None,
        batch: int = DEFAULT_BATCH,
        flush_s: float | None = DEFAULT_FLUSH_S,
    ) -> None:
        if queue_size < 1 or batch < 1:
            raise ValueError("queue_size and batch must be >= 1")
        self.log = log
        self._pending: deque[tuple[ChannelSpec, Encoder, tuple, int]] = deque()
        self._queue_size = queue_size
        self._batch = batch
        self._flush_s = flush_s  # None: wake on a full batch or finish() only
        self._wake = threading.Event()
        self._on_failure = on_failure
        self._thread: threading.Thread | None = None
        self._drop_lock = threading.Lock()
        self._dropped = 0
        self._reported = 0
        self._high_water = 0
        self._finished = False
        self._stopping = False
        self.wakeups = 0  # times the writer thread woke (a full batch, the timer, finish)
        self.yields = 0  # batches cut short because the timed loop's deadline was near
        self.failed: BaseException | None = None
        self._next_deadline_ns: Callable[[], int] | None = None
        self._yield_margin_ns = DEFAULT_YIELD_MARGIN_NS

    @property
    def dropped(self) -> int:
        """Records not written: queue full, a record that did not encode, or after a failure."""
        return self._dropped

    @property
    def high_water(self) -> int:
        """Largest number of records waiting, seen right after a write_*."""
        return self._high_water

    @property
    def queue_size(self) -> int:
        return self._queue_size

    def yield_to(
        self,
        next_deadline_ns: Callable[[], int] | None,
        margin_ns: int = DEFAULT_YIELD_MARGIN_NS,
    ) -> None:
        """Write only while a timed loop sleeps; None: write as soon as woken (the default).

        `next_deadline_ns()` is the loop's next wake-up on CLOCK_MONOTONIC (`rt.CycleClock`).
        The writer holds the GIL for as long as it encodes (nothing in a batch blocks), and in
        one process a loop woken meanwhile waits for the rest of the batch (or the 5 ms switch
        interval): so the writer starts no record within `margin_ns` of that deadline and
        waits for its next wake-up, which comes from the loop's record stage at the end of
        the cycle. A backlog of half the queue is written regardless: no drops for the sake
        of jitter. finish() writes everything.
        """
        self._yield_margin_ns = margin_ns
        self._next_deadline_ns = next_deadline_ns

    def _must_yield(self, depth: int) -> bool:
        next_deadline_ns = self._next_deadline_ns
        if next_deadline_ns is None or depth >= self._queue_size // 2:
            return False
        return time.clock_gettime_ns(time.CLOCK_MONOTONIC) + self._yield_margin_ns >= (
            next_deadline_ns()
        )

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("recorder already started")
        self.log.start()
        # daemon: a caller that forgets finish() must not hang interpreter exit.
        self._thread = helper_thread(self._run, "dedc-hil-recorder")
        self._thread.start()

    def finish(self, timeout_s: float | None = None) -> bool:
        """Write what waits, finish the file and join; False if the thread did not end in time."""
        if self._thread is None:
            return True
        self._finished = True  # from now on writes are dropped
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def __enter__(self) -> ThreadedRecorder:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.finish()

    def _offer(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> bool:
        """True if taken, False if dropped. The control thread's whole cost of a record."""
        if self._thread is None:
            raise RuntimeError("write before start()")
        pending = self._pending
        depth = len(pending)
        if depth >= self._queue_size or self.failed is not None or self._finished:
            self._count_drop()
            return False
        pending.append((spec, encode, args, log_time_ns))
        depth += 1
        if depth > self._high_water:
            self._high_water = depth
        if depth >= self._batch and not self._wake.is_set():
            self._wake.set()
        return True

    def _count_drop(self, n: int = 1) -> None:
        # Producers and the writer thread both count; += on an attribute is not atomic.
        with self._drop_lock:
            self._dropped += n

    def _report_drops(self, log_time_ns: int) -> None:
        pending = self._dropped - self._reported
        if pending > 0:
            self._reported += pending
            self.log.write_event(
                LogLevel.WARNING,
                f"recorder dropped {pending} records (total {self._reported})",
                log_time_ns,
                name="dedc_hil.recorder",
            )

    def _run(self) -> None:
        last_ns = 0
        pending = self._pending
        while True:
            self._wake.wait(self._flush_s)
            self._wake.clear()
            self.wakeups += 1
            stopping = self._stopping  # read before draining: nothing is taken after it is set
            # What waits now, not what comes in meanwhile: the wake-up comes from the control
            # thread's record stage at the end of its cycle, so this batch is written while it
            # sleeps, and records of the next cycle wait for their own batch. finish() takes
            # everything.
            left = len(pending)
            while pending and (stopping or left > 0):
                if not stopping and self._must_yield(len(pending)):
                    self.yields += 1
                    break
                left -= 1
                spec, encode, args, log_time_ns = pending.popleft()
                if self.failed is not None:
                    self._count_drop()
                    continue
                last_ns = log_time_ns
                self._write_one(spec, encode, args, log_time_ns)
            if stopping:
                break
        if self.failed is None:
            try:
                self._report_drops(last_ns)
                self.log.finish()
            except Exception as exc:
                self._fail(exc, lost=0)

    def _write_one(self, spec: ChannelSpec, encode: Encoder, args: tuple, log_time_ns: int) -> None:
        try:
            data = encode(*args)
        except (ValueError, TypeError) as exc:
            # A bad record of the caller's: lose it, not the log.
            self._count_drop()
            data, bad = None, f"recorder dropped a {spec.topic} record that did not encode: {exc}"
        try:
            self._report_drops(log_time_ns)
            if data is None:
                self.log.write_event(LogLevel.ERROR, bad, log_time_ns, name="dedc_hil.recorder")
            else:
                self.log.write_message(spec, data, log_time_ns)
        except Exception as exc:  # OSError mostly; nothing may end this thread early
            self._fail(exc, lost=0 if data is None else 1)

    def _fail(self, exc: Exception, lost: int) -> None:
        self.failed = exc
        self._count_drop(lost)
        self.log.abort()
        if self._on_failure is not None:
            try:
                self._on_failure(exc)
            except Exception:
                pass  # a faulty callback must not take the writer thread down
