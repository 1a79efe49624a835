#!/usr/bin/env python3
"""Every dedc-hil benchmark in one run, each next to its reference measured in the same run
(issue #6). Prints the machine, the command, and a markdown figures table for BENCHMARKS.md.

    .venv/bin/python tools/bench                    # the full run, ~8 minutes
    .venv/bin/python tools/bench --smoke            # every benchmark for a fraction of a s
    .venv/bin/python tools/bench --only 1,6 --json out.json

1 cycle cost on the host by stage (tools/bench/cycle.py)   5 realtime jitter vs cyclictest
2 recorder (tools/bench/recorder.py)                       6 bus load (dedc_hil.fieldbus.busload)
3 lockstep on vcan0, 3 masters (tools/bench/vcan.py)       7 scaling with N links (cycle.py)
4 in-process lockstep demo (tools/bench/demo.py)           8 N links on B buses (scaling.py)
9 core step vs its float floor (core.py)

Benchmark 3 needs a real SocketCAN vcan0: it runs here when the host has one, else through
``--vcan-runner CMD`` / $DEDC_VCAN_RUNNER (e.g. ../shared/vcan-vm/run, which runs CMD in a
small Linux guest), else it is skipped with a note. Nothing is installed by this script:
benchmark 5 says how to get cyclictest when it is missing. Not part of the test suite
(tests/integration/test_bench_smoke.py runs ``--smoke``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

TOOLS = Path(__file__).resolve().parent
ROOT = TOOLS.parents[1]
if str(TOOLS) not in sys.path:  # the helper modules sit beside this file
    sys.path.insert(0, str(TOOLS))

from stats import Section, markdown, ratio_text, verdict  # noqa: E402

from dedc_hil.fieldbus import busload  # noqa: E402

ALL = ("1", "2", "3", "4", "5", "6", "7", "8", "9")


# -- machine ------------------------------------------------------------------------------------


def _cmd(args: list[str]) -> str:
    try:
        return subprocess.run(args, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def machine() -> dict[str, str]:
    lscpu = _cmd(["lscpu"]).splitlines()
    model = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Model name")), "")
    hyper = next((ln.split(":", 1)[1].strip() for ln in lscpu if ln.startswith("Hypervisor")), "")
    return {
        "date": _cmd(["date"]),
        "nproc": _cmd(["nproc"]),
        "cpu": model + (f" ({hyper} guest)" if hyper else ""),
        "kernel": platform.release(),
        "python": sys.version.split()[0],
        "load_average": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "lscpu_head": "\n".join(lscpu[:10]),
    }


# -- 6: bus load --------------------------------------------------------------------------------


def bench_busload(
    n_drives: int = 3, period_s: float = 0.001, bitrate: int | None = None
) -> Section:
    s = Section("6", "Bus load, classical CAN, worst-case bit stuffing")
    rate = bitrate or busload.CLASSICAL_MAX_BITRATE
    dlcs = busload.cycle_frame_dlcs(n_drives)
    bits = busload.bits_per_cycle(dlcs)
    best = sum(busload.frame_bits_unstuffed(n) for n in dlcs)
    load, warning = busload.check(dlcs, period_s, bitrate)
    max_hz = busload.max_cycle_rate_hz(dlcs, busload.CLASSICAL_MAX_BITRATE)
    s.add(
        f"bits per cycle: SYNC + {n_drives} TPDO1 (8 B) + {n_drives} RPDO1 (4 B), 11-bit ids",
        f"{bits} bits worst case ({busload.frame_bits_worst(0)} + {n_drives}x"
        f"{busload.frame_bits_worst(8)} + {n_drives}x{busload.frame_bits_worst(4)})",
        f"no stuffing: {best} bits",
        ratio_text(bits, best),
        "",
        "",
    )
    s.add(
        f"bus load at {1 / period_s:g} Hz on {rate / 1000:g} kbit/s",
        f"{load:.1%}",
        f"no stuffing: {best / (rate * period_s):.1%}",
        "",
        f"<= {busload.WARN_LOAD_FRACTION:.0%} (daemon warns above)",
        verdict(warning is None),
    )
    s.add(
        "highest cycle rate on 1 Mbit/s classical CAN",
        f"{max_hz:.0f} Hz at 100 % load; {max_hz * busload.WARN_LOAD_FRACTION:.0f} Hz at 80 %",
        f"no stuffing: {busload.CLASSICAL_MAX_BITRATE / best:.0f} Hz",
        "",
        "",
        "",
    )
    fits = {
        n: busload.load_fraction(busload.cycle_frame_dlcs(n), period_s, rate) for n in (1, 3, 4, 8)
    }
    s.add(
        f"load for N drives at {1 / period_s:g} Hz",
        ", ".join(f"N={n}: {f:.0%}" for n, f in fits.items()),
        "",
        "",
        "",
        "",
    )
    hb_bits_s = n_drives * busload.frame_bits_worst(1) / 0.1
    s.notes.append(
        "Formula: Davis, Burns, Bril, Lukkien, Real-Time Systems 35 (2007), sect. 3: "
        "C = 8n + 47 + floor((34 + 8n - 1)/4) bits for an n-byte base frame, 3-bit intermission "
        "included (8 bytes: 135 bits). The issue's '8n + 44 + ...' leaves out the 3 intermission "
        "bits; with them the published 135 bits comes out (tests/unit/test_busload.py checks it "
        "against published values and against bit-stuffed frames built bit by bit)."
    )
    s.notes.append(
        f"Not per cycle: heartbeats of {n_drives} drives every 100 ms add {hb_bits_s:.0f} bit/s "
        f"({hb_bits_s / rate:.2%}). Configuration: config/dedc-hil.yaml ({n_drives} drives, "
        f"its scenario's period {period_s:g} s), bitrate "
        + (f"{bitrate} bit/s." if bitrate else "null (vcan): 1 Mbit/s assumed, the best case.")
    )
    if warning:
        s.notes.append(f"daemon warning would read: {warning}")
    s.data = {"bits_per_cycle": bits, "unstuffed_bits": best, "load": load, "max_hz": max_hz}
    return s


# -- 3: vcan, here or through the runner --------------------------------------------------------


def bench_vcan(seconds: float, runner: str | None) -> Section:
    from vcan import MARK

    s = Section("3", "Lockstep throughput on vcan0, two processes")
    script = f"{shlex.quote(sys.executable)} tools/bench/vcan.py --seconds {seconds:g}"
    if Path("/sys/class/net/vcan0").exists():
        where = "this host's vcan0"
        cmd = ["bash", "-c", f"cd {shlex.quote(str(ROOT))} && {script}"]
    elif runner:
        where = f"vcan0 in the guest of {runner}"
        cmd = [runner, f"cd {shlex.quote(str(ROOT))} && {script}"]
    else:
        s.skipped = (
            "no vcan0 on this host and no --vcan-runner / DEDC_VCAN_RUNNER "
            "(e.g. DEDC_VCAN_RUNNER=../shared/vcan-vm/run)"
        )
        return s
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=600)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(MARK)]
    if not lines:
        tail = (proc.stdout + proc.stderr)[-600:]
        s.skipped = f"tools/bench/vcan.py gave no result (exit {proc.returncode}): {tail}"
        return s
    r = json.loads(lines[-1][len(MARK) :])
    s.data = r
    bare, dmn, cop = r.get("bare", {}), r.get("daemon", {}), r.get("canopen", {})
    for name, d in (("bare", bare), ("daemon", dmn), ("canopen", cop)):
        if "error" in d:
            s.notes.append(f"{name} master failed: {d['error']}")

    def cps(d: dict) -> float:
        return float(d.get("cycles_per_s", float("nan")))

    s.add(
        "dedc-hil daemon + dedc-sim, cycles/s",
        f"{cps(dmn):,.0f} cycles/s ({dmn.get('cycles', 0)} cycles)",
        f"(a) bare python-can exchange: {cps(bare):,.0f} cycles/s",
        ratio_text(cps(dmn) * 100, cps(bare), " %"),
        ">= 70 % of (a)",
        verdict(cps(dmn) >= 0.7 * cps(bare)),
    )
    s.add(
        "dedc-hil daemon vs the canopen-package master (same emulator, core, recorder)",
        f"{cps(dmn):,.0f} cycles/s",
        f"(b) canopen SYNC producer + PDO callbacks: {cps(cop):,.0f} cycles/s",
        ratio_text(cps(dmn), cps(cop)),
        ">= 1.3x (b)",
        verdict(cps(dmn) >= 1.3 * cps(cop)),
    )
    jit = r.get("sync_jitter", {})
    if "kernel" in jit:
        k, py, ct = jit["kernel"], jit["python"], jit.get("cyclictest") or {}
        s.add(
            f"SYNC period jitter at {jit['period_us']:.0f} µs, kernel timestamps: BCM task "
            "(cycle.sync kernel) | Python timer (python)",
            f"BCM p50 {k['p50']:.0f} / p99 {k['p99']:.0f} µs (mean period "
            f"{k['mean_period_us']:.0f} µs) | Python p50 {py['p50']:.0f} / p99 {py['p99']:.0f} µs",
            f"cyclictest p50 {ct.get('p50', float('nan')):.0f} / p99 "
            f"{ct.get('p99', float('nan')):.0f} µs",
            ratio_text(k["p99"], ct.get("p99", float("nan"))),
            "BCM p99 <= 1.5x cyclictest's",
            verdict(k["p99"] <= 1.5 * ct.get("p99", float("inf"))),
        )
    for name, d in r.get("syscalls", {}).items():
        if "per_cycle" in d:
            calls = ", ".join(f"{k} {v:g}" for k, v in d["per_cycle"].items())
            s.add(
                f"syscalls per cycle, {name} (strace -f -c, all threads)",
                f"{d['total_per_cycle']:g} ({calls})",
                "",
                "",
                "",
                "",
            )
        elif "error" in d:
            s.notes.append(f"syscall count {name} failed: {d['error']}")
    sc = r.get("syscall_us", {})
    if "monotonic" in sc:
        s.add(
            "cost of one syscall on that kernel (µs)",
            f"clock read {sc['monotonic']:.2f}, empty recv {sc['recv_empty']:.1f}, "
            f"send {sc['send']:.1f}",
            "",
            "",
            "",
            "",
        )
    s.notes.append(
        f"Ran on {where} ({r.get('cpus')} CPU), {seconds:g} s per master. In the vcan-vm guest "
        "(user-mode Linux) every syscall traps to the host, clock reads included, and all "
        "processes share ONE CPU: these figures measure the guest's syscall cost more than our "
        "code; the row above shows what one syscall costs there."
    )
    return s


# -- the run ------------------------------------------------------------------------------------


def run(selected: tuple[str, ...], smoke: bool, runner: str | None) -> list[Section]:
    import core
    import cycle
    import demo
    import recorder
    import scaling

    plan = {
        "1": lambda: cycle.bench_cycle_cost(300 if smoke else 10_000),
        "2": lambda: recorder.bench_recorder(0.3 if smoke else 60.0),
        "3": lambda: bench_vcan(0.2 if smoke else 10.0, runner),
        "4": lambda: demo.bench_lockstep_demo(0.2 if smoke else None),
        "5": lambda: demo.bench_realtime_jitter(0.3 if smoke else 60.0),
        "6": lambda: bench_busload(),
        "7": lambda: cycle.bench_scaling(n_cycles=300 if smoke else 5000),
        "8": lambda: scaling.bench_bus_scaling(300 if smoke else 3000),
        "9": lambda: core.bench_core(300 if smoke else 20_000),
    }
    if smoke and runner and not Path("/sys/class/net/vcan0").exists():
        plan["3"] = lambda: Section("3", "Lockstep throughput on vcan0", skipped="smoke: no vcan0")
    sections = []
    for key in selected:
        t0 = time.monotonic()
        print(f"bench {key} ...", file=sys.stderr, flush=True)
        section = plan[key]()
        print(f"bench {key} done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
        sections.append(section)
    return sections


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smoke", action="store_true", help="each benchmark for a moment")
    parser.add_argument("--only", default=",".join(ALL), help="e.g. 1,6 (default: all)")
    parser.add_argument(
        "--vcan-runner",
        default=os.environ.get("DEDC_VCAN_RUNNER"),
        help="command that runs its argument where vcan0 exists (default $DEDC_VCAN_RUNNER)",
    )
    parser.add_argument("--json", help="write every raw figure to this file")
    args = parser.parse_args(argv)
    selected = tuple(k.strip() for k in args.only.split(",") if k.strip())
    unknown = [k for k in selected if k not in ALL]
    if unknown:
        parser.error(f"--only: unknown benchmark(s) {unknown}; choose from {','.join(ALL)}")
    logging.basicConfig(level=logging.ERROR, stream=sys.stderr)
    os.chdir(ROOT)
    info = machine()
    started = time.monotonic()
    sections = run(selected, args.smoke, args.vcan_runner)
    wall_s = time.monotonic() - started
    command = "tools/bench " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    print(f"command: {command.strip()}")
    for key in ("date", "nproc", "cpu", "kernel", "python", "load_average"):
        print(f"{key}: {info[key]}")
    print(f"wall time: {wall_s:.0f} s\n")
    print(markdown(sections))
    if args.json:
        payload = {
            "machine": info,
            "command": command,
            "wall_s": wall_s,
            "sections": {
                s.key: {"title": s.title, "skipped": s.skipped, "data": s.data} for s in sections
            },
        }
        Path(args.json).write_text(json.dumps(payload, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
