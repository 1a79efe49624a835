"""MCAP records walked front to back with `struct`, including files cut off by a crash.

Reading never needs the summary or the footer. A record is used only once all of its bytes
are there (and a chunk only once it decompresses and its CRC matches), so a file cut
anywhere yields every message of every complete chunk, in order, and nothing half-parsed;
`FileStatus` says whether the file ended with its footer, how far it was readable and why
reading stopped. Damage inside a file (a scribbled chunk) ends the reading of that file
there; nothing after it is resynchronised. Chunk CRCs are checked; the data-section CRC in
DataEnd is not (a second CRC pass over every byte, for nothing the chunk CRCs and the record
lengths do not already catch).

Speed: mcap's `StreamReader` spends ~4 us per message building record objects; here a
chunk's messages are located by the MessageIndex records after it, when those provably tile
the chunk, so a topic nobody asked for (a run's /can) costs nothing but decompression.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Metadata, Schema

from dedc_hil.recorder import schemas

if TYPE_CHECKING:
    from dedc_hil.recorder.scan import LogScan

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA = 0x07, 0x0C
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, body length
_MESSAGE_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time (publish time follows)
_MESSAGE_HEAD_SIZE = 22
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len


@dataclass
class FileStatus:
    path: Path
    complete: bool = False  # footer and closing magic read
    messages: int = 0  # messages of the requested topics
    error: str | None = None  # why reading stopped early, if it did
    size_bytes: int = 0
    good_bytes: int = 0  # end of the last record that was whole (and used)
    chunks: int = 0  # chunks read whole
    topic_counts: dict[str, int] = field(default_factory=dict)  # every topic, read or not


# -- record walking -------------------------------------------------------------------------------


class _Damaged(Exception):
    """The file cannot be read further; the text says why and where."""


class _Source:
    """A file read front to back in whole records; a cut or a wild length raises _Damaged.

    Checking a record's length against what is left in the file before reading it keeps a
    scribbled length field from allocating gigabytes.
    """

    def __init__(self, path: Path) -> None:
        self._file = open(path, "rb", buffering=1 << 20)
        self.size = os.fstat(self._file.fileno()).st_size
        self.offset = 0

    def read(self, n: int, what: str) -> bytes:
        if n > self.size - self.offset:
            raise _Damaged(
                f"cut off in {what} at byte {self.offset} "
                f"({n} bytes needed, {self.size - self.offset} left)"
            )
        data = self._file.read(n)
        if len(data) != n:
            raise _Damaged(f"short read in {what} at byte {self.offset}")
        self.offset += n
        return data

    def peek(self, n: int) -> bytes:
        """Up to n bytes from here, without consuming them."""
        data = self._file.read(n)
        self._file.seek(self.offset)
        return data

    def close(self) -> None:
        self._file.close()


def _decompress(
    zstd: zstandard.ZstdDecompressor, compression: str, data: bytes, size: int
) -> bytes:
    if compression == "zstd":
        return zstd.decompress(data, max_output_size=size)
    if compression == "":
        return data
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise _Damaged("lz4 chunk but the lz4 package is not installed") from None
        return lz4.frame.decompress(data)
    raise _Damaged(f"unsupported chunk compression {compression!r}")


def _record_stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


@dataclass(frozen=True)
class SchemaInfo:
    """A schema record as the file holds it, for checks that do not trust this package."""

    name: str
    encoding: str
    data: bytes


# One yield of the walker: a topic and the log times and payloads of a run of its messages.
MessageRun = tuple[str, list[int], list[bytes]]


class FileWalk:
    """Yields the messages of one file chunk by chunk, grouped by topic."""

    def __init__(self, scan: LogScan, path: Path, topics: frozenset[str], status: FileStatus):
        self.scan = scan
        self.path = path
        self.topics = topics
        self.status = status
        self.channels: dict[int, str] = {}  # channel id -> topic
        self.schema_by_id: dict[int, SchemaInfo] = {}
        self._zstd = zstandard.ZstdDecompressor()  # one per walk: not safe to share by threads

    def runs(self) -> Iterator[MessageRun]:
        source = _Source(self.path)
        try:
            yield from self._records(source)
        finally:
            source.close()

    def _records(self, source: _Source) -> Iterator[MessageRun]:
        status = self.status
        status.size_bytes = source.size
        head = source.peek(len(MCAP_MAGIC))
        if not MCAP_MAGIC.startswith(head):  # a short file is a cut MCAP only if it fits
            raise InvalidMagic(head)
        # A chunk waits for the MessageIndex records that follow it: with them its messages
        # are found without walking it (see _indexed_runs).
        pending: tuple[bytes, int, list[bytes]] | None = None  # chunk body, start, indexes
        damage: str | None = None
        try:
            source.read(len(MCAP_MAGIC), "the magic")
            status.good_bytes = source.offset
            while True:
                opcode, length = _RECORD_HEAD.unpack(source.read(_RECORD_HEAD.size, "a record"))
                start = source.offset - _RECORD_HEAD.size
                if opcode == 0:
                    # Not a record: typically the zero-filled tail a crash leaves behind.
                    raise _Damaged(f"no record at byte {start} (zero opcode)")
                body = source.read(length, _opcode_name(opcode))
                if opcode == _OP_MESSAGE_INDEX and pending is not None:
                    pending[2].append(body)
                    status.good_bytes = source.offset
                    continue
                if pending is not None:
                    chunk, pending = pending, None
                    try:
                        yield from self._chunk(*chunk)
                    except _Damaged:
                        status.good_bytes = chunk[1]  # readable up to that chunk only
                        raise
                if opcode == _OP_CHUNK:
                    pending = (body, start, [])
                elif opcode == _OP_MESSAGE:
                    yield from self._loose_message(body)
                elif opcode == _OP_CHANNEL:
                    self._channel(Channel.read(_record_stream(body)))
                elif opcode == _OP_SCHEMA:
                    self._schema(Schema.read(_record_stream(body)))
                elif opcode == _OP_METADATA:
                    self._metadata(Metadata.read(_record_stream(body)))
                elif opcode == _OP_FOOTER:
                    status.good_bytes = source.offset
                    closing = source.read(len(MCAP_MAGIC), "the closing magic")
                    if closing != MCAP_MAGIC:
                        raise _Damaged("bad magic after footer")
                    status.good_bytes = source.offset
                    status.complete = True
                    return
                status.good_bytes = source.offset
        except _Damaged as exc:
            damage = str(exc)
        except InvalidMagic:
            raise  # not an MCAP file at all: the caller gave the wrong path
        except (McapError, struct.error, zstandard.ZstdError, ValueError, UnicodeError) as exc:
            # A scribbled record: what its parser raised, and where.
            text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            damage = f"{text} (record at byte {status.good_bytes})"
        if pending is not None:
            # Cut after a whole chunk: its messages still count (walked, as its indexes may
            # be partial). A fault of the chunk itself is the better explanation.
            body, start, _ = pending
            try:
                yield from self._chunk(body, start, [])
            except _Damaged as exc:
                damage = str(exc)
                status.good_bytes = start
        status.error = damage

    def _chunk(self, body: bytes, start: int, indexes: list[bytes]) -> Iterator[MessageRun]:
        try:
            _, _, size, crc, name_len = _CHUNK_HEAD.unpack_from(body)
            at = _CHUNK_HEAD.size
            compression = body[at : at + name_len].decode()
            at += name_len
            (data_len,) = struct.unpack_from("<Q", body, at)
            at += 8
            if at + data_len > len(body):
                raise _Damaged("chunk data longer than its record")
            data = _decompress(self._zstd, compression, body[at : at + data_len], size)
            if len(data) != size:
                raise _Damaged(f"chunk decompressed to {len(data)} bytes, header says {size}")
            if crc != 0 and zlib.crc32(data) != crc:
                raise _Damaged("chunk CRC does not match")
            # The whole chunk is read before anything is yielded: used entirely or not at all.
            runs = self._indexed_runs(data, indexes) if indexes else None
            if runs is None:
                runs = self._walk_chunk(data)
        except (McapError, struct.error, zstandard.ZstdError, ValueError, UnicodeError) as exc:
            text = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            raise _Damaged(f"{text} (chunk at byte {start})") from None
        except _Damaged as exc:
            raise _Damaged(f"{exc} (chunk at byte {start})") from None
        self.status.chunks += 1
        for topic, (times, payloads) in runs.items():
            self.status.messages += len(payloads)
            yield topic, times, payloads

    def _indexed_runs(
        self, data: bytes, indexes: list[bytes]
    ) -> dict[str, tuple[list[int], list[bytes]]] | None:
        """The chunk's messages located by its MessageIndex records, without a record walk.

        Used only when the indexes provably describe the chunk: every indexed record is a
        Message of the indexed channel, and the records tile the chunk exactly (so it holds
        no Channel or Schema record that a walk would have to see). None otherwise.
        """
        by_channel: list[tuple[int, np.ndarray]] = []
        for index in indexes:
            if len(index) < 6:
                return None
            channel_id, n_bytes = struct.unpack_from("<HI", index)
            if n_bytes % 16 or 6 + n_bytes != len(index) or channel_id not in self.channels:
                return None
            pairs = np.frombuffer(index, dtype="<u8", count=n_bytes // 8, offset=6)
            by_channel.append((channel_id, pairs[1::2].astype(np.int64)))
        if not by_channel:
            return None
        offsets = np.concatenate([o for _, o in by_channel])
        src = np.frombuffer(data, np.uint8)
        if offsets.size == 0 or offsets.min() < 0 or offsets.max() > src.size - 31:
            return None
        head = src[offsets[:, None] + np.arange(_RECORD_HEAD.size + 16)]
        lengths = head[:, 1:9].copy().view("<u8").ravel().astype(np.int64)
        order = np.argsort(offsets, kind="stable")
        ends = offsets[order] + _RECORD_HEAD.size + lengths[order]
        tiled = offsets[order][0] == 0 and ends[-1] == src.size
        if not (tiled and np.array_equal(offsets[order][1:], ends[:-1])):
            return None
        if not (head[:, 0] == _OP_MESSAGE).all():
            return None
        ids = head[:, 9:11].copy().view("<u2").ravel()
        times = head[:, 15:23].copy().view("<u8").ravel()
        at = 0
        for channel_id, chan_offsets in by_channel:
            if not (ids[at : at + chan_offsets.size] == channel_id).all():
                return None
            at += chan_offsets.size
        runs: dict[str, tuple[list[int], list[bytes]]] = {}
        counts = self.status.topic_counts
        at = 0
        for channel_id, chan_offsets in by_channel:
            n = chan_offsets.size
            rows = slice(at, at + n)
            at += n
            topic = self.channels[channel_id]
            counts[topic] = counts.get(topic, 0) + n
            if topic not in self.topics:
                continue
            within = np.argsort(chan_offsets, kind="stable")  # write order
            starts = (chan_offsets + _RECORD_HEAD.size + _MESSAGE_HEAD_SIZE)[within].tolist()
            stops = (chan_offsets + _RECORD_HEAD.size + lengths[rows])[within].tolist()
            run = runs.setdefault(topic, ([], []))
            run[0].extend(times[rows][within].tolist())
            run[1].extend([data[a:b] for a, b in zip(starts, stops, strict=True)])
        return runs

    def _walk_chunk(self, data: bytes) -> dict[str, tuple[list[int], list[bytes]]]:
        wanted: dict[int, tuple[list[int], list[bytes]]] = {}  # channel id -> its run
        runs: dict[str, tuple[list[int], list[bytes]]] = {}
        skipped: dict[int, int] = {}  # channel id -> messages counted, not kept
        channels, topics = self.channels, self.topics
        unpack_head, unpack_msg = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
        pos, end = 0, len(data)
        while pos < end:
            opcode, length = unpack_head(data, pos)
            body = pos + _RECORD_HEAD.size
            pos = body + length
            if pos > end:
                raise _Damaged("record overruns its chunk")
            if opcode == _OP_MESSAGE:
                channel_id, _, log_time = unpack_msg(data, body)
                sink = wanted.get(channel_id)
                if sink is None:
                    if channel_id in skipped:
                        skipped[channel_id] += 1
                        continue
                    topic = channels.get(channel_id)
                    if topic is None:
                        raise McapError(f"message on unknown channel {channel_id}")
                    if topic not in topics:
                        skipped[channel_id] = 1
                        continue
                    sink = wanted[channel_id] = runs.setdefault(topic, ([], []))
                sink[0].append(log_time)
                sink[1].append(data[body + _MESSAGE_HEAD_SIZE : pos])
            elif opcode == _OP_CHANNEL:
                self._channel(Channel.read(_record_stream(data[body:pos])))
            elif opcode == _OP_SCHEMA:
                self._schema(Schema.read(_record_stream(data[body:pos])))
        counts = self.status.topic_counts
        for topic, (_, payloads) in runs.items():
            counts[topic] = counts.get(topic, 0) + len(payloads)
        for channel_id, n in skipped.items():
            topic = channels[channel_id]
            counts[topic] = counts.get(topic, 0) + n
        return runs

    def _loose_message(self, body: bytes) -> Iterator[MessageRun]:
        # Messages outside chunks are legal MCAP; the dedc-hil writer never makes them.
        channel_id, _, log_time = _MESSAGE_HEAD.unpack_from(body)
        topic = self.channels.get(channel_id)
        if topic is None:
            raise McapError(f"message on unknown channel {channel_id}")
        counts = self.status.topic_counts
        counts[topic] = counts.get(topic, 0) + 1
        if topic in self.topics:
            self.status.messages += 1
            yield topic, [log_time], [body[_MESSAGE_HEAD_SIZE:]]

    def _channel(self, channel: Channel) -> None:
        self.channels[channel.id] = channel.topic
        self.scan.message_encodings.setdefault(channel.topic, channel.message_encoding)
        schema = self.schema_by_id.get(channel.schema_id)
        if schema is not None:
            self.scan.schemas.setdefault(channel.topic, schema)

    def _schema(self, schema: Schema) -> None:
        self.schema_by_id[schema.id] = SchemaInfo(schema.name, schema.encoding, schema.data)

    def _metadata(self, record: Metadata) -> None:
        if record.name != schemas.METADATA_NAME:
            return
        scan = self.scan
        if not scan.metadata:
            scan.metadata.update(record.metadata)
            scan.metadata_path = self.path
            return
        first, this = scan.metadata.get("run_id"), record.metadata.get("run_id")
        if first and this and first != this:
            raise LogSetError(
                f"{self.path}: another run's log than {scan.metadata_path} (run_id {this}, "
                f"not {first}): a log is one run's file or rotated set; give its files alone"
            )


class LogSetError(Exception):
    """Files of different runs given as one log (not damage: the walk does not swallow it)."""


def _opcode_name(opcode: int) -> str:
    names = {
        _OP_HEADER: "the header",
        _OP_FOOTER: "the footer",
        _OP_CHUNK: "a chunk",
        _OP_MESSAGE: "a message",
        _OP_METADATA: "a metadata record",
    }
    return names.get(opcode, f"a record (opcode {opcode:#04x})")
