"""Where the reference starts (pure): from where the links are, or where the scenario demands.

By default the first measurement is the start: a link that stands elsewhere than the
trajectory's ``q0_rad`` gets a reference that begins at its measured position (a min_jerk
moves from there to ``q1_rad``; every other kind is shifted by the difference), so no cycle
commands a step towards a position the links are not at; the consensus couples the
positions less that shift (`folded.OFFSETS`), so links started apart get no step from it
either. A link on the encoder count that
``q0_rad`` falls on starts at ``q0_rad`` itself: the measurement cannot tell the two apart,
and a run from the trajectory's own start stays what it was.

A scenario that demands its start (``start.require_q0``) gets the trajectory as written, and a
link farther than ``start.tolerance_rad`` from ``q0_rad`` is refused before any enable
(`refusal`).
"""

from __future__ import annotations

import numpy as np


def start_positions(
    q0_rad: float,
    y0_rad: np.ndarray,
    quantum_rad: np.ndarray | None,
    from_measured: bool,
) -> np.ndarray:
    """The per-link position the reference starts from, given the first measurement."""
    y0 = np.asarray(y0_rad, dtype=np.float64)
    if not from_measured:
        return np.full(len(y0), q0_rad)
    if quantum_rad is None:
        at_q0 = y0 == q0_rad
    else:
        at_q0 = np.rint(y0 / quantum_rad) == np.rint(q0_rad / quantum_rad)
    return np.where(at_q0, q0_rad, y0)


def refusal(
    q0_rad: float, y0_rad: np.ndarray, tolerance_rad: float, labels: list[str]
) -> str | None:
    """The one line that refuses a run whose links are not at the demanded start, or None."""
    off = [
        f"{label} at {y:.6f} rad"
        for label, y in zip(labels, np.asarray(y0_rad, dtype=np.float64), strict=True)
        if not abs(y - q0_rad) <= tolerance_rad
    ]
    if not off:
        return None
    return (
        f"start.require_q0: {', '.join(off)}, not within {tolerance_rad:g} rad of the "
        f"trajectory's q0_rad {q0_rad:g}"
    )


def describe(
    q0_rad: float, y0_rad: np.ndarray, start_q_rad: np.ndarray, from_measured: bool
) -> str:
    """The log's line on the start: the measured position of each link, what the reference
    starts from and its offset from q0_rad (repr: the values read back bit for bit)."""
    how = "the measured position" if from_measured else "q0_rad (start.require_q0)"
    links = "; ".join(
        f"link {j + 1}: measured {float(y)!r} rad, start {float(s)!r} rad, "
        f"offset {float(s - q0_rad)!r} rad"
        for j, (y, s) in enumerate(zip(y0_rad, start_q_rad, strict=True))
    )
    return f"reference starts at {how}: {links}"


def describe_core(p, y0_rad: np.ndarray, core) -> str:
    """`describe` for a core (ControllerParams ``p``, ControllerState ``core``) after its
    first step: the line the daemon and `simulate` write to /events."""
    return describe(p.trajectory.q0_rad, y0_rad, core.start_q_rad, p.start_from_measured)
