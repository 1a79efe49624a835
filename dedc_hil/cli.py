"""dedc-hil: fieldbus HIL controller (PD + disturbance estimator + consensus, CiA 402 drives).

The command line (argparse subcommands). Exit codes: 0 done, 1 runtime fault (drive or bus),
2 bad usage or config (one line naming file, field and problem)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from dedc_hil import __version__
from dedc_hil.config import ConfigError, ExitCode


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's own default is the same code)
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(ExitCode.USAGE)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dedc_hil import simulate
    from dedc_hil.config import load_scenario, scenario_yaml
    from dedc_hil.config.outputs import check_output_file, output_errors
    from dedc_hil.recorder.writer import McapLog

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    check_output_file(out, "--out")
    simulate.check_start(scenario)  # before the log is opened: a refusal leaves no file
    metadata = {
        "version": __version__,
        "config": scenario_yaml(args.scenario),
        "scenario": scenario.name,
        "mode": "simulate",
    }
    with output_errors(out, "--out"), McapLog(out, metadata) as log:
        try:
            simulate.run(scenario, log, progress=True)
        except simulate.Stopped as stop:
            print(f"simulate: {scenario.name}: stopped: {stop} -> {out}", file=sys.stderr)
            return ExitCode.FAULT
    print(f"simulate: {scenario.name}: {scenario.n_cycles} cycles -> {out}")
    return ExitCode.OK


def _cmd_config_export(args: argparse.Namespace) -> int:
    from dedc_hil.resources import export_config

    written = export_config(args.dir, force=args.force)
    print(f"config export: {len(written)} files -> {args.dir}")
    return ExitCode.OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dedc-hil", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"dedc-hil {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="run a scenario offline (lockstep, no bus) to MCAP")
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--out", required=True, help="output MCAP file")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("config", help="the shipped configuration")
    config_sub = p.add_subparsers(dest="config_command", required=True, parser_class=_Parser)
    p = config_sub.add_parser(
        "export",
        help="write the shipped configuration (daemon, emulator, EDS, DBC, scenarios, systemd "
        "unit) to DIR for editing, e.g. /etc/dedc-hil",
    )
    p.add_argument("dir", help="folder to write into (created)")
    p.add_argument("--force", action="store_true", help="overwrite files that exist")
    p.set_defaults(func=_cmd_config_export)

    from dedc_hil.analysis import design_args

    design_args.register(sub)
    from dedc_hil.analysis import commands as analysis_commands

    analysis_commands.register(sub)
    from dedc_hil.runtime import commands

    commands.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        from dedc_hil.runtime.logsetup import journal_prefix

        print(f"{journal_prefix(logging.ERROR)}dedc-hil {args.command}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
