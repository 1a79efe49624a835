"""Read dedc-hil MCAP logs into numpy arrays, fast, including logs cut off by a crash.

The public API (also importable from `dedc_hil.recorder`): `read_log` loads everything;
`iter_cycles` yields `/cycle` in fixed-size batches in bounded memory; `LogScan` is the
single pass both are built on, for callers (inspect, export) that want several topics at
once without holding them. The reader is in parts, each one job:

- `paths`: which files a log is (a file, a glob, a list, a rotated set);
- `mcap_walk`: MCAP records walked front to back, chunk by chunk, whatever the file's end;
- `wire`: the field layout of /cycle and /sim/truth and the plain JSON-objects path;
- `json_columns`: payloads to numbers without building JSON objects (the fast path);
- `columns`: the result types (`Cycles`, `Truth`, `LogEvent`, `CanFrame`, `LogData`);
- `scan`: `LogScan`, batching and (with `workers=N`) decoding in N processes;
- `truth_merge`: `TruthMerge`, the /sim/truth of several logs (one per bus) merged by link.

Speed (one hour at 1 kHz is 3.6 M cycles) is measured by `tools/bench/inspect_log.py`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from dedc_hil.recorder.columns import CanFrame, Cycles, LogData, LogEvent, Truth
from dedc_hil.recorder.mcap_walk import FileStatus, LogSetError, SchemaInfo
from dedc_hil.recorder.paths import PathSpec, resolve_paths
from dedc_hil.recorder.scan import ALL_TOPICS, DEFAULT_BATCH, LogScan
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH
from dedc_hil.recorder.truth_merge import TruthMerge, TruthMergeError

__all__ = [
    "ALL_TOPICS",
    "DEFAULT_BATCH",
    "CanFrame",
    "Cycles",
    "FileStatus",
    "LogData",
    "LogEvent",
    "LogScan",
    "LogSetError",
    "PathSpec",
    "SchemaInfo",
    "Truth",
    "TruthMerge",
    "TruthMergeError",
    "iter_can",
    "iter_cycles",
    "iter_truth",
    "read_can",
    "read_events",
    "read_log",
    "read_metadata",
    "read_truth",
    "resolve_paths",
]


def read_log(paths: PathSpec, *, batch: int = DEFAULT_BATCH) -> LogData:
    """Everything in a log (or rotated set) in one pass; never raises for a truncated file."""
    scan = LogScan(paths, batch=batch)
    parts: dict[str, list[Any]] = {topic: [] for topic in ALL_TOPICS}
    for topic, part in scan.parts(ALL_TOPICS):
        parts[topic].append(part)
    return LogData(
        metadata=scan.metadata,
        cycles=Cycles.concatenate(parts[CYCLE.topic]),
        truth=Truth.concatenate(parts[TRUTH.topic]),
        events=[e for part in parts[EVENTS.topic] for e in part],
        can=[f for part in parts[CAN.topic] for f in part],
        files=scan.files,
    )


def iter_cycles(
    paths: PathSpec,
    *,
    batch: int = DEFAULT_BATCH,
    status: list[FileStatus] | None = None,
    fields: Iterable[str] | None = None,
) -> Iterator[Cycles]:
    """/cycle in batches of `batch` rows (the last may be shorter), in bounded memory.

    Pass a list as `status` to get one FileStatus per file once iteration ends. With
    `fields` (names of /cycle fields) only those columns are decoded; the others are None.
    """
    scan = LogScan(paths, batch=batch)
    try:
        for _, part in scan.parts({CYCLE.topic}, cycle_fields=fields):
            yield part
    finally:
        if status is not None:
            status.extend(scan.files)


def iter_truth(
    paths: PathSpec, *, batch: int = DEFAULT_BATCH, fields: Iterable[str] | None = None
) -> Iterator[Truth]:
    """/sim/truth in batches, like `iter_cycles`."""
    for _, part in LogScan(paths, batch=batch).parts({TRUTH.topic}, truth_fields=fields):
        yield part


def iter_can(paths: PathSpec) -> Iterator[CanFrame]:
    """/can frames in log order, one at a time (a run can hold tens of millions)."""
    for _, part in LogScan(paths).parts({CAN.topic}):
        yield from part


def read_truth(paths: PathSpec, *more: PathSpec, n_links: int | None = None) -> Truth:
    """/sim/truth of a log; with `more` logs (one per bus), all of them merged by link."""
    if not more:
        return Truth.concatenate(list(iter_truth(paths)))
    return Truth.concatenate(list(TruthMerge([paths, *more], n_links=n_links)))


def read_events(paths: PathSpec) -> list[LogEvent]:
    return [e for _, part in LogScan(paths).parts({EVENTS.topic}) for e in part]


def read_can(paths: PathSpec) -> list[CanFrame]:
    return list(iter_can(paths))


def read_metadata(paths: PathSpec) -> dict[str, str]:
    """The `dedc_hil` metadata record of the first file that has one."""
    scan = LogScan(resolve_paths(paths)[:1])
    # The record precedes the first chunk, so the first message means it is known.
    for _ in scan.runs(ALL_TOPICS):
        break
    return scan.metadata
