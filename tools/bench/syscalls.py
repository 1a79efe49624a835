#!/usr/bin/env python3
"""Syscalls and clock reads per cycle of the daemon on a real SocketCAN bus, counted by
`strace -f -c` (every thread of the daemon's process; the drives run in their own process,
outside strace). Needs vcan0 and strace; run in the vcan guest:

    ../shared/vcan-vm/run ".venv/bin/python tools/bench/syscalls.py --mode lockstep"
    ../shared/vcan-vm/run ".venv/bin/python tools/bench/syscalls.py --root /work/main"

Per cycle = the difference of two runs (``--seconds`` and three times that) divided by the
difference of their cycle counts, so start-up, bring-up and the stop cancel out. In the guest
`clock_gettime` is a real syscall (user-mode Linux has no vDSO), so the clock reads are in the
count; on a host with a vDSO they would not be. ``--root`` runs another checkout's dedc_hil
(e.g. main, for the figures before a change) with this script. Prints one
``BENCH_SYSCALLS_JSON {...}`` line.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve()
ROOT = HERE.parents[2]
MARK = "BENCH_SYSCALLS_JSON "


def run_daemon(mode: str, seconds: float, channel: str, out: Path, kernel_sync: bool) -> None:
    """One daemon run against drives already on the bus; prints its cycle count."""
    from dedc_hil.runtime.daemon import Daemon
    from dedc_hil.runtime.daemon_config import load_config, with_overrides
    from dedc_hil.runtime.runplan import prepare
    from dedc_hil.runtime.sdnotify import Notifier

    over = {"bus.interface": "socketcan", "bus.channel": channel, "cycle.mode": mode}
    # A traced guest freezes for longer than the drives' 150 ms heartbeat consumer at times.
    over["master.consumer_time_ms"] = 5000
    if mode == "realtime":  # strace makes late TPDOs common: hold them rather than fault
        over.update({"cycle.max_missed_tpdo": 1000, "cycle.tpdo_deadline_fraction": 0.9})
    if kernel_sync:
        over["cycle.sync"] = "kernel"
    cfg = with_overrides(load_config(None), **over)
    scenario = Path(os.environ.get("DEDC_ROOT", ROOT)) / "config/scenarios" / _scenario(mode)
    plan = prepare(cfg, scenario_path=scenario, out=out, duration_s=seconds)
    report = Daemon(plan, notifier=Notifier(None), install_signals=False).run()
    print(json.dumps({"cycles": report.cycles, "exit": int(report.exit_code)}), flush=True)


def _scenario(mode: str) -> str:
    # Realtime at 1 kHz under strace in the one-CPU guest would be mostly overruns; 100 Hz runs.
    return "hil_fig9c.yaml" if mode == "lockstep" else "hil_rt_100hz.yaml"


def _strace_counts(path: Path) -> dict[str, int]:
    """syscall -> calls from `strace -c` output (errors included: a failed call is a call)."""
    counts = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        # % time, seconds, usecs/call, calls, [errors], syscall
        if len(parts) >= 5 and parts[0].replace(".", "").isdigit() and parts[-1] != "total":
            counts[parts[-1]] = int(parts[3])
    return counts


def measure(mode: str, seconds: float, channel: str, root: Path, kernel_sync: bool) -> dict:
    sim_mode = "lockstep" if mode == "lockstep" else "realtime"
    env = dict(os.environ, PYTHONPATH=str(root), DEDC_ROOT=str(root))
    runs = []
    with tempfile.TemporaryDirectory(prefix="dedc-syscalls-") as tmp_name:
        tmp = Path(tmp_name)
        # strace slows the daemon by several times: the emulator's watchdogs (a fault after
        # 10 SYNCs without an RPDO, 0.5 s without a SYNC) would stop the run; this counts
        # syscalls, not safety, so they are off here.
        sim_cfg = yaml.safe_load((root / "config/sim.yaml").read_text())
        sim_cfg["watchdog"].update({"max_syncs_without_rpdo": 0, "sync_timeout_s": 0.0})
        (tmp / "sim.yaml").write_text(yaml.safe_dump(sim_cfg))
        for k, dur in enumerate((seconds, 3 * seconds)):
            sim = subprocess.Popen(
                [sys.executable, "-m", "sim_device", "--mode", sim_mode]
                + ["--config", str(tmp / "sim.yaml")]
                + ["--scenario", str(root / "config/scenarios" / _scenario(mode))]
                + ["--interface", "socketcan", "--channel", channel],
                cwd=root,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                time.sleep(3.0)  # the emulator's start-up (no frame to wait for: strace'd below)
                trace = tmp / f"strace{k}.txt"
                cmd = ["strace", "-f", "-c", "-o", str(trace), sys.executable, str(HERE)]
                cmd += ["run", "--mode", mode, "--seconds", str(dur), "--channel", channel]
                cmd += ["--out", str(tmp / f"run{k}.mcap")] + (["--kernel-sync"] * kernel_sync)
                done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
                if done.returncode != 0:
                    raise RuntimeError(done.stderr[-2000:])
                result = json.loads(done.stdout.strip().splitlines()[-1])
                if result["exit"] != 0:
                    raise RuntimeError(f"daemon run failed: {done.stderr[-1500:]}")
                runs.append((result["cycles"], _strace_counts(trace)))
            finally:
                sim.terminate()
                sim.wait(10)
    (c1, s1), (c2, s2) = runs
    if c2 <= c1:
        raise RuntimeError(f"the longer run had no more cycles ({c1}, {c2})")
    per = {
        name: round((s2.get(name, 0) - s1.get(name, 0)) / (c2 - c1), 2)
        for name in sorted(set(s1) | set(s2))
    }
    per = {k: v for k, v in per.items() if abs(v) >= 0.05}
    return {
        "mode": mode,
        "kernel_sync": kernel_sync,
        "root": str(root),
        "cycles": [c1, c2],
        "per_cycle": per,
        "total_per_cycle": round(sum(per.values()), 2),
        "clock_gettime_per_cycle": per.get("clock_gettime", 0.0),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("role", nargs="?", default="count", choices=("count", "run"))
    parser.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    parser.add_argument("--seconds", type=float, default=1.0)
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--root", type=Path, default=ROOT, help="checkout whose dedc_hil runs")
    parser.add_argument("--kernel-sync", action="store_true", help="realtime: SYNC by the BCM")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    if args.role == "run":
        run_daemon(args.mode, args.seconds, args.channel, args.out, args.kernel_sync)
        return 0
    result = measure(args.mode, args.seconds, args.channel, args.root.resolve(), args.kernel_sync)
    print(MARK + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
