"""What a run did: timing statistics and the report the CLI prints and the tests read."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dedc_hil.config import ExitCode
from dedc_hil.control import controller as ctl


class Stats:
    """Lateness or execution time in µs: count, max and percentiles of the last 2^16."""

    def __init__(self, keep: int = 1 << 16) -> None:
        self._ring = np.zeros(keep)
        self.count = 0
        self.max = 0.0

    def add(self, value: float) -> None:
        self._ring[self.count % self._ring.size] = value
        self.count += 1
        if value > self.max:
            self.max = value

    def percentile(self, p: float) -> float:
        n = min(self.count, self._ring.size)
        return float(np.percentile(self._ring[:n], p)) if n else 0.0

    def summary(self) -> dict[str, float]:
        return {
            "p50": self.percentile(50),
            "p99": self.percentile(99),
            "max": self.max,
            "n": self.count,
        }


@dataclass
class Report:
    """What a run did; the CLI prints it and the tests read it."""

    exit_code: int = ExitCode.OK
    lifecycle: list[str] = field(default_factory=list)
    fault: str = ""
    cycles: int = 0  # control cycles run (one /cycle record each)
    last_seq: int = -1
    overruns: int = 0  # realtime: cycles skipped
    overrun_events: int = 0
    missed_tpdo: int = 0
    late_us: dict[str, float] = field(default_factory=dict)
    exec_us: dict[str, float] = field(default_factory=dict)
    bus: dict[str, int] = field(default_factory=dict)
    # With several buses, each bus's counters by its channel (`bus` is their sum); else {}.
    bus_by_channel: dict[str, dict[str, int]] = field(default_factory=dict)
    recorder_dropped: int = 0
    recorder_high_water: int = 0
    log_paths: list[str] = field(default_factory=list)
    final_statuswords: dict[int, int | None] = field(default_factory=dict)
    drives: dict[int, dict] = field(default_factory=dict)
    reloads: int = 0
    reloads_rejected: int = 0
    bus_recoveries: int = 0
    wall_s: float = 0.0  # the whole run, bring-up and stop included
    cycling_s: float = 0.0  # from the first SYNC to the end of the control loop
    last_output: ctl.CycleOutput | None = None
