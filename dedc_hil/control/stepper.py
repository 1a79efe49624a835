"""Stepping the core along measurements: the one way the daemon, `simulate` and `replay` do it.

A measurement is link radians (and a velocity, where one is measured), or the drive's raw
position counts, unwrapped and turned into radians as a TPDO1 carries them. When the cycle
number jumps (a realtime overrun, or cycles without a measurement) the core is first caught up
with the last measurement held (`controller.catch_up`); then one `controller.step`. State in,
state and output out: all three callers give the same bits for the same measurements.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dedc_hil.control import controller as ctl
from dedc_hil.control import units


class Along(NamedTuple):
    """The stepper's state: the core's, and what it holds through a catch-up."""

    core: ctl.ControllerState | None = None  # None until the first measurement
    y_rad: np.ndarray | None = None  # the last measurement
    dq_rad_s: np.ndarray | None = None  # ... and its velocity, where measured
    counts: units.Unwrapped | None = None  # the position counts, when given as counts


def step(
    p: ctl.ControllerParams,
    s: Along,
    seq: int,
    y_rad: np.ndarray,
    dq_rad_s: np.ndarray | None = None,
) -> tuple[Along, ctl.CycleOutput]:
    """The output of cycle ``seq`` from its measurement, and the state after it."""
    return _step(p, s, seq, y_rad, dq_rad_s, s.counts)


def _step(p, s: Along, seq: int, y_rad, dq_rad_s, counts) -> tuple[Along, ctl.CycleOutput]:
    core = ctl.initial_state(p, y_rad) if s.core is None else s.core
    if core.k != seq:
        core = ctl.catch_up(p, core, seq, s.y_rad, s.dq_rad_s)
    core, out = ctl.step(p, core, y_rad, dq_rad_s)
    # tuple.__new__: NamedTuple._replace is a Python function, a microsecond per cycle
    return _new(Along, (core, y_rad, dq_rad_s, counts)), out


_new = tuple.__new__


def step_counts(
    p: ctl.ControllerParams,
    s: Along,
    seq: int,
    raw_counts: np.ndarray,
    counts_per_rev: np.ndarray,
    velocity_counts: np.ndarray | None = None,
) -> tuple[Along, ctl.CycleOutput]:
    """`step` from the drives' raw (int32, wrapping) position counts; velocity by difference,
    or from 0x606C in counts/s where the drives measure it."""
    counts, y_rad, dq = from_counts(s.counts, raw_counts, counts_per_rev, velocity_counts)
    return _step(p, s, seq, y_rad, dq, counts)


def from_counts(
    prev: units.Unwrapped | None,
    raw_counts: np.ndarray,
    counts_per_rev: np.ndarray,
    velocity_counts: np.ndarray | None = None,
) -> tuple[units.Unwrapped, np.ndarray, np.ndarray | None]:
    """The unwrapped counts, the position (rad) and the measured velocity (rad/s, or None)
    of a TPDO1 reading, elementwise (a sweep converts all members' links at once).

    One run's links (1-D) go link by link on Python ints and floats, the same arithmetic bit
    for bit: for a few values numpy's cost per call is most of the conversion (issue 14)."""
    if raw_counts.ndim == 1:
        counts = units.unwrap_ints(prev, raw_counts.tolist())
        y_rad = np.array(units.counts_to_rad_floats(counts.total, counts_per_rev))
        dq = None
        if velocity_counts is not None:
            dq = np.array(units.counts_to_rad_floats(velocity_counts.tolist(), counts_per_rev))
        return counts, y_rad, dq
    counts = units.unwrap(prev, raw_counts)
    y_rad = units.counts_to_rad(counts.total, counts_per_rev)
    dq = None if velocity_counts is None else units.counts_to_rad(velocity_counts, counts_per_rev)
    return counts, y_rad, dq
