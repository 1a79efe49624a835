#!/usr/bin/env python3
"""Benchmark: the emulator's lockstep cycle rate against a bare python-can exchange.

One run measures, with the same minimal master (sim_device.minimaster: SYNC, wait for every
TPDO1, send every RPDO1):

1. bare: the drives are a bare python-can loop that answers each SYNC with N prebuilt TPDOs
   and reads the RPDOs, nothing else: the cost of the frames themselves;
2. dedc-sim: the emulator (``python -m sim_device --mode lockstep``), drives enabled in CST and
   commanded every cycle: NMT, CiA 402, the watchdog, LinkBank physics, heartbeats.

On socketcan the drives run in a second process, as they would; on python-can's ``virtual``
interface (no processes can share it) in a thread of this one, for a smoke test only.

    tools/bench/sim.py [--interface socketcan] [--channel vcan0] [--seconds 1] [--rounds 10]
                       [--json] [--check] [--target 0.8]

This is a benchmark, not a test: it prints the figures and exits 0 (``--check`` exits 1 when
the emulator is below ``--target`` of the bare rate). Inside the vcan-vm guest run it as
``../shared/vcan-vm/run ".venv/bin/python tools/bench/sim.py"``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from dedc_hil.fieldbus import cia402  # noqa: E402
from sim_device.minimaster import MiniMaster  # noqa: E402

WARMUP_S = 0.3


# -- the bare drives ---------------------------------------------------------------------------


def bare_drives(bus: can.BusABC, node_ids: tuple[int, ...], stop: threading.Event) -> int:
    """Answer each SYNC with one TPDO1 per node; read everything else. Nothing more."""
    tpdos = [
        can.Message(
            arbitration_id=cia402.tpdo1_id(n),
            is_extended_id=False,
            data=cia402.encode_tpdo1(0x1237, 0, 0),
        )
        for n in node_ids
    ]
    syncs = 0
    while not stop.is_set():
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == cia402.SYNC_ID:
            syncs += 1
            for tpdo in tpdos:
                bus.send(tpdo)
    return syncs


def _drives_child(args: argparse.Namespace) -> int:
    """The drive side of the socketcan benchmark, switching sides on SIGUSR1.

    It starts as the bare drives; each SIGUSR1 swaps to the other side: a fresh `Emulator`
    on the same socket, set up exactly as ``dedc-sim`` sets it up from config/sim.yaml
    (lockstep), or back to the bare loop. Switching inside one process lets the benchmark
    alternate many short rounds without a Python start-up (seconds in the guest) per round.
    """
    from sim_device.config import build_scenario, load_sim_config, with_overrides
    from sim_device.emulator import Emulator

    cfg = load_sim_config(ROOT / "config" / "sim.yaml")
    cfg = with_overrides(cfg, mode="lockstep", interface=args.interface, channel=args.channel)
    scenario = build_scenario(cfg)
    node_ids = tuple(range(1, args.nodes + 1))
    switch, done = threading.Event(), threading.Event()
    current: list[Emulator] = []

    def on_usr1(signum, frame):
        switch.set()
        for emu in current:
            emu.request_stop()

    def on_term(signum, frame):
        done.set()
        on_usr1(signum, frame)

    signal.signal(signal.SIGUSR1, on_usr1)
    signal.signal(signal.SIGTERM, on_term)
    with can.Bus(interface=args.interface, channel=args.channel) as bus:
        # Each phase ends with a line of its CPU time (user + system, this process only) per
        # SYNC: unlike the cycle rate, that does not depend on who else shares the CPU.
        while not done.is_set():
            print("bare", flush=True)
            cpu0 = time.process_time()
            syncs = bare_drives(bus, node_ids, switch)
            _cpu_line("bare", time.process_time() - cpu0, syncs)
            switch.clear()
            if done.is_set():
                break
            emu = Emulator(cfg, scenario, bus)
            current.append(emu)
            print("emulator", flush=True)
            cpu0 = time.process_time()
            emu.run()
            _cpu_line("emulator", time.process_time() - cpu0, emu.sync_count)
            current.clear()
            switch.clear()
            if emu.failure is not None:
                raise emu.failure
    return 0


# -- the master side -------------------------------------------------------------------------


class CountingMaster(MiniMaster):
    """The minimal master, counting every SYNC it puts on the bus (cycles and bring-up)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.syncs_sent = 0

    def sync(self) -> None:
        super().sync()
        self.syncs_sent += 1


def measure(master: MiniMaster, seconds: float, enable: bool) -> float:
    commands = None
    if enable:
        master.start_and_enable()
        commands = {n: (0x0F, 50) for n in master.node_ids}
    else:
        commands = {n: (0x0F, 0) for n in master.node_ids}
    end_warmup = time.perf_counter() + WARMUP_S
    while time.perf_counter() < end_warmup:
        master.cycle(commands)
    n = 0
    t0 = time.perf_counter()
    end = t0 + seconds
    while True:
        master.cycle(commands)
        n += 1
        now = time.perf_counter()
        if now >= end:
            return n / (now - t0)


def wait_for_bootups(bus: can.BusABC, node_ids: tuple[int, ...], timeout_s: float) -> None:
    want = {cia402.heartbeat_id(n) for n in node_ids}
    end = time.monotonic() + timeout_s
    while want and time.monotonic() < end:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id in want and bytes(msg.data) == b"\x00":
            want.discard(msg.arbitration_id)
    if want:
        raise RuntimeError(f"no boot-up from {sorted(w - 0x700 for w in want)}")


@contextlib.contextmanager
def drives_process(cmd: list[str], ready: str | None):
    log = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        stdout=subprocess.PIPE if ready else subprocess.DEVNULL,
        stderr=log,
        text=True,
    )
    try:
        if ready:
            line = proc.stdout.readline()
            if ready not in line:
                raise RuntimeError(f"{cmd[2:]} did not start")
        yield proc
    except Exception:
        log.seek(0)
        sys.stderr.write(log.read()[-3000:])
        raise
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()


def bench_socketcan(args: argparse.Namespace) -> dict:
    """Many short alternating rounds, bare then emulator, against one drive process.

    These machines drift and stall by tens of percent over seconds (other guests share the
    CPUs), so a single long measurement of each side would compare moments, not sides. Each
    round pairs a bare and an emulator measurement taken seconds apart; the figures are the
    medians over the rounds, and the median of the paired ratios.
    """
    node_ids = tuple(range(1, args.nodes + 1))
    child = [sys.executable, str(Path(__file__).resolve()), "--role", "drives"]
    child += ["--interface", args.interface, "--channel", args.channel]
    child += ["--nodes", str(args.nodes)]
    bare, emulator = [], []
    cpu: dict[str, list[float]] = {"bare": [], "emulator": []}
    # Per phase, the SYNCs this master sent and the SYNCs the drive process says it received:
    # two ends of the bus that must agree, or the figures count cycles that did not happen.
    syncs: list[dict] = []

    def phase(side: str, rates: list[float], enable: bool, next_word: str) -> None:
        sent0 = master.syncs_sent
        rates.append(measure(master, args.seconds, enable=enable))
        proc.send_signal(signal.SIGUSR1)
        seen = _expect(proc, next_word, cpu)
        syncs.append({"side": side, "sent": master.syncs_sent - sent0, "seen": seen})

    with can.Bus(interface=args.interface, channel=args.channel) as bus:
        master = CountingMaster(bus, node_ids, timeout_s=2.0)
        with drives_process(child, ready="bare") as proc:
            for _ in range(args.rounds):
                time.sleep(0.05)
                phase("bare", bare, False, "emulator")
                wait_for_bootups(bus, node_ids, 20.0)
                phase("emulator", emulator, True, "bare")
                master.drain(0.1)
    paired = [e / b for b, e in zip(bare, emulator, strict=True)]
    return {
        "bare_cycles_per_s": statistics.median(bare),
        "emulator_cycles_per_s": statistics.median(emulator),
        "paired_ratio_median": statistics.median(paired),
        "bare_drive_cpu_us_per_cycle": 1e6 * statistics.median(cpu["bare"]),
        "emulator_cpu_us_per_cycle": 1e6 * statistics.median(cpu["emulator"]),
        "bare_rounds": bare,
        "emulator_rounds": emulator,
        "syncs": syncs,
    }


def _cpu_line(side: str, cpu_s: float, syncs: int) -> None:
    print(json.dumps({"side": side, "cpu_s": cpu_s, "syncs": syncs}), flush=True)


def _expect(
    proc: subprocess.Popen, word: str, cpu: dict[str, list[float]] | None = None
) -> int | None:
    """Read the drive process's lines up to ``word``, collecting its CPU-per-SYNC reports.

    Returns the SYNC count of the last phase report read (None without one).
    """
    seen = None
    while True:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"drive process ended, expected {word!r}")
        if line.startswith("{"):
            report = json.loads(line)
            seen = report["syncs"]
            if cpu is not None and report["syncs"]:
                cpu[report["side"]].append(report["cpu_s"] / report["syncs"])
            continue
        if word not in line:
            raise RuntimeError(f"drive process said {line!r}, expected {word!r}")
        return seen


def bench_virtual(args: argparse.Namespace) -> dict:
    """Smoke mode: everything in this process on python-can's virtual bus."""
    from dataclasses import replace

    from sim_device.config import build_scenario, default_config
    from sim_device.emulator import Emulator

    node_ids = tuple(range(1, args.nodes + 1))
    channel = f"bench-{os.getpid()}"
    with (
        can.Bus(interface="virtual", channel=channel) as bus,
        can.Bus(interface="virtual", channel=channel) as drive_bus,
    ):
        master = MiniMaster(bus, node_ids, timeout_s=2.0)
        stop = threading.Event()
        t = threading.Thread(target=bare_drives, args=(drive_bus, node_ids, stop), daemon=True)
        t.start()
        bare = measure(master, args.seconds, enable=False)
        stop.set()
        t.join(2)
        master.drain(0.05)
        cfg = replace(default_config(), node_ids=node_ids)
        if args.nodes != 3:
            raise SystemExit("--interface virtual runs the default 3 Table II links only")
        with Emulator(cfg, build_scenario(cfg), drive_bus, mode="lockstep"):
            emulator = measure(master, args.seconds, enable=True)
    return {"bare_cycles_per_s": bare, "emulator_cycles_per_s": emulator}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--interface", default="socketcan")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--seconds", type=float, default=1.0, help="measuring time per side and round")
    p.add_argument("--rounds", type=int, default=10, help="bare/emulator rounds (socketcan)")
    p.add_argument("--nodes", type=int, default=3)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--check", action="store_true", help="exit 1 below --target")
    p.add_argument("--target", type=float, default=0.8)
    p.add_argument(
        "--role",
        choices=("master", "drives"),
        default="master",
        help=argparse.SUPPRESS,
    )
    args = p.parse_args(argv)
    if args.role == "drives":
        return _drives_child(args)
    result = bench_virtual(args) if args.interface == "virtual" else bench_socketcan(args)
    ratio = result["emulator_cycles_per_s"] / result["bare_cycles_per_s"]
    result.update(
        ratio=ratio,
        nodes=args.nodes,
        interface=args.interface,
        channel=args.channel,
        seconds=args.seconds,
        rounds=args.rounds,
    )
    if args.json:
        print(json.dumps(result, sort_keys=True))
    else:
        where = (
            args.interface if args.interface == "virtual" else f"{args.interface} {args.channel}"
        )
        rounds = f", {args.rounds} rounds (medians)" if "bare_rounds" in result else ""
        head = f"bench sim: {args.nodes} drives, lockstep, {where}"
        print(f"{head}, {args.seconds:g} s per side{rounds}")
        print(f"  frames per cycle: SYNC + {args.nodes} TPDO1 + {args.nodes} RPDO1")
        print(f"  bare python-can exchange : {result['bare_cycles_per_s']:8.1f} cycles/s")
        print(f"  dedc-sim emulator        : {result['emulator_cycles_per_s']:8.1f} cycles/s")
        target = f"(target >= {100 * args.target:.0f} %)"
        print(f"  ratio                    : {100 * ratio:8.1f} %   {target}")
        if "bare_rounds" in result:
            each = ", ".join(
                f"{b:.0f}/{e:.0f}"
                for b, e in zip(result["bare_rounds"], result["emulator_rounds"], strict=True)
            )
            print(f"  paired ratio, median     : {100 * result['paired_ratio_median']:8.1f} %")
            print(
                "  drive-side CPU per cycle : "
                f"bare {result['bare_drive_cpu_us_per_cycle']:.0f} us, "
                f"emulator {result['emulator_cpu_us_per_cycle']:.0f} us"
            )
            print(f"  rounds (bare/emulator)   : {each}")
    if args.check and ratio < args.target:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
