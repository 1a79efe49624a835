"""Supervision: the checks that stop a run, as values and pure functions (state in, decision
out; no logging, no clock, no bus).

Two kinds:

- control checks on the core's output, for a loss of control that no drive reports: an
  encoder that jumps or freezes leaves the drive OPERATION ENABLED, and only the controller
  sees it, as a following error (jump; freeze during a move) or as a current pinned at the
  limit (freeze at standstill, where the DE integrates the motion it cannot see); and in open
  loop, where nothing holds the links, the position window of an excitation run. Following
  error and window are one check, |q - q_ref|: under the PD q_ref is the reference, in open
  loop it is the hold position (a current excitation leaves q_ref at the hold);
- drive checks on what the drives reported this cycle: TPDO1s missing too long, a statusword
  in FAULT or out of OPERATION ENABLED, a heartbeat too old.

The daemon runs both every cycle and raises the decision as its fault; `replay` runs the
control checks along a log, so a control fault is reproduced from the recording. The CiA 402
statusword is decoded by the caller (fieldbus), so this module needs nothing but numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple


class Trip(NamedTuple):
    """A check that fired: the reason (one line naming the drive) and the reaction to take."""

    reason: str
    reaction: str  # a faults.on_* value: "disable", "quick_stop", ...
    kind: str  # "following_error", "position_window", "saturation", "lost_drive",
    # "drive_state", "heartbeat"
    seq: int
    node_id: int
    lost: frozenset[int] = frozenset()


# -- control checks ----------------------------------------------------------------------


@dataclass(frozen=True)
class ControlLimits:
    node_ids: tuple[int, ...]
    reaction: str  # faults.on_control_fault
    max_following_error_rad: float | None = None  # None: not checked
    max_saturated_s: float | None = None  # None: not checked
    period_s: float = 1.0
    window_rad: float | None = None  # open loop: |q - hold|; None: not checked

    @property
    def active(self) -> bool:
        """Whether any control check is on."""
        return any(
            v is not None
            for v in (self.max_following_error_rad, self.window_rad, self.max_saturated_s)
        )

    @property
    def max_saturated_cycles(self) -> int | None:
        """Cycles in a row at the limit that are still allowed (at least one)."""
        if self.max_saturated_s is None:
            return None
        return max(1, math.ceil(self.max_saturated_s / self.period_s - 1e-9))


def control_limits(
    node_ids: Iterable[int],
    reaction: str,
    period_s: float,
    max_following_error_rad: float | None,
    max_saturated_s: float | None,
    has_pd: bool,
    window_rad: float | None = None,
) -> ControlLimits:
    """The limits as configured; a following error means nothing without a PD reference, a
    window (about the hold) nothing with one."""
    return ControlLimits(
        node_ids=tuple(node_ids),
        reaction=reaction,
        max_following_error_rad=max_following_error_rad if has_pd else None,
        max_saturated_s=max_saturated_s,
        period_s=period_s,
        window_rad=None if has_pd else window_rad,
    )


def no_saturation(n_links: int) -> tuple[int, ...]:
    """The saturation run before the first cycle: cycles at the limit in a row, per link."""
    return (0,) * n_links


def check_control(
    limits: ControlLimits, sat_run: tuple[int, ...], seq: int, out
) -> tuple[tuple[int, ...], Trip | None]:
    """The saturation run after cycle ``seq`` and the trip, if its output ``out`` (a
    `controller.CycleOutput`) must not be sent. On its numbers as lists (`values`): the float
    path's output makes no array for the checks, and for a few links a list costs less."""
    trip = _deviation(limits, seq, out)
    if trip is not None:
        return sat_run, trip
    n_max = limits.max_saturated_cycles
    if n_max is not None:
        at_limit = out.values("saturated")
        sat_run = tuple([r + 1 if s else 0 for r, s in zip(sat_run, at_limit, strict=True)])
        longest = max(sat_run)
        if longest > n_max:
            j = sat_run.index(longest)  # the first link of the longest run, as argmax had it
            node = limits.node_ids[j]
            return sat_run, Trip(
                f"drive node {node}: current at the limit ({out.values('u')[j]:.4g} A) for "
                f"{longest} cycles at cycle {seq} (limit {limits.max_saturated_s} s = "
                f"{n_max} cycles): control lost",
                limits.reaction,
                "saturation",
                seq,
                node,
            )
    return sat_run, None


def _deviation(limits: ControlLimits, seq: int, out) -> Trip | None:
    """|q - q_ref| over its limit: the following error under the PD, the window in open loop."""
    following = limits.max_following_error_rad
    e_max = following if following is not None else limits.window_rad
    if e_max is None:
        return None
    q, q_ref = out.values("q"), out.values("q_ref")
    err = [abs(a - b) for a, b in zip(q, q_ref, strict=True)]
    total = sum(err)  # NaN when any link's is: a position that is not a number trips too
    if total == total and max(err) <= e_max:
        return None
    j = next((i for i, e in enumerate(err) if e != e), None)
    if j is None:
        j = err.index(max(err))  # the link furthest off, the first of equals (argmax's)
    node = limits.node_ids[j]
    if following is not None:
        reason = (
            f"drive node {node}: following error {err[j]:.4f} rad at cycle {seq} (q "
            f"{q[j]:.4f} rad, q_ref {q_ref[j]:.4f} rad; limit {e_max} rad)"
        )
        return Trip(reason, limits.reaction, "following_error", seq, node)
    reason = (
        f"drive node {node}: link {j + 1} left the position window at cycle {seq}: q "
        f"{q[j]:.4f} rad is {err[j]:.4f} rad from the hold {q_ref[j]:.4f} rad "
        f"(window +-{e_max} rad)"
    )
    return Trip(reason, limits.reaction, "position_window", seq, node)


# -- drive checks ------------------------------------------------------------------------


class DriveStatus(NamedTuple):
    """One drive after this cycle's read, with its statusword already decoded."""

    node_id: int
    fresh: bool  # its TPDO1 of this cycle arrived
    missed_run: int  # cycles in a row without one
    statusword: int | None  # the last one received (held when not fresh)
    fault: bool  # statusword reports FAULT
    enabled: bool  # statusword reports OPERATION ENABLED
    state: str | None  # the CiA 402 state's name, None when the word matches none
    heartbeat_age_s: float | None = None  # None: heartbeats not monitored
    last_emcy: int = 0  # error code of the last EMCY seen (0: none)


@dataclass(frozen=True)
class DriveLimits:
    max_missed_tpdo: int
    on_lost_drive: str
    on_drive_fault: str
    heartbeat_timeout_ms: int | None = None  # None: heartbeats not monitored


def check_drives(limits: DriveLimits, seq: int, drives: list[DriveStatus]) -> Trip | None:
    """The first trip among the drives: lost (TPDO1s), then statusword, then heartbeat."""
    m = limits.max_missed_tpdo
    lost = frozenset(d.node_id for d in drives if d.missed_run > m)
    for d in drives:
        if d.missed_run > m:
            return Trip(
                f"drive node {d.node_id}: no TPDO1 for {d.missed_run} cycles "
                f"(limit {m}): drive lost",
                limits.on_lost_drive,
                "lost_drive",
                seq,
                d.node_id,
                lost,
            )
    for d in drives:
        sw = d.statusword
        if sw is None or not d.fresh:
            continue
        if d.fault:
            emcy = f" (last EMCY {d.last_emcy:#06x})" if d.last_emcy else ""
            return Trip(
                f"drive node {d.node_id}: statusword {sw:#06x} reports FAULT" + emcy,
                limits.on_drive_fault,
                "drive_state",
                seq,
                d.node_id,
                lost,
            )
        if not d.enabled:
            return Trip(
                f"drive node {d.node_id}: left OPERATION ENABLED: statusword {sw:#06x} "
                f"({d.state if d.state else 'no CiA 402 state'})",
                limits.on_drive_fault,
                "drive_state",
                seq,
                d.node_id,
                lost,
            )
    timeout_ms = limits.heartbeat_timeout_ms
    if timeout_ms:
        for d in drives:
            age = d.heartbeat_age_s
            if age is not None and age > timeout_ms / 1000.0:
                return Trip(
                    f"drive node {d.node_id}: no heartbeat for {age:.2f} s "
                    f"(limit {timeout_ms} ms)",
                    limits.on_lost_drive,
                    "heartbeat",
                    seq,
                    d.node_id,
                    lost | {d.node_id},
                )
    return None
