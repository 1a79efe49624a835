"""A sweep's output folder: rows saved as they come, so an interrupted sweep leaves a valid
partial result that --resume completes.

    DIR/parts/part-NNNNNN.parquet   rows of finished chunks, each written atomically
    DIR/results.parquet             every row so far, sorted by member (merged at the end,
                                    and on Ctrl-C or SIGTERM)
    DIR/sweep.yaml                  the spec as run, seed, member count, the base scenario
                                    (what --resume must agree with), versions
    DIR/summary.txt                 counts and each metric's spread; the plots it made

A part is written to a temporary name and renamed, so a crash leaves whole parts only; the
merge rewrites results.parquet the same way.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dedc_hil.analysis.sweep.spec import METRICS, Spec

RESULTS = "results.parquet"
PARTS = "parts"


def _arrow():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def _write_atomic(table: Any, path: Path) -> None:
    _, pq = _arrow()
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


@dataclass
class ResultStore:
    out: Path
    _next_part: int = 0
    written: int = field(default=0)

    def __post_init__(self) -> None:
        existing = sorted((self.out / PARTS).glob("part-*.parquet"))
        self._next_part = 1 + max((int(p.stem.split("-")[1]) for p in existing), default=-1)

    def done_members(self) -> set[int]:
        """Members already saved (in results.parquet or a part)."""
        done: set[int] = set()
        for path in self._files():
            done.update(_read(path).column("member").to_pylist())
        return done

    def add(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        pa, _ = _arrow()
        (self.out / PARTS).mkdir(parents=True, exist_ok=True)
        path = self.out / PARTS / f"part-{self._next_part:06d}.parquet"
        _write_atomic(pa.Table.from_pylist(rows), path)
        self._next_part += 1
        self.written += len(rows)

    def merge(self) -> Any:
        """Rewrite results.parquet from everything saved, sorted by member; drop the parts."""
        pa, _ = _arrow()
        tables = [_read(p) for p in self._files()]
        if not tables:
            return None
        table = pa.concat_tables(tables, promote_options="default")
        order = np.argsort(np.asarray(table.column("member").to_pylist()), kind="stable")
        table = table.take(pa.array(order))
        _write_atomic(table, self.out / RESULTS)
        for p in (self.out / PARTS).glob("part-*.parquet"):
            p.unlink()
        return table

    def _files(self) -> list[Path]:
        files = sorted((self.out / PARTS).glob("part-*.parquet"))
        results = self.out / RESULTS
        return ([results] if results.is_file() else []) + files


def _read(path: Path) -> Any:
    _, pq = _arrow()
    return pq.read_table(path)


def read_results(out: str | Path) -> Any:
    return _read(Path(out) / RESULTS)


def versions() -> dict[str, str]:
    out = {}
    for name in ("dedc-hil", "numpy", "scipy", "pyarrow", "dask", "distributed"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def holds_rows(out: Path) -> bool:
    """Whether the folder holds a sweep's rows: merged, or parts a killed run left."""
    return (out / RESULTS).is_file() or any((out / PARTS).glob("part-*.parquet"))


def _identity(spec: Spec) -> dict[str, Any]:
    """What decides every member's row: a folder's rows are one sweep's only if these agree.
    Of the base scenario, what no row depends on is left out: its name and description."""
    base = {k: v for k, v in spec.base.items() if k not in ("name", "description")}
    return {
        "as_read": spec.text,
        "runs": spec.runs,
        "seed": spec.seed,
        "members": spec.n_members,
        "base_scenario": base,
    }


def _first_difference(there: Any, here: Any, path: str = "") -> str:
    """The dotted key where two plain documents first differ ("" at the top)."""
    if isinstance(there, dict) and isinstance(here, dict):
        for key in sorted(set(there) | set(here), key=str):
            if there.get(key) != here.get(key):
                return _first_difference(there.get(key), here.get(key), f"{path}.{key}")
    elif isinstance(there, list) and isinstance(here, list) and len(there) == len(here):
        for i, (a, b) in enumerate(zip(there, here, strict=True)):
            if a != b:
                return _first_difference(a, b, f"{path}[{i}]")
    return path.lstrip(".")


def resume_problem(spec: Spec, out: Path) -> str | None:
    """Why ``spec`` cannot complete the rows in ``out`` (another spec, --runs, seed or base
    scenario made them), or None."""
    try:
        record = yaml.safe_load((out / "sweep.yaml").read_text())
    except (OSError, yaml.YAMLError) as exc:
        return f"{out}/sweep.yaml: unreadable ({exc}): which sweep made these rows is not known"
    if not isinstance(record, dict):
        return f"{out}/sweep.yaml: not a sweep record"
    # a key the record lacks (a folder of before 2026-12-24 has no base_scenario) is not known
    differ = [k for k, v in _identity(spec).items() if k in record and record[k] != _plain(v)]
    if not differ:
        return None
    shown = ", ".join(
        f"{k} {record.get(k)!r} there, {_plain(v)!r} now"
        if k in ("runs", "seed", "members")
        else "the spec differs"
        if k == "as_read"
        else f"the base scenario's {_first_difference(record.get(k), _plain(v))} differs"
        for k, v in _identity(spec).items()
        if k in differ
    )
    return (
        f"{out} holds rows of another sweep ({shown}): --resume with what made them, or a "
        "new --out"
    )


def _plain(value: Any) -> Any:
    """As sweep.yaml reads back (YAML's types)."""
    return yaml.safe_load(yaml.safe_dump(value))


def write_sweep_yaml(spec: Spec, out: Path, engine: str) -> None:
    record = {
        "spec": spec.source,
        "base": spec.base_path,
        **_identity(spec),
        "grid_points": spec.n_grid,
        "metrics": {"after_s": spec.metrics.after_s, "diverged_rad": spec.metrics.diverged_rad},
        "engine": engine,
        "versions": versions(),
    }
    (out / "sweep.yaml").write_text(yaml.safe_dump(record, sort_keys=False))


def summary_text(spec: Spec, table: Any, plots: list[str], notes: list[str]) -> str:
    n = table.num_rows if table is not None else 0
    lines = [
        f"sweep {spec.source}: base {spec.base_path}",
        f"members: {n} of {spec.n_members} ({spec.n_grid} grid points x {spec.runs} runs, "
        f"seed {spec.seed})" + ("" if n == spec.n_members else "  PARTIAL: --resume completes"),
    ]
    if n:
        diverged = table.column("diverged").to_pylist()
        lines.append(
            f"diverged (max |q_ref - q| > {spec.metrics.diverged_rad} rad or not finite): "
            f"{sum(diverged)} of {n}"
        )
        lines.append(f"metrics after t >= {spec.metrics.after_s} s: min / median / max")
        for name in METRICS:
            if name not in table.column_names:
                continue
            x = np.asarray(table.column(name).to_pylist(), dtype=float)
            x = x[np.isfinite(x)]
            if x.size == 0:
                lines.append(f"  {name:28s} (none)")
                continue
            lines.append(
                f"  {name:28s} {_g(x.min())} / {_g(float(np.median(x)))} / {_g(x.max())}"
            )
    lines.extend(plots)
    lines.extend(notes)
    return "\n".join(lines) + "\n"


def _g(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.4g}"
