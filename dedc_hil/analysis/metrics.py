"""Control metrics of a run, defined once: tracking error, disagreement, D_hat, saturation.

Pure code: `ControlMetrics` is folded over /cycle batches (`add`), so a log of any length
takes bounded memory, or built from whole columns (`ControlMetrics.of`). `dedc-hil inspect`,
the demo summary, tools/fig10.py and tools/paper_figures.py all read their numbers from it.

Definitions, per link j over the cycles k of the run; "after" means the cycles with
t >= `after_s` (the settled part of a run):

- tracking error e = q_ref - q (rad): max |e| and RMS = sqrt(sum e^2 / n);
- disagreement of the pair (i, j) = |q_i - q_j| (rad): max, RMS and the last cycle's value;
  the worst pair of a cycle, max_ij |q_i - q_j| = max_j q_j - min_j q_j, and the first time
  it peaked (`worst_rad`, `worst_t_s`);
- D_hat final: the last cycle's estimate (A);
- |u| max (A); saturated cycles per link and, with `period_s`, saturated time (s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Pairwise differences are computed in blocks of at most this many (row, pair) values.
_PAIR_BLOCK = 1 << 21


@dataclass
class Running:
    """max |x|, sum of x^2 and count, per column."""

    n: int = 0
    max_abs: np.ndarray | None = None
    sum_sq: np.ndarray | None = None

    def add(self, x: np.ndarray) -> None:
        if x.shape[0] == 0:
            return
        m = np.abs(x).max(axis=0)
        s = np.einsum("ij,ij->j", x, x)
        if self.max_abs is None:
            self.max_abs, self.sum_sq = m, s
        else:
            self.max_abs = np.maximum(self.max_abs, m)
            self.sum_sq = self.sum_sq + s
        self.n += x.shape[0]

    @property
    def rms(self) -> np.ndarray | None:
        return None if self.sum_sq is None else np.sqrt(self.sum_sq / self.n)

    def max_list(self, width: int) -> list[float | None]:
        return [None] * width if self.max_abs is None else _floats(self.max_abs)

    def rms_list(self, width: int) -> list[float | None]:
        rms = self.rms
        return [None] * width if rms is None else _floats(rms)


@dataclass
class Disagreement:
    """|q_i - q_j| for every pair of links i < j, folded in."""

    n_links: int
    n: int = 0
    max_abs: np.ndarray | None = None  # per pair
    sum_sq: np.ndarray | None = None
    final: np.ndarray | None = None
    worst_rad: float | None = None  # max over cycles of the worst pair
    worst_t_s: float | None = None

    def __post_init__(self) -> None:
        n = self.n_links
        self.pairs = np.array(
            [(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64
        ).reshape(-1, 2)

    def add(self, q: np.ndarray, t: np.ndarray) -> None:
        if q.shape[0] == 0:
            return
        self.n += q.shape[0]
        spread = np.max(q, axis=1) - np.min(q, axis=1)
        k = int(np.argmax(spread))
        if self.worst_rad is None or spread[k] > self.worst_rad:
            self.worst_rad, self.worst_t_s = float(spread[k]), float(t[k])
        pairs = self.pairs
        if pairs.shape[0] == 0:
            return
        if self.max_abs is None:
            self.max_abs = np.zeros(pairs.shape[0])
            self.sum_sq = np.zeros(pairs.shape[0])
        rows = max(1, _PAIR_BLOCK // pairs.shape[0])
        for start in range(0, q.shape[0], rows):
            block = q[start : start + rows]
            d = block[:, pairs[:, 0]] - block[:, pairs[:, 1]]
            self.max_abs = np.maximum(self.max_abs, np.abs(d).max(axis=0))
            self.sum_sq += np.einsum("ij,ij->j", d, d)
        self.final = np.abs(q[-1, pairs[:, 0]] - q[-1, pairs[:, 1]])

    @property
    def rms(self) -> np.ndarray | None:
        return None if self.sum_sq is None else np.sqrt(self.sum_sq / self.n)

    @property
    def max_rad(self) -> float | None:
        """The largest disagreement of any pair in any cycle."""
        return None if self.max_abs is None else float(self.max_abs.max())


@dataclass
class ControlMetrics:
    """The module's metrics over the cycles added so far; see the module docstring."""

    after_s: float = 0.0
    period_s: float | None = None
    count: int = 0
    n_links: int | None = None
    tracking: Running = field(default_factory=Running)
    tracking_after: Running = field(default_factory=Running)
    u: Running = field(default_factory=Running)
    disagreement: Disagreement | None = None
    disagreement_after: Disagreement | None = None
    saturated: np.ndarray | None = None  # cycles per link
    d_hat_final: np.ndarray | None = None

    def add(self, c: Any) -> None:
        """Fold in a batch of /cycle columns (a `recorder.Cycles` with t, q, q_ref, d_hat,
        u and saturated decoded)."""
        n = c.q.shape[0]
        if n == 0:
            return
        if self.n_links is None:
            self.n_links = c.q.shape[1]
            self.disagreement = Disagreement(self.n_links)
            self.disagreement_after = Disagreement(self.n_links)
            self.saturated = np.zeros(self.n_links, dtype=np.int64)
        elif c.q.shape[1] != self.n_links:
            raise ValueError(f"/cycle changes from {self.n_links} to {c.q.shape[1]} links")
        after = c.t >= self.after_s
        err = c.q_ref - c.q
        self.tracking.add(err)
        self.tracking_after.add(err[after])
        self.u.add(c.u)
        self.saturated += c.saturated.sum(axis=0)
        self.disagreement.add(c.q, c.t)
        self.disagreement_after.add(c.q[after], c.t[after])
        self.d_hat_final = c.d_hat[-1].copy()
        self.count += n

    @classmethod
    def of(cls, c: Any, *, after_s: float = 0.0, period_s: float | None = None) -> ControlMetrics:
        """The metrics of whole /cycle columns (e.g. `read_log(path).cycles`)."""
        metrics = cls(after_s=after_s, period_s=period_s)
        metrics.add(c)
        return metrics

    @property
    def saturated_s(self) -> np.ndarray | None:
        if self.saturated is None or self.period_s is None:
            return None
        return self.saturated * self.period_s


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in a]
