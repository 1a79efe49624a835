"""`dedc-hil sweep SPEC.yaml --out DIR`: the spec's members, run and saved (registered by
analysis.commands). Every member is validated before the first one runs (a bad spec or
member is one line and exit 2, nothing computed). Ctrl-C saves what finished (exit 130), as
SIGTERM does (exit 143); --resume completes only rows the same spec, --runs, seed and base
scenario made."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from dedc_hil.config import ConfigError, ExitCode
from dedc_hil.config.outputs import check_output_dir, check_output_folder, output_errors

DEFAULT_BATCH = 200  # members per batched pass and per task (~120 MB at 5000 cycles): BENCHMARKS.md
PROGRESS_EVERY_S = 0.5


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="run many variants of a scenario (grid and/or seeded Monte Carlo) -> parquet",
        description="Members of a sweep spec (format: dedc_hil/analysis/sweep/spec.py) run "
        "by the core simulate runs, their figures as inspect computes them, one row each in "
        "DIR/results.parquet.",
    )
    p.add_argument("spec", help="sweep spec YAML (config/sweeps/ has examples)")
    p.add_argument("--out", metavar="DIR", help="output folder (created)")
    p.add_argument("--runs", type=int, metavar="N", help="Monte Carlo draws (overrides runs:)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="a local pool of N processes")
    where.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler")
    p.add_argument("--resume", action="store_true", help="skip members already in DIR")
    p.add_argument(
        "--batch",
        type=int,
        default=DEFAULT_BATCH,
        metavar="B",
        help=f"members per numpy pass and per task (default {DEFAULT_BATCH}; 1 = one "
        "simulate per member)",
    )
    p.add_argument("--member", type=int, metavar="K", help="with --print-scenario")
    p.add_argument(
        "--print-scenario", action="store_true", help="print member K's scenario YAML and exit"
    )
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    from dedc_hil.analysis.sweep.spec import load_spec, member_scenario, member_yaml

    spec = load_spec(args.spec)
    if args.runs is not None:
        spec = spec.with_runs(args.runs)
    if args.print_scenario or args.member is not None:
        if not (args.print_scenario and args.member is not None):
            raise ConfigError("--member and --print-scenario go together")
        sys.stdout.write(member_yaml(spec, args.member))
        return ExitCode.OK
    if not args.out:
        raise ConfigError("--out: needed (the output folder)")
    for name in ("workers", "batch"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ConfigError(f"--{name}: must be >= 1, got {value}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out: {out} exists and is not a folder")
    if not out.parent.is_dir():
        raise ConfigError(f"--out: folder {out.parent} does not exist")
    try:
        from dedc_hil.analysis.sweep import engines, results
    except ModuleNotFoundError as exc:
        raise ConfigError(f"{exc.name} is not installed: pip install 'dedc-hil[sweep]'") from None
    if results.holds_rows(out):
        if not args.resume:
            raise ConfigError(f"--out: {out} holds a sweep already (--resume to complete it)")
        problem = results.resume_problem(spec, out)
        if problem is not None:
            raise ConfigError(f"--resume: {problem}")
    _check_writable(out)
    store = results.ResultStore(out)
    done = store.done_members() if args.resume else set()
    todo = [k for k in range(spec.n_members) if k not in done]
    for k in todo:  # every member loads before anything runs
        member_scenario(spec, k)
    client = engines.connect(args.scheduler) if args.scheduler else None
    engine = (
        f"dask {args.scheduler}" if args.scheduler
        else f"pool of {args.workers}" if args.workers else "in-process"
    )
    with output_errors(out, "--out"):
        out.mkdir(exist_ok=True)
        results.write_sweep_yaml(spec, out, f"{engine}, batch {args.batch}")
    work = engines.chunks(todo, args.batch)
    if client is not None:
        stream = engines.dask_cluster(spec, work, args.batch, client)
    elif args.workers:
        stream = engines.process_pool(spec, work, args.batch, args.workers)
    else:
        stream = engines.in_process(spec, work, args.batch)
    progress = Progress(len(todo), len(done))
    interrupted = 0  # the exit code of a stop: 130 Ctrl-C, 143 SIGTERM (systemd, a scheduler)
    previous = _stop_on_sigterm()
    try:
        for rows in stream:
            # only the saving: an OSError of the engine (a Dask comm closing) is not --out's
            with output_errors(out, "--out"):
                store.add(rows)
            progress.update(len(rows))
    except KeyboardInterrupt as exc:
        interrupted = 143 if isinstance(exc, _Terminated) else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        close = getattr(stream, "close", None)
        if close is not None:
            close()
        if client is not None:
            client.close()
    progress.finish()
    with output_errors(out, "--out"):
        table = store.merge()
        plots, notes = [], []
        if not interrupted and table is not None:
            plots, notes = _plots(spec, table, out)
        (out / "summary.txt").write_text(results.summary_text(spec, table, plots, notes))
    n = 0 if table is None else table.num_rows
    print(f"sweep: {n} of {spec.n_members} members -> {out / results.RESULTS}")
    return interrupted or ExitCode.OK


def _check_writable(out: Path) -> None:
    """Before the first member runs: ``out`` takes new files (parts, results.parquet by a
    rename, the plots) and the files written over (sweep.yaml, summary.txt) can be; a folder
    not made yet (mkdir later) only needs its parent to take one."""
    check_output_dir(out, ("sweep.yaml", "summary.txt"), "--out")
    from dedc_hil.analysis.sweep.results import PARTS

    if (out / PARTS).exists():
        check_output_folder(out / PARTS, "--out")


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is: the finished rows merged, the summary written."""


def _stop_on_sigterm():
    """SIGTERM raises _Terminated in the main thread; the handler it replaces, or None."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def terminated(signum, frame):
        raise _Terminated()

    return signal.signal(signal.SIGTERM, terminated)


def _plots(spec: Any, table: Any, out: Path) -> tuple[list[str], list[str]]:
    if not (spec.plot.get("map") or spec.plot.get("line")):
        return [], []
    try:
        from dedc_hil.analysis.sweep import plots
    except ModuleNotFoundError:
        return [], ["plots: matplotlib is not installed: pip install 'dedc-hil[plot]'"]
    try:
        return plots.draw(spec, table, out), []
    except ModuleNotFoundError:
        return [], ["plots: matplotlib is not installed: pip install 'dedc-hil[plot]'"]


class Progress:
    """One stderr line, at most every PROGRESS_EVERY_S: members done and runs per second."""

    def __init__(self, total: int, skipped: int) -> None:
        self.total, self.skipped, self.done = total, skipped, 0
        self.started = self.last = time.monotonic()
        self.tty = sys.stderr.isatty()

    def update(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if now - self.last >= PROGRESS_EVERY_S or self.done == self.total:
            self.last = now
            self._print(now)

    def _print(self, now: float) -> None:
        rate = self.done / max(now - self.started, 1e-9)
        skipped = f" ({self.skipped} done before)" if self.skipped else ""
        line = f"sweep: {self.done}/{self.total}{skipped} members, {rate:.1f} runs/s"
        print(("\r" if self.tty else "") + line, end="" if self.tty else "\n",
              file=sys.stderr, flush=True)

    def finish(self) -> None:
        if self.tty:
            print(file=sys.stderr)
