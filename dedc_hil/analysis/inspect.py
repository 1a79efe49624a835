"""`dedc-hil inspect`: the figures of a log, as a table for people and JSON for scripts.

One streaming pass (`recorder.reader.LogScan`) decodes only the /cycle columns the figures
need and folds each batch into running sums (`CycleStats`, `TruthStats`; the control figures
are `metrics.ControlMetrics`), so memory does not grow with the length of the log; /can is
counted, never decoded. The report is a plain dict whose shape is documented in `REPORT_DOC`
and versioned by its "format" key; scripts may rely on it, the table
(`inspect_table.format_table`) is for reading.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from dedc_hil.analysis.metrics import ControlMetrics, Running
from dedc_hil.config import ConfigError, Scenario, from_mapping, parse_yaml
from dedc_hil.recorder.reader import (
    Cycles,
    FileStatus,
    LogEvent,
    LogScan,
    PathSpec,
    Truth,
)
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS, TRUTH, LogLevel
from dedc_hil.recorder.truth_merge import TruthMerge

REPORT_FORMAT = "dedc-hil.inspect/1"
INSPECT_CYCLE_FIELDS = (
    "seq",
    "t",
    "q",
    "q_ref",
    "d_hat",
    "u",
    "saturated",
    "late_us",
    "exec_us",
    "missed",
)
INSPECT_TRUTH_FIELDS = ("t", "q", "i", "d_in", "d_out")
BATCH_ROWS = 16384  # bounded memory: a few MB of columns at a time
MAX_LISTED_GAPS = 20
MAX_LISTED_EVENTS = 100
# Lateness percentiles come from a log-spaced histogram: 0.1 % wide bins from 1 ns to 1000 s.
_HIST_MIN_US = 1e-3
_HIST_RATIO = 1.001
_HIST_BINS = int(math.ceil(math.log(1e9 / _HIST_MIN_US) / math.log(_HIST_RATIO))) + 2

REPORT_DOC = """\
`dedc-hil inspect LOG --json` prints one JSON object (format "dedc-hil.inspect/1"):

format           "dedc-hil.inspect/1"; a new key may be added, a changed meaning bumps /1
paths            [str]  the files read, in order (a rotated set has several)
files            [{path, complete, size_bytes, good_bytes, chunks, error}]  complete = footer
                 read; good_bytes = end of the last whole record used; error = why reading
                 stopped early (null when complete)
truncated        bool   some file ended before its footer (crash, or still being written)
metadata         {version, scenario, mode}  from the `dedc_hil` record (null if absent)
topics           {topic: messages}  every topic in the files, decoded or not
cycles           {count, recovered, first_seq, last_seq, t_first_s, t_last_s, duration_s,
                 n_links}  recovered = count (what a truncated file gave up); null fields
                 when count is 0; duration_s = t_last_s - t_first_s + period_s
rate             {period_s, nominal_hz, measured_hz, log_time}  measured from log times of
                 the first and last cycle; log_time "wall" (realtime: CLOCK_REALTIME at
                 SYNC) or "nominal" (seq * period: lockstep, simulate)
timing           null unless cycles carry late_us/exec_us (realtime), else
                 {late_us: {count, p50, p99, max, mean}, exec_us: {...},
                 overruns: {events, skipped_cycles, exec_over_period}}  p50/p99 to 0.1 %;
                 events = /events warnings that start with "overrun"; skipped_cycles =
                 cycles missing from seq; exec_over_period = cycles whose exec_us > period
seq_gaps         {count, missing_cycles, backwards, first: [{after_seq, next_seq}]}
                 (first: at most 20)
missed_tpdo      {cycles, per_link: [int]}  cycles where some drive's TPDO was held
events           {count, by_level: {LEVEL: n}, faults: int, listed: [{t_s, level, name,
                 message}], more: int}  listed = WARNING and above, at most 100 (more:
                 how many were left out); t_s = log time after the first cycle's
control          null when there are no cycles, else
                 {after_s, per_link: [{link, tracking_max_rad, tracking_rms_rad,
                 tracking_after_max_rad, tracking_after_rms_rad, d_hat_final_A, u_max_A,
                 saturated_cycles, saturated_s, saturated_fraction}],
                 pairs: [{links: [i, j], max_rad, rms_rad, final_rad}],
                 disagreement_max_rad, disagreement_final_rad, disagreement_after_max_rad}
                 tracking error = q_ref - q (measured); *_after_* over cycles with t >= after_s
                 (null if none); disagreement of a pair = |q_i - q_j|; links count from 1;
                 disagreement_after_max_rad: the largest over t >= after_s (null if none)
truth            null without /sim/truth, else {count, t_first_s, t_last_s, n_links,
                 q_final_rad: [..], i_max_A: [..], d_in_max_Nm: [..], d_out_max_rad: [..],
                 sources, unmatched}  sources: null for the log's own /sim/truth; with
                 --truth logs (merged by link, recorder/truth_merge.py) [{path, links,
                 links_from, samples, complete}] (links from 1; links_from "metadata" or
                 "order"); unmatched = samples not in every truth log (null: not merged)
"""


# -- the scenario a log was run with ------------------------------------------------------------


def logged_scenario(metadata: dict[str, str], where: str = "log") -> Scenario:
    """The scenario in the log's `dedc_hil` metadata record (the YAML text as run)."""
    text = metadata.get("config")
    if not text:
        raise ConfigError(f"{where}: no `dedc_hil` metadata record with the config")
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: metadata config is not valid YAML: {exc}") from None
    try:
        return from_mapping(Scenario, data)
    except ConfigError as exc:
        raise ConfigError(f"{where}: metadata config: {exc}") from None


def settle_time_s(scenario: Scenario) -> float:
    """Default start of the "after" window: when the reference stops moving (or 0)."""
    traj = scenario.trajectory
    if traj.kind == "min_jerk":
        return traj.t1_s
    if traj.kind == "step":
        return traj.t0_s
    return 0.0


# -- running statistics (pure: fold batches in, read a dict out) -------------------------------


class LogHistogram:
    """Counts of positive values in 0.1 %-wide log bins; percentiles to that precision."""

    def __init__(self) -> None:
        self.counts = np.zeros(_HIST_BINS, dtype=np.int64)
        self.n = 0
        self.total = 0.0
        self.max = -math.inf

    def add(self, x: np.ndarray) -> None:
        x = x[np.isfinite(x)]
        if x.size == 0:
            return
        self.n += x.size
        self.total += float(x.sum())
        self.max = max(self.max, float(x.max()))
        with np.errstate(divide="ignore", invalid="ignore"):
            index = np.floor(np.log(x / _HIST_MIN_US) / math.log(_HIST_RATIO)) + 1
        index = np.clip(np.nan_to_num(index, nan=0.0, neginf=0.0), 0, _HIST_BINS - 1)
        self.counts += np.bincount(index.astype(np.int64), minlength=_HIST_BINS)

    def percentile(self, p: float) -> float | None:
        """The value below which `p` % of the samples lie (nearest rank, bin centre)."""
        if self.n == 0:
            return None
        rank = max(1, math.ceil(p / 100.0 * self.n))
        b = int(np.searchsorted(np.cumsum(self.counts), rank))
        if b == 0:
            return 0.0  # at or below 1 ns (lateness is never negative in practice)
        centre = _HIST_MIN_US * _HIST_RATIO ** (b - 0.5)
        return min(centre, self.max)

    def summary(self) -> dict[str, Any]:
        return {
            "count": self.n,
            "p50": self.percentile(50.0),
            "p99": self.percentile(99.0),
            "max": None if self.n == 0 else self.max,
            "mean": None if self.n == 0 else self.total / self.n,
        }


@dataclass
class CycleStats:
    """Everything `inspect` says about /cycle, folded in batch by batch."""

    after_s: float
    period_s: float | None
    count: int = 0
    n_links: int | None = None
    first_seq: int | None = None
    last_seq: int | None = None
    t_first_s: float | None = None
    t_last_s: float | None = None
    log_time_first_ns: int | None = None
    log_time_last_ns: int | None = None
    gaps: int = 0
    missing: int = 0
    backwards: int = 0
    gap_list: list[dict[str, int]] = field(default_factory=list)
    control: ControlMetrics = field(init=False)
    missed: np.ndarray | None = None
    missed_cycles: int = 0
    late: LogHistogram = field(default_factory=LogHistogram)
    exec_: LogHistogram = field(default_factory=LogHistogram)
    exec_over_period: int = 0
    has_timing: bool = False

    def __post_init__(self) -> None:
        self.control = ControlMetrics(after_s=self.after_s, period_s=self.period_s)

    def add(self, c: Cycles) -> None:
        n = len(c)
        if n == 0:
            return
        self.control.add(c)  # checks the link count stays the same
        if self.n_links is None:
            self.n_links = c.n_links
            self.missed = np.zeros(c.n_links, dtype=np.int64)
        self._add_sequence(c)
        if c.missed is not None:
            self.missed += c.missed.sum(axis=0)
            self.missed_cycles += int(c.missed.any(axis=1).sum())
        for hist, values in ((self.late, c.late_us), (self.exec_, c.exec_us)):
            if values is not None:
                self.has_timing = True
                hist.add(values)
        if c.exec_us is not None and self.period_s is not None:
            self.exec_over_period += int((c.exec_us > self.period_s * 1e6).sum())
        self.count += n

    def _add_sequence(self, c: Cycles) -> None:
        seq = c.seq
        if self.first_seq is None:
            self.first_seq = int(seq[0])
            self.t_first_s = float(c.t[0])
            self.log_time_first_ns = int(c.log_time_ns[0])
            before, after = seq[:-1], seq[1:]
        else:  # the step from the previous batch's last cycle counts too
            before, after = np.concatenate(([self.last_seq], seq[:-1])), seq
        steps = after - before
        jumps = np.flatnonzero(steps > 1)
        self.gaps += jumps.size
        self.missing += int((steps[jumps] - 1).sum())
        self.backwards += int((steps <= 0).sum())
        for k in jumps[: max(0, MAX_LISTED_GAPS - len(self.gap_list))].tolist():
            self.gap_list.append({"after_seq": int(before[k]), "next_seq": int(after[k])})
        self.last_seq = int(seq[-1])
        self.t_last_s = float(c.t[-1])
        self.log_time_last_ns = int(c.log_time_ns[-1])

    # -- the report sections --

    def cycles_section(self) -> dict[str, Any]:
        duration = None
        if self.count:
            duration = self.t_last_s - self.t_first_s + (self.period_s or 0.0)
        return {
            "count": self.count,
            "recovered": self.count,
            "first_seq": self.first_seq,
            "last_seq": self.last_seq,
            "t_first_s": self.t_first_s,
            "t_last_s": self.t_last_s,
            "duration_s": duration,
            "n_links": self.n_links,
        }

    def measured_hz(self) -> float | None:
        if self.count < 2:
            return None
        span_ns = self.log_time_last_ns - self.log_time_first_ns
        return None if span_ns <= 0 else (self.count - 1) * 1e9 / span_ns

    def control_section(self) -> dict[str, Any] | None:
        if not self.count:
            return None
        n = self.n_links
        period = self.period_s
        m = self.control
        track_max, track_rms = m.tracking.max_list(n), m.tracking.rms_list(n)
        after_max = m.tracking_after.max_list(n)
        after_rms = m.tracking_after.rms_list(n)
        u_max = m.u.max_list(n)
        per_link = []
        for j in range(n):
            sat = int(m.saturated[j])
            per_link.append(
                {
                    "link": j + 1,
                    "tracking_max_rad": track_max[j],
                    "tracking_rms_rad": track_rms[j],
                    "tracking_after_max_rad": after_max[j],
                    "tracking_after_rms_rad": after_rms[j],
                    "d_hat_final_A": float(m.d_hat_final[j]),
                    "u_max_A": u_max[j],
                    "saturated_cycles": sat,
                    "saturated_s": None if period is None else sat * period,
                    "saturated_fraction": sat / self.count,
                }
            )
        pairs = []
        d = m.disagreement
        if d.max_abs is not None:
            rms = d.rms
            for k, (i, j) in enumerate(d.pairs.tolist()):
                pairs.append(
                    {
                        "links": [i + 1, j + 1],
                        "max_rad": float(d.max_abs[k]),
                        "rms_rad": float(rms[k]),
                        "final_rad": float(d.final[k]),
                    }
                )
        return {
            "after_s": self.after_s,
            "per_link": per_link,
            "pairs": pairs,
            "disagreement_max_rad": max((p["max_rad"] for p in pairs), default=None),
            "disagreement_final_rad": max((p["final_rad"] for p in pairs), default=None),
            "disagreement_after_max_rad": m.disagreement_after.max_rad,
        }


@dataclass
class TruthStats:
    count: int = 0
    n_links: int | None = None
    t_first_s: float | None = None
    t_last_s: float | None = None
    q_final: np.ndarray | None = None
    i: Running = field(default_factory=Running)
    d_in: Running = field(default_factory=Running)
    d_out: Running = field(default_factory=Running)

    def add(self, tr: Truth) -> None:
        if len(tr) == 0:
            return
        if self.n_links is None:
            self.n_links = tr.n_links
            self.t_first_s = float(tr.t[0])
        self.t_last_s = float(tr.t[-1])
        self.q_final = tr.q[-1].copy()
        self.i.add(tr.i)
        self.d_in.add(tr.d_in)
        self.d_out.add(tr.d_out)
        self.count += len(tr)

    def section(self, merge: TruthMerge | None = None) -> dict[str, Any] | None:
        if not self.count:
            return None
        n = self.n_links
        return {
            "count": self.count,
            "t_first_s": self.t_first_s,
            "t_last_s": self.t_last_s,
            "n_links": n,
            "q_final_rad": [float(x) for x in self.q_final],
            "i_max_A": self.i.max_list(n),
            "d_in_max_Nm": self.d_in.max_list(n),
            "d_out_max_rad": self.d_out.max_list(n),
            "sources": None if merge is None else [src.as_dict() for src in merge.sources],
            "unmatched": None if merge is None else merge.unmatched,
        }


# -- report assembly --------------------------------------------------------------------------


def _events_section(events: list[LogEvent], t0_ns: int | None) -> dict[str, Any]:
    by_level = Counter(e.level.name for e in events)
    serious = [e for e in events if e.level >= LogLevel.WARNING]
    base = t0_ns or 0
    return {
        "count": len(events),
        "by_level": dict(sorted(by_level.items(), key=lambda kv: LogLevel[kv[0]])),
        "faults": sum(1 for e in events if e.level >= LogLevel.ERROR),
        "listed": [
            {
                "t_s": (e.log_time_ns - base) / 1e9,
                "level": e.level.name,
                "name": e.name,
                "message": e.message,
            }
            for e in serious[:MAX_LISTED_EVENTS]
        ],
        "more": max(0, len(serious) - MAX_LISTED_EVENTS),
    }


def _file_entry(status: FileStatus) -> dict[str, Any]:
    return {
        "path": str(status.path),
        "complete": status.complete,
        "size_bytes": status.size_bytes,
        "good_bytes": status.good_bytes,
        "chunks": status.chunks,
        "error": status.error,
    }


def inspect_log(
    paths: PathSpec,
    *,
    after_s: float | None = None,
    batch: int = BATCH_ROWS,
    workers: int = 0,
    truth_paths: list[PathSpec] | None = None,
) -> dict[str, Any]:
    """Read a log (file, rotated set, or truncated file) once and return the report dict.

    With `truth_paths` (one truth log per bus's emulator) the truth section is theirs, merged
    by link (`TruthMerge`; a `TruthMergeError` when their links overlap or miss one), in a
    second pass; the log's own /sim/truth is then not read.

    `workers` > 0 decodes in that many processes; the report does not depend on it. It pays
    on an idle multi-core machine; on a busy 2-CPU box it measured slower than 0 (pickling,
    and the processes compete with each other), so the default is 0.
    """
    scan = LogScan(paths, batch=batch, workers=workers)
    events: list[LogEvent] = []
    cycles: CycleStats | None = None
    truth = TruthStats()
    scenario: Scenario | None = None
    topics = {CYCLE.topic, EVENTS.topic} | (set() if truth_paths else {TRUTH.topic})
    parts = scan.parts(topics, cycle_fields=INSPECT_CYCLE_FIELDS, truth_fields=INSPECT_TRUTH_FIELDS)
    for topic, part in parts:
        if topic == CYCLE.topic:
            if cycles is None:
                # The metadata record precedes the first chunk, so it is known by now.
                scenario = _scenario_or_none(scan.metadata)
                period = scenario.period_s if scenario else _period_from(part)
                after = after_s
                if after is None:
                    after = settle_time_s(scenario) if scenario else 0.0
                cycles = CycleStats(after_s=after, period_s=period)
            cycles.add(part)
        elif topic == TRUTH.topic:
            truth.add(part)
        elif topic == EVENTS.topic:
            events.extend(part)
    if cycles is None:
        scenario = _scenario_or_none(scan.metadata)
        cycles = CycleStats(
            after_s=after_s or 0.0, period_s=scenario.period_s if scenario else None
        )
    merge = None
    if truth_paths:
        n_links = scenario.n_links if scenario else cycles.n_links
        merge = TruthMerge(truth_paths, n_links=n_links, batch=batch, fields_=INSPECT_TRUTH_FIELDS)
        for part in merge:
            truth.add(part)
    return _report(scan, cycles, truth, events, merge)


def _scenario_or_none(metadata: dict[str, str]) -> Scenario | None:
    try:
        return logged_scenario(metadata)
    except ConfigError:
        return None  # inspect still works on a log whose config it cannot read


def _period_from(c: Cycles) -> float | None:
    if len(c) < 2:
        return None
    steps = np.diff(c.t) / np.maximum(np.diff(c.seq), 1)
    return float(np.median(steps))


def _report(
    scan: LogScan,
    cycles: CycleStats,
    truth: TruthStats,
    events: list[LogEvent],
    merge: TruthMerge | None = None,
) -> dict[str, Any]:
    meta = scan.metadata
    mode = meta.get("mode")
    period = cycles.period_s
    timing = None
    if cycles.has_timing:
        overrun_events = sum(
            1 for e in events if e.level >= LogLevel.WARNING and e.message.startswith("overrun")
        )
        timing = {
            "late_us": cycles.late.summary(),
            "exec_us": cycles.exec_.summary(),
            "overruns": {
                "events": overrun_events,
                "skipped_cycles": cycles.missing,
                "exec_over_period": cycles.exec_over_period,
            },
        }
    counts = scan.topic_counts()
    return {
        "format": REPORT_FORMAT,
        "paths": [str(p) for p in scan.paths],
        "files": [_file_entry(s) for s in scan.files],
        "truncated": scan.truncated,
        "metadata": (
            {key: meta.get(key) for key in ("version", "scenario", "mode")} if meta else None
        ),
        "topics": {
            topic: counts.get(topic, 0)
            for topic in (CYCLE.topic, TRUTH.topic, EVENTS.topic, CAN.topic, *sorted(counts))
        },
        "cycles": cycles.cycles_section(),
        "rate": {
            "period_s": period,
            "nominal_hz": None if not period else 1.0 / period,
            "measured_hz": cycles.measured_hz(),
            "log_time": "wall" if mode == "realtime" else "nominal",
        },
        "timing": timing,
        "seq_gaps": {
            "count": cycles.gaps,
            "missing_cycles": cycles.missing,
            "backwards": cycles.backwards,
            "first": cycles.gap_list,
        },
        "missed_tpdo": {
            "cycles": cycles.missed_cycles,
            "per_link": [] if cycles.missed is None else [int(x) for x in cycles.missed],
        },
        "events": _events_section(events, cycles.log_time_first_ns),
        "control": cycles.control_section(),
        "truth": truth.section(merge),
    }
