"""Offline simulation: the controller against the emulator's physics, lockstep, no bus.

Cycle k: the link bank samples at t_k; the measurement goes through the same unit path a
drive's TPDO would (encoder counts, unwrapping, and velocity by difference when the scenario
models the drive: `control.stepper`, as the daemon and replay step the core); the controller
computes the command; the command goes through the same per-mille path an RPDO would and is
held over [t_k, t_k+1). The daemon against the emulator therefore computes bit-identical
commands, which the vcan tests check.

The daemon's control checks are its config's, which a simulation has not; the scenario's own
one, the open-loop position window, is run here as the daemon runs it
(`control.supervision`): the run stops at the cycle that trips (its command neither recorded
nor applied), with a FAULT event in the log, and `Stopped` is raised.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dedc_hil.compose import control_limits, controller_params
from dedc_hil.config import ConfigError, Scenario
from dedc_hil.control import controller as ctl
from dedc_hil.control import start, stepper, supervision, units
from dedc_hil.fieldbus.profile import resolve_scenario
from dedc_hil.plant.links import LinkBank
from dedc_hil.recorder import schemas


class CycleSink(Protocol):
    def write_cycle(self, record: dict, log_time_ns: int) -> None: ...
    def write_truth(self, record: dict, log_time_ns: int) -> None: ...
    def write_event(self, level: int, message: str, log_time_ns: int) -> None: ...


# The per-link fields of /cycle and /sim/truth, as the schemas list them (Trace columns).
FIELDS = (*schemas.CYCLE_LINK_FLOAT_FIELDS, *schemas.CYCLE_LINK_BOOL_FIELDS)
TRUTH_FIELDS = schemas.TRUTH_LINK_FLOAT_FIELDS


@dataclass
class Trace:
    """Per-cycle arrays of a run, (n_cycles, N) each; for tests and figures."""

    t: np.ndarray
    cycle: dict[str, np.ndarray] = field(default_factory=dict)
    truth: dict[str, np.ndarray] = field(default_factory=dict)


class Stopped(Exception):
    """The scenario's position window stopped the run, as it stops the daemon's."""

    def __init__(self, trip: supervision.Trip, trace: Trace | None) -> None:
        super().__init__(trip.reason)
        self.trip = trip
        self.trace = trace  # the cycles before the trip, when kept


def applied_current(scenario: Scenario, out: ctl.CycleOutput) -> np.ndarray:
    """The current a drive applies for this command (per-mille path when modelled).

    ``scenario`` has resolved drive units (`profile.resolve_scenario`)."""
    # From the output's numbers, not its arrays: a kept trace holds every cycle's output, and
    # one that made its arrays would hold its numbers twice.
    per_link = scenario.drive_units()
    if per_link is None:
        return np.array(out.values("u"))
    full_scale = np.array([d.full_scale_A for d in per_link])
    return units.per_mille_to_current(out.values("target_torque"), full_scale)


def first_position_rad(scenario: Scenario, m) -> np.ndarray:
    """The links' position in a first measurement, as the core reads it (counts -> rad)."""
    per_link = scenario.drive_units()
    if per_link is None:
        return m.y_rad
    return units.counts_to_rad(m.counts, np.array([d.counts_per_link_rev for d in per_link]))


def check_start(scenario: Scenario, y0_rad: np.ndarray | None = None) -> None:
    """A scenario that demands its start (``start.require_q0``) with a link elsewhere is a
    ConfigError (exit 2) before cycle 0, as the daemon refuses before any enable."""
    if not scenario.start.require_q0:
        return
    if y0_rad is None:
        scenario = resolve_scenario(scenario)
        y0_rad = first_position_rad(scenario, LinkBank(scenario).measure())
    problem = start.refusal(
        scenario.trajectory.q0_rad,
        y0_rad,
        scenario.start.tolerance_rad,
        [f"link {j + 1}" for j in range(len(y0_rad))],
    )
    if problem:
        raise ConfigError(f"scenario {scenario.name}: {problem}")


def run(
    scenario: Scenario,
    sink: CycleSink | None = None,
    *,
    keep_trace: bool = False,
    progress: bool = False,
) -> Trace | None:
    scenario = resolve_scenario(scenario)
    params = controller_params(scenario)
    bank = LinkBank(scenario)
    # The measurement a drive's TPDOs carry (counts) when the scenario models the drive.
    cpr = bank.counts_per_rev
    period_ns = round(scenario.period_s * 1e9)
    n_cycles = scenario.n_cycles
    trace_rows: list[ctl.CycleOutput] = []
    truth_rows = []
    along = stepper.Along()
    limits = control_limits(scenario)
    sat_run = supervision.no_saturation(scenario.n_links)
    started = time.monotonic()
    last_report = started
    if sink is not None:
        sink.write_event(2, f"simulate {scenario.name}: {n_cycles} cycles", 0)
    for k in range(n_cycles):
        m = bank.measure()
        if k == 0:
            check_start(scenario, first_position_rad(scenario, m))
        if cpr is None:
            along, out = stepper.step(params, along, k, m.y_rad, m.dq_rad_s)
        else:
            along, out = stepper.step_counts(params, along, k, m.counts, cpr, m.velocity_counts)
        if k == 0 and sink is not None:
            sink.write_event(2, start.describe_core(params, out.q, along.core), 0)
        if limits.active:
            sat_run, trip = supervision.check_control(limits, sat_run, k, out)
            if trip is not None:
                if sink is not None:
                    sink.write_event(schemas.LogLevel.ERROR, f"FAULT: {trip.reason}", k * period_ns)
                kept = _trace(scenario, trace_rows, truth_rows) if keep_trace else None
                raise Stopped(trip, kept)
        truth = bank.apply(applied_current(scenario, out))
        if sink is not None:
            sink.write_cycle(out.as_record(k, scenario.period_s), k * period_ns)
            sink.write_truth(truth.as_dict(), k * period_ns)
        if keep_trace:
            trace_rows.append(out)
            truth_rows.append(truth)
        if progress and k % 1000 == 0:
            now = time.monotonic()
            if now - last_report > 2.0:
                print(f"simulate: {k}/{n_cycles} cycles", file=sys.stderr, flush=True)
                last_report = now
    if sink is not None:
        sink.write_event(2, f"simulate {scenario.name}: done", n_cycles * period_ns)
    if not keep_trace:
        return None
    return _trace(scenario, trace_rows, truth_rows)


def _trace(scenario: Scenario, trace_rows: list[ctl.CycleOutput], truth_rows: list) -> Trace:
    trace = Trace(t=np.arange(len(trace_rows)) * scenario.period_s)
    for name in FIELDS:
        trace.cycle[name] = np.array([o.values(name) for o in trace_rows])
    for name in TRUTH_FIELDS:
        trace.truth[name] = np.array([getattr(r, name) for r in truth_rows])
    return trace
