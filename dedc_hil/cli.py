"""``dedc-hil``: the command line (argparse subcommands). Exit codes: 0 done, 1 runtime fault
(drive or bus), 2 bad usage or config (one line naming file, field and problem)."""

from __future__ import annotations

import argparse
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
    from dedc_hil.recorder.writer import McapLog

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    if not out.parent.is_dir():
        raise ConfigError(f"--out: folder {out.parent} does not exist")
    simulate.check_start(scenario)  # before the log is opened: a refusal leaves no file
    metadata = {
        "version": __version__,
        "config": scenario_yaml(args.scenario),
        "scenario": scenario.name,
        "mode": "simulate",
    }
    with McapLog(out, metadata) as log:
        simulate.run(scenario, log, progress=True)
    print(f"simulate: {scenario.name}: {scenario.n_cycles} cycles -> {out}")
    return ExitCode.OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dedc-hil", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"dedc-hil {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("simulate", help="run a scenario offline (lockstep, no bus) to MCAP")
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--out", required=True, help="output MCAP file")
    p.set_defaults(func=_cmd_simulate)

    from dedc_hil.analysis import design_cmd

    design_cmd.register(sub)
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
        print(f"dedc-hil {args.command}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
