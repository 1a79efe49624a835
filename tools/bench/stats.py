"""What every benchmark of tools/bench returns: rows of figures, notes, and raw numbers.

A `Section` is one benchmark's result: rows for the figures table (dedc-hil's figure, the
reference measured in the same run, their ratio, the target and whether it was met), notes
that say how it was measured and why a target was missed, and `data` (plain numbers, for
``--json``). Formatting lives here once so every benchmark prints the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Spread:
    """Median, p99 and max of a sample (any unit; the caller names it)."""

    median: float
    p99: float
    max: float
    n: int

    @classmethod
    def of(cls, values) -> Spread:
        a = np.asarray(values, dtype=np.float64)
        if a.size == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        return cls(float(np.median(a)), float(np.percentile(a, 99)), float(a.max()), int(a.size))

    def text(self, unit: str, digits: int = 1) -> str:
        f = f"{{:.{digits}f}}"
        return (
            f"median {f.format(self.median)} / p99 {f.format(self.p99)} / "
            f"max {f.format(self.max)} {unit}"
        )

    def as_dict(self) -> dict[str, float]:
        return {"median": self.median, "p99": self.p99, "max": self.max, "n": self.n}


@dataclass(frozen=True)
class Row:
    figure: str
    value: str
    reference: str = ""
    ratio: str = ""
    target: str = ""
    verdict: str = ""  # "met", "MISSED", "" (no target)


@dataclass
class Section:
    key: str  # "1".."7" as in the issue
    title: str
    rows: list[Row] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    data: dict = field(default_factory=dict)
    skipped: str = ""  # why the benchmark did not run here

    def add(self, *args, **kwargs) -> Row:
        row = Row(*args, **kwargs)
        self.rows.append(row)
        return row


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def ratio_text(value: float, reference: float, unit: str = "x") -> str:
    if not (reference and np.isfinite(reference) and np.isfinite(value)):
        return "n/a"
    return f"{value / reference:.2f}{unit}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def markdown(sections: list[Section]) -> str:
    """The figures table (one block for every section) and each section's notes below it."""
    lines = [
        "| # | figure | dedc-hil | reference (same run) | ratio | target | |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in sections:
        if s.skipped:
            lines.append(f"| {s.key} | {_cell(s.title)} | skipped: {_cell(s.skipped)} | | | | |")
            continue
        for r in s.rows:
            cells = (r.figure, r.value, r.reference, r.ratio, r.target, r.verdict)
            lines.append(f"| {s.key} | " + " | ".join(_cell(c) for c in cells) + " |")
    out = ["\n".join(lines), ""]
    for s in sections:
        if s.notes:
            out.append(f"**{s.key}. {s.title}**")
            out.append("")
            out.extend(f"- {n}" for n in s.notes)
            out.append("")
    return "\n".join(out)
