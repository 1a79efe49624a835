#!/usr/bin/env python3
"""Benchmark 2: the recorder. 1 kHz /cycle records fed AT THE REAL RATE (rt.CycleClock
deadlines, as the daemon's realtime loop puts them) into the daemon's `ThreadedRecorder` with
the daemon's record settings (queue 8192, 0.5 s chunks, 768 KiB, zstd), for ``--seconds``.

- writer thread: CPU time (`time.thread_time_ns` inside the thread) and wall time of every
  `McapLog.write_message` call, plus the final `finish()`, divided by the records written;
- disk: file size / records;
- control thread: the time of each `write_cycle_of` (the hand-off of the numbers: one deque
  append; the writer thread encodes), the high water mark (most records waiting right after a
  hand-off) and drops: it never blocks, by construction.

Records are those of a `simulate` run of hil_fig9c (full-precision floats), with realtime's
`late_us` / `exec_us` fields, so sizes and compression are those of a real realtime log.

Reference, same run: the same payloads written with `mcap.writer.Writer` directly (zstd, same
chunk size, synchronous, one thread) - what a user would do with the mcap library alone.

    .venv/bin/python tools/bench/recorder.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.writer import CompressionType, Writer
from stats import Section, Spread, ratio_text, verdict

from dedc_hil import simulate
from dedc_hil.config import load_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.recorder import schemas
from dedc_hil.recorder.encoding import encode_cycle_of
from dedc_hil.recorder.writer import McapLog, ThreadedRecorder
from dedc_hil.runtime import rt
from dedc_hil.runtime.daemon_config import RecordCfg

ROOT = Path(__file__).resolve().parents[2]
HIL_FIG9C = ROOT / "config" / "scenarios" / "hil_fig9c.yaml"
RECORD = RecordCfg()  # the daemon's defaults: what `dedc-hil run` records with
TARGET_HANDOFF_US = 5.0  # issue 14: recording costs the control thread at most 5 µs a cycle


class _Numbers(NamedTuple):
    """What the daemon hands over per cycle: seq, t, the CycleOutput's arrays, late/exec."""

    seq: int
    t_s: float
    links: ctl.CycleOutput  # the /cycle link fields as (N,) arrays
    late_us: float
    exec_us: float


def _records(n: int) -> list[_Numbers]:
    """n distinct /cycle records of a real run (the 5 s trace repeated, seq and t advancing)."""
    scenario = load_scenario(HIL_FIG9C)
    trace = simulate.run(scenario, keep_trace=True)
    c = trace.cycle
    m = len(trace.t)
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        j = k % m
        links = ctl.CycleOutput(
            **{name: c[name][j].copy() for name in simulate.FIELDS}, target_torque=None
        )
        late_us, exec_us = float(rng.gamma(2.0, 30.0)), float(rng.gamma(4.0, 25.0))
        out.append(_Numbers(k, k * scenario.period_s, links, late_us, exec_us))
    return out


def _payload(r: _Numbers) -> bytes:
    return encode_cycle_of(r.seq, r.t_s, r.links, late_us=r.late_us, exec_us=r.exec_us)


class _TimedRecorder(ThreadedRecorder):
    """ThreadedRecorder whose writer thread reports its whole CPU time (encode + write)."""

    thread_cpu_ns = 0

    def _run(self):
        c0 = time.thread_time_ns()
        try:
            super()._run()
        finally:
            self.thread_cpu_ns = time.thread_time_ns() - c0


class _TimedLog(McapLog):
    """McapLog that adds up the writer thread's CPU and wall time spent in it."""

    cpu_ns = 0
    wall_ns = 0
    calls = 0

    def write_message(self, spec, data, log_time_ns):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        super().write_message(spec, data, log_time_ns)
        self.cpu_ns += time.thread_time_ns() - c0
        self.wall_ns += time.perf_counter_ns() - w0
        self.calls += 1

    def finish(self):
        c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
        super().finish()
        self.cpu_ns += time.thread_time_ns() - c0
        self.wall_ns += time.perf_counter_ns() - w0


def _metadata() -> dict[str, str]:
    return {"version": "bench", "config": "", "scenario": "hil_fig9c", "mode": "realtime"}


def run_threaded(records: list[dict], n_cycles: int, path: Path, period_ns: int) -> dict:
    log = _TimedLog(
        path,
        _metadata(),
        chunk_size=RECORD.chunk_kib * 1024,
        chunk_span_s=RECORD.chunk_span_s,
    )
    recorder = _TimedRecorder(log, RECORD.queue_size)
    recorder.start()
    clock = rt.CycleClock(period_ns)
    put_us = np.zeros(n_cycles)
    late_ns = np.zeros(n_cycles)
    now = time.perf_counter_ns
    for k in range(n_cycles):
        tick = clock.wait_next()
        late_ns[k] = tick.late_ns
        t0 = now()
        r = records[k % len(records)]
        recorder.write_cycle_of(
            tick.seq, r.t_s, r.links, tick.seq * period_ns, late_us=r.late_us, exec_us=r.exec_us
        )
        put_us[k] = (now() - t0) / 1000.0
    recorder.finish(timeout_s=60.0)
    written = log.message_counts[schemas.CYCLE.topic]
    size = path.stat().st_size
    return {
        "cycles_fed": n_cycles,
        "written": written,
        "dropped": recorder.dropped,
        "high_water": recorder.high_water,
        "queue_size": recorder.queue_size,
        "writer_cpu_us_per_cycle": log.cpu_ns / 1000.0 / max(1, written),
        "writer_wall_us_per_cycle": log.wall_ns / 1000.0 / max(1, written),
        "writer_thread_cpu_us_per_cycle": recorder.thread_cpu_ns / 1000.0 / max(1, written),
        "writer_wakeups_per_s": recorder.wakeups / (n_cycles * period_ns / 1e9),
        "bytes_per_cycle": size / max(1, written),
        "file_bytes": size,
        "put_us": Spread.of(put_us),
        "overruns": clock.overruns,
    }


def run_plain_mcap(records: list[dict], n_cycles: int, path: Path) -> dict:
    """Reference: mcap's Writer, same payloads and chunking, synchronous, back to back."""
    payloads = [_payload(r) for r in records]
    cpu0, wall0 = time.thread_time_ns(), time.perf_counter_ns()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=RECORD.chunk_kib * 1024, compression=CompressionType.ZSTD)
        w.start(profile="", library="bench")
        sid = w.register_schema(
            name=schemas.CYCLE.schema_name,
            encoding=schemas.SCHEMA_ENCODING,
            data=schemas.CYCLE.schema_bytes,
        )
        cid = w.register_channel(
            topic=schemas.CYCLE.topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=sid
        )
        for k in range(n_cycles):
            t = k * 1_000_000
            w.add_message(cid, log_time=t, data=payloads[k % len(payloads)], publish_time=t)
        w.finish()
    cpu_ns, wall_ns = time.thread_time_ns() - cpu0, time.perf_counter_ns() - wall0
    return {
        "cpu_us_per_cycle": cpu_ns / 1000.0 / n_cycles,
        "wall_us_per_cycle": wall_ns / 1000.0 / n_cycles,
        "bytes_per_cycle": path.stat().st_size / n_cycles,
    }


def run_mcaplog_back_to_back(records: list[dict], n_cycles: int, path: Path) -> float:
    """Our McapLog, synchronous and back to back: separates its own cost from the cost of
    waking a thread once per record (cold caches) in the threaded, paced run."""
    payloads = [_payload(r) for r in records]
    log = McapLog(
        path, _metadata(), chunk_size=RECORD.chunk_kib * 1024, chunk_span_s=RECORD.chunk_span_s
    )
    cpu0 = time.thread_time_ns()
    log.start()
    for k in range(n_cycles):
        log.write_message(schemas.CYCLE, payloads[k % len(payloads)], k * 1_000_000)
    log.finish()
    return (time.thread_time_ns() - cpu0) / 1000.0 / n_cycles


def bench_recorder(seconds: float = 60.0) -> Section:
    s = Section("2", "Recorder (1 kHz /cycle records, 3 links)")
    period_ns = 1_000_000
    n_cycles = max(10, int(round(seconds * 1e9 / period_ns)))
    records = _records(min(n_cycles, 10_000))
    with tempfile.TemporaryDirectory(prefix="dedc-bench-rec-") as tmp:
        r = run_threaded(records, n_cycles, Path(tmp) / "threaded.mcap", period_ns)
        ref = run_plain_mcap(records, n_cycles, Path(tmp) / "plain.mcap")
        ref["mcaplog_b2b_cpu_us_per_cycle"] = run_mcaplog_back_to_back(
            records, n_cycles, Path(tmp) / "mcaplog.mcap"
        )
    s.add(
        "writer thread, per cycle",
        f"{r['writer_cpu_us_per_cycle']:.1f} µs CPU ({r['writer_wall_us_per_cycle']:.1f} µs wall)",
        f"mcap Writer alone, back to back: {ref['cpu_us_per_cycle']:.1f} µs CPU "
        f"(our McapLog back to back: {ref['mcaplog_b2b_cpu_us_per_cycle']:.1f} µs)",
        ratio_text(r["writer_cpu_us_per_cycle"], ref["cpu_us_per_cycle"]),
        "",
        "",
    )
    s.add(
        "on disk, per cycle",
        f"{r['bytes_per_cycle']:.0f} B ({r['file_bytes'] / 1e6:.1f} MB for {r['written']} cycles)",
        f"mcap Writer alone: {ref['bytes_per_cycle']:.0f} B",
        ratio_text(r["bytes_per_cycle"], ref["bytes_per_cycle"]),
        "",
        "",
    )
    s.add(
        "writer thread, whole (encode + write + waits' bookkeeping), per cycle",
        f"{r['writer_thread_cpu_us_per_cycle']:.1f} µs CPU; woke "
        f"{r['writer_wakeups_per_s']:.1f} times a second",
        f"per record at 1 kHz: {1000.0:.0f} wake-ups a second",
        "",
        "wakes on a batch or a timer, not per record (<= 1 per 4 records)",
        verdict(r["writer_wakeups_per_s"] <= 1e9 / period_ns / 4),
    )
    s.add(
        "control thread: write_cycle_of (the hand-off: one deque append)",
        r["put_us"].text("µs"),
        "",
        "",
        f"median ≤ {TARGET_HANDOFF_US:g} µs, never waits on the writer",
        verdict(r["dropped"] == 0 and r["put_us"].median <= TARGET_HANDOFF_US),
    )
    s.add(
        f"queue high-water mark over {seconds:g} s",
        f"{r['high_water']} of {r['queue_size']} records; dropped {r['dropped']}",
        "",
        f"{r['high_water'] / r['queue_size']:.1%} of the queue",
        "no drops",
        verdict(r["dropped"] == 0),
    )
    s.notes.append(
        f"{n_cycles} records fed at the real rate (1 kHz on rt.CycleClock deadlines; "
        f"{r['overruns']} cycles skipped by the clock), daemon record settings: queue "
        f"{RECORD.queue_size}, chunks of {RECORD.chunk_span_s} s / {RECORD.chunk_kib} KiB, zstd."
    )
    s.notes.append(
        "Writer time = CPU (and wall) time of the writer thread inside McapLog.write_message and "
        "finish (chunk building, zstd, file writes), per record written; 'whole' adds the JSON "
        "encoding, which the writer thread does since issue 14 (the control thread hands over "
        "the numbers: benchmark 1's record stage)."
    )
    s.data = {
        **{k: v for k, v in r.items() if k != "put_us"},
        "put_us": r["put_us"].as_dict(),
        "reference": ref,
    }
    return s


def main(argv=None) -> int:
    from stats import markdown

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args(argv)
    print(markdown([bench_recorder(args.seconds)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
