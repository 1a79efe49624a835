"""Recorder room: MCAP writer, threaded recorder and reader, against mcap's own reader."""

from __future__ import annotations

import errno
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from dedc_hil.recorder import encoding, reader, schemas
from dedc_hil.recorder.encoding import encode_cycle
from dedc_hil.recorder.reader import FileStatus, iter_cycles, read_log
from dedc_hil.recorder.schemas import LogLevel
from dedc_hil.recorder.writer import McapLog, RecorderState, ThreadedRecorder

METADATA = {
    "version": "0.1.0",
    "config": "period_s: 0.001\nlinks: 3\n",
    "scenario": "unit",
    "mode": "simulate",
    "run_id": "unit",  # as given (a log without one gets a fresh uuid4)
}
PERIOD_NS = 1_000_000
N_LINKS = 3

# Values whose shortest repr is long, tiny, signed zero, subnormal or extreme.
AWKWARD = [
    0.1 + 0.2,
    1e-300,
    -0.0,
    5e-324,
    -2.2250738585072014e-308,
    1.7976931348623157e308,
    float(np.nextafter(1.0, 2.0)),
    1.0 / 3.0,
    math.pi,
    -123456.789e-7,
]


def make_cycle(seq: int, rng: np.random.Generator, n_links: int = N_LINKS) -> dict[str, Any]:
    record: dict[str, Any] = {"seq": seq, "t": seq * 1e-3}
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        record[name] = rng.standard_normal(n_links)
    record["saturated"] = rng.random(n_links) < 0.2
    return record


def make_cycles(n: int, seed: int = 0, n_links: int = N_LINKS) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    return [make_cycle(k, rng, n_links) for k in range(n)]


def write_cycles(path: Path, records: list[dict[str, Any]], **kwargs: Any) -> McapLog:
    with McapLog(path, METADATA, **kwargs) as log:
        for record in records:
            log.write_cycle(record, record["seq"] * PERIOD_NS)
    return log


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def assert_cycles_equal(got: reader.Cycles, records: list[dict[str, Any]]) -> None:
    assert len(got) == len(records)
    assert np.array_equal(got.seq, [r["seq"] for r in records])
    assert np.array_equal(bits(got.t), bits(np.array([r["t"] for r in records])))
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        expected = np.array([r[name] for r in records], dtype=np.float64).reshape(
            len(got), got.n_links
        )
        assert np.array_equal(bits(getattr(got, name)), bits(expected)), name
    saturated = np.array([r["saturated"] for r in records], dtype=bool).reshape(
        len(got), got.n_links
    )
    assert np.array_equal(got.saturated, saturated)


# -- round trip ------------------------------------------------------------------------------


def test_round_trip_is_bit_identical(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    records = make_cycles(50, seed=7)
    for k, value in enumerate(AWKWARD):
        for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
            records[k][name] = np.array([value, -value, rng.standard_normal()])
        records[k]["t"] = value
    # Plain Python lists and numpy scalars must encode exactly like arrays.
    records[20]["u"] = [np.float64(0.1 + 0.2), 1e-300, -0.0]
    records[21]["saturated"] = [np.bool_(True), False, np.bool_(False)]
    records[22]["seq"] = np.int64(22)

    log = write_cycles(tmp_path / "rt.mcap", records)
    data = read_log(tmp_path / "rt.mcap")

    assert log.state is RecorderState.FINISHED
    assert not data.truncated and data.recovered_cycles == 50
    assert_cycles_equal(data.cycles, records)
    assert np.signbit(data.cycles.u[20, 2]) and np.signbit(data.cycles.q[2, 0])
    assert np.array_equal(data.cycles.log_time_ns, np.arange(50) * PERIOD_NS)
    assert data.cycles.late_us is None and data.cycles.missed is None
    assert data.metadata == METADATA


def test_round_trip_any_number_of_links_and_optional_fields(tmp_path: Path) -> None:
    records = make_cycles(10, n_links=5)
    for r in records[5:]:
        r["late_us"] = 12.5
        r["exec_us"] = 40.0
    records[7]["missed"] = [False, True, False, False, True]
    write_cycles(tmp_path / "five.mcap", records)

    # batch=3 puts batches with and without the optional fields in one concatenation.
    parts = list(iter_cycles(tmp_path / "five.mcap", batch=3))
    cycles = reader.Cycles.concatenate(parts)

    assert [len(p) for p in parts] == [3, 3, 3, 1]
    assert cycles.n_links == 5
    assert_cycles_equal(cycles, records)
    assert np.isnan(cycles.late_us[:5]).all() and (cycles.late_us[5:] == 12.5).all()
    assert cycles.missed.dtype == np.bool_ and cycles.missed.sum() == 2
    assert cycles.missed[7, 1] and cycles.missed[7, 4]


def test_truth_events_and_can_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    path = tmp_path / "all.mcap"
    truths = []
    with McapLog(path, METADATA) as log:
        log.write_event(LogLevel.INFO, "start", 0)
        for k in range(20):
            truth = {name: rng.standard_normal(N_LINKS) for name in schemas.TRUTH_LINK_FLOAT_FIELDS}
            truth["t"] = k * 1e-3
            truth["seq"] = k
            truths.append(truth)
            log.write_truth(truth, k * PERIOD_NS)
            log.write_can(
                k * 1e-3, 0x181, bytes([0x27, 0x06, k, 0, 0, 0, 0xFF, 0x7F]), k * PERIOD_NS
            )
        log.write_can(0.5, 0x1ABCDEF0, b"", 20 * PERIOD_NS, ext=True, direction="tx", error=True)
        log.write_event(
            LogLevel.ERROR, "bus off", 21 * PERIOD_NS + 5, name="fieldbus", file="bus.py", line=42
        )

    data = read_log(path)

    assert len(data.truth) == 20 and np.array_equal(data.truth.seq, np.arange(20))
    for name in schemas.TRUTH_LINK_FLOAT_FIELDS:
        assert np.array_equal(
            bits(getattr(data.truth, name)), bits(np.array([t[name] for t in truths]))
        )
    assert [(e.level, e.message) for e in data.events] == [
        (LogLevel.INFO, "start"),
        (LogLevel.ERROR, "bus off"),
    ]
    assert data.events[1].log_time_ns == 21 * PERIOD_NS + 5 and data.events[1].line == 42
    assert len(data.can) == 21 and data.can[3].data == bytes([0x27, 0x06, 3, 0, 0, 0, 0xFF, 0x7F])
    last = data.can[-1]
    assert (last.can_id, last.ext, last.direction, last.error, last.dlc) == (
        0x1ABCDEF0,
        True,
        "tx",
        True,
        0,
    )
    assert reader.read_truth(path).t.shape == (20,)
    assert len(reader.read_events(path)) == 2 and len(reader.read_can(path)) == 21
    assert reader.read_metadata(path) == METADATA


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused(tmp_path: Path, bad: float) -> None:
    record = make_cycles(1)[0]
    record["d_hat"] = np.array([0.0, bad, 1.0])
    with pytest.raises(ValueError, match=r"d_hat\[1\]"):
        encode_cycle(record)
    with McapLog(tmp_path / "nan.mcap", METADATA) as log:
        with pytest.raises(ValueError):
            log.write_cycle(record, 0)
    assert read_log(tmp_path / "nan.mcap").recovered_cycles == 0


def test_record_fields_are_checked_and_bytes_do_not_depend_on_key_order() -> None:
    record = make_cycles(1)[0]
    shuffled = dict(reversed(list(record.items())))
    assert encode_cycle(shuffled) == encode_cycle(record)
    with pytest.raises(ValueError, match="missing"):
        encode_cycle({k: v for k, v in record.items() if k != "u"})
    with pytest.raises(ValueError, match="unknown"):
        encode_cycle({**record, "extra": 1.0})
    with pytest.raises(ValueError):
        encoding.encode_can(0.0, 0x800, b"")  # 12 bits in an 11-bit id
    with pytest.raises(ValueError):
        encoding.encode_can(0.0, 0x100, b"", direction="sideways")


def test_metadata_must_carry_the_contract_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="scenario"):
        McapLog(tmp_path / "m.mcap", {"version": "1", "config": "", "mode": "x"})
    with pytest.raises(TypeError):
        McapLog(tmp_path / "m.mcap", {**METADATA, "links": 3})  # type: ignore[dict-item]


# -- contract with other readers ---------------------------------------------------------------


def write_every_topic(path: Path) -> McapLog:
    records = make_cycles(30)
    records[3]["late_us"] = 1.5
    records[3]["exec_us"] = 80
    records[4]["missed"] = [True, False, False]
    rng = np.random.default_rng(5)
    with McapLog(path, METADATA) as log:
        log.write_event(LogLevel.DEBUG, "begin", 0)
        for record in records:
            t_ns = record["seq"] * PERIOD_NS
            log.write_can(record["t"], 0x080, b"", t_ns, direction="tx")
            log.write_cycle(record, t_ns)
            truth = {name: rng.standard_normal(N_LINKS) for name in schemas.TRUTH_LINK_FLOAT_FIELDS}
            log.write_truth({**truth, "t": record["t"]}, t_ns)
        log.write_event(LogLevel.FATAL, "end", 3_000_000_123)
    return log


def test_each_message_validates_against_its_channel_schema(tmp_path: Path) -> None:
    path = tmp_path / "schemas.mcap"
    write_every_topic(path)
    seen: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            validator = jsonschema.Draft202012Validator(json.loads(schema.data))
            validator.validate(json.loads(message.data))
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen == {"/events": 2, "/can": 30, "/cycle": 30, "/sim/truth": 30}

    for spec in schemas.CHANNELS:
        jsonschema.Draft202012Validator.check_schema(spec.schema)
    cycle_validator = jsonschema.Draft202012Validator(schemas.CYCLE_SCHEMA)
    good = json.loads(encode_cycle(make_cycles(1)[0]))
    assert cycle_validator.is_valid(good)
    assert not cycle_validator.is_valid({**good, "bogus": 1})
    assert not cycle_validator.is_valid({**good, "q": ["x"]})


def test_mcap_make_reader_summary_matches_what_was_written(tmp_path: Path) -> None:
    path = tmp_path / "summary.mcap"
    log = write_every_topic(path)
    with open(path, "rb") as f:
        mcap_reader = make_reader(f)
        summary = mcap_reader.get_summary()
        metadata = list(mcap_reader.iter_metadata())
    assert summary is not None and summary.statistics is not None
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {spec.topic for spec in schemas.CHANNELS}
    assert {s.name for s in summary.schemas.values()} == {
        "dedc_hil.Cycle",
        "dedc_hil.Truth",
        "foxglove.Log",
        "dedc_hil.CanFrame",
    }
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    assert summary.statistics.channel_count == 4 and summary.statistics.schema_count == 4
    counts = summary.statistics.channel_message_counts
    assert {c.topic: counts.get(c.id, 0) for c in summary.channels.values()} == log.message_counts
    assert summary.statistics.message_count == 92 == sum(log.message_counts.values())
    assert summary.statistics.metadata_count == 1
    assert [(m.name, m.metadata) for m in metadata] == [("dedc_hil", METADATA)]


def test_cycle_message_size_and_default_chunking(tmp_path: Path) -> None:
    records = make_cycles(5000, seed=11)
    payload = np.mean([len(encode_cycle(r)) for r in records])
    path = tmp_path / "size.mcap"
    write_cycles(path, records)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    per_chunk = [
        round((c.message_end_time - c.message_start_time) / PERIOD_NS) + 1
        for c in summary.chunk_indexes
    ]
    ratio = sum(c.compressed_size for c in summary.chunk_indexes) / sum(
        c.uncompressed_size for c in summary.chunk_indexes
    )
    print(
        f"/cycle payload {payload:.0f} B (3 links), cycles per chunk {per_chunk}, "
        f"zstd ratio {ratio:.2f}, file {os.path.getsize(path) / 5000:.0f} B/cycle"
    )
    # The writer docstring quotes these numbers; keep them honest.
    assert 550 < payload < 800
    assert all(900 <= n <= 1000 for n in per_chunk[:-1])


def test_chunks_never_span_more_than_chunk_span_s(tmp_path: Path) -> None:
    path = tmp_path / "span.mcap"
    write_cycles(path, make_cycles(3000), chunk_span_s=0.25, chunk_size=64 * 1024 * 1024)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 12
    assert all(c.message_end_time - c.message_start_time < 250 * PERIOD_NS for c in chunks)


# -- crash recovery ---------------------------------------------------------------------------


def test_truncated_at_random_offsets_reads_prefix_without_error(tmp_path: Path) -> None:
    records = make_cycles(3000, seed=2)
    full = tmp_path / "full.mcap"
    write_cycles(full, records, chunk_size=32 * 1024)
    blob = full.read_bytes()
    with open(full, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 10
    first = chunks[0]
    after_first_chunk = first.chunk_start_offset + first.chunk_length
    first_chunk_cycles = round((first.message_end_time - first.message_start_time) / PERIOD_NS) + 1

    rng = np.random.default_rng(99)
    offsets = sorted(
        {0, 5, 8, 30, after_first_chunk - 1, after_first_chunk, len(blob) - 1}
        | {int(x) for x in rng.integers(0, len(blob), size=20)}
    )
    recovered = []
    cut = tmp_path / "cut.mcap"
    for offset in offsets:
        cut.write_bytes(blob[:offset])
        data = read_log(cut)
        assert data.truncated
        n = data.recovered_cycles
        assert n <= len(records)
        assert_cycles_equal(data.cycles, records[:n])  # a prefix, never a mangled record
        recovered.append(n)
        if offset >= after_first_chunk:
            assert n >= first_chunk_cycles > 0
            assert data.metadata == METADATA
    assert recovered == sorted(recovered)
    assert recovered[offsets.index(after_first_chunk - 1)] == 0
    assert recovered[offsets.index(after_first_chunk)] == first_chunk_cycles
    assert recovered[-1] == len(records)  # only the closing magic is missing

    # A crash can leave a zero-filled tail; iter_cycles reports the damage through status.
    cut.write_bytes(blob[: chunks[3].chunk_start_offset] + bytes(4096))
    status: list[FileStatus] = []
    n = sum(len(part) for part in iter_cycles(cut, batch=500, status=status))
    assert n == round((chunks[2].message_end_time) / PERIOD_NS) + 1
    assert len(status) == 1 and not status[0].complete and status[0].error

    not_mcap = tmp_path / "not.mcap"
    not_mcap.write_bytes(b"definitely not an mcap file")
    with pytest.raises(Exception, match="magic"):
        read_log(not_mcap)


class FailingStream:
    """A real file that behaves like a full disk after `capacity` bytes (ENOSPC)."""

    def __init__(self, path: Path, capacity: int) -> None:
        self._file = open(path, "wb")
        self._left = capacity
        self.failures = 0

    def write(self, data: bytes | memoryview) -> int:
        if len(data) > self._left:
            self._file.write(bytes(data[: self._left]))
            self._left = 0
            self.failures += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._left -= len(data)
        return self._file.write(data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class GatedStream:
    """A real file whose writes stall while the gate is closed, like a disk that hangs."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb")
        self.gate = threading.Event()
        self.gate.set()
        self.stalled = threading.Event()

    def write(self, data: bytes | memoryview) -> int:
        if not self.gate.is_set():
            self.stalled.set()
            assert self.gate.wait(timeout=20), "test never reopened the gate"
        return self._file.write(data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def test_sync_log_raises_disk_errors_and_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "full_disk.mcap"
    log = McapLog(
        path, METADATA, chunk_size=8 * 1024, opener=lambda p: FailingStream(p, capacity=60_000)
    )
    log.start()
    records = make_cycles(2000)
    with pytest.raises(OSError) as excinfo:
        for record in records:
            log.write_cycle(record, record["seq"] * PERIOD_NS)
    assert excinfo.value.errno == errno.ENOSPC
    assert log.state is RecorderState.FAILED and log.failed is excinfo.value
    log.finish()  # no-op once failed
    data = read_log(path)
    assert data.truncated and 0 < data.recovered_cycles < 2000
    assert_cycles_equal(data.cycles, records[: data.recovered_cycles])


def test_threaded_disk_failure_is_contained(tmp_path: Path) -> None:
    path = tmp_path / "enospc.mcap"
    failures: list[BaseException] = []
    log = McapLog(
        path, METADATA, chunk_size=8 * 1024, opener=lambda p: FailingStream(p, capacity=60_000)
    )
    rec = ThreadedRecorder(log, queue_size=10_000, on_failure=failures.append)
    rec.start()
    records = make_cycles(2000)
    accepted = sum(rec.write_cycle(r, r["seq"] * PERIOD_NS) for r in records)
    deadline = time.monotonic() + 10
    while rec.failed is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert isinstance(rec.failed, OSError) and rec.failed.errno == errno.ENOSPC
    before = rec.dropped
    assert rec.write_cycle(records[0], 0) is False
    assert rec.dropped == before + 1
    assert rec.finish(timeout_s=10)

    assert failures == [rec.failed]
    assert log.state is RecorderState.FAILED
    data = read_log(path)
    assert data.truncated and 0 < data.recovered_cycles < accepted
    assert_cycles_equal(data.cycles, records[: data.recovered_cycles])
    # Everything after the failing write was counted, not silently lost.
    assert rec.dropped >= 2000 - accepted + 1


def test_threaded_puts_never_block_and_drops_are_reported(tmp_path: Path) -> None:
    path = tmp_path / "drops.mcap"
    streams: list[GatedStream] = []

    def opener(p: Path) -> GatedStream:
        streams.append(GatedStream(p))
        return streams[-1]

    # chunk_size 1 KiB: every cycle closes a chunk, i.e. reaches the (stalled) disk.
    log = McapLog(path, METADATA, chunk_size=1024, opener=opener)
    rec = ThreadedRecorder(log, queue_size=8)
    rec.start()
    streams[0].gate.clear()  # the disk hangs from now on
    records = make_cycles(400)
    worst_put_s = 0.0
    results = []
    for r in records[:300]:
        t0 = time.perf_counter()
        results.append(rec.write_cycle(r, r["seq"] * PERIOD_NS))
        worst_put_s = max(worst_put_s, time.perf_counter() - t0)
    assert streams[0].stalled.wait(5)
    assert worst_put_s < 0.05  # the writer is stuck, yet no put waited for it
    assert rec.high_water == 8
    dropped_while_stalled = rec.dropped
    assert dropped_while_stalled >= 300 - 8 - 3  # queue + the few the writer took
    streams[0].gate.set()
    for r in records[300:]:
        results.append(rec.write_cycle(r, r["seq"] * PERIOD_NS))
        time.sleep(0.0005)  # a paced producer the writer keeps up with
    assert rec.finish(timeout_s=10)

    assert rec.failed is None and log.state is RecorderState.FINISHED
    data = read_log(path)
    written = [r for r, ok in zip(records, results, strict=True) if ok]
    assert not data.truncated
    assert_cycles_equal(data.cycles, written)
    assert rec.dropped == results.count(False) == len(records) - len(written)
    warnings = [e for e in data.events if e.level is LogLevel.WARNING]
    assert warnings and all(e.message.startswith("recorder dropped ") for e in warnings)
    assert sum(int(e.message.split()[2]) for e in warnings) == rec.dropped


def test_threaded_recorder_matches_sync_log_byte_for_byte(tmp_path: Path) -> None:
    records = make_cycles(1500, seed=4)
    write_cycles(tmp_path / "sync.mcap", records)
    with ThreadedRecorder(McapLog(tmp_path / "thr.mcap", METADATA), queue_size=4096) as rec:
        for r in records:
            assert rec.write_cycle(r, r["seq"] * PERIOD_NS)
    assert rec.dropped == 0 and rec.failed is None
    assert (tmp_path / "sync.mcap").read_bytes() == (tmp_path / "thr.mcap").read_bytes()


def test_puts_before_start_raise_and_after_finish_drop(tmp_path: Path) -> None:
    rec = ThreadedRecorder(McapLog(tmp_path / "x.mcap", METADATA))
    with pytest.raises(RuntimeError):
        rec.write_event(LogLevel.INFO, "too early", 0)
    rec.start()
    rec.finish()
    assert rec.write_event(LogLevel.INFO, "too late", 0) is False and rec.dropped == 1


# -- rotation ---------------------------------------------------------------------------------


def test_rotation_by_bytes_gives_complete_files_without_gaps(tmp_path: Path) -> None:
    records = make_cycles(3000, seed=8)
    log = write_cycles(tmp_path / "rot.mcap", records, chunk_size=4 * 1024, rotate_bytes=60_000)

    assert len(log.paths) >= 4
    assert [p.name for p in log.paths[:3]] == ["rot_0000.mcap", "rot_0001.mcap", "rot_0002.mcap"]
    assert not (tmp_path / "rot.mcap").exists()
    for p in log.paths:
        with open(p, "rb") as f:
            mcap_reader = make_reader(f)
            assert mcap_reader.get_summary().statistics.message_count > 0
            assert [m.metadata for m in mcap_reader.iter_metadata()] == [METADATA]
        assert p.stat().st_size < 60_000 + 4 * 1024 + 8 * 1024

    for spec in (log.paths, str(tmp_path / "rot_*.mcap"), tmp_path / "rot.mcap"):
        data = read_log(spec)
        assert not data.truncated and len(data.files) == len(log.paths)
        assert_cycles_equal(data.cycles, records)
        assert np.array_equal(np.diff(data.cycles.seq), np.ones(2999))


def test_rotation_by_log_time(tmp_path: Path) -> None:
    records = make_cycles(2000)
    log = write_cycles(tmp_path / "t.mcap", records, rotate_s=0.5)
    assert len(log.paths) == 4
    for k, p in enumerate(log.paths):
        part = read_log(p).cycles
        assert np.array_equal(part.seq, np.arange(500 * k, 500 * (k + 1)))
    assert_cycles_equal(read_log(log.paths).cycles, records)


def test_unopenable_path_raises_at_start_not_later(tmp_path: Path) -> None:
    log = McapLog(tmp_path / "no_such_dir" / "x.mcap", METADATA)
    rec = ThreadedRecorder(log)
    with pytest.raises(FileNotFoundError):
        rec.start()
    assert log.state is RecorderState.FAILED and log.paths == []
    assert rec.finish()  # nothing was started; nothing to wait for


def test_a_log_that_keeps_existing_files_takes_the_next_free_name(tmp_path: Path) -> None:
    """Two runs that start in the same second into one record.folder get one name: the second
    writes <stem>-2 (and a rotating one <stem>-2_0000 ...) and both logs read whole; the
    first is not opened for writing again."""
    first, second = make_cycles(50, seed=1), make_cycles(60, seed=2)
    one = McapLog(tmp_path / "run.mcap", METADATA, keep_existing=True)
    two = McapLog(tmp_path / "run.mcap", METADATA, keep_existing=True)
    one.start()
    two.start()  # while the first is open, as two daemons would
    for log, records in ((one, first), (two, second)):
        for record in records:
            log.write_cycle(record, record["seq"] * PERIOD_NS)
    one.finish()
    two.finish()
    assert (one.paths, two.paths) == ([tmp_path / "run.mcap"], [tmp_path / "run-2.mcap"])
    assert_cycles_equal(read_log(tmp_path / "run.mcap").cycles, first)
    assert_cycles_equal(read_log(tmp_path / "run-2.mcap").cycles, second)
    rotating = write_cycles(tmp_path / "run.mcap", first, rotate_s=0.02, keep_existing=True)
    assert rotating.paths[0] == tmp_path / "run-3_0000.mcap" and len(rotating.paths) == 3
    assert_cycles_equal(read_log(tmp_path / "run-3.mcap").cycles, first)
    plain = write_cycles(tmp_path / "run.mcap", second)  # --out: the user's file, written over
    assert plain.paths == [tmp_path / "run.mcap"]
    assert_cycles_equal(read_log(tmp_path / "run.mcap").cycles, second)


def test_the_files_of_two_runs_are_not_read_as_one_log(tmp_path: Path) -> None:
    """Each log carries a run_id in every file of its set: a glob over a folder of runs is
    refused, naming both (before, four runs read as one: 9027 cycles of seq 0..1917 at
    4708 Hz, and replay DIFFERENT where each file alone MATCHED)."""
    fresh = {k: v for k, v in METADATA.items() if k != "run_id"}
    with McapLog(tmp_path / "a.mcap", fresh, rotate_s=0.02) as rotated:
        for record in make_cycles(50):
            rotated.write_cycle(record, record["seq"] * PERIOD_NS)
    assert len(rotated.paths) == 3
    assert len(read_log(tmp_path / "a.mcap").cycles) == 50  # one run's set: whole
    with McapLog(tmp_path / "b.mcap", fresh) as other:
        other.write_cycle(make_cycles(1)[0], 0)
    with pytest.raises(reader.LogSetError, match=r"b\.mcap: another run's log than .*a_0000"):
        read_log(str(tmp_path / "*.mcap"))
