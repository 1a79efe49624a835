"""The log commands of `dedc-hil`: inspect, plot, replay, export, identify, and sweep
(analysis/sweep/command.py) (registered by dedc_hil.cli).

Each handler returns an exit code (0 done; replay: 1 when a command differs; identify: 1 when
a link cannot be identified) and raises
ConfigError for bad input, which the CLI prints as one line with exit 2. A log argument is a
file, a glob, or the `<stem>.mcap` name of a rotated set; a truncated log is read up to its
last whole chunk, and every command says how many cycles it recovered.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from dedc_hil.config import ConfigError, ExitCode
from dedc_hil.config.outputs import check_output_dir, check_output_file, output_errors


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "inspect",
        help="duration, rate, timing, gaps, events and control figures of a log",
        description="Read a log once and print its figures: a table, or --json (shape "
        "documented in dedc_hil/analysis/inspect.py, REPORT_DOC).",
    )
    p.add_argument("log", help="MCAP log, glob, or <stem>.mcap of a rotated set")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--after",
        type=float,
        metavar="S",
        help="tracking error also over t >= S (default: when the reference stops moving)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        default=0,
        help="decode in N worker processes (default 0; pays on an idle multi-core machine)",
    )
    p.add_argument(
        "--truth",
        action="append",
        metavar="TRUTH.mcap",
        help="an emulator's truth log (repeat: one per bus, merged by link; replaces the "
        "log's own /sim/truth)",
    )
    p.set_defaults(func=cmd_inspect)

    p = subparsers.add_parser(
        "plot",
        help="positions vs reference, currents, D_hat, disagreement; logs side by side",
    )
    p.add_argument("logs", nargs="+", help="one or more MCAP logs (one column each)")
    p.add_argument("-o", "--out", required=True, help="image file (.png, .pdf, .svg)")
    p.add_argument("--title", action="append", help="column title (repeat once per log)")
    p.add_argument(
        "--max-points", type=int, default=20_000, help="rows kept per log (default 20000)"
    )
    p.add_argument(
        "--truth",
        action="append",
        metavar="TRUTH.mcap",
        help="with one log: an emulator's truth log (repeat: one per bus, merged by link)",
    )
    p.set_defaults(func=cmd_plot)

    p = subparsers.add_parser(
        "replay",
        help="re-run the control core on a log's measurements; exit 0 if every command "
        "matches bit for bit, 1 if not",
    )
    p.add_argument("log", help="MCAP log, glob, or <stem>.mcap of a rotated set")
    p.add_argument("--config", help="scenario YAML to replay with (default: the log's own)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser(
        "export", help="a log as CSV (one file per topic) or as a candump log for canplayer"
    )
    p.add_argument("log", help="MCAP log, glob, or <stem>.mcap of a rotated set")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--csv", metavar="DIR", help="write cycle/sim_truth/events/can.csv here")
    what.add_argument("--candump", metavar="FILE", help="write /can frames as a candump log")
    p.add_argument(
        "--interface", default="vcan0", help="interface name in the candump log (default vcan0)"
    )
    p.add_argument(
        "--direction",
        choices=("both", "rx", "tx"),
        default="both",
        help="which /can frames go to the candump log (default both)",
    )
    p.add_argument(
        "--truth",
        action="append",
        metavar="TRUTH.mcap",
        help="with --csv: sim_truth.csv from these truth logs (one per bus, merged by link)",
    )
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser(
        "identify",
        help="fit each link's K/J, B/J, c/J, m g l/J (95 %% intervals, free-run NRMSE) from a log",
        description="Fit J q'' + B q' + c sign(q') + m g l cos(q) = K u per link from /cycle's q "
        "and u (method: dedc_hil/analysis/identify.py). Exit 1 when a link cannot be identified.",
    )
    p.add_argument("log", help="MCAP log, glob, or <stem>.mcap of a rotated set")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--after", type=float, default=0.0, metavar="S", help="use cycles t >= S")
    p.add_argument("--out", metavar="PLANT.yaml", help="write a scenario `plant:` fragment")
    p.add_argument(
        "--K",
        metavar="K1[,K2,...]",
        help="torque constant(s), N·m/A, one or one per link (default: the log's scenario)",
    )
    p.add_argument(
        "--window",
        type=float,
        metavar="S",
        help="integration window (default 0.2 s or 50 periods, the longer; 30 periods at least)",
    )
    p.set_defaults(func=cmd_identify)

    from dedc_hil.analysis.sweep import command as sweep_command

    sweep_command.register(subparsers)


# -- opening logs with one-line errors -------------------------------------------------------


def _resolve(spec: str) -> list[Path]:
    from dedc_hil.recorder.reader import resolve_paths

    try:
        return resolve_paths(spec)
    except FileNotFoundError as exc:
        raise ConfigError(str(exc)) from None


def _guarded(fn: Any, where: str, *args: Any, **kwargs: Any) -> Any:
    """Run a reading function; a file that is not MCAP becomes one line, not a traceback."""
    from mcap.exceptions import McapError

    from dedc_hil.recorder.mcap_walk import LogSetError
    from dedc_hil.recorder.truth_merge import TruthMergeError

    try:
        return fn(*args, **kwargs)
    except (TruthMergeError, LogSetError) as exc:
        raise ConfigError(str(exc)) from None
    except McapError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except IsADirectoryError as exc:
        if exc.filename is not None and Path(exc.filename) not in _log_files(where):
            raise ConfigError(f"{exc.filename}: is a directory") from None  # an output
        raise ConfigError(f"{where}: is a directory, not an MCAP file") from None
    except PermissionError as exc:
        # the file it names: the log, or an output the command writes
        raise ConfigError(f"{exc.filename or where}: {exc.strerror}") from None


def _log_files(where: str) -> list[Path]:
    from dedc_hil.recorder.paths import resolve_paths

    try:
        return resolve_paths(where)
    except FileNotFoundError:
        return []


def _recovered_note(files: list[Any]) -> str | None:
    """One line for a truncated log: how many cycles it gave up and where it was cut."""
    bad = [f for f in files if not f.complete]
    if not bad:
        return None
    cycles = sum(f.topic_counts.get("/cycle", 0) for f in files)
    f = bad[0]
    return (
        f"truncated log: recovered {cycles} cycles ({f.path}: readable to byte "
        f"{f.good_bytes} of {f.size_bytes}: {f.error or 'no footer'})"
    )


def _emit(text: str) -> None:
    try:
        print(text, flush=True)
    except BrokenPipeError:
        # `inspect LOG --json | head`: the reader left; not an error of this command.
        sys.stdout = open(os.devnull, "w")  # the interpreter flushes stdout at exit


# -- handlers ---------------------------------------------------------------------------------


def cmd_inspect(args: argparse.Namespace) -> int:
    from dedc_hil.analysis.inspect import inspect_log
    from dedc_hil.analysis.inspect_table import format_table

    if args.jobs < 0:
        raise ConfigError(f"--jobs: must be >= 0, got {args.jobs}")
    if args.after is not None and not math.isfinite(args.after):
        raise ConfigError(f"--after: must be a finite number of seconds, got {args.after}")
    paths = _resolve(args.log)
    truth = [_resolve(t) for t in args.truth or ()]
    report = _guarded(
        inspect_log, args.log, paths, after_s=args.after, workers=args.jobs, truth_paths=truth
    )
    _emit(json.dumps(report, indent=2) if args.json else format_table(report))
    return ExitCode.OK


def cmd_plot(args: argparse.Namespace) -> int:
    try:
        from dedc_hil.analysis.plot import plot_logs
    except ModuleNotFoundError as exc:  # matplotlib is the `plot` extra, not a service dependency
        if (exc.name or "").partition(".")[0] != "matplotlib":
            raise
        raise ConfigError("matplotlib is not installed: pip install 'dedc-hil[plot]'") from None

    if args.title and len(args.title) != len(args.logs):
        raise ConfigError(f"--title: give one per log ({len(args.logs)}), got {len(args.title)}")
    if args.max_points < 2:
        raise ConfigError(f"--max-points: must be >= 2, got {args.max_points}")
    if args.truth and len(args.logs) != 1:
        raise ConfigError(f"--truth: goes with one log, got {len(args.logs)}")
    out = Path(args.out)
    check_output_file(out, "--out")  # before every log is read and drawn, not after
    from matplotlib.backend_bases import FigureCanvasBase

    kinds = FigureCanvasBase.get_supported_filetypes()  # what savefig writes, by suffix
    if out.suffix.lstrip(".").lower() not in kinds:
        what = "no suffix" if not out.suffix else f"suffix {out.suffix}"
        raise ConfigError(
            f"--out: {out.name}: {what}; matplotlib writes {', '.join(sorted(kinds))}, by "
            "the suffix (e.g. plot.png)"
        )
    specs = [_resolve(log) for log in args.logs]
    truth = [_resolve(t) for t in args.truth or ()]
    with output_errors(out, "--out"):
        logs = _guarded(
            plot_logs,
            ", ".join(args.logs),
            specs,
            out,
            titles=args.title,
            max_points=args.max_points,
            truth_paths=truth,
        )
    for spec, log in zip(args.logs, logs, strict=True):
        note = _recovered_note(log.files)
        truth = f", {log.n_truth} truth samples" if log.n_truth else ""
        print(f"plot: {spec}: {log.n_cycles} cycles{truth}" + (f"; {note}" if note else ""))
    print(f"plot: -> {out}")
    return ExitCode.OK


def cmd_replay(args: argparse.Namespace) -> int:
    from dedc_hil.analysis.replay import format_result, replay_log
    from dedc_hil.config import load_scenario

    paths = _resolve(args.log)
    scenario = load_scenario(args.config) if args.config else None
    result = _guarded(
        replay_log, args.log, paths, scenario=scenario, config_source=args.config or None
    )
    _emit(json.dumps(result.as_dict(), indent=2) if args.json else format_result(result))
    return ExitCode.OK if result.matched else ExitCode.FAULT


def cmd_export(args: argparse.Namespace) -> int:
    from dedc_hil.analysis.export import CSV_NAMES, export_candump, export_csv

    paths = _resolve(args.log)
    if args.truth and not args.csv:
        raise ConfigError("--truth: goes with --csv")
    truth = [_resolve(t) for t in args.truth or ()]
    if args.csv:
        out = Path(args.csv)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--csv: {out} exists and is not a folder")
        if not out.parent.is_dir():
            raise ConfigError(f"--csv: folder {out.parent} does not exist")
        # export_csv makes DIR where it is not there yet
        check_output_dir(out, tuple(CSV_NAMES.values()), "--csv")
        with output_errors(out, "--csv"):
            result = _guarded(export_csv, args.log, paths, out, truth)
        for topic, path in result.outputs.items():
            print(f"export: {topic}: {result.rows[topic]} rows -> {path}")
    else:
        out = Path(args.candump)
        check_output_file(out, "--candump")
        directions = ("rx", "tx") if args.direction == "both" else (args.direction,)
        with output_errors(out, "--candump"):
            result = _guarded(
                export_candump,
                args.log,
                paths,
                out,
                interface=args.interface,
                directions=directions,
            )
        print(f"export: /can: {result.rows['/can']} frames -> {out}")
    note = _recovered_note(result.files)
    if note:
        print(f"export: {note}")
    return ExitCode.OK


def cmd_identify(args: argparse.Namespace) -> int:
    from dedc_hil.analysis import identify

    K = None
    if args.K:
        try:
            K = [float(v) for v in args.K.split(",")]
        except ValueError:
            raise ConfigError(
                f"--K: expected numbers separated by commas, got {args.K!r}"
            ) from None
        if not all(0 < k < math.inf for k in K):
            raise ConfigError(f"--K: must be finite and > 0, got {args.K}")
    if args.window is not None and not 0 < args.window < math.inf:
        raise ConfigError(f"--window: must be finite and > 0, got {args.window}")
    if not math.isfinite(args.after):
        raise ConfigError(f"--after: must be a finite number of seconds, got {args.after}")
    if args.out:  # before the fit: a long log takes minutes
        check_output_file(args.out, "--out")
    settings = identify.Settings(window_s=args.window, after_s=args.after)
    paths = _resolve(args.log)
    result = _guarded(identify.identify_log, args.log, paths, settings, K)
    _emit(json.dumps(result.as_dict(), indent=2) if args.json else identify.format_table(result))
    if not result.ok:
        for f in result.links:
            if f.problem is not None:
                print(f"dedc-hil identify: {f.problem}", file=sys.stderr)
        return ExitCode.FAULT
    if args.out:
        text = identify.plant_fragment(result)
        with output_errors(args.out, "--out"):
            Path(args.out).write_text(text)
        print(f"identify: plant -> {args.out}", file=sys.stderr if args.json else sys.stdout)
    return ExitCode.OK
