"""Figures of a sweep's results (matplotlib, the `plot` extra; imported only when drawing).

- map: two axes, a metric's median over the members of each cell (the other axes and the
  draws), and beside it the fraction of the cell's members that diverged;
- line: one axis, the metric's median against the value with the 10-90 % band and min-max.

A grid axis is taken value by value; a drawn axis in 10 bins of equal count; an axis drawn
per element (NAME[i] columns) by the mean of its elements.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dedc_hil.analysis.sweep.spec import Spec

MAX_LEVELS = 12
BINS = 10


def _axis_values(table: Any, name: str) -> np.ndarray:
    if name in table.column_names:
        return np.asarray(table.column(name).to_pylist(), dtype=float)
    cols = [c for c in table.column_names if c.startswith(f"{name}[")]
    return np.mean([np.asarray(table.column(c).to_pylist(), dtype=float) for c in cols], axis=0)


def _levels(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index of each member's level, the level values)."""
    unique = np.unique(x)
    if unique.size <= MAX_LEVELS:
        return np.searchsorted(unique, x), unique
    edges = np.quantile(x, np.linspace(0, 1, BINS + 1))
    index = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, BINS - 1)
    return index, 0.5 * (edges[:-1] + edges[1:])


def draw(spec: Spec, table: Any, out: Path) -> list[str]:
    """Write the plots the spec asks for; returns one line per file written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = spec.plot.get("metric", "tracking_after_max_rad")
    y = np.asarray(table.column(metric).to_pylist(), dtype=float)
    diverged = np.asarray(table.column("diverged").to_pylist(), dtype=bool)
    written = []
    pair = spec.plot.get("map")
    if pair:
        (ia, va), (ib, vb) = (_levels(_axis_values(table, n)) for n in pair)
        med = np.full((vb.size, va.size), np.nan)
        div = np.full((vb.size, va.size), np.nan)
        for i in range(va.size):
            for j in range(vb.size):
                cell = (ia == i) & (ib == j)
                if cell.any():
                    finite = y[cell][np.isfinite(y[cell])]
                    med[j, i] = np.median(finite) if finite.size else np.nan
                    div[j, i] = diverged[cell].mean()
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
        for ax, data, title in ((axes[0], med, metric), (axes[1], div, "diverged fraction")):
            im = ax.pcolormesh(np.arange(va.size + 1), np.arange(vb.size + 1), data,
                               shading="flat")
            ax.set_xticks(np.arange(va.size) + 0.5, [f"{v:.3g}" for v in va], rotation=45)
            ax.set_yticks(np.arange(vb.size) + 0.5, [f"{v:.3g}" for v in vb])
            ax.set_xlabel(pair[0])
            ax.set_ylabel(pair[1])
            ax.set_title(title)
            fig.colorbar(im, ax=ax)
        path = out / f"map_{pair[0]}_{pair[1]}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(f"plot: map of {metric} and the diverged region -> {path}")
    line = spec.plot.get("line")
    if line:
        index, levels = _levels(_axis_values(table, line))
        stats = []
        for i in range(levels.size):
            v = y[(index == i) & np.isfinite(y)]
            stats.append(np.percentile(v, [0, 10, 50, 90, 100]) if v.size else [np.nan] * 5)
        s = np.asarray(stats)
        fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
        ax.fill_between(levels, s[:, 0], s[:, 4], alpha=0.15, label="min-max")
        ax.fill_between(levels, s[:, 1], s[:, 3], alpha=0.3, label="10-90 %")
        ax.plot(levels, s[:, 2], "o-", label="median")
        ax.set_xlabel(line)
        ax.set_ylabel(metric)
        ax.legend()
        path = out / f"line_{line}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(f"plot: {metric} against {line} -> {path}")
    return written
