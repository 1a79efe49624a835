"""How long `dedc-hil inspect` takes on a one-hour 1 kHz log, and how much memory it needs.

    .venv/bin/python tools/bench/inspect_log.py [--hours 1.0] [--log /tmp/bench_1h.mcap] [--keep]
                                            [--truth] [--jobs N]

Generates the log itself (unless --log names one that exists and --keep was given before):
the cycles of a real `simulate` run of fig9c_consensus_de repeated with fresh seq and t, plus
what a realtime `run` adds (late_us and exec_us every cycle, a held TPDO now and then, a few
overrun skips with their /events warnings); --truth adds /sim/truth like a simulate log. Then
it runs `dedc-hil inspect --json` in a child process, so the figures are the command's own:
wall time, cycles per second, CPU time and peak RSS of the command (getrusage of children;
with --jobs N the decoding processes are children of multiprocessing's fork server and are
not counted). The machine's load average is printed with it: on a shared box the wall time
depends on it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from dedc_hil import simulate  # noqa: E402
from dedc_hil.config import load_scenario, scenario_yaml  # noqa: E402
from dedc_hil.recorder.encoding import encode_cycle, encode_truth  # noqa: E402
from dedc_hil.recorder.schemas import CYCLE, TRUTH, LogLevel  # noqa: E402
from dedc_hil.recorder.writer import McapLog  # noqa: E402

SCENARIO = ROOT / "config" / "scenarios" / "fig9c_consensus_de.yaml"
PERIOD_NS = 1_000_000
MISSED_EVERY = 9973  # cycles between held TPDOs (a prime, so they drift through chunks)
SKIP_EVERY = 600_000  # cycles between overruns that skip one cycle


class _Capture:
    """A simulate sink that keeps the encoded payloads instead of writing them."""

    def __init__(self) -> None:
        self.cycles: list[bytes] = []
        self.truth: list[bytes] = []

    def write_cycle(self, record: dict, log_time_ns: int) -> None:
        self.cycles.append(encode_cycle(record))

    def write_truth(self, record: dict, log_time_ns: int) -> None:
        self.truth.append(encode_truth(record))

    def write_event(self, level: int, message: str, log_time_ns: int) -> None:
        pass


def _tail(payload: bytes, first_key: bytes) -> bytes:
    """The payload from its first per-link field on: what stays when seq and t change."""
    return payload[payload.index(first_key) :]


def generate(path: Path, hours: float, with_truth: bool) -> int:
    scenario = load_scenario(SCENARIO)
    capture = _Capture()
    simulate.run(scenario, capture)
    cycle_tails = [_tail(p, b',"q":')[:-1] for p in capture.cycles]  # without the closing }
    truth_tails = [_tail(p, b',"q":') for p in capture.truth]
    n_template = len(cycle_tails)
    n_cycles = round(hours * 3600 * 1000)
    rng = np.random.default_rng(1)
    metadata = {
        "version": "bench",
        "config": scenario_yaml(SCENARIO),
        "scenario": scenario.name,
        "mode": "realtime",
    }
    started = time.monotonic()
    written = 0
    with McapLog(path, metadata) as log:
        log.write_event(LogLevel.INFO, "bench: generated realtime-like log", 0)
        seq = 0
        while seq < n_cycles:
            block = min(100_000, n_cycles - seq)
            late = np.round(rng.gamma(2.0, 15.0, block), 1).tolist()
            execs = np.round(rng.gamma(6.0, 20.0, block), 1).tolist()
            for j in range(block):
                k = seq + j
                if k and k % SKIP_EVERY == 0:
                    log.write_event(LogLevel.WARNING, "overrun: skipped 1 cycle(s)", k * PERIOD_NS)
                    continue  # this seq never ran: a gap in /cycle
                log_time = k * PERIOD_NS
                tail = cycle_tails[k % n_template]
                extra = b',"late_us":%r,"exec_us":%r' % (late[j], execs[j])
                if k % MISSED_EVERY == MISSED_EVERY - 1:
                    extra += b',"missed":[false,true,false]'
                head = b'{"seq":%d,"t":%r' % (k, k * 0.001)
                log.write_message(CYCLE, head + tail + extra + b"}", log_time)
                if with_truth:
                    truth_head = b'{"t":%r' % (k * 0.001)
                    log.write_message(TRUTH, truth_head + truth_tails[k % n_template], log_time)
                written += 1
            seq += block
            rate = seq / (time.monotonic() - started)
            print(f"generate: {seq}/{n_cycles} cycles ({rate:.0f}/s)", file=sys.stderr)
    return written


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--log", type=Path, default=Path("/tmp/bench_1h.mcap"))
    ap.add_argument("--keep", action="store_true", help="reuse --log if it exists")
    ap.add_argument("--truth", action="store_true", help="also write /sim/truth every cycle")
    ap.add_argument("--jobs", type=int, help="passed to inspect (default: its own choice)")
    args = ap.parse_args()

    if not (args.keep and args.log.exists()):
        t0 = time.monotonic()
        n = generate(args.log, args.hours, args.truth)
        print(f"generated {n} cycles in {time.monotonic() - t0:.1f} s -> {args.log}")
    size_mb = args.log.stat().st_size / 1e6
    print(f"log: {args.log} ({size_mb:.0f} MB)")

    cmd = [str(ROOT / ".venv" / "bin" / "dedc-hil"), "inspect", str(args.log), "--json"]
    if not Path(cmd[0]).exists():
        cmd = [sys.executable, "-m", "dedc_hil.cli", *cmd[1:]]
    if args.jobs is not None:
        cmd += ["--jobs", str(args.jobs)]
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall_s = time.monotonic() - t0
    if result.returncode != 0:
        print(result.stderr, file=sys.stderr)
        return result.returncode
    report = json.loads(result.stdout)
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    peak_rss_mb = usage.ru_maxrss / 1024  # KiB on Linux
    cpu_s = usage.ru_utime + usage.ru_stime
    cycles = report["cycles"]["count"]
    print(f"command: {' '.join(cmd)}")
    print(
        f"inspect: {cycles} cycles in {wall_s:.1f} s ({cycles / wall_s / 1e3:.0f} k cycles/s, "
        f"{wall_s / cycles * 1e6:.2f} us/cycle), CPU {cpu_s:.1f} s, peak RSS {peak_rss_mb:.0f} MB"
    )
    load_after = os.getloadavg()[0]
    print(f"cpus: {os.cpu_count()}, load average {load_before:.2f} before, {load_after:.2f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
