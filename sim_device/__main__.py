"""``dedc-sim``: the CANopen CiA 402 drive emulator as its own process.

    dedc-sim [--config config/sim.yaml] [--scenario FILE] [--mode lockstep|realtime]
             [--interface socketcan] [--channel vcan0] [--truth FILE.mcap]
             [--control-socket PATH] [--duration S] [--links FIRST-LAST]
             [--node-ids 1,2,3] [-v]

One process serves one bus: with several buses, one dedc-sim per bus, each with the links
of the scenario behind its nodes (``--links 4-6 --node-ids 1,2,3`` on vcan1).

Exit codes: 0 done (SIGTERM / SIGINT / a control-socket "stop" / --duration end), 1 runtime
fault (the bus failed), 2 bad usage or config: one line naming file, field and problem.
SIGUSR1 injects the faults of ``faults.on_sigusr1`` from now; SIGUSR2 clears every fault.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from dedc_hil.config import ConfigError, ExitCode, to_plain

DEFAULT_CONFIG = "config/sim.yaml"
log = logging.getLogger("sim_device")


def default_config_path() -> Path:
    """The config without --config: ./config/sim.yaml where the working directory has one
    (a checkout), else the shipped sim.yaml (package data), so that dedc-sim runs with the
    same defaults from any folder; the schema's own are only the fallback of a file's keys."""
    if Path(DEFAULT_CONFIG).is_file():
        return Path(DEFAULT_CONFIG)
    from dedc_hil.resources import shipped

    return shipped("sim.yaml")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(ExitCode.USAGE)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="dedc-sim", description="CANopen CiA 402 (CST) drive emulator")
    p.add_argument(
        "--config",
        help=f"emulator settings (default {DEFAULT_CONFIG} if present, else the shipped sim.yaml)",
    )
    p.add_argument("--scenario", help="scenario YAML: links, period, disturbances, drive units")
    p.add_argument("--mode", choices=("lockstep", "realtime"))
    p.add_argument("--interface", help="python-can interface (socketcan, virtual, ...)")
    p.add_argument("--channel", help="python-can channel (vcan0, ...)")
    p.add_argument("--truth", help="record /sim/truth to this MCAP file")
    p.add_argument("--control-socket", help="AF_UNIX control socket path (mode 0600)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument(
        "--links", help="serve only these links of the scenario, FIRST-LAST (1-based): one bus's"
    )
    p.add_argument("--node-ids", help="the emulated node ids, comma-separated (default: config's)")
    p.add_argument(
        "-v", "--verbose", action="count", default=0, help="debug log, with canopen's SDO transfers"
    )
    return p


def _load(args: argparse.Namespace):
    from sim_device.config import (
        build_scenario,
        load_sim_config,
        parse_links,
        with_overrides,
    )

    cfg = load_sim_config(default_config_path() if args.config is None else args.config)
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration: must be > 0, got {args.duration}")
    node_ids = None
    if args.node_ids is not None:
        try:
            node_ids = tuple(int(n) for n in args.node_ids.split(","))
        except ValueError:
            raise ConfigError(f"--node-ids: {args.node_ids!r} is not N,N,...") from None
    cfg = with_overrides(
        cfg, mode=args.mode, interface=args.interface, channel=args.channel, node_ids=node_ids
    )
    problem = cfg.check()
    if problem:
        raise ConfigError(f"--node-ids: {problem[0]}: {problem[1]}")
    if args.truth is not None:
        from dataclasses import replace

        cfg = replace(cfg, truth=replace(cfg.truth, enabled=True, path=args.truth))
    if args.control_socket is not None:
        from dataclasses import replace

        cfg = replace(cfg, faults=replace(cfg.faults, control_socket=args.control_socket))
    if cfg.eds is not None and not Path(cfg.eds).is_file():
        raise ConfigError(f"{args.config or 'sim config'}: eds: file {cfg.eds} not found")
    links = parse_links(args.links) if args.links is not None else None
    scenario = build_scenario(cfg, args.scenario, links)
    if cfg.truth.enabled:  # before the bus is opened
        from dedc_hil.config.outputs import check_output_file

        check_output_file(cfg.truth.path, _truth_where(args))
    return cfg, scenario


def _truth_where(args: argparse.Namespace) -> str:
    if args.truth is not None:
        return "--truth"
    return f"{args.config or default_config_path()}: truth.path"


def _truth_sink(cfg, scenario, args):
    from sim_device.config import parse_links
    from sim_device.truth import McapTruth, NullTruth

    if not cfg.truth.enabled:
        return NullTruth()
    import dataclasses

    import yaml

    from dedc_hil import __version__

    config_text = yaml.safe_dump(to_plain(dataclasses.asdict(cfg)), sort_keys=False)
    metadata = {
        "version": __version__,
        "config": config_text,
        "scenario": scenario.name,
        "mode": cfg.mode,
    }
    if args.links is not None:
        # Which of the scenario's links this emulator's /sim/truth columns are (1-based):
        # `inspect` merges the truth logs of one emulator per bus by these.
        first, _ = parse_links(args.links)
        metadata["links"] = json.dumps(list(range(first, first + scenario.n_links)))
        metadata["channel"] = cfg.channel
    return McapTruth(cfg.truth.path, metadata)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose + 1, 2)  # default INFO, -v DEBUG
    logging.basicConfig(
        level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr
    )
    if not args.verbose:  # canopen's SDO server logs every transfer at INFO: ~100 lines a boot
        logging.getLogger("canopen").setLevel(logging.WARNING)
    try:
        cfg, scenario = _load(args)
    except ConfigError as exc:
        print(f"dedc-sim: {exc}", file=sys.stderr)
        return ExitCode.USAGE

    import can

    from dedc_hil.config.outputs import output_errors
    from sim_device.control import ControlServer
    from sim_device.emulator import Emulator, EmulatorState

    try:
        bus = can.Bus(interface=cfg.interface, channel=cfg.channel)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        print(
            f"dedc-sim: cannot open {cfg.interface} channel {cfg.channel}: {exc}", file=sys.stderr
        )
        return ExitCode.FAULT
    try:
        truth = _truth_sink(cfg, scenario, args)
        emu = Emulator(cfg, scenario, bus, truth=truth)
        on_usr1 = cfg.faults.on_sigusr1

        def stop(signum, frame):
            emu.request_stop()

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        signal.signal(
            signal.SIGUSR1, lambda s, f: emu.submit_nowait({"op": "inject_many", "faults": on_usr1})
        )
        signal.signal(signal.SIGUSR2, lambda s, f: emu.submit_nowait({"op": "clear"}))
        timer = None
        with contextlib.ExitStack() as stack:
            if cfg.faults.control_socket:
                stack.enter_context(ControlServer(cfg.faults.control_socket, emu.submit))
            # opened here, not in emu.run (a no-op there then), which takes any error as an
            # internal one: a traceback and exit 1 for what is a bad output
            with output_errors(cfg.truth.path or "", _truth_where(args)):
                truth.start()
            if args.duration is not None:
                timer = threading.Timer(args.duration, emu.request_stop)
                timer.daemon = True
                timer.start()
            emu.run()
        if timer is not None:
            timer.cancel()
        if emu.state != EmulatorState.FAILED:  # a bus fault is the exit code to tell first
            with output_errors(cfg.truth.path or "", _truth_where(args)):
                truth.raise_failure()
    except ConfigError as exc:
        print(f"dedc-sim: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except OSError as exc:
        print(f"dedc-sim: {exc}", file=sys.stderr)
        return ExitCode.FAULT
    finally:
        bus.shutdown()
    if emu.state == EmulatorState.FAILED:
        print(f"dedc-sim: runtime fault: {emu.failure}", file=sys.stderr)
        return ExitCode.FAULT
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
