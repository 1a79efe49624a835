#!/usr/bin/env python3
"""How much a count of late wake-ups says (BENCHMARKS.md, Round 13): in N turns of 10 s at
1 kHz, cyclictest, then benchmark 5's plain Python loop in a small process of its own, then
the same loop in this process after a demo run (as big as benchmark 5's). Prints each turn's
late wake-ups (every deadline a wake-up passed) and the totals.

    .venv/bin/python tools/bench/late_turns.py 6
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from demo import _cyclictest_figures, _cyclictest_run, _deadlines_passed, plain_python_loop

from dedc_hil.runtime import rt
from dedc_hil.runtime.demo import run_demo

PERIOD_US = 1000
TURN_CYCLES = 10_000

# plain_python_loop's loop written out: importing it (tools/bench/demo.py) would load numpy
# and the demo's modules, and the point of this process is to be small
SMALL = f"""
import json
from dedc_hil.runtime import rt
rt.apply_realtime(rt.RealtimeSettings(timer_slack_ns=1))
clock, late_us = rt.CycleClock({PERIOD_US * 1000}), []
for _ in range({TURN_CYCLES}):
    tick = clock.wait_next()
    late_us.append((tick.late_ns + tick.skipped * {PERIOD_US * 1000}) / 1000)
print(json.dumps(late_us))
"""


def main(turns: int) -> None:
    rt.apply_realtime(rt.RealtimeSettings(timer_slack_ns=1))  # as benchmark 5's loops
    with tempfile.TemporaryDirectory() as tmp:
        run_demo(None, Path(tmp) / "warm.mcap", "lockstep", duration_s=1.0)
    late = {"cyclictest": [], "small process": [], "the demo's process": []}
    for turn in range(turns):
        ct = _cyclictest_run(PERIOD_US, TURN_CYCLES)
        if ct is None:
            sys.exit("no cyclictest: apt-get install -y rt-tests")
        late["cyclictest"].append(_cyclictest_figures([ct], PERIOD_US)["over_period"])
        small = subprocess.run(
            [sys.executable, "-c", SMALL], capture_output=True, text=True, check=True
        ).stdout
        late["small process"].append(_deadlines_passed(np.array(json.loads(small)), PERIOD_US))
        big = plain_python_loop(PERIOD_US, TURN_CYCLES)
        late["the demo's process"].append(_deadlines_passed(big, PERIOD_US))
        print(f"turn {turn + 1}: " + ", ".join(f"{k} {v[-1]}" for k, v in late.items()))
    for key, counts in late.items():
        print(f"{key}: {counts}, total {sum(counts)}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 6)
