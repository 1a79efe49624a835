"""`dedc-hil replay`: run the control core again on a log's measurements and compare, bit for bit.

The core is pure (`control.controller.step`), so the same scenario and the same measured
positions (and velocities, unless the core derives them from positions) must give the same
commands to the last bit; the log's floats round-trip exactly. A match proves the run was
deterministic; a difference (another scenario file via `scenario=`, or a code change) is
reported at the first cycle and link where a command differs, with both values.

What the daemon does to the core's state is mirrored: the state starts from the first
logged measurement, and when seq jumps (a realtime overrun skip, or cycles without
measurements) the cycle counter follows seq so the reference keeps its phase. A SIGHUP
reload of gains mid-run cannot be replayed from the log's one config; the result says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dedc_hil.analysis.inspect import logged_scenario
from dedc_hil.compose import controller_params
from dedc_hil.config import ConfigError, Scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import stepper
from dedc_hil.recorder.reader import Cycles, FileStatus, LogScan, PathSpec
from dedc_hil.recorder.schemas import CYCLE, EVENTS

COMMAND = "u"
# Outputs of the core compared besides the command; dq only where the core computes it.
OTHER_OUTPUTS = ("q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "saturated")
BATCH_ROWS = 16384


@dataclass(frozen=True)
class Difference:
    """Where a replayed value first differs from the logged one (link counts from 1)."""

    field: str
    row: int  # index of the cycle in the log
    seq: int
    t_s: float
    link: int
    logged: float
    replayed: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "field": self.field,
            "row": self.row,
            "seq": self.seq,
            "t_s": self.t_s,
            "link": self.link,
            "logged": self.logged,
            "replayed": self.replayed,
            "logged_hex": _hex(self.logged),
            "replayed_hex": _hex(self.replayed),
        }


@dataclass
class ReplayResult:
    scenario: str
    config_source: str
    cycles: int = 0
    values: int = 0  # commands compared (cycles x links)
    differing_cycles: int = 0
    first: Difference | None = None  # first differing command
    first_by_field: dict[str, Difference] = field(default_factory=dict)
    files: list[FileStatus] = field(default_factory=list)
    reloads: int = 0  # SIGHUP reloads in /events: gains changed mid-run

    @property
    def matched(self) -> bool:
        # No cycle compared proves nothing: a log cut off before its first chunk must not
        # pass a determinism check.
        return self.first is None and self.cycles > 0

    @property
    def truncated(self) -> bool:
        return any(not f.complete for f in self.files)

    def as_dict(self) -> dict[str, Any]:
        return {
            "format": "dedc-hil.replay/1",
            "scenario": self.scenario,
            "config": self.config_source,
            "match": self.matched,
            "cycles": self.cycles,
            "commands_compared": self.values,
            "differing_cycles": self.differing_cycles,
            "first_difference": None if self.first is None else self.first.as_dict(),
            "first_difference_by_field": {
                name: d.as_dict() for name, d in sorted(self.first_by_field.items())
            },
            "truncated": self.truncated,
            "reloads": self.reloads,
        }


def _hex(x: float) -> str:
    return float(x).hex()


def _bits(a: np.ndarray) -> np.ndarray:
    if a.dtype == np.bool_:
        return a
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


class Replayer:
    """The core stepped along a log as the daemon stepped it: cycle by cycle, skipped cycles
    caught up (`controller.catch_up`), state carried across batches."""

    def __init__(self, scenario: Scenario, n_links_logged: int) -> None:
        if scenario.n_links != n_links_logged:
            raise ConfigError(
                f"scenario {scenario.name!r} has {scenario.n_links} links, the log {n_links_logged}"
            )
        self.params = controller_params(scenario)
        self.along = stepper.Along()
        self.compared = (
            (COMMAND, *OTHER_OUTPUTS, "dq")
            if self.params.velocity_from_position
            else (COMMAND, *OTHER_OUTPUTS)
        )

    def run(self, c: Cycles) -> dict[str, np.ndarray]:
        """Replayed outputs of a batch, shaped like the logged columns."""
        n, links = len(c), c.n_links
        out = {
            name: np.empty((n, links), dtype=bool if name == "saturated" else np.float64)
            for name in self.compared
        }
        derive_dq = self.params.velocity_from_position
        for k in range(n):
            o = self.step(int(c.seq[k]), c.q[k], None if derive_dq else c.dq[k])
            for name, column in out.items():
                column[k] = getattr(o, name)
        return out

    @property
    def state(self) -> ctl.ControllerState | None:
        """The core's state after the last step."""
        return self.along.core

    def step(self, seq: int, y: np.ndarray, dq: np.ndarray | None = None) -> ctl.CycleOutput:
        """The outputs of logged cycle ``seq`` from its measurement; ``self.along`` after it."""
        self.along, out = stepper.step(self.params, self.along, seq, y, dq)
        return out


def replay_log(
    paths: PathSpec, *, scenario: Scenario | None = None, config_source: str | None = None
) -> ReplayResult:
    """Replay every recovered cycle of a log (file, rotated set or truncated file)."""
    scan = LogScan(paths, batch=BATCH_ROWS)
    replayer: Replayer | None = None
    result: ReplayResult | None = None
    row0 = 0
    reloads = 0
    for topic, part in scan.parts({CYCLE.topic, EVENTS.topic}):
        if topic == EVENTS.topic:
            reloads += sum(1 for e in part if e.message.startswith("reloaded gains"))
            continue
        if replayer is None:
            if scenario is None:
                scenario = logged_scenario(scan.metadata, where=str(scan.paths[0]))
                config_source = "the log's metadata"
            replayer = Replayer(scenario, part.n_links)
            result = ReplayResult(scenario.name, config_source or "given scenario")
        _compare(result, part, replayer.run(part), row0)
        row0 += len(part)
    if result is None:
        name = scenario.name if scenario is not None else scan.metadata.get("scenario", "?")
        result = ReplayResult(name, config_source or "the log's metadata")
    result.files = scan.files
    result.reloads = reloads
    return result


def _compare(result: ReplayResult, c: Cycles, replayed: dict[str, np.ndarray], row0: int) -> None:
    for name, mine in replayed.items():
        logged = getattr(c, name)
        differs = _bits(logged) != _bits(mine)
        if name == COMMAND:
            result.differing_cycles += int(differs.any(axis=1).sum())
            result.values += differs.size
        if name in result.first_by_field or not differs.any():
            continue
        row, link = np.argwhere(differs)[0].tolist()
        diff = Difference(
            field=name,
            row=row0 + row,
            seq=int(c.seq[row]),
            t_s=float(c.t[row]),
            link=link + 1,
            logged=float(logged[row, link]),
            replayed=float(mine[row, link]),
        )
        result.first_by_field[name] = diff
        if name == COMMAND:
            result.first = diff
    result.cycles += len(c)


def format_result(result: ReplayResult) -> str:
    lines = [
        f"replay     {result.scenario}: {result.cycles} cycles, config from {result.config_source}"
    ]
    if result.truncated:
        lines.append(f"           (truncated log: replayed the {result.cycles} recovered cycles)")
    if result.reloads:
        lines.append(
            f"           note: the run reloaded its gains {result.reloads} time(s) (SIGHUP); "
            "replay uses one config throughout"
        )
    if result.cycles == 0:
        lines.append("NO CYCLES  nothing to compare (exit 1: nothing was proven)")
    elif result.matched:
        lines.append(
            f"MATCH      all {result.values} commands ({result.cycles} cycles) are bit-identical"
        )
    else:
        d = result.first
        assert d is not None
        lines.append(
            f"DIFFERENT  first at cycle {d.row} (seq {d.seq}, t = {d.t_s:.6g} s), link {d.link}: "
            f"logged u = {d.logged!r} ({_hex(d.logged)}), replayed {d.replayed!r} "
            f"({_hex(d.replayed)})"
        )
        lines.append(f"           {result.differing_cycles} of {result.cycles} cycles differ")
    others = [d for name, d in sorted(result.first_by_field.items()) if name != COMMAND]
    if others:
        where = ", ".join(f"{d.field} at seq {d.seq} (link {d.link})" for d in others)
        lines.append(f"           other outputs first differ: {where}")
    return "\n".join(lines)
