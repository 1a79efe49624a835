"""The `run` and `demo` subcommands of `dedc-hil` (registered by dedc_hil.cli).

Exit codes as DESIGN.md: 0 done, 1 runtime fault (drive or bus), 2 bad usage or config. A
ConfigError raised here is printed as one line by the CLI, which exits 2.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from dedc_hil.config import ConfigError

DEFAULT_CONFIG = "config/dedc-hil.yaml"
MODES = ("lockstep", "realtime")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="the service: bring up the drives, run the controller every cycle, record to MCAP",
        description="Bring up the CiA 402 drives (NMT, SDO, CiA 402), run the control core "
        "every cycle, stop safely on SIGTERM or a fault, record every cycle. systemd "
        "Type=notify when $NOTIFY_SOCKET is set; SIGHUP reloads gains and limits.",
    )
    p.add_argument(
        "--config", help=f"daemon config (default {DEFAULT_CONFIG} when it exists, else built-in)"
    )
    p.add_argument("--scenario", help="scenario YAML (default: the config's `scenario`)")
    p.add_argument("--mode", choices=MODES, help="timing mode (default: the config's)")
    p.add_argument("--interface", help="python-can interface (socketcan, virtual, ...)")
    p.add_argument("--channel", help="python-can channel (vcan0, can0, ...)")
    p.add_argument(
        "--duration",
        type=float,
        help="seconds to run, 0 = until SIGTERM (default: the config's cycle.duration_s: 0 in "
        "config/dedc-hil.yaml; when unset, the scenario's duration_s)",
    )
    p.add_argument("--out", help="MCAP log file (default: record.folder/<scenario>_<time>.mcap)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="serve the cycle topics to Foxglove over WebSocket (default 127.0.0.1:8765)",
    )
    p.set_defaults(func=cmd_run)

    c = subparsers.add_parser(
        "check",
        help="validate the daemon config, scenario, drive profiles, EDS files and the log's "
        "folder (no bus)",
        description="Offline: the bus interfaces; every mapped object in its EDS, PDO-mappable "
        "with the right access and size; each PDO within 8 bytes; startup SDOs writable and in "
        "range; units; the bus load of the configured frames; the log's folder (record.folder, "
        "or --out's) takes a new file. One line per problem and exit 2, or a summary and exit "
        "0. `dedc-hil run` runs the same checks before it opens the bus.",
    )
    c.add_argument(
        "--config", help=f"daemon config (default {DEFAULT_CONFIG} when it exists, else built-in)"
    )
    c.add_argument("--scenario", help="scenario YAML (default: the config's `scenario`)")
    c.add_argument(
        "--out", help="the MCAP log file run will be given (default: check record.folder)"
    )
    c.set_defaults(func=cmd_check)

    d = subparsers.add_parser(
        "demo",
        help="emulator + daemon in one process on a virtual bus (fig9c, lockstep) and a summary",
        description="Run the embedded fig9c_consensus_de scenario (plus emulated drive units: "
        "2^20 increments/rev, 2.0 A rated) with the emulator and the daemon in one process, "
        "write an MCAP log and print a summary.",
    )
    d.add_argument("--scenario", help="scenario YAML instead of the embedded fig9c")
    d.add_argument("--out", default="demo.mcap", help="MCAP log file (default demo.mcap)")
    d.add_argument("--mode", choices=MODES, default="lockstep")
    d.add_argument("--interface", default="virtual", help="python-can interface (default virtual)")
    d.add_argument("--channel", help="python-can channel (default: a private virtual channel)")
    d.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    d.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default="warning")
    d.add_argument(
        "--live",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="HOST:PORT",
        help="serve the cycle topics to Foxglove over WebSocket (default 127.0.0.1:8765)",
    )
    d.set_defaults(func=cmd_demo)


def cmd_run(args: argparse.Namespace) -> int:
    from dedc_hil.runtime.daemon import Daemon
    from dedc_hil.runtime.daemon_config import load_config
    from dedc_hil.runtime.logsetup import setup_logging
    from dedc_hil.runtime.runplan import prepare

    config_path = args.config
    if config_path is None and Path(DEFAULT_CONFIG).is_file():
        config_path = DEFAULT_CONFIG
    cfg = load_config(config_path)
    setup_logging((args.log_level or cfg.log_level).upper(), stream=sys.stderr)
    if args.duration is not None and args.duration < 0:
        raise ConfigError(f"--duration: must be >= 0 (0 = until SIGTERM), got {args.duration}")
    plan = prepare(
        cfg,
        scenario_path=args.scenario,
        out=args.out,
        mode=args.mode,
        interface=args.interface,
        channel=args.channel,
        duration_s=args.duration,
        config_where=config_path or "built-in config",
    )
    with _live_view(args.live) as live:
        report = Daemon(plan, live=live).run()
    print(_run_summary(report, plan), file=sys.stderr)
    return int(report.exit_code)


def cmd_check(args: argparse.Namespace) -> int:
    from dedc_hil.config import ExitCode, load_controller_part
    from dedc_hil.runtime.daemon_config import load_config
    from dedc_hil.runtime.runplan import check_run

    config_path = args.config
    if config_path is None and Path(DEFAULT_CONFIG).is_file():
        config_path = DEFAULT_CONFIG
    where = config_path or "built-in config"
    cfg = load_config(config_path)
    scenario_path = args.scenario or cfg.scenario
    _, result = check_run(cfg, load_controller_part(scenario_path), where, args.out)
    for line in (*result.problems, *result.warnings):
        print(line, file=sys.stderr)
    if result.problems:
        return int(ExitCode.USAGE)
    print(f"dedc-hil check: {where} with {scenario_path}: OK: {result.summary(cfg)}")
    return int(ExitCode.OK)


@contextlib.contextmanager
def _live_view(address: str | None):
    """A started LiveView for --live (ConfigError, exit 2, for a bad address or a busy port),
    else None."""
    if address is None:
        yield None
        return
    from dedc_hil.recorder.live import LiveView, LiveViewError, parse_address

    try:
        view = LiveView(*parse_address(address)).start()
    except LiveViewError as exc:
        raise ConfigError(str(exc)) from None
    try:
        yield view
    finally:
        view.stop()


def _run_summary(report, plan) -> str:
    parts = [
        f"dedc-hil run: {plan.scenario.name}: {report.lifecycle[-1] if report.lifecycle else '?'}",
        f"{report.cycles} cycles"
        + (f" ({report.cycles / report.cycling_s:.0f}/s)" if report.cycling_s > 0 else ""),
    ]
    if plan.cfg.cycle.mode == "realtime":
        late = report.late_us
        parts.append(
            f"late p50/p99/max {late.get('p50', 0):.0f}/{late.get('p99', 0):.0f}/"
            f"{late.get('max', 0):.0f} us, overruns {report.overruns}"
        )
    parts.append(f"TPDOs held {report.missed_tpdo}")
    for channel, counts in report.bus_by_channel.items():  # several buses: the ones with news
        news = [f"{key} {n}" for key, n in counts.items() if n]
        if news:
            parts.append(f"bus {channel}: " + ", ".join(news))
    if report.fault:
        parts.append(f"fault: {report.fault}")
    parts.append(f"log {', '.join(report.log_paths) or '(none)'}")
    return "; ".join(parts)


def cmd_demo(args: argparse.Namespace) -> int:
    from dedc_hil.runtime.demo import DEMO_CHANNEL, run_demo
    from dedc_hil.runtime.logsetup import setup_logging

    setup_logging(args.log_level.upper(), stream=sys.stderr)
    out = Path(args.out)  # checked, as run's, by `runplan.prepare` before the bus is opened
    channel = args.channel
    if channel is None:
        channel = DEMO_CHANNEL if args.interface == "virtual" else "vcan0"
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration: must be > 0, got {args.duration}")
    from dedc_hil.fieldbus.bus import BusOpenError

    try:
        with _live_view(args.live) as live:
            report, text = run_demo(
                args.scenario,
                out,
                args.mode,
                args.interface,
                channel,
                duration_s=args.duration,
                live=live,
            )
    except BusOpenError as exc:
        print(f"dedc-hil demo: {exc}", file=sys.stderr)
        return 1
    print(text)
    return int(report.exit_code)
