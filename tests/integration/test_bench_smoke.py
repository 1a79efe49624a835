"""tools/bench --smoke: every benchmark runs for a moment, so that none of them can rot.

Asserts that each one ran and produced figures, never how fast anything was (these machines
stall for tens of ms now and then; timing lives in BENCHMARKS.md, not in tests). Benchmark 3
needs a real vcan0: skipped here unless the host has one (then 0.2 s per master).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_every_benchmark_runs_briefly(tmp_path):
    out = tmp_path / "bench.json"
    env = {k: v for k, v in os.environ.items() if k != "DEDC_VCAN_RUNNER"}  # no guest here
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "bench"), "--smoke", "--json", str(out)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    sections = result["sections"]
    assert sorted(sections) == ["1", "2", "3", "4", "5", "6", "7", "8", "9"]
    for key in ("1", "2", "4", "5", "6", "7", "8", "9"):
        assert not sections[key]["skipped"], (key, sections[key]["skipped"])
        assert sections[key]["data"], key
    if not Path("/sys/class/net/vcan0").exists():
        assert "no vcan0" in sections["3"]["skipped"]
    # the printed table carries every benchmark and the machine it ran on
    for key in ("| 1 |", "| 2 |", "| 4 |", "| 5 |", "| 6 |", "| 7 |", "| 8 |", "| 9 |"):
        assert key in proc.stdout
    assert "nproc:" in proc.stdout and "kernel:" in proc.stdout
    # figures that are exact, not timing: the bus-load arithmetic of the default config
    assert sections["6"]["data"]["bits_per_cycle"] == 745
    assert sections["2"]["data"]["written"] > 0  # the recorder wrote what it was fed
    assert "total_us" in sections["1"]["data"]["paced at 1 kHz, idle_poll"]  # its eighth loop
    # N links on B buses: every case with B <= N, its frames and per-bus loads (arithmetic)
    scaling = sections["8"]["data"]
    assert sorted(scaling) == ["12x1", "12x2", "12x4", "3x1", "3x2", "6x1", "6x2", "6x4"]
    assert scaling["12x4"]["frames"] == 4 + 2 * 12
    assert [round(x, 3) for x in scaling["12x4"]["loads"]] == [0.745] * 4


def test_a_stall_counts_every_deadline_it_passed_as_cyclictest_does():
    """Benchmark 5 compares late wake-ups with cyclictest's count, whose timer fires once for
    every period a stall passed: 3.4 ms late at 1 ms is three late wake-ups there, so it must
    be three for the daemon's cycle too (it skips them), not one."""
    sys.path.insert(0, str(REPO / "tools" / "bench"))
    try:
        import demo
    finally:
        sys.path.remove(str(REPO / "tools" / "bench"))
    assert demo._deadlines_passed([3400.0, 999.9, 1000.0, 20.0, 0.0], 1000) == 3 + 0 + 1
    assert demo._deadlines_passed([], 1000) == 0
