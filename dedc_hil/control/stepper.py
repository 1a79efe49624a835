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
    y_rad: np.ndarray | list | None = None  # the last measurement (floats, from counts)
    dq_rad_s: np.ndarray | list | None = None  # ... and its velocity, where measured
    counts: units.Unwrapped | None = None  # the position counts, when given as counts


def step(
    p: ctl.ControllerParams,
    s: Along,
    seq: int,
    y_rad: np.ndarray,
    dq_rad_s: np.ndarray | None = None,
) -> tuple[Along, ctl.CycleOutput]:
    """The output of cycle ``seq`` from its measurement, and the state after it."""
    return _step(p, s, seq, y_rad, dq_rad_s, s.counts, ctl.step)


def _step(p, s: Along, seq: int, y_rad, dq_rad_s, counts, step_core) -> tuple:
    core = ctl.initial_state(p, y_rad) if s.core is None else s.core
    if core.k != seq:
        core = ctl.catch_up(p, core, seq, s.y_rad, s.dq_rad_s)
    core, out = step_core(p, core, y_rad, dq_rad_s)
    # tuple.__new__: NamedTuple._replace is a Python function, a microsecond per cycle
    return _new(Along, (core, y_rad, dq_rad_s, counts)), out


def step_counts(
    p: ctl.ControllerParams,
    s: Along,
    seq: int,
    raw_counts,
    counts_per_rev,
    velocity_counts=None,
) -> tuple[Along, ctl.CycleOutput]:
    """`step` from the drives' raw (int32, wrapping) position counts of one run's links (a
    tuple of ints as a `Sample` has them, or an int array); velocity by difference, or from
    0x606C in counts/s where the drives measure it. ``counts_per_rev``: per link (a tuple, as
    the daemon holds it, or an array), or one for all.

    On Python ints and floats, link by link, and the same arithmetic bit for bit as
    `from_counts`: for a few values numpy's cost per call was most of the conversion, and
    the float core takes the lists as they are (issue 14)."""
    per_link = units.per_link(counts_per_rev, len(raw_counts))
    if type(raw_counts) is not tuple:
        raw_counts = tuple(np.asarray(raw_counts).tolist())  # held by the state: not a view
    counts = units.unwrap_ints(s.counts, raw_counts)
    y_floats = units.counts_to_rad_floats(counts.total, per_link)
    dq_floats = None
    if velocity_counts is not None:
        velocity = velocity_counts
        if type(velocity) is not tuple:
            velocity = np.asarray(velocity).tolist()
        dq_floats = units.counts_to_rad_floats(velocity, per_link)
    return _step(p, s, seq, y_floats, dq_floats, counts, ctl.step_on_floats)


def from_counts(
    prev: units.Unwrapped | None,
    raw_counts: np.ndarray,
    counts_per_rev: np.ndarray,
    velocity_counts: np.ndarray | None = None,
) -> tuple[units.Unwrapped, np.ndarray, np.ndarray | None]:
    """The unwrapped counts, the position (rad) and the measured velocity (rad/s, or None)
    of TPDO1 readings, elementwise (a sweep converts all members' links at once); the same
    arithmetic as `step_counts`'s."""
    counts = units.unwrap(prev, raw_counts)
    y_rad = units.counts_to_rad(counts.total, counts_per_rev)
    dq = None if velocity_counts is None else units.counts_to_rad(velocity_counts, counts_per_rev)
    return counts, y_rad, dq


_new = tuple.__new__
