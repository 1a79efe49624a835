"""`dedc-hil replay`: run the control core again on a log's measurements and compare, bit for bit.

The core is pure (`control.controller.step`), so the same scenario and the same measured
positions (and velocities, unless the core derives them from positions) must give the same
commands to the last bit; the log's floats round-trip exactly. A match proves the run was
deterministic; a difference (another scenario file via `scenario=`, or a code change) is
reported at the first cycle and link where a command differs, with both values.

What the daemon does to the core's state is mirrored: the state starts from the first
logged measurement, and when seq jumps (a realtime overrun skip, or cycles without
measurements) the cycle counter follows seq so the reference keeps its phase. A SIGHUP
reload's gains are in its /events line (`config.scenario.reload_event_text`): the replay
takes them from the first cycle logged after it, as the daemon did (a log of before
2026-12-24 names only the file; the result says so).

A daemon log that ends in a control fault (following error, open-loop position window,
saturation run) is also re-decided: `control.supervision` runs along the replayed outputs with
the limits of the log's daemon config and scenario (the window is the scenario's). The cycle
that tripped is not in /cycle (its command was never sent), so its measurement is taken from
/cycle's last position and that cycle's TPDO1s on /can (a log recorded with `record.can:
true`); the result says whether supervision trips at the same cycle for the same reason.
Exact in lockstep; in realtime the cycle number of the fault is found from the log times.
With several buses the drives are the log's `buses` metadata (links in order onto (bus,
node)) and a /can record's `bus` tells the TPDO1s of equal node ids on different buses apart.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dedc_hil.analysis.inspect import logged_scenario
from dedc_hil.compose import control_limits, controller_params
from dedc_hil.config import ConfigError, Scenario, parse_yaml
from dedc_hil.config.scenario import RELOADED_PREFIX, reloaded_scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import stepper, supervision, units
from dedc_hil.fieldbus import cia402
from dedc_hil.recorder.reader import CanFrame, Cycles, FileStatus, LogScan, PathSpec
from dedc_hil.recorder.schemas import CAN, CYCLE, EVENTS

COMMAND = "u"
# Outputs of the core compared besides the command; dq only where the core computes it.
OTHER_OUTPUTS = ("q_ref", "dq_ref", "u_pd", "u_cons", "u_outer", "d_hat", "saturated")
BATCH_ROWS = 16384
# The daemon's FAULT event for a loss of control (control.supervision.check_control's texts).
# With several buses the drive is named "CHANNEL:node" (node ids may repeat across buses).
CONTROL_FAULT = re.compile(
    r"FAULT: (drive node (?:\S+?:)?\d+: (?:following error|current at the limit|link \d+ left "
    r"the position window) .*)"
)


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
class FaultCheck:
    """The log's control fault, decided again by supervision along the replay."""

    logged: str  # the reason in the log's FAULT event
    replayed: str | None = None  # supervision's reason; None: it did not trip
    seq: int | None = None  # the cycle where it tripped
    note: str = ""  # why the fault's own cycle could not be replayed

    @property
    def reproduced(self) -> bool:
        return self.replayed is not None and self.replayed == self.logged

    def as_dict(self) -> dict[str, Any]:
        return {
            "logged": self.logged,
            "replayed": self.replayed,
            "seq": self.seq,
            "reproduced": self.reproduced,
            "note": self.note,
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
    reloads_replayed: int = 0  # ... whose gains the replay took from their event
    reloads_after_end: int = 0  # ... taken after the last logged cycle (no cycle ran them)
    fault: FaultCheck | None = None  # the log ended in a control fault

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
            "reloads_replayed": self.reloads_replayed,
            "reloads_after_end": self.reloads_after_end,
            "fault": None if self.fault is None else self.fault.as_dict(),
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

    def __init__(
        self,
        scenario: Scenario,
        n_links_logged: int,
        limits: supervision.ControlLimits | None = None,
    ) -> None:
        if scenario.n_links != n_links_logged:
            raise ConfigError(
                f"scenario {scenario.name!r} has {scenario.n_links} links, the log {n_links_logged}"
            )
        self.params = controller_params(scenario)
        self.along = stepper.Along()
        self.scenario = scenario
        self.reloads_taken = 0  # of the reloads `run` was given: switched to, or tried
        self.unreplayed_reloads = 0  # reload events without their gains (older logs)
        self.limits = limits  # control checks along the replay (None: not checked)
        self.sat_run = supervision.no_saturation(n_links_logged)
        self.trip: supervision.Trip | None = None  # the first check that fired
        self.compared = (
            (COMMAND, *OTHER_OUTPUTS, "dq")
            if self.params.velocity_from_position
            else (COMMAND, *OTHER_OUTPUTS)
        )

    def run(self, c: Cycles, reloads=()) -> dict[str, np.ndarray]:
        """Replayed outputs of a batch, shaped like the logged columns. ``reloads``: (log
        time, event line) of the run's SIGHUP reloads; each one's gains from the first cycle
        logged after it, as the daemon takes them at the top of the next cycle."""
        n, links = len(c), c.n_links
        out = {
            name: np.empty((n, links), dtype=bool if name == "saturated" else np.float64)
            for name in self.compared
        }
        derive_dq = self.params.velocity_from_position
        for k in range(n):
            while reloads and self.reloads_taken < len(reloads):
                at_ns, text = reloads[self.reloads_taken]
                if at_ns >= int(c.log_time_ns[k]):
                    break
                self.reloads_taken += 1
                self.reloaded(text)
            o = self.step(int(c.seq[k]), c.q[k], None if derive_dq else c.dq[k])
            for name, column in out.items():
                column[k] = o.values(name)  # the numbers, no array made per step
        return out

    def reloaded(self, text: str) -> None:
        """Take a reload event's gains (the daemon's `Reloader`), where the line has them."""
        new = reloaded_scenario(self.scenario, text)
        if new is None:
            self.unreplayed_reloads += 1
            return
        self.scenario, self.params = new, controller_params(new)

    @property
    def state(self) -> ctl.ControllerState | None:
        """The core's state after the last step."""
        return self.along.core

    def step(self, seq: int, y: np.ndarray, dq: np.ndarray | None = None) -> ctl.CycleOutput:
        """The outputs of logged cycle ``seq`` from its measurement; ``self.along`` after it."""
        self.along, out = stepper.step(self.params, self.along, seq, y, dq)
        if self.limits is not None and self.trip is None:
            self.sat_run, self.trip = supervision.check_control(
                self.limits, self.sat_run, seq, out
            )
        return out

    def step_after(self, seq: int, raw_counts: list[int | None]) -> ctl.CycleOutput:
        """A cycle after the last logged one, from the drives' raw position counts (None: the
        drive's TPDO1 is missing, its last position is held, as the daemon holds it)."""
        cpr = np.array([d.counts_per_link_rev for d in self.scenario.drive_units()])
        y_last = self.along.y_rad
        # /cycle holds the unwrapped position in radians; its counts are whole numbers.
        total = np.rint(y_last / (units.TWO_PI / cpr)).astype(np.int64)
        raw_last = units.wrap_i32(total)
        raw = np.array(
            [raw_last[j] if c is None else c for j, c in enumerate(raw_counts)], dtype=np.int64
        )
        counts = units.unwrap(units.Unwrapped(raw_last, total), raw)
        y = units.counts_to_rad(counts.total, cpr)
        return self.step(seq, y)


def replay_log(
    paths: PathSpec, *, scenario: Scenario | None = None, config_source: str | None = None
) -> ReplayResult:
    """Replay every recovered cycle of a log (file, rotated set or truncated file)."""
    scan = LogScan(paths, batch=BATCH_ROWS)
    replayer: Replayer | None = None
    result: ReplayResult | None = None
    row0 = 0
    fault: str | None = None
    tail = _FramesAfter()
    # A reload's event comes as the walk meets it, a batch of cycles once full: a batch is
    # replayed when the next part comes (or at the end), with every reload before its cycles
    # known (`Replayer.run` switches the gains at the first cycle after each)
    pending: Cycles | None = None
    gains: list[tuple[int, str]] = []  # (log time, the event's line) of each taken reload

    def replay(part: Cycles) -> None:
        nonlocal replayer, result, scenario, config_source, row0
        if replayer is None:
            if scenario is None:
                scenario = logged_scenario(scan.metadata, where=str(scan.paths[0]))
                config_source = "the log's metadata"
            limits = _logged_limits(scan.metadata, scenario)
            replayer = Replayer(scenario, part.n_links, limits)
            result = ReplayResult(scenario.name, config_source or "given scenario")
        _compare(result, part, replayer.run(part, gains if reload_gains else ()), row0)
        row0 += len(part)
        tail.after(int(part.log_time_ns[-1]), int(part.seq[-1]))

    reload_gains = scenario is None  # a scenario given (replay --config) is run as given
    for topic, part in scan.parts({CYCLE.topic, EVENTS.topic, CAN.topic}):
        if topic == CAN.topic:
            tail.add(part)
            continue
        if topic == EVENTS.topic:
            for e in part:
                if e.message.startswith(RELOADED_PREFIX):
                    gains.append((e.log_time_ns, e.message))
                m = CONTROL_FAULT.fullmatch(e.message)
                if m and fault is None:
                    fault = m.group(1)
            continue
        if pending is not None:
            replay(pending)
        pending = part
    if pending is not None:
        replay(pending)
    if result is None:
        name = scenario.name if scenario is not None else scan.metadata.get("scenario", "?")
        result = ReplayResult(name, config_source or "the log's metadata")
    result.files = scan.files
    result.reloads = len(gains)
    if replayer is not None and reload_gains:
        taken = replayer.reloads_taken
        result.reloads_replayed = taken - replayer.unreplayed_reloads
        result.reloads_after_end = sum(
            reloaded_scenario(replayer.scenario, text) is not None for _, text in gains[taken:]
        )
    if fault is not None and replayer is not None:
        result.fault = _check_fault(replayer, fault, tail, scan.metadata)
    return result


def _logged_limits(metadata: dict[str, str], scenario: Scenario):
    """The control checks the daemon ran (its config is in the log), or None."""
    text = metadata.get("daemon_config")
    if not text:
        return None  # not a daemon log (simulate, demo without a daemon config)
    d = parse_yaml(text)
    f = d.get("faults") or {}
    drives = logged_drives(metadata)
    if not drives:
        return None
    limits = control_limits(
        scenario,
        # The names the daemon gave its drives (runtime.buses.MultiIO.names).
        [n if bus is None else f"{bus}:{n}" for bus, n in drives],
        f.get("on_control_fault", ""),
        f.get("max_following_error_rad"),
        f.get("max_saturated_s"),
    )
    return limits if limits.active else None


def logged_drives(metadata: dict[str, str]) -> list[tuple[str | None, int]] | None:
    """Each link's drive as (bus channel, node id), in link order, from the daemon's log
    metadata; the channel is None with one bus (its /can records name no bus)."""
    rows = metadata.get("buses")
    if rows:
        buses = json.loads(rows)
        several = len(buses) > 1
        return [(b["channel"] if several else None, n) for b in buses for n in b["node_ids"]]
    text = metadata.get("daemon_config")
    node_ids = (parse_yaml(text).get("drives") or {}).get("node_ids") if text else None
    return [(None, n) for n in node_ids] if node_ids else None


class _FramesAfter:
    """The /can frames after the last logged cycle (bounded: older ones are dropped as the
    cycles come in)."""

    def __init__(self) -> None:
        self.frames: list[CanFrame] = []
        self.last_time_ns = -1
        self.last_seq = -1

    def add(self, frames: list[CanFrame]) -> None:
        self.frames.extend(f for f in frames if f.log_time_ns > self.last_time_ns)

    def after(self, log_time_ns: int, seq: int) -> None:
        self.last_time_ns, self.last_seq = log_time_ns, seq
        self.frames = [f for f in self.frames if f.log_time_ns > log_time_ns]


def _check_fault(
    replayer: Replayer, logged: str, tail: _FramesAfter, metadata: dict[str, str]
) -> FaultCheck:
    check = FaultCheck(logged)
    if replayer.trip is not None:
        # Tripped on a logged cycle: the daemon would not have sent (nor logged) its command.
        check.replayed, check.seq = replayer.trip.reason, replayer.trip.seq
        return check
    if replayer.limits is None:
        check.note = "the log's daemon config has no control checks"
        return check
    if not tail.frames:
        check.note = "no /can frames after the last cycle (record.can: false)"
        return check
    # The fault's cycle: the frames stamped with the first log time after the last cycle's
    # (the stop's cycles that follow carry their own).
    t_ns = min(f.log_time_ns for f in tail.frames)
    drives = logged_drives(metadata) or []
    if any(bus is not None for bus, _ in drives) and all(f.bus is None for f in tail.frames):
        # A log of several buses from before /can named the bus: equal node ids are ambiguous.
        check.note = "the /can records do not say their bus: the fault's TPDO1s are ambiguous"
        return check
    column = {(bus, cia402.tpdo1_id(n)): j for j, (bus, n) in enumerate(drives)}
    raw: list[int | None] = [None] * len(drives)
    for f in tail.frames:
        j = column.get((f.bus, f.can_id))
        if f.log_time_ns != t_ns or f.direction != "rx" or j is None:
            continue
        try:
            _, raw[j], _ = cia402.decode_tpdo1(f.data)
        except cia402.FrameError:
            continue  # the daemon skips a bad frame too
    period_ns = round(replayer.params.period_s * 1e9)
    seq = tail.last_seq + max(1, round((t_ns - tail.last_time_ns) / period_ns))
    replayer.step_after(seq, raw)
    if replayer.trip is None:
        check.note = f"supervision does not trip at cycle {seq}"
        return check
    check.replayed, check.seq = replayer.trip.reason, replayer.trip.seq
    return check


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
        after = result.reloads_after_end
        left = result.reloads - result.reloads_replayed - after
        said = []
        if result.reloads_replayed:
            said.append(
                f"{result.reloads_replayed} replayed with its gains from the cycle after it"
            )
        if after:
            said.append(f"{after} after the last logged cycle (no cycle ran with it)")
        if left:
            said.append(
                f"{left} without their gains in the log (a log before 2026-12-24, or "
                "--config): replayed with the config before them"
            )
        lines.append(
            f"           note: the run reloaded its gains {result.reloads} time(s) (SIGHUP); "
            + "; ".join(said)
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
    f = result.fault
    if f is not None:
        if f.reproduced:
            lines.append(f"FAULT      reproduced: supervision trips at cycle {f.seq}: {f.replayed}")
        else:
            lines.append(f"FAULT      logged: {f.logged}")
            why = f.note or f"replayed at cycle {f.seq}: {f.replayed}"
            lines.append(f"           NOT reproduced: {why}")
    others = [d for name, d in sorted(result.first_by_field.items()) if name != COMMAND]
    if others:
        where = ", ".join(f"{d.field} at seq {d.seq} (link {d.link})" for d in others)
        lines.append(f"           other outputs first differ: {where}")
    return "\n".join(lines)
