"""The disturbance schedule of a scenario, evaluated per cycle.

Terms are held over ``[t_k, t_k+1)`` like the current. A term starting at ``t_s`` is on from
the first cycle ``k`` with ``k * period >= t_s`` (decided on integers, so 1.5 s at 1 kHz is
cycle 1500 exactly, whatever the rounding of 1.5/0.001).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dedc_hil.config import Disturbance, per_link

SIGNALS = ("d_in", "d_out", "mass")


@dataclass(frozen=True)
class DisturbanceValues:
    d_in_Nm: np.ndarray
    d_out_rad: np.ndarray
    mass_kg: np.ndarray


def _first_cycle(t_s: float, period_s: float) -> int:
    return math.ceil(t_s / period_s - 1e-9)


@dataclass(frozen=True)
class _Term:
    signal: str
    kind: str
    k_on: int
    k_end: int | None
    t_on_s: float
    t_end_s: float | None
    freq_hz: float
    value: np.ndarray  # (N,), zero on links the term does not touch


class Schedule:
    """Evaluates a scenario's disturbances; a pure function of the cycle index."""

    def __init__(self, terms: Sequence[Disturbance], n_links: int, period_s: float):
        self.n_links = n_links
        self.period_s = period_s
        self._terms = []
        self._last: tuple[int, DisturbanceValues] | None = None
        for d in terms:
            value = np.array(per_link(d.value, n_links), dtype=np.float64)
            if d.links is not None:
                mask = np.zeros(n_links, dtype=bool)
                mask[[i - 1 for i in d.links]] = True
                value = np.where(mask, value, 0.0)
            k_end = None if d.t_end_s is None else _first_cycle(d.t_end_s, period_s)
            self._terms.append(
                _Term(
                    d.signal,
                    d.kind,
                    _first_cycle(d.t_s, period_s),
                    k_end,
                    d.t_s,
                    d.t_end_s,
                    d.freq_hz,
                    value,
                )
            )

    def at(self, k: int) -> DisturbanceValues:
        # A cycle asks twice (the sample at t_k, then the inputs held over [t_k, t_k+1)).
        if self._last is not None and self._last[0] == k:
            return self._last[1]
        values = self._evaluate(k)
        self._last = (k, values)
        return values

    def _evaluate(self, k: int) -> DisturbanceValues:
        out = {s: np.zeros(self.n_links) for s in SIGNALS}
        t = k * self.period_s
        for term in self._terms:
            if k < term.k_on:
                continue
            if term.kind == "step":
                out[term.signal] += term.value
            elif term.kind == "pulse":
                if k < term.k_end:
                    out[term.signal] += term.value
            elif term.kind == "ramp":
                span = term.t_end_s - term.t_on_s
                frac = 1.0 if k >= term.k_end else (t - term.t_on_s) / span
                out[term.signal] += term.value * frac
            elif term.kind == "sine":
                if term.k_end is None or k < term.k_end:
                    phase = 2.0 * math.pi * term.freq_hz * (t - term.t_on_s)
                    out[term.signal] += term.value * math.sin(phase)
        return DisturbanceValues(out["d_in"], out["d_out"], out["mass"])
