"""`dedc-hil plot`: positions against the reference, currents, D_hat and disagreement.

One column per log, so fig9a/b/c side by side read like the paper's Fig. 9; the emulator's
truth (/sim/truth) is overlaid dashed where the log has it (or, with `truth_paths`, the truth
logs of every bus merged by link). Up to six links each has a colour of its own; beyond six,
each group of links is a band with its mean (`analysis/links.py`). Logs are read in one streaming
pass and thinned to at most `max_points` rows (every k-th row, k doubling as the log grows),
so an hour-long log plots in bounded memory.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dedc_hil.analysis.figures import draw_links, draw_truth, link_colour, plt
from dedc_hil.analysis.links import group_label, link_groups
from dedc_hil.recorder.reader import FileStatus, LogScan, PathSpec
from dedc_hil.recorder.schemas import CYCLE, TRUTH
from dedc_hil.recorder.truth_merge import TruthMerge

PLOT_CYCLE_FIELDS = ("t", "q", "q_ref", "u", "d_hat")
PLOT_TRUTH_FIELDS = ("t", "q", "i")
DEFAULT_MAX_POINTS = 20_000
MAX_PAIRS_DRAWN = 6  # more pairs than this: the largest and the mean over pairs


class Thinner:
    """Keeps every k-th row of a stream of column batches; k doubles to stay under a bound."""

    def __init__(self, names: Sequence[str], max_points: int) -> None:
        self.names = tuple(names)
        self.max_points = max(2, max_points)
        self.stride = 1
        self.seen = 0
        self._kept: dict[str, list[np.ndarray]] = {name: [] for name in self.names}
        self._count = 0

    def add(self, part: Any) -> None:
        n = len(part)
        index = self.seen + np.arange(n)
        keep = index % self.stride == 0
        for name in self.names:
            self._kept[name].append(getattr(part, name)[keep])
        self._count += int(keep.sum())
        self.seen += n
        if self._count > 2 * self.max_points:
            self._halve()

    def _halve(self) -> None:
        columns = self.columns()
        # Rows kept so far are the multiples of the stride; keep the multiples of twice it.
        self.stride *= 2
        rows = slice(0, None, 2)
        self._kept = {name: [columns[name][rows]] for name in self.names}
        self._count = len(next(iter(self._kept.values()))[0])

    def columns(self) -> dict[str, np.ndarray]:
        return {
            name: (np.concatenate(parts) if parts else np.empty(0))
            for name, parts in self._kept.items()
        }


@dataclass
class PlotLog:
    path: str
    metadata: dict[str, str]
    cycles: dict[str, np.ndarray]
    truth: dict[str, np.ndarray]
    files: list[FileStatus] = field(default_factory=list)
    n_cycles: int = 0
    n_truth: int = 0

    @property
    def title(self) -> str:
        return self.metadata.get("scenario") or Path(self.path).stem


def load_for_plot(
    path: PathSpec,
    max_points: int = DEFAULT_MAX_POINTS,
    truth_paths: Sequence[PathSpec] | None = None,
) -> PlotLog:
    """A log thinned for drawing; with `truth_paths` (one emulator's truth log per bus) the
    truth is theirs merged by link (`TruthMerge`) instead of the log's own /sim/truth."""
    scan = LogScan(path, batch=16384)
    cycles = Thinner(PLOT_CYCLE_FIELDS, max_points)
    truth = Thinner(PLOT_TRUTH_FIELDS, max_points)
    topics = {CYCLE.topic} | (set() if truth_paths else {TRUTH.topic})
    for topic, part in scan.parts(
        topics, cycle_fields=PLOT_CYCLE_FIELDS, truth_fields=PLOT_TRUTH_FIELDS
    ):
        (cycles if topic == CYCLE.topic else truth).add(part)
    if truth_paths:
        n_links = cycles.columns()["q"].shape[1] if cycles.seen else None
        for part in TruthMerge(truth_paths, n_links=n_links, fields_=PLOT_TRUTH_FIELDS):
            truth.add(part)
    return PlotLog(
        path=str(path),
        metadata=dict(scan.metadata),
        cycles=cycles.columns() if cycles.seen else {},
        truth=truth.columns() if truth.seen else {},
        files=scan.files,
        n_cycles=cycles.seen,
        n_truth=truth.seen,
    )


def figure(logs: Sequence[PlotLog], titles: Sequence[str] | None = None) -> Any:
    """Four rows (position, current, D_hat, disagreement), one column per log."""
    titles = list(titles) if titles else [log.title for log in logs]
    fig, axes = plt.subplots(
        4, len(logs), figsize=(5.2 * len(logs), 11), sharex="col", squeeze=False
    )
    for col, (log, title) in enumerate(zip(logs, titles, strict=True)):
        ax_q, ax_u, ax_d, ax_dis = axes[:, col]
        c, tr = log.cycles, log.truth
        if log.files and any(not f.complete for f in log.files):
            title += f"\n(truncated: {log.n_cycles} cycles recovered)"
        ax_q.set_title(title, fontsize=10)
        if not c and not tr:
            ax_q.text(0.5, 0.5, "no /cycle or /sim/truth", ha="center", transform=ax_q.transAxes)
            continue
        if c:
            ax_q.plot(c["t"], c["q_ref"][:, 0], color="tab:red", lw=2.0, label="reference")
            draw_links(ax_q, c["t"], c["q"])
            draw_links(ax_u, c["t"], c["u"], lw=0.8, legend=False)
            draw_links(ax_d, c["t"], c["d_hat"], lw=0.8, legend=False)
        if tr and c:
            draw_truth(ax_q, tr["t"], tr["q"])
            draw_truth(ax_u, tr["t"], tr["i"])
        elif tr:  # an emulator's truth log alone: its links drawn as the cycles would be
            draw_links(ax_q, tr["t"], tr["q"])
            draw_links(ax_u, tr["t"], tr["i"], lw=0.8, legend=False)
        q = c["q"] if c else tr["q"]
        _disagreement(ax_dis, c["t"] if c else tr["t"], q)
        ax_q.set_ylabel("position (rad)")
        ax_u.set_ylabel("commanded current u (A)")
        ax_d.set_ylabel("D_hat (A)")
        ax_dis.set_ylabel("disagreement (rad)")
        ax_dis.set_xlabel("t (s)")
        for ax in (ax_q, ax_u, ax_d, ax_dis):
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def _disagreement(ax: Any, t: np.ndarray, q: np.ndarray) -> None:
    """|q_i - q_j|: every pair when there are few, else the largest and the mean over pairs;
    with groups (analysis/links.py) also the largest within each group."""
    n_links = q.shape[1]
    if n_links < 2:
        ax.text(0.5, 0.5, "one link", ha="center", transform=ax.transAxes)
        return
    pairs = [(i, j) for i in range(n_links) for j in range(i + 1, n_links)]
    d = np.abs(q[:, [i for i, _ in pairs]] - q[:, [j for _, j in pairs]])
    if len(pairs) <= MAX_PAIRS_DRAWN:
        for k, (i, j) in enumerate(pairs):
            ax.plot(t, d[:, k], lw=0.8, label=f"|q{i + 1} - q{j + 1}|")
        return
    ax.plot(t, d.max(axis=1), color="k", lw=0.8, label="max over all pairs")
    ax.plot(t, d.mean(axis=1), color="grey", lw=0.8, label="mean over all pairs")
    for g, links in enumerate(link_groups(n_links) or ()):
        within = [k for k, (i, j) in enumerate(pairs) if i in links and j in links]
        if within:
            ax.plot(
                t,
                d[:, within].max(axis=1),
                color=link_colour(g),
                lw=0.7,
                label=f"max within {group_label(links)}",
            )


def plot_logs(
    paths: Sequence[PathSpec],
    out: str | Path,
    *,
    titles: Sequence[str] | None = None,
    max_points: int = DEFAULT_MAX_POINTS,
    truth_paths: Sequence[PathSpec] | None = None,
) -> list[PlotLog]:
    """`truth_paths`: several truth logs merged by link, for a single log only."""
    if truth_paths and len(paths) != 1:
        raise ValueError("truth logs go with one log")
    logs = [load_for_plot(p, max_points, truth_paths) for p in paths]
    fig = figure(logs, titles)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return logs
