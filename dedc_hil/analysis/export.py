"""`dedc-hil export`: a log as CSV files (one per topic) or as a candump log for canplayer.

Both stream (bounded memory) and work on truncated logs and rotated sets. Floats are
written with Python's repr, the shortest text that reads back to the same float64, so a CSV
round-trips the log's values exactly.

CSV files, one per topic, always all four, each with a header row:
  cycle.csv      log_time_ns, seq, t, then <field>_<link> for q dq q_ref dq_ref u_pd u_cons
                 u_outer d_hat u saturated, then late_us, exec_us, missed_<link> (empty where
                 a cycle did not carry them); booleans as 1/0; links count from 1
  sim_truth.csv  log_time_ns, seq (empty if absent), t, <field>_<link> for q dq i d_in d_out
  events.csv     log_time_ns, level, name, file, line, message
  can.csv        log_time_ns, t, id (hex), ext, dlc, data (hex), dir, error, bus (the
                 channel in the log of a daemon with several buses, else empty); t is the
                 wall clock: the kernel's stamp of a received frame, the send time of a sent
                 one (0 in logs before 2026-12-24, whose sent frames carried none)

candump: `(SECONDS.MICROS) IFACE ID#DATA` per frame as can-utils' `candump -l` writes it
(3 hex digits for 11-bit ids, 8 for 29-bit, `ID##F` + data for CAN FD frames longer than 8
bytes, error frames with CAN_ERR_FLAG in the id), so `canplayer -I FILE` puts a run back on a
bus. The time is the frame's t; in a log whose sent frames carry none (before 2026-12-24),
every frame takes its log time instead, so that the file keeps one clock (mixed, canplayer
would wait decades between a sent and a received frame).
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from dedc_hil.recorder import schemas
from dedc_hil.recorder.reader import (
    CanFrame,
    Cycles,
    FileStatus,
    LogEvent,
    LogScan,
    PathSpec,
    Truth,
)
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH
from dedc_hil.recorder.truth_merge import TruthMerge

CSV_NAMES = {
    CYCLE.topic: "cycle.csv",
    TRUTH.topic: "sim_truth.csv",
    EVENTS.topic: "events.csv",
    CAN.topic: "can.csv",
}
CAN_ERR_FLAG = 0x20000000  # linux/can.h: the id of an error frame carries this bit
BATCH_ROWS = 16384
_CYCLE_LINK_FIELDS = (*schemas.CYCLE_LINK_FLOAT_FIELDS, *schemas.CYCLE_LINK_BOOL_FIELDS)


@dataclass
class ExportResult:
    outputs: dict[str, Path]  # topic -> file written
    rows: dict[str, int]  # topic -> rows (or frames) written
    files: list[FileStatus]

    @property
    def truncated(self) -> bool:
        return any(not f.complete for f in self.files)


# -- formatting (pure) --------------------------------------------------------------------------


def _float_texts(column: np.ndarray) -> list[str]:
    """repr of each value (shortest round-trip text); NaN (absent) becomes an empty cell."""
    return ["" if x != x else repr(x) for x in column.tolist()]


def _bool_texts(column: np.ndarray) -> list[str]:
    return ["1" if x else "0" for x in column.tolist()]


def cycle_header(n_links: int) -> list[str]:
    head = ["log_time_ns", "seq", "t"]
    head += [f"{name}_{j + 1}" for name in _CYCLE_LINK_FIELDS for j in range(n_links)]
    head += ["late_us", "exec_us"] + [f"missed_{j + 1}" for j in range(n_links)]
    return head


def cycle_rows(c: Cycles) -> list[str]:
    """CSV lines (without newline) of a batch, in `cycle_header` column order."""
    n = len(c)
    columns: list[list[str]] = [
        [str(x) for x in c.log_time_ns.tolist()],
        [str(x) for x in c.seq.tolist()],
        _float_texts(c.t),
    ]
    for name in schemas.CYCLE_LINK_FLOAT_FIELDS:
        a = getattr(c, name)
        columns += [_float_texts(a[:, j]) for j in range(c.n_links)]
    columns += [_bool_texts(c.saturated[:, j]) for j in range(c.n_links)]
    for name in schemas.CYCLE_OPTIONAL_SCALAR_FIELDS:
        a = getattr(c, name)
        columns.append([""] * n if a is None else _float_texts(a))
    if c.missed is None:
        columns += [[""] * n] * c.n_links
    else:
        columns += [_bool_texts(c.missed[:, j]) for j in range(c.n_links)]
    return [",".join(row) for row in zip(*columns, strict=True)]


def truth_header(n_links: int) -> list[str]:
    head = ["log_time_ns", "seq", "t"]
    return head + [
        f"{name}_{j + 1}" for name in schemas.TRUTH_LINK_FLOAT_FIELDS for j in range(n_links)
    ]


def truth_rows(tr: Truth) -> list[str]:
    n = len(tr)
    seq = [""] * n if tr.seq is None else [("" if s < 0 else str(s)) for s in tr.seq.tolist()]
    columns = [[str(x) for x in tr.log_time_ns.tolist()], seq, _float_texts(tr.t)]
    for name in schemas.TRUTH_LINK_FLOAT_FIELDS:
        a = getattr(tr, name)
        columns += [_float_texts(a[:, j]) for j in range(tr.n_links)]
    return [",".join(row) for row in zip(*columns, strict=True)]


EVENT_HEADER = ["log_time_ns", "level", "name", "file", "line", "message"]
CAN_HEADER = ["log_time_ns", "t", "id", "ext", "dlc", "data", "dir", "error", "bus"]


def event_row(e: LogEvent) -> list[Any]:
    return [e.log_time_ns, e.level.name, e.name, e.file, e.line, e.message]


def can_row(f: CanFrame) -> list[Any]:
    width = 8 if f.ext else 3
    return [
        f.log_time_ns,
        repr(f.t_s),
        f"{f.can_id:0{width}X}",
        int(f.ext),
        f.dlc,
        f.data.hex().upper(),
        f.direction,
        int(f.error),
        f.bus or "",
    ]


def candump_line(f: CanFrame, interface: str, log_time: bool = False) -> str:
    """One frame in `candump -l` format: `(1700000000.123456) vcan0 123#DEADBEEF`; the
    frame's own bus where the log names it (several buses), else ``interface``; at its t,
    or with ``log_time`` (or no t) at its log time."""
    if f.t_s > 0 and not log_time:
        sec, usec = divmod(round(f.t_s * 1e6), 1_000_000)
    else:
        sec, usec = divmod(f.log_time_ns // 1000, 1_000_000)
    data = f.data.hex().upper()
    if f.error:
        frame = f"{CAN_ERR_FLAG | (f.can_id & 0x1FFFFFFF):08X}#{data}"
    else:
        can_id = f"{f.can_id:08X}" if f.ext else f"{f.can_id:03X}"
        # CAN FD: '##' and a flags nibble (0: no BRS/ESI, which the log does not record).
        frame = f"{can_id}##0{data}" if f.dlc > 8 else f"{can_id}#{data}"
    return f"({sec:010d}.{usec:06d}) {f.bus or interface} {frame}"


# -- the shell --------------------------------------------------------------------------------


class _SeriesCsv:
    """A CSV file whose header waits for the first batch (it needs the number of links)."""

    def __init__(self, path: Path, header: Any, rows: Any) -> None:
        self.path = path
        self._header = header
        self._rows = rows
        self._file: IO[str] = open(path, "w", newline="")
        self.count = 0
        self.n_links: int | None = None
        self._started = False

    def add(self, part: Any) -> None:
        if len(part) == 0:
            return
        if not self._started:
            self.n_links = part.n_links
            self._file.write(",".join(self._header(part.n_links)) + "\n")
            self._started = True
        lines = self._rows(part)
        self._file.write("\n".join(lines) + "\n")
        self.count += len(lines)

    def close(self) -> None:
        if not self._started:  # no messages: the header of a log with no links
            self._file.write(",".join(self._header(0)) + "\n")
        self._file.close()


def export_csv(
    paths: PathSpec, out_dir: str | Path, truth_paths: list[PathSpec] | None = None
) -> ExportResult:
    """One CSV per topic; with `truth_paths` (one emulator's truth log per bus) sim_truth.csv
    is theirs merged by link (`TruthMerge`) instead of the log's own /sim/truth."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scan = LogScan(paths, batch=BATCH_ROWS)
    cycles = _SeriesCsv(out / CSV_NAMES[CYCLE.topic], cycle_header, cycle_rows)
    truth = _SeriesCsv(out / CSV_NAMES[TRUTH.topic], truth_header, truth_rows)
    rows = {topic: 0 for topic in CSV_NAMES}
    with (
        open(out / CSV_NAMES[EVENTS.topic], "w", newline="") as ev_file,
        open(out / CSV_NAMES[CAN.topic], "w", newline="") as can_file,
    ):
        try:
            ev_csv, can_csv = csv.writer(ev_file), csv.writer(can_file)
            ev_csv.writerow(EVENT_HEADER)
            can_csv.writerow(CAN_HEADER)
            topics = set(CSV_NAMES) - ({TRUTH.topic} if truth_paths else set())
            for topic, part in scan.parts(topics):
                if topic == CYCLE.topic:
                    cycles.add(part)
                elif topic == TRUTH.topic:
                    truth.add(part)
                elif topic == EVENTS.topic:
                    ev_csv.writerows(event_row(e) for e in part)
                    rows[topic] += len(part)
                elif topic == CAN.topic:
                    can_csv.writerows(can_row(f) for f in part)
                    rows[topic] += len(part)
            for part in TruthMerge(truth_paths, n_links=cycles.n_links) if truth_paths else ():
                truth.add(part)
        finally:
            cycles.close()
            truth.close()
    rows[CYCLE.topic], rows[TRUTH.topic] = cycles.count, truth.count
    outputs = {topic: out / name for topic, name in CSV_NAMES.items()}
    return ExportResult(outputs=outputs, rows=rows, files=scan.files)


def export_candump(
    paths: PathSpec,
    out_file: str | Path,
    *,
    interface: str = "vcan0",
    directions: Iterable[str] = schemas.CAN_DIRECTIONS,
) -> ExportResult:
    wanted = frozenset(directions)
    # one clock for the file: the frames' own, unless one lacks it (a log of before
    # 2026-12-24, whose sent frames carried none); a first pass over /can decides
    untimed = any(
        fr.t_s <= 0
        for _, part in LogScan(paths).parts({CAN.topic})
        for fr in part
        if fr.direction in wanted
    )
    scan = LogScan(paths)
    n = 0
    with open(out_file, "w") as f:
        for _, part in scan.parts({CAN.topic}):
            lines = [
                candump_line(fr, interface, log_time=untimed)
                for fr in part
                if fr.direction in wanted
            ]
            if lines:
                f.write("\n".join(lines) + "\n")
                n += len(lines)
    return ExportResult(outputs={CAN.topic: Path(out_file)}, rows={CAN.topic: n}, files=scan.files)
