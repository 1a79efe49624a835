"""Reference trajectories for the PD position loop: (q_ref, dq_ref) as pure functions of t.

Besides the moves (min_jerk, step, sine, hold) there are three excitation kinds for system
identification, each added on top of a hold at ``q0_rad`` from ``t0_s`` for ``duration_s``
(None: to the end), faded in over ``fade_s`` by the minimum-jerk shape:

- ``chirp``: ``amplitude_rad sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 duration)))``, a linear
  sweep from ``f0_hz`` to ``f1_hz`` over ``duration_s``;
- ``prbs``: ``+-amplitude_rad``, switching on a clock of ``clock_s`` by a maximal-length
  15-bit LFSR (x^15 + x^14 + 1, period 32767 clocks) started from ``seed``; the sequence is
  computed once when the parameters are made, so ``reference`` stays a pure lookup;
- ``multisine``: ``sum_i A_i sin(2 pi f_i tau + phi_i)`` with Schroeder's phases
  ``phi_k = -2 pi sum_{l<k} (k - l) p_l`` (``p_l = A_l^2 / sum A^2``; a low crest factor for a
  given spectrum) unless ``phases_rad`` are given.

An excitation is a position (``amplitude_rad``, ``amplitudes_rad``; closed loop, added to the
hold) or, with ``excites="current"``, a current (``amplitude_A``, ``amplitudes_A``; open
loop, added to the constant open-loop current by the controller): the reference is then the
hold at ``q0_rad`` alone, the centre of the position window that stops such a run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

PRBS_ORDER = 15  # register length of the LFSR; taps 15 and 14 give the maximal period
PRBS_PERIOD = (1 << PRBS_ORDER) - 1
EXCITATIONS = ("chirp", "prbs", "multisine")


@dataclass(frozen=True)
class TrajectoryParams:
    kind: Literal["min_jerk", "step", "sine", "hold", "chirp", "prbs", "multisine"]
    q0_rad: float = 0.0
    q1_rad: float = 0.0
    t0_s: float = 0.0
    t1_s: float = 0.0
    amplitude_rad: float = 0.0
    freq_hz: float = 0.0
    f0_hz: float = 0.0  # chirp start frequency
    f1_hz: float = 0.0  # chirp end frequency
    duration_s: float | None = None  # excitation length; None = to the end
    fade_s: float = 0.0  # excitation fade-in
    clock_s: float = 0.0  # prbs clock period
    seed: int = 1  # prbs LFSR start state, 1..32767
    freqs_hz: tuple[float, ...] = ()  # multisine components
    amplitudes_rad: tuple[float, ...] = ()  # multisine; empty = amplitude_rad for each
    phases_rad: tuple[float, ...] | None = None  # multisine; None = Schroeder's
    excites: Literal["position", "current"] = "position"  # what the excitation adds to
    amplitude_A: float = 0.0  # excites="current": as amplitude_rad, in A
    amplitudes_A: tuple[float, ...] = ()  # excites="current": as amplitudes_rad, in A
    prbs_levels: tuple[int, ...] = field(init=False, default=(), repr=False, compare=False)
    components: tuple[tuple[float, float, float], ...] = field(
        init=False, default=(), repr=False, compare=False
    )  # (2 pi f, A, phi) per component

    def __post_init__(self):
        if self.kind == "prbs":
            object.__setattr__(self, "prbs_levels", prbs_levels(self.seed))
        if self.kind == "multisine":
            amps = self.amplitudes or (self.amplitude,) * len(self.freqs_hz)
            phases = self.phases_rad if self.phases_rad is not None else schroeder_phases(amps)
            parts = tuple(
                (2.0 * math.pi * f, a, p)
                for f, a, p in zip(self.freqs_hz, amps, phases, strict=True)
            )
            object.__setattr__(self, "components", parts)

    @property
    def amplitude(self) -> float:
        """The excitation's amplitude in its own unit (rad, or A for a current)."""
        return self.amplitude_A if self.excites == "current" else self.amplitude_rad

    @property
    def amplitudes(self) -> tuple[float, ...]:
        return self.amplitudes_A if self.excites == "current" else self.amplitudes_rad

    @property
    def excites_current(self) -> bool:
        return self.kind in EXCITATIONS and self.excites == "current"


def prbs_levels(seed: int) -> tuple[int, ...]:
    """One period of the LFSR's output as +-1, from the non-zero start state ``seed``."""
    if not 1 <= seed <= PRBS_PERIOD:
        raise ValueError(f"prbs seed must be in 1..{PRBS_PERIOD}, got {seed}")
    state = seed
    out = []
    for _ in range(PRBS_PERIOD):
        bit = ((state >> 14) ^ (state >> 13)) & 1
        out.append(1 if state & 1 else -1)
        state = ((state << 1) | bit) & PRBS_PERIOD
    return tuple(out)


def schroeder_phases(amplitudes: tuple[float, ...]) -> tuple[float, ...]:
    """Schroeder's low-crest-factor phases for components of these amplitudes."""
    total = sum(a * a for a in amplitudes) or 1.0
    power = [a * a / total for a in amplitudes]
    return tuple(
        -2.0 * math.pi * sum((k - l) * power[l] for l in range(k)) for k in range(len(power))
    )


def reference(traj: TrajectoryParams, t_s: float) -> tuple[float, float]:
    """Position (rad) and velocity (rad/s) of the reference at ``t_s``."""
    if traj.kind == "min_jerk":
        return _min_jerk(traj, t_s)
    if traj.kind == "step":
        return (traj.q1_rad if t_s >= traj.t0_s else traj.q0_rad), 0.0
    if traj.kind == "sine":
        if t_s < traj.t0_s:
            return traj.q0_rad, 0.0
        w = 2.0 * math.pi * traj.freq_hz
        phase = w * (t_s - traj.t0_s)
        q = traj.q0_rad + traj.amplitude_rad * math.sin(phase)
        return q, traj.amplitude_rad * w * math.cos(phase)
    if traj.kind in EXCITATIONS and traj.excites == "position":
        e, de = excitation(traj, t_s)
        return traj.q0_rad + e, de
    return traj.q0_rad, 0.0


def reference_from(
    traj: TrajectoryParams, t_s: float, start_q_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Each link's reference when the links started at ``start_q_rad`` (`control.start`): a
    min_jerk moves from there to ``q1_rad``, every other kind is shifted by ``start - q0``.
    A link started at ``q0_rad`` gets `reference` itself, bit for bit."""
    n = len(start_q_rad)
    if traj.kind == "min_jerk":
        if t_s <= traj.t0_s:
            return start_q_rad.copy(), np.zeros(n)
        if t_s >= traj.t1_s:
            return np.full(n, traj.q1_rad), np.zeros(n)
        span = traj.t1_s - traj.t0_s
        dist = traj.q1_rad - start_q_rad
        shape, slope = _min_jerk_shape((t_s - traj.t0_s) / span)
        return start_q_rad + dist * shape, dist * slope / span
    q, dq = reference(traj, t_s)
    return q + (start_q_rad - traj.q0_rad), np.full(n, dq)


def excitation_current(traj: TrajectoryParams, t_s: float) -> float:
    """The current (A) a current excitation adds at ``t_s``; 0 for any other reference."""
    return excitation(traj, t_s)[0] if traj.excites_current else 0.0


def excitation(traj: TrajectoryParams, t_s: float) -> tuple[float, float]:
    """The excitation part of an excitation kind (value, rate) in its amplitude's unit, 0
    outside its time span."""
    tau = t_s - traj.t0_s
    if tau < 0.0 or (traj.duration_s is not None and tau >= traj.duration_s):
        return 0.0, 0.0
    if traj.kind == "chirp":
        span = traj.duration_s
        sweep = (traj.f1_hz - traj.f0_hz) / span
        phase = 2.0 * math.pi * (traj.f0_hz * tau + 0.5 * sweep * tau * tau)
        rate = 2.0 * math.pi * (traj.f0_hz + sweep * tau)
        e, de = traj.amplitude * math.sin(phase), traj.amplitude * rate * math.cos(phase)
    elif traj.kind == "prbs":
        # the small offset keeps a clock edge that falls on a cycle from rounding below it
        n = int(math.floor(tau / traj.clock_s + 1e-9))
        e, de = traj.amplitude * traj.prbs_levels[n % PRBS_PERIOD], 0.0
    else:
        e = sum(a * math.sin(w * tau + p) for w, a, p in traj.components)
        de = sum(a * w * math.cos(w * tau + p) for w, a, p in traj.components)
    if traj.fade_s > 0.0 and tau < traj.fade_s:
        shape, slope = _min_jerk_shape(tau / traj.fade_s)
        return shape * e, shape * de + slope / traj.fade_s * e
    return e, de


def _min_jerk_shape(tau: float) -> tuple[float, float]:
    """10 tau^3 - 15 tau^4 + 6 tau^5 and its slope: zero velocity and acceleration at both ends."""
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2), 30.0 * tau**2 * (1.0 - tau) ** 2


def _min_jerk(traj: TrajectoryParams, t_s: float) -> tuple[float, float]:
    span = traj.t1_s - traj.t0_s
    if t_s <= traj.t0_s:
        return traj.q0_rad, 0.0
    if t_s >= traj.t1_s:
        return traj.q1_rad, 0.0
    tau = (t_s - traj.t0_s) / span
    dist = traj.q1_rad - traj.q0_rad
    shape, slope = _min_jerk_shape(tau)
    return traj.q0_rad + dist * shape, dist * slope / span
