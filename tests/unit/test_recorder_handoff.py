"""The recorder's hand-off (issue 14): the control thread appends the numbers, the writer thread
wakes on a full batch or its timer, encodes and writes; drops are counted at the bound; a
finished recorder has written everything; the writer's encoding is the old one's bytes.

Every wait here is for an event (a message count reached, a stalled write); none is timed.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from dedc_hil.control import controller as ctl
from dedc_hil.recorder.encoding import encode_cycle, encode_cycle_of
from dedc_hil.recorder.reader import read_log
from dedc_hil.recorder.schemas import CYCLE, LogLevel
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder

METADATA = {
    "version": "test", "config": "", "scenario": "handoff", "mode": "realtime", "run_id": "handoff"
}  # one run_id: the two logs compared byte for byte
PERIOD_S = 0.001
PERIOD_NS = 1_000_000


def outputs(n: int, seed: int = 0, n_links: int = 3) -> list[ctl.CycleOutput]:
    rng = np.random.default_rng(seed)
    result = []
    for _ in range(n):
        floats = [rng.standard_normal(n_links) for _ in range(9)]
        saturated = rng.random(n_links) < 0.3
        torque = rng.integers(-1000, 1000, n_links)
        result.append(ctl.CycleOutput(*floats, saturated, torque))
    return result


class CountingLog(McapLog):
    """An McapLog that says when its n-th /cycle message is written, and can hold a write."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, METADATA)
        self._cond = threading.Condition()
        self.gate = threading.Event()
        self.gate.set()
        self.stalled = threading.Event()

    def write_message(self, spec, data, log_time_ns) -> None:
        if not self.gate.is_set():
            self.stalled.set()
            assert self.gate.wait(timeout=20), "test never reopened the gate"
        super().write_message(spec, data, log_time_ns)
        with self._cond:
            self._cond.notify_all()

    def wait_cycles(self, n: int) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.message_counts[CYCLE.topic] >= n, timeout=20)


def write(rec: ThreadedRecorder, k: int, out: ctl.CycleOutput, **extra) -> bool:
    return rec.write_cycle_of(k, k * PERIOD_S, out, k * PERIOD_NS, **extra)


def test_the_writers_encoding_is_the_old_encodings_bytes() -> None:
    out = outputs(1)[0]
    missed = [False, True, False]
    for extra in ({}, {"late_us": 12.5, "exec_us": 80.25}, {"missed": missed, "late_us": 3.0}):
        old = out.as_record(42, PERIOD_S)
        if "missed" in extra:
            old["missed"] = extra["missed"]
        for key in ("late_us", "exec_us"):
            if key in extra:
                old[key] = extra[key]
        assert encode_cycle_of(42, 42 * PERIOD_S, out, **extra) == encode_cycle(old)


def test_a_handed_over_log_is_byte_identical_to_a_synchronous_one(tmp_path: Path) -> None:
    outs = outputs(300, seed=3)
    with McapLog(tmp_path / "sync.mcap", METADATA) as log:
        for k, out in enumerate(outs):
            record = out.as_record(k, PERIOD_S)
            record["late_us"] = float(k)
            log.write_cycle(record, k * PERIOD_NS)
    with ThreadedRecorder(McapLog(tmp_path / "thr.mcap", METADATA), batch=7) as rec:
        for k, out in enumerate(outs):
            assert write(rec, k, out, late_us=float(k))
    assert rec.dropped == 0
    assert (tmp_path / "sync.mcap").read_bytes() == (tmp_path / "thr.mcap").read_bytes()


def test_a_full_batch_wakes_the_writer(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "batch.mcap")
    rec = ThreadedRecorder(log, queue_size=100, batch=4, flush_s=None)  # no timer
    rec.start()
    outs = outputs(8)
    for k in range(3):
        assert write(rec, k, outs[k])
    assert log.message_counts[CYCLE.topic] == 0  # a part batch: the writer sleeps on
    assert write(rec, 3, outs[3])
    assert log.wait_cycles(4)
    assert rec.finish(timeout_s=20)
    assert len(read_log(tmp_path / "batch.mcap").cycles) == 4


def test_the_timer_writes_a_part_batch(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "timer.mcap")
    rec = ThreadedRecorder(log, queue_size=100, batch=1000, flush_s=0.01)
    rec.start()
    for k, out in enumerate(outputs(3)):
        assert write(rec, k, out)
    assert log.wait_cycles(3)  # no batch filled, no finish: the timer woke the writer
    assert rec.wakeups >= 1
    assert rec.finish(timeout_s=20)


def test_drops_are_counted_at_the_bound_and_reported(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "bound.mcap")
    rec = ThreadedRecorder(log, queue_size=8, batch=1, flush_s=None)
    rec.start()
    outs = outputs(14)
    log.gate.clear()  # the disk hangs in the first write
    assert write(rec, 0, outs[0])
    assert log.stalled.wait(20)  # the writer holds record 0; nothing waits
    results = [write(rec, k, outs[k]) for k in range(1, 14)]
    assert results == [True] * 8 + [False] * 5
    assert rec.dropped == 5 and rec.high_water == 8
    log.gate.set()
    assert rec.finish(timeout_s=20)
    data = read_log(tmp_path / "bound.mcap")
    assert list(data.cycles.seq) == list(range(9))
    warnings = [e for e in data.events if e.level is LogLevel.WARNING]
    assert [e.message for e in warnings] == ["recorder dropped 5 records (total 5)"]


def test_a_finished_recorder_has_written_everything(tmp_path: Path) -> None:
    rec = ThreadedRecorder(
        McapLog(tmp_path / "all.mcap", METADATA), queue_size=1000, batch=1000, flush_s=None
    )
    rec.start()
    outs = outputs(50)
    for k, out in enumerate(outs):
        assert write(rec, k, out)
    rec.write_event(LogLevel.INFO, "last words", 50 * PERIOD_NS)
    assert rec.finish(timeout_s=20)
    data = read_log(tmp_path / "all.mcap")
    assert list(data.cycles.seq) == list(range(50))
    assert np.array_equal(data.cycles.q, np.array([o.q for o in outs]))
    assert [e.message for e in data.events] == ["last words"]
    assert rec.write_cycle_of(51, 0.051, outs[0], 0) is False and rec.dropped == 1


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_record_that_does_not_encode_is_dropped_not_the_log(tmp_path: Path, bad) -> None:
    outs = outputs(3)
    outs[1].d_hat[2] = bad
    with ThreadedRecorder(McapLog(tmp_path / "bad.mcap", METADATA)) as rec:
        for k, out in enumerate(outs):
            assert write(rec, k, out)  # taken: the writer thread finds out
    assert rec.failed is None and rec.dropped == 1
    data = read_log(tmp_path / "bad.mcap")
    assert list(data.cycles.seq) == [0, 2]
    errors = [e.message for e in data.events if e.level is LogLevel.ERROR]
    assert len(errors) == 1 and "d_hat[2]" in errors[0]


def test_records_that_came_during_a_stalled_write_are_not_stranded(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "backlog.mcap")
    rec = ThreadedRecorder(log, queue_size=100, batch=2, flush_s=None)  # no timer to rescue
    rec.start()
    outs = outputs(7)
    log.gate.clear()
    assert write(rec, 0, outs[0])  # a part batch: no wake-up yet
    assert write(rec, 1, outs[1])  # a full one: the writer takes 0 and stalls in its write
    assert log.stalled.wait(20)
    for k in range(2, 7):
        assert write(rec, k, outs[k])  # a backlog, which sets the event again
    log.gate.set()
    assert log.wait_cycles(7)  # all of it, without finish()
    assert rec.finish(timeout_s=20)
    assert list(read_log(tmp_path / "backlog.mcap").cycles.seq) == list(range(7))


class Deadline:
    """A timed loop's next deadline for `yield_to`, settable; says when the writer asked."""

    def __init__(self, ns: int) -> None:
        self.ns = ns
        self.asked = threading.Event()

    def __call__(self) -> int:
        ns = self.ns  # read before saying so: the test may move it once asked
        self.asked.set()
        return ns


FAR_NS = 1 << 62  # a deadline no writer comes near


def test_the_writer_starts_no_record_near_the_loops_deadline(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "yield.mcap")
    rec = ThreadedRecorder(log, queue_size=100, batch=2, flush_s=None)
    deadline = Deadline(0)  # passed: the loop is in its cycle
    rec.yield_to(deadline)
    rec.start()
    outs = outputs(4)
    assert write(rec, 0, outs[0]) and write(rec, 1, outs[1])  # a full batch wakes the writer
    assert deadline.asked.wait(20)
    deadline.ns = FAR_NS  # the loop sleeps: its next record stage wakes the writer again
    assert write(rec, 2, outs[2])
    assert log.wait_cycles(3)
    assert rec.yields == 1 and rec.dropped == 0
    assert write(rec, 3, outs[3])
    assert rec.finish(timeout_s=20)
    assert list(read_log(tmp_path / "yield.mcap").cycles.seq) == list(range(4))


def test_a_backlog_of_half_the_queue_is_written_whatever_the_deadline(tmp_path: Path) -> None:
    log = CountingLog(tmp_path / "backlog-yield.mcap")
    rec = ThreadedRecorder(log, queue_size=8, batch=1, flush_s=None)
    rec.yield_to(Deadline(0))  # the deadline never leaves the writer room
    rec.start()
    outs = outputs(6)
    for k in range(4):
        assert write(rec, k, outs[k])
    assert log.wait_cycles(1)  # four waiting, half the queue: written, not dropped
    for k in range(4, 6):
        assert write(rec, k, outs[k])
    assert rec.finish(timeout_s=20)  # finish() writes all, deadline or not
    assert rec.dropped == 0
    assert list(read_log(tmp_path / "backlog-yield.mcap").cycles.seq) == list(range(6))
